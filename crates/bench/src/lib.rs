//! `sightline-bench`: the paper's benchmarks (Finean et al., RA-L 2022, Sec. V).
//!
//! It owns the benchmark protocol, not the stack: the 2D benchmark
//! ([`two_d`]: generated environments, a step-based loop over the mapping,
//! planner and gaze crates on a flat map), the task lists and their parallel,
//! resumable, shardable execution ([`tasks`]), the results files and merging
//! ([`results`]), and the paper's tables and plots ([`report`]). The 3D
//! episodes come from `sightline-runner` through the caller (the `bench`
//! binary), so this crate does not depend on the runner or on rerun.

pub mod report;
pub mod results;
pub mod tasks;
pub mod two_d;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use sightline_core::RobotModel;
use sightline_gaze::GazeMethod;

pub use results::{
    BenchError, Key, ResultStore, Row, RunConfig, Shard, Timing, merge, read_config, read_rows,
};
pub use tasks::{Execution, TaskSpec, execute};
pub use two_d::Params2d;

/// Everything a run needs besides its tasks.
#[derive(Debug, Clone)]
pub struct RunSettings<'a> {
    pub out: &'a Path,
    pub methods: &'a [GazeMethod],
    pub shard: Shard,
    pub jobs: usize,
    pub progress: bool,
}

/// Runs (or resumes) the 2D benchmark into `settings.out`.
pub fn run_2d(
    params: &Params2d,
    settings: &RunSettings,
    interrupt: &AtomicBool,
) -> Result<Execution, BenchError> {
    if params.envs == 0 || params.pairs == 0 {
        return Err(BenchError::Invalid("--envs and --pairs must be at least 1".into()));
    }
    let config = RunConfig {
        benchmark: "2d".into(),
        methods: settings.methods.to_vec(),
        params: serde_json::json!({
            "envs": params.envs,
            "pairs": params.pairs,
            "seed": params.seed,
            "grid_cells": two_d::GRID_CELLS,
            "cell_m": two_d::CELL_M,
            "step_s": two_d::STEP_S,
            "speed": two_d::SPEED,
            "max_steps": two_d::MAX_STEPS,
        }),
        shard: settings.shard,
    };
    let (mut store, _) = ResultStore::open(settings.out, &config)?;
    let robot = RobotModel::builtin_hsr();
    let radius = two_d::robot_radius(&robot);
    let environments: Vec<two_d::Environment> =
        (0..params.envs).map(|e| two_d::environment(params.seed, e, params.pairs, radius)).collect();
    let tasks = two_d::tasks(params, settings.methods);
    execute(&tasks, settings.shard, &mut store, settings.jobs, interrupt, settings.progress, |task, stop| {
        two_d::run_episode(&environments[task.env], task.pair, task.method, task.seed, &robot, stop)
    })
}
