//! `sightline-runner`: one episode of the closed loop, start to end.
//!
//! An [`Episode`] holds the parts (a [`Plant`] and its [`Sensor`], the voxel
//! map, the planner's distance field, the receding-horizon planner, the gaze
//! controller under test) and has one method per stage of the lockstep loop
//! of `ARCHITECTURE.md`; [`run`] is that loop. It decides how the episode ends
//! (goal, first ground-truth collision, time limit, or an interrupt),
//! measures the paper's metrics and each stage's compute time, and returns a
//! [`Summary`] whose JSON form is the `--json` output. Nothing that decides
//! the outcome reads the wall clock: only the timings do.
//!
//! The runner knows nothing of rerun: whoever watches an episode implements
//! [`Observer`] (plain data per event; `viz` records it). The 3D plant and
//! sensor are the simulator and the depth camera ([`run_episode`] builds them
//! from a scene); the 2D benchmark brings its own behind the same traits.

mod episode;
mod metrics;
pub mod observer;
mod plant;

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use serde::{Deserialize, Serialize};
use sightline_core::{ArmJoints, BasePose};
use sightline_gaze::GazeMethod;
use sightline_scene::{LoadedScene, Scene};
use sightline_sensor::DepthCamera;
use sightline_sim::{StraightLineDriver, World};

pub use episode::Episode;
pub use metrics::{AGE_CLIP, AgeHistogram, StageTiming, Timings};
pub use observer::{NoObserver, Observer, ObserverError};
pub use plant::{Act, BaseAct, Plant, Sensor, SimPlant};
/// The head part of an [`Act`]: the target and the speeds to approach it at.
pub use sightline_sim::HeadCommand;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Goal,
    Collision,
    Timeout,
    /// The known map walled the goal off for `planner.guide.unreachable_patience_s`.
    Unreachable,
    Interrupted,
}

impl Outcome {
    /// The name used in summaries and result rows.
    pub fn as_str(&self) -> &'static str {
        match self {
            Outcome::Goal => "goal",
            Outcome::Collision => "collision",
            Outcome::Timeout => "timeout",
            Outcome::Unreachable => "unreachable",
            Outcome::Interrupted => "interrupted",
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A ground-truth contact, as reported in the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollisionRecord {
    pub tick: u64,
    pub time_s: f64,
    pub obstacle: String,
    /// Whether the obstacle has a motion (false for walls and static ones).
    #[serde(default)]
    pub moving: bool,
}

/// Counts of what the planner did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlannerStats {
    pub checks: u64,
    pub replans: u64,
    pub failures: u64,
    /// Guides computed: the first, and each after the map blocked the last or the robot was stuck.
    pub guides: u64,
    /// Stuck events: no progress (along the guide or towards the goal) for `planner.guide.stuck_checks` checks.
    pub stuck_events: u64,
    /// Plans that are the guide as it is (every optimisation failed).
    pub guide_as_is: u64,
}

/// What one episode did: the `--json` output.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub scene: String,
    pub seed: u64,
    pub method: GazeMethod,
    pub outcome: Outcome,
    pub success: bool,
    pub ticks: u64,
    pub sim_time_s: f64,
    /// Simulated time at which the goal was reached.
    pub time_to_goal_s: Option<f64>,
    pub wall_time_s: f64,
    pub speed_factor: f64,
    pub path_length_m: f64,
    /// Where the trial started (the scene's start moved by its `trial` draw).
    pub start_pose: BasePose,
    pub final_pose: BasePose,
    /// Where the arm ended, for a whole-body goal (`robot.goal_arm`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_arm: Option<ArmJoints>,
    pub collisions: Vec<CollisionRecord>,
    /// Ever-observed voxels / all voxels of the map, in percent, at the end:
    /// the paper's figure (FOV-stamped, occlusion ignored, as the reference).
    pub coverage_percent: f64,
    /// FOV-stamped voxels of the room's interior below its walls' height
    /// (the whole map without a room), in percent of that region.
    pub room_coverage_percent: f64,
    /// Voxels of the same region a ray has observed, free or occupied
    /// (occlusion included), in percent of it.
    pub seen_coverage_percent: f64,
    pub sensor_updates: u32,
    pub gaze_decisions: u64,
    pub planner: PlannerStats,
    /// For every voxel the robot's body entered: how many sensor updates ago it
    /// was last inside the camera's FOV frustum, clipped at [`AGE_CLIP`].
    pub age_at_occupancy: AgeHistogram,
    /// Median and p95 wall-clock time per call of each stage, and its total.
    pub timings_ms: BTreeMap<String, StageTiming>,
}

