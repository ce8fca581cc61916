//! `sightline-runner`: one episode, start to end.
//!
//! It wires the parts into the lockstep loop of `ARCHITECTURE.md`: simulator
//! step → depth capture at the sensor rate → map integration and FOV stamping
//! every frame → distance-field update and replanning check at the planner's
//! rate → gaze decision at the gaze period → base tracking and head command →
//! recording. It decides how the episode ends (goal, first ground-truth
//! collision, time limit, or an interrupt), measures the paper's metrics and
//! each stage's compute time, and returns a [`Summary`] whose JSON form is the
//! `--json` output. Nothing that decides the outcome reads the wall clock:
//! only the timings do.

mod metrics;
mod record;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::Serialize;
use sightline_core::world::Driver;
use sightline_core::{BasePose, wrap_angle};
use sightline_gaze::{GazeContext, GazeController, GazeError, GazeMethod, HeadTarget, Observations};
use sightline_mapping::{DistanceField, Frustum, HeightBand, VoxelBox, VoxelMap};
use sightline_planner::{BaseState, PlanError, Planner, RecedingHorizon, TrackingGains, Update, track};
use sightline_scene::{LoadedScene, Scene};
use sightline_sensor::{DepthCamera, SensorError};
use sightline_sim::{BaseVelocity, Command, HeadCommand, StraightLineDriver, World};
use sightline_viz::{Recorder, VizError};

pub use metrics::{AGE_CLIP, AgeHistogram, StageTiming};

use crate::metrics::{BodyVoxels, Timings};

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

