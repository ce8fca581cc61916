//! `sightline-runner`: one episode, start to end.
//!
//! It wires the parts into the lockstep loop of `ARCHITECTURE.md` — simulator
//! step, driver, recording — decides how the episode ends (goal, first
//! ground-truth collision, time limit, or an interrupt), measures each stage,
//! and returns a [`Summary`] whose JSON form is the `--json` output. Nothing
//! that decides the outcome reads the wall clock: only the timings do.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::Serialize;
use sightline_core::BasePose;
use sightline_core::scene::{GazeMethod, LoadedScene};
use sightline_sim::{Command, StraightLineDriver, World};
use sightline_viz::{Recorder, VizError};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Goal,
    Collision,
    Timeout,
    Interrupted,
}

/// A ground-truth contact, as reported in the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollisionRecord {
    pub tick: u64,
    pub time_s: f64,
    pub obstacle: String,
}

/// Median and 95th percentile of one stage's time per call, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageTiming {
    pub median: f64,
    pub p95: f64,
    pub calls: usize,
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
    pub wall_time_s: f64,
    pub speed_factor: f64,
    pub path_length_m: f64,
    pub final_pose: BasePose,
    pub collisions: Vec<CollisionRecord>,
    pub timings_ms: BTreeMap<String, StageTiming>,
}

/// Per-run choices that override the scene.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunOptions {
    pub seed: Option<u64>,
    pub method: Option<GazeMethod>,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Recording(#[from] VizError),
}

/// Collects wall-clock durations per stage.
#[derive(Debug, Default)]
struct Timings {
    samples: BTreeMap<&'static str, Vec<f64>>,
}

impl Timings {
    fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.samples.entry(stage).or_default().push(start.elapsed().as_secs_f64() * 1e3);
        out
    }

    fn summarise(mut self) -> BTreeMap<String, StageTiming> {
        self.samples
            .iter_mut()
            .map(|(stage, samples)| {
                samples.sort_by(f64::total_cmp);
                let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
                (stage.to_string(), StageTiming { median: at(0.5), p95: at(0.95), calls: samples.len() })
            })
            .collect()
    }
}

/// Whether the base is at the goal within the planner's tolerance.
pub fn at_goal(scene: &sightline_core::Scene, base: &BasePose) -> bool {
    let goal = &scene.robot.goal;
    let tolerance = &scene.planner.goal_tolerance;
    (base.x - goal.x).abs() <= tolerance.x
        && (base.y - goal.y).abs() <= tolerance.y
        && sightline_core::wrap_angle(base.theta - goal.theta).abs() <= tolerance.theta
}

/// Runs one episode; the caller flushes the recorder. `interrupt` is polled once per tick; `progress` is told the tick after each step.
pub fn run_episode(
    loaded: &LoadedScene,
    options: &RunOptions,
    mut recorder: Option<&mut Recorder>,
    interrupt: &AtomicBool,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    let mut scene = loaded.scene.clone();
    if let Some(seed) = options.seed {
        scene.seed = seed;
    }
    let method = options.method.unwrap_or(scene.gaze.method);
    let started = Instant::now();
    let mut timings = Timings::default();
    let mut world = World::new(&scene, &loaded.robot);
    let driver = StraightLineDriver::from_scene(&scene);
    let goal = scene.robot.goal;

    if let Some(rec) = recorder.as_deref_mut() {
        rec.set_time(0, 0.0);
        rec.log_setup(&loaded.robot, world.obstacles(), &goal)?;
        rec.log_text("INFO", &format!("{}: {} → {:?}", scene.name, method, goal))?;
        log_tick(rec, &world)?;
    }

    let mut collisions = Vec::new();
    let mut path_length_m = 0.0;
    let outcome = loop {
        if at_goal(&scene, &world.base_pose()) {
            break Outcome::Goal;
        }
        if world.tick() >= scene.max_ticks() {
            break Outcome::Timeout;
        }
        if interrupt.load(Ordering::Relaxed) {
            break Outcome::Interrupted;
        }
        let before = world.base_pose();
        let command = Command { base: driver.command(&before, &goal), head: None };
        let contacts = timings.time("physics", || world.step(&command).to_vec());
        path_length_m += before.distance_to(&world.base_pose());

        if let Some(rec) = recorder.as_deref_mut() {
            timings.time("record", || log_tick(rec, &world))?;
        }
        progress(world.tick());
        if let Some(contact) = contacts.first() {
            let obstacle = world.obstacles()[contact.obstacle].name.clone();
            if let Some(rec) = recorder.as_deref_mut() {
                rec.log_contact(&world.base_pose(), &obstacle, contact.time_s)?;
            }
            collisions.push(CollisionRecord { tick: contact.tick, time_s: contact.time_s, obstacle });
            break Outcome::Collision;
        }
    };

    if let Some(rec) = recorder {
        rec.log_text("INFO", &format!("outcome: {outcome:?} at t = {:.2} s", world.time_s()))?;
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    let sim_time_s = world.time_s();
    Ok(Summary {
        scene: scene.name.clone(),
        seed: scene.seed,
        method,
        outcome,
        success: outcome == Outcome::Goal,
        ticks: world.tick(),
        sim_time_s,
        wall_time_s,
        speed_factor: if wall_time_s > 0.0 { sim_time_s / wall_time_s } else { f64::INFINITY },
        path_length_m,
        final_pose: world.base_pose(),
        collisions,
        timings_ms: timings.summarise(),
    })
}

fn log_tick(rec: &Recorder, world: &World) -> Result<(), VizError> {
    rec.set_time(world.tick(), world.time_s());
    let world_from_base = world.base_pose().world_from_base();
    let world_from_links: Vec<_> = world
        .robot()
        .base_from_links(&world.joints())
        .into_iter()
        .map(|pose| world_from_base * pose)
        .collect();
    rec.log_robot(&world_from_links)?;
    rec.log_moving_obstacles(world.obstacles(), &world.obstacle_poses())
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
            Outcome::Interrupted => format!("interrupted at t = {:.1} s", self.sim_time_s),
        };
        format!(
            "{} ({}, seed {}): {what}; path {:.2} m, {} ticks in {:.2} s wall ({:.0}× real time)",
            self.scene,
            self.method,
            self.seed,
            self.path_length_m,
            self.ticks,
            self.wall_time_s,
            self.speed_factor
        )
    }
}