/// Per-run choices that override the scene.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunOptions {
    pub seed: Option<u64>,
    pub method: Option<GazeMethod>,
}

/// Why an episode could not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("the sensor's configuration")]
    Sensor(#[source] sightline_sensor::SensorError),
    #[error("the planner's configuration")]
    Planner(#[source] sightline_planner::PlanError),
    #[error("the gaze configuration")]
    Gaze(#[source] sightline_gaze::GazeError),
    #[error("map update failed")]
    Mapping(#[source] sightline_mapping::MappingError),
    #[error("the observer failed")]
    Observer(#[source] ObserverError),
}

/// Whether the base is at the goal within the planner's tolerance (and, for
/// a whole-body goal, the arm at its goal within `planner.arm_goal_tolerance`).
pub fn at_goal(scene: &Scene, base: &BasePose, arm: &ArmJoints) -> bool {
    let planner = &scene.planner;
    sightline_planner::goal_reached(base, &scene.robot.goal, &planner.goal_tolerance)
        && scene.robot.goal_arm.is_none_or(|goal| {
            sightline_planner::arm_goal_reached(arm, &goal.joints(), planner.arm_goal_tolerance)
        })
}

/// Runs one episode of a scene in the simulator, with its depth camera, as
/// its seed makes it a trial ([`Scene::trial`]: the start pose and the moving
/// obstacles' timing varied within the scene's `trial` section);
/// `interrupt` is polled once per tick, `progress` is told the tick after each
/// step, and `observer` sees everything as it happens.
pub fn run_episode(
    loaded: &LoadedScene,
    options: &RunOptions,
    observer: &mut dyn Observer,
    interrupt: &AtomicBool,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    let mut scene = loaded.scene.clone();
    if let Some(seed) = options.seed {
        scene.seed = seed;
    }
    if let Some(method) = options.method {
        scene.gaze.method = method;
    }
    let scene = scene.trial();
    let plant = SimPlant {
        world: World::new(&loaded.robot, &scene.robot, scene.all_obstacles(), scene.dt()),
        gains: sightline_planner::TrackingGains::default(),
        limits: scene.robot.max_velocity,
        driver: StraightLineDriver::new(
            &scene.driver,
            scene.planner.max_velocity.x,
            scene.robot.max_velocity.theta,
        ),
    };
    let camera = DepthCamera::new(&scene.sensor, scene.seed).map_err(RunError::Sensor)?;
    run(Episode::new(&scene, &loaded.robot, plant, camera)?, observer, interrupt, progress)
}

/// The lockstep loop over an episode: sense, end?, plan, look, act, step.
pub fn run<P: Plant, S: Sensor<P>>(
    mut episode: Episode<'_, P, S>,
    observer: &mut dyn Observer,
    interrupt: &AtomicBool,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    episode.start(observer)?;
    let outcome = loop {
        episode.sense(observer)?;
        if let Some(outcome) = episode.end(interrupt) {
            break outcome;
        }
        episode.plan(observer)?;
        episode.look(observer)?;
        let act = episode.act();
        let ended = episode.step(&act, observer)?;
        progress(episode.plant().tick());
        if let Some(outcome) = ended {
            break outcome;
        }
    };
    episode.finish(outcome, observer)
}

impl Summary {
    /// One human-readable line.
    pub fn human(&self) -> String {
        let what = match self.outcome {
            Outcome::Goal => format!("reached the goal at t = {:.1} s", self.sim_time_s),
            Outcome::Collision => {
                let c = &self.collisions[0];
                format!("collided with `{}` at t = {:.1} s", c.obstacle, c.time_s)
            }
            Outcome::Timeout => format!("timed out at t = {:.1} s", self.sim_time_s),
            Outcome::Unreachable => {
                format!("stopped at t = {:.1} s: no route to the goal in the known map", self.sim_time_s)
            }
            Outcome::Interrupted => format!("interrupted at t = {:.1} s", self.sim_time_s),
        };
        let gaze =
            self.timings_ms.get("gaze").map(|t| format!(", gaze {:.2} ms", t.median)).unwrap_or_default();
        format!(
            "{} ({}, seed {}): {what}; coverage {:.2} %, path {:.2} m, {} replans; {} ticks in {:.2} s wall ({:.1}× real time{gaze})",
            self.scene,
            self.method,
            self.seed,
            self.coverage_percent,
            self.path_length_m,
            self.planner.replans,
            self.ticks,
            self.wall_time_s,
            self.speed_factor
        )
    }
}