/// Counts of what the planner did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PlannerStats {
    pub checks: u64,
    pub replans: u64,
    pub failures: u64,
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
    pub final_pose: BasePose,
    pub collisions: Vec<CollisionRecord>,
    /// Ever-observed voxels / all voxels of the map, in percent, at the end.
    pub coverage_percent: f64,
    pub sensor_updates: u32,
    pub gaze_decisions: u64,
    pub planner: PlannerStats,
    /// For every voxel the robot's body entered: how many sensor updates ago it
    /// was last inside the camera's FOV frustum, clipped at [`AGE_CLIP`].
    pub age_at_occupancy: AgeHistogram,
    /// Median and p95 wall-clock time per call of each stage.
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
    #[error(transparent)]
    Sensor(#[from] SensorError),
    #[error(transparent)]
    Planner(#[from] PlanError),
    #[error(transparent)]
    Gaze(#[from] GazeError),
    #[error("map update failed: {0}")]
    Mapping(String),
}

/// Whether the base is at the goal within the planner's tolerance.
pub fn at_goal(scene: &Scene, base: &BasePose) -> bool {
    sightline_planner::goal_reached(base, &scene.robot.goal, &scene.planner.goal_tolerance)
}

/// Ticks between two events at `period_s`, at least one.
fn every(period_s: f64, tick_hz: f64) -> u64 {
    ((period_s * tick_hz).round() as u64).max(1)
}

/// The phase of an episode: the paper's start, then the method under test.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// The head turns toward the goal; the base waits; frames are integrated.
    LookAtGoal(HeadTarget),
    /// The planner drives the base and the gaze controller the head.
    Run,
}

/// Runs one episode; the caller flushes the recorder. `interrupt` is polled
/// once per tick; `progress` is told the tick after each step.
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
    if let Some(method) = options.method {
        scene.gaze.method = method;
    }
    let robot = &loaded.robot;
    let started = Instant::now();
    let mut timings = Timings::default();

    let mut world = World::new(robot, &scene.robot, scene.all_obstacles(), scene.dt());
    let camera = DepthCamera::new(&scene.sensor, scene.seed)?;
    let mut map = VoxelMap::new(&scene.workspace);
    let planner = Planner::new(scene.planner.clone())?;
    // Truncated where the planner stops telling distances apart: updates stay local.
    let mut field = DistanceField::new(map.grid(), HeightBand::HSR)
        .with_max_distance(planner.distance_range() + 2.0 * map.grid().voxel_size);
    let goal = scene.robot.goal;
    let mut horizon = RecedingHorizon::new(planner, goal);
    let initial_joints = world.joints();
    let mut gaze: Box<dyn GazeController> =
        sightline_gaze::controller_from_config(&scene.gaze, camera.model(), robot, &initial_joints)?;
    let straight_line = match scene.driver {
        Driver::Planner => None,
        Driver::StraightLine { .. } => Some(StraightLineDriver::new(
            &scene.driver,
            scene.planner.max_velocity.x,
            scene.robot.max_velocity.theta,
        )),
    };

    let tick_hz = scene.tick_hz;
    let replan_every = every(1.0 / scene.planner.replan_hz, tick_hz);
    let gaze_every = every(scene.gaze.period_s, tick_hz);
    let latency = scene.gaze.head_latency_s.max(scene.dt());
    let view_range = scene.gaze.view_range_m;
    let (hfov, vfov) = (camera.model().hfov(), camera.model().vfov());
    let limits = scene.robot.max_velocity;
    let gains = TrackingGains::default();

    let mut phase = {
        let base = world.base_pose();
        let toward_goal = wrap_angle((goal.y - base.y).atan2(goal.x - base.x) - base.theta);
        Phase::LookAtGoal(HeadTarget {
            pan: robot.head_pan_limits().clamp(toward_goal),
            tilt: initial_joints.head_tilt,
        })
    };
    let mut head_target = match phase {
        Phase::LookAtGoal(target) => target,
        Phase::Run => unreachable!("episodes start by looking at the goal"),
    };
    let mut body = BodyVoxels::new(&scene.workspace);
    let mut ages = AgeHistogram::default();
    let mut stats = PlannerStats::default();
    let mut dirty = VoxelBox { min: [0; 3], end: [0; 3] };
    let mut collisions = Vec::new();
    let mut path_length_m = 0.0;
    let mut gaze_decisions = 0;
    let mut next_gaze_tick = 0;
    let mut plan_failed = false;

    if let Some(rec) = recorder.as_deref_mut() {
        rec.set_time(0, 0.0);
        rec.log_setup(robot, world.obstacles(), &goal)?;
        rec.log_text(
            "INFO",
            &format!("{}: {} head, seed {}, goal {:?}", scene.name, scene.gaze.method, scene.seed, goal),
        )?;
        record::robot(rec, &world)?;
    }

    let outcome = loop {
        let tick = world.tick();
        let time = world.time_s();

        // Sense: capture, integrate, stamp the FOV frustum.
        if camera.is_due(tick, tick_hz) {
            let frame = timings.time("sensor", || camera.capture(&world));
            let report = timings.time("mapping", || {
                let report = map.integrate(&frame);
                map.stamp_frustum(&Frustum::new(frame.world_from_camera, hfov, vfov, view_range));
                report
            });
            let report = report.map_err(|err| RunError::Mapping(err.to_string()))?;
            dirty = dirty.union(&report.region);
            body.update(robot, &world.base_pose(), &world.joints(), &map, &mut ages)
                .map_err(|err| RunError::Mapping(err.to_string()))?;
            if let Some(rec) = recorder.as_deref_mut() {
                let with_image =
                    map.update_count() % scene.sensor.record_every == 1 || scene.sensor.record_every == 1;
                timings.time("record", || {
                    rec.log_camera(
                        &frame.world_from_camera,
                        &frame.camera,
                        with_image.then_some(&frame.image),
                    )?;
                    rec.log_scalar("plots/coverage", map.coverage_percent())
                })?;
            }
        }

        if at_goal(&scene, &world.base_pose()) && phase == Phase::Run {
            break Outcome::Goal;
        }
        if tick >= scene.max_ticks() {
            break Outcome::Timeout;
        }
        if interrupt.load(Ordering::Relaxed) {
            break Outcome::Interrupted;
        }

        if let Phase::LookAtGoal(target) = phase {
            let joints = world.joints();
            if (joints.head_pan - target.pan).abs() < 1e-6 && (joints.head_tilt - target.tilt).abs() < 1e-6 {
                phase = Phase::Run;
                next_gaze_tick = tick;
            }
        }

        // Plan: at the planner's rate, on the distance field of everything seen so far.
        if phase == Phase::Run
            && straight_line.is_none()
            && (tick.is_multiple_of(replan_every) || stats.checks == 0)
        {
            if !dirty.is_empty() {
                timings.time("distance_field", || field.update(&map, &dirty));
                dirty = VoxelBox { min: [0; 3], end: [0; 3] };
            }
            let state = base_state(&world);
            let update = timings.time("planner", || horizon.update(time, &state, &field));
            stats.checks += 1;
            match &update {
                Update::Replanned { reason, iterations, .. } => {
                    stats.replans += 1;
                    plan_failed = false;
                    if let Some(rec) = recorder.as_deref_mut() {
                        rec.log_text("DEBUG", &format!("replanned ({reason:?}) in {iterations} iterations"))?;
                        if let Some(trajectory) = horizon.trajectory() {
                            let poses: Vec<BasePose> = trajectory.states().iter().map(|s| s.pose).collect();
                            rec.log_plan(&poses)?;
                        }
                    }
                }
                Update::Failed { reason, error } => {
                    stats.failures += 1;
                    if !plan_failed && let Some(rec) = recorder.as_deref_mut() {
                        rec.log_text(
                            "WARN",
                            &format!("planning failed ({reason:?}): {error}; stopping to wait"),
                        )?;
                    }
                    plan_failed = true;
                }
                Update::Kept | Update::GoalReached => {}
            }
        }

        // Look: the gaze controller, once per gaze period, on the current plan.
        if phase == Phase::Run && tick >= next_gaze_tick {
            let plan: Vec<BasePose> = match (&straight_line, horizon.trajectory()) {
                (None, Some(trajectory)) => trajectory.states().iter().map(|s| s.pose).collect(),
                (Some(_), _) => straight_plan(&world.base_pose(), &goal, &scene),
                (None, None) => Vec::new(),
            };
            let (current_index, step_dt) = match (&straight_line, horizon.trajectory()) {
                (None, Some(trajectory)) => (
                    (((time - trajectory.start_time()) / trajectory.support_dt()).floor().max(0.0) as usize)
                        .min(trajectory.len().saturating_sub(1)),
                    trajectory.support_dt(),
                ),
                _ => (0, scene.planner.support_dt),
            };
            if !plan.is_empty() {
                let ctx = GazeContext {
                    observations: Observations::from(&map),
                    robot,
                    plan: &plan,
                    current_index,
                    step_dt,
                    base: world.base_pose(),
                    joints: world.joints(),
                    time,
                };
                let decision = timings.time("gaze", || gaze.decide(&ctx));
                gaze_decisions += 1;
                head_target = decision.target;
                if let Some(rec) = recorder.as_deref_mut() {
                    timings.time("record", || {
                        record::gaze(rec, robot, &scene, &plan, current_index, &world.joints(), &decision)
                    })?;
                }
                next_gaze_tick = tick + gaze_every;
            }
        }

        // Act: track the plan; move the head to its target within the latency.
        let base_command = match (&phase, &straight_line, horizon.trajectory()) {
            (Phase::LookAtGoal(_), _, _) => BaseVelocity::default(),
            (Phase::Run, Some(driver), _) => driver.command(&world.base_pose(), &goal),
            (Phase::Run, None, Some(trajectory)) if !plan_failed => {
                let v = track(trajectory, time + scene.dt(), &world.base_pose(), &gains, &limits);
                BaseVelocity { vx: v.vx, vy: v.vy, omega: v.omega }
            }
            (Phase::Run, None, _) => BaseVelocity::default(),
        };
        let joints = world.joints();
        let head = HeadCommand {
            pan: head_target.pan,
            tilt: head_target.tilt,
            pan_speed: (head_target.pan - joints.head_pan).abs() / latency,
            tilt_speed: (head_target.tilt - joints.head_tilt).abs() / latency,
        };
        let head = match phase {
            // The start: turn at full speed.
            Phase::LookAtGoal(_) => {
                HeadCommand { pan_speed: f64::INFINITY, tilt_speed: f64::INFINITY, ..head }
            }
            Phase::Run => head,
        };

        let before = world.base_pose();
        let contacts = timings
            .time("physics", || world.step(&Command { base: base_command, head: Some(head) }).to_vec());
        path_length_m += before.distance_to(&world.base_pose());
        if let Some(rec) = recorder.as_deref_mut() {
            timings.time("record", || record::robot(rec, &world))?;
            if world.tick().is_multiple_of(every(1.0, tick_hz)) {
                record::timings(rec, &timings)?;
                timings.time("record", || record::occupied(rec, &map))?;
            }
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
        record::occupied(rec, &map)?;
        rec.log_text(
            "INFO",
            &format!(
                "outcome: {outcome:?} at t = {:.2} s, coverage {:.2} %",
                world.time_s(),
                map.coverage_percent()
            ),
        )?;
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    let sim_time_s = world.time_s();
    Ok(Summary {
        scene: scene.name.clone(),
        seed: scene.seed,
        method: scene.gaze.method,
        outcome,
        success: outcome == Outcome::Goal,
        ticks: world.tick(),
        sim_time_s,
        time_to_goal_s: (outcome == Outcome::Goal).then_some(sim_time_s),
        wall_time_s,
        speed_factor: if wall_time_s > 0.0 { sim_time_s / wall_time_s } else { f64::INFINITY },
        path_length_m,
        final_pose: world.base_pose(),
        collisions,
        coverage_percent: map.coverage_percent(),
        sensor_updates: map.update_count(),
        gaze_decisions,
        planner: stats,
        age_at_occupancy: ages,
        timings_ms: timings.summarise(),
    })
}

/// The measured base state for the planner: pose and velocity in the world frame.
fn base_state(world: &World) -> BaseState {
    let pose = world.base_pose();
    let v = world.base_velocity();
    let (s, c) = pose.theta.sin_cos();
    BaseState::new(pose, nalgebra::Vector3::new(c * v.vx - s * v.vy, s * v.vx + c * v.vy, v.omega))
}

/// The straight-line driver's plan, as support states for the gaze: the line to
/// the goal sampled at the planner's step and horizon speed.
fn straight_plan(base: &BasePose, goal: &BasePose, scene: &Scene) -> Vec<BasePose> {
    let dt = scene.planner.support_dt;
    let steps = ((base.distance_to(goal) / scene.planner.horizon_speed / dt).ceil() as usize).max(1);
    (0..=steps)
        .map(|i| {
            let s = i as f64 / steps as f64;
            BasePose::new(base.x + (goal.x - base.x) * s, base.y + (goal.y - base.y) * s, goal.theta)
        })
        .collect()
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
