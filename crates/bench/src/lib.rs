//! `sightline-bench`: the paper's benchmarks (Finean et al., RA-L 2022, Sec. V).
//!
//! It owns the benchmark protocol, not the stack: every episode runs through
//! the runner's one closed loop. It holds the 2D benchmark ([`two_d`]:
//! generated environments, and the flat plant and ray cast that the runner's
//! episode runs on a one-layer map), the 3D and any-folder scene runs
//! ([`run_scenes`]), the task lists and their parallel, resumable, shardable
//! execution ([`tasks`]), the results files and merging ([`results`]), and
//! the paper's tables and plots ([`report`]), one benchmark's runs at
//! different settings side by side ([`compare`]), the 2D sensitivity grid of
//! Panning's rate × the camera range ([`sensitivity`]), and the randomized
//! dynamic benchmark ([`dynamic`]: generated scenes, run as scene files are). It does
//! not record (no rerun).

pub mod compare;
pub mod dynamic;
pub mod report;
pub mod results;
pub mod sensitivity;
pub mod tasks;
pub mod two_d;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use sightline_core::RobotModel;
use sightline_gaze::GazeMethod;
use sightline_runner::{NoObserver, RunOptions, run_episode};
use sightline_scene::{LoadedScene, Scene};

pub use dynamic::{ParamsDynamic, Span};
pub use results::{BenchError, Key, ResultStore, Row, RunConfig, Shard, merge, read_config, read_rows};
pub use tasks::{Execution, TaskSpec, execute};
pub use two_d::{Head2d, Params2d};

/// The 3D benchmark's scenes, in `scenes/`: the paper's (Sec. V-B), then the
/// whole-body goals (an arm over a table top, and the hardware experiment's pick).
pub const SCENES_3D: [&str; 7] =
    ["free", "one_obstacle", "occluded", "clutter", "dynamic", "overhang", "pick"];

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
    params.validate()?;
    let head = params.head;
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
            "pan_rate": head.pan_rate,
            "head_speed": head.head_speed,
            "range_cells": head.range_cells,
            "max_age": head.max_age,
            "age_histogram_clip": sightline_runner::AGE_CLIP,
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
        two_d::run_episode(&environments[task.env], task, &head, &robot, stop)
    })
}

/// Runs (or resumes) scene files into `settings.out`: every scene × `reps`
/// repetitions × method, repetition `r` with seed `seed + r`. `benchmark`
/// names the run in its configuration (`3d`, `scenes`).
pub fn run_scenes(
    benchmark: &str,
    paths: &[PathBuf],
    reps: u64,
    seed: u64,
    settings: &RunSettings,
    interrupt: &AtomicBool,
) -> Result<Execution, BenchError> {
    if reps == 0 {
        return Err(BenchError::Invalid("--reps must be at least 1".into()));
    }
    let mut scenes: Vec<LoadedScene> = Vec::new();
    let mut texts = Vec::new();
    for path in paths {
        let loaded = Scene::load(path)?;
        if scenes.iter().any(|s| s.scene.name == loaded.scene.name) {
            return Err(BenchError::Invalid(format!("two scenes are named `{}`", loaded.scene.name)));
        }
        let text = std::fs::read_to_string(path).map_err(|err| BenchError::io(path, err))?;
        texts.push(serde_json::json!({ "name": loaded.scene.name, "ron": text }));
        scenes.push(loaded);
    }
    let config = RunConfig {
        benchmark: benchmark.into(),
        methods: settings.methods.to_vec(),
        params: serde_json::json!({ "reps": reps, "seed": seed, "scenes": texts }),
        shard: settings.shard,
    };
    let (mut store, _) = ResultStore::open(settings.out, &config)?;
    let mut tasks = Vec::new();
    for (env, loaded) in scenes.iter().enumerate() {
        for rep in 0..reps {
            for &method in settings.methods {
                tasks.push(TaskSpec {
                    task: loaded.scene.name.clone(),
                    scene: loaded.scene.name.clone(),
                    method,
                    seed: seed + rep,
                    env,
                    pair: 0,
                });
            }
        }
    }
    execute(&tasks, settings.shard, &mut store, settings.jobs, interrupt, settings.progress, |task, stop| {
        run_scene(&scenes[task.env], task, stop)
    })
}

/// Runs (or resumes) the randomized dynamic benchmark into `settings.out`:
/// every generated task × method, each task's scene run as `bench scenes`
/// runs a file.
pub fn run_dynamic(
    params: &ParamsDynamic,
    settings: &RunSettings,
    interrupt: &AtomicBool,
) -> Result<Execution, BenchError> {
    params.validate()?;
    let scenes = (0..params.tasks)
        .map(|index| dynamic::task(params, index)?.load())
        .collect::<Result<Vec<LoadedScene>, BenchError>>()?;
    let config = RunConfig {
        benchmark: "dynamic".into(),
        methods: settings.methods.to_vec(),
        params: params.config(),
        shard: settings.shard,
    };
    let (mut store, _) = ResultStore::open(settings.out, &config)?;
    let tasks = dynamic::tasks(params, settings.methods);
    execute(&tasks, settings.shard, &mut store, settings.jobs, interrupt, settings.progress, |task, stop| {
        run_scene(&scenes[task.env], task, stop)
    })
}

/// One scene task through the runner's episode, with the task's seed and
/// method; `None` when interrupted.
fn run_scene(
    loaded: &LoadedScene,
    task: &TaskSpec,
    interrupt: &AtomicBool,
) -> Result<Option<Row>, BenchError> {
    let options = RunOptions { seed: Some(task.seed), method: Some(task.method) };
    let summary = run_episode(loaded, &options, &mut NoObserver, interrupt, &mut |_| {})
        .map_err(|err| BenchError::run(task, err))?;
    Ok(Row::from_summary(task, summary, None))
}
