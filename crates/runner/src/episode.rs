//! One episode as a value: its parts and one method per stage of the loop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::Point3;

use sightline_core::robot::RobotModel;
use sightline_core::world::Driver;
use sightline_core::{BasePose, wrap_angle};
use sightline_gaze::GazeMethod;
use sightline_gaze::{GazeContext, GazeController, HeadTarget, Observations, Rig};
use sightline_mapping::{DistanceField, DistanceField3d, Frustum, HeightBand, VoxelBox, VoxelMap};
use sightline_planner::{ObstacleField, PlanError, Planner, RecedingHorizon, Update, VolumeField};
use sightline_scene::Scene;
use sightline_sim::HeadCommand;

use crate::metrics::{AgeHistogram, BodyVoxels, Timings};
use crate::observer::{self, Observer};
use crate::plant::{Act, BaseAct, Plant, Sensor};
use crate::{CollisionRecord, Outcome, PlannerStats, RunError, Summary};

/// The phase of an episode: the paper's start, then the method under test.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// The head turns toward the goal; the base waits; frames are integrated.
    LookAtGoal(HeadTarget),
    /// The planner drives the base and the gaze controller the head.
    Run,
}

/// Ticks between two events at `period_s`, at least one.
fn every(period_s: f64, tick_hz: f64) -> u64 {
    ((period_s * tick_hz).round() as u64).max(1)
}

/// What the episode measures on the way (the summary's raw material).
#[derive(Debug)]
struct Metrics {
    timings: Timings,
    body: BodyVoxels,
    ages: AgeHistogram,
    planner: PlannerStats,
    collisions: Vec<CollisionRecord>,
    path_length_m: f64,
    gaze_decisions: u64,
}

/// One episode of the closed loop: a plant and its sensor, the map and the
/// planner's distance field built from the frames, the receding-horizon
/// planner and the gaze controller under test, and the metrics.
///
/// [`crate::run`] calls the stages in this order every tick, as in
/// `ARCHITECTURE.md`: [`sense`](Self::sense), [`end`](Self::end),
/// [`plan`](Self::plan), [`look`](Self::look), [`act`](Self::act),
/// [`step`](Self::step) (which also tells the observer where everything is).
pub struct Episode<'a, P, S> {
    scene: &'a Scene,
    robot: &'a RobotModel,
    plant: P,
    sensor: S,
    map: VoxelMap,
    field: DistanceField,
    /// The 3D field, when the planner's spheres read it (`planner.obstacle_field: Volume`).
    volume: Option<DistanceField3d>,
    horizon: RecedingHorizon,
    gaze: Box<dyn GazeController>,
    metrics: Metrics,
    phase: Phase,
    head_target: HeadTarget,
    /// The box of the voxels whose occupied reading the frames changed since
    /// the fields' last update: all the distance fields need to re-read.
    dirty: VoxelBox,
    next_gaze_tick: u64,
    /// Whether the last replan failed (the observer hears of the first failure only).
    plan_failed: bool,
    /// Since when (s) every check has found no route to the goal.
    no_route_since: Option<f64>,
    replan_every: u64,
    gaze_every: u64,
    started: Instant,
}

impl<P, S> std::fmt::Debug for Episode<'_, P, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("scene", &self.scene.name)
            .field("phase", &self.phase)
            .field("gaze", &self.gaze)
            .finish_non_exhaustive()
    }
}

impl<'a, P: Plant, S: Sensor<P>> Episode<'a, P, S> {
    /// The episode of `scene` (seed and method as they are in it) on a plant
    /// and sensor built for that scene.
    pub fn new(scene: &'a Scene, robot: &'a RobotModel, plant: P, sensor: S) -> Result<Self, RunError> {
        let map = VoxelMap::with_params(&scene.workspace, scene.mapping).map_err(RunError::Mapping)?;
        // The arm and torso are held as they start: the body is placed on the robot once.
        let planner =
            Planner::new(scene.planner.clone(), robot, &plant.joints()).map_err(RunError::Planner)?;
        // A one-layer map is a floor plan (the 2D benchmark): every cell of it is
        // an obstacle. Otherwise the HSR's height band; or, where the spheres
        // read the 3D field and the ground field only guides the route, the
        // body's own height (an overhang above it leaves the way open).
        let volume_spheres = scene.planner.obstacle_field == ObstacleField::Volume;
        let band = match (scene.workspace.nz, volume_spheres) {
            (1, _) => HeightBand::ALL,
            (_, false) => HeightBand::HSR,
            (_, true) => HeightBand { min_z: HeightBand::HSR.min_z, max_z: planner.body_height() },
        };
        // Truncated where the planner stops telling distances apart: updates stay local.
        let reach = planner.distance_range() + 2.0 * map.grid().voxel_size;
        let field = DistanceField::truncated(map.grid(), band, reach);
        let volume =
            volume_spheres.then(|| DistanceField3d::truncated(map.grid(), HeightBand::ABOVE_FLOOR, reach));
        let goal = scene.robot.goal;
        let horizon = match scene.robot.goal_arm {
            Some(goal_arm) => RecedingHorizon::new(planner, goal).with_arm_goal(goal_arm.joints()),
            None => RecedingHorizon::new(planner, goal),
        };
        // Whole-body goals are checked at their own (the reference's lower) rate.
        let replan_hz = match scene.robot.goal_arm {
            Some(_) => scene.planner.whole_body_replan_hz,
            None => scene.planner.replan_hz,
        };
        let rig = Rig {
            robot,
            camera: sensor.camera(),
            placement: sensor.placement(),
            initial: scene.robot.initial_joints(),
        };
        let gaze = sightline_gaze::controller(&scene.gaze, &rig).map_err(RunError::Gaze)?;

        let base = plant.base_pose();
        let toward_goal = wrap_angle((goal.y - base.y).atan2(goal.x - base.x) - base.theta);
        let look_at_goal =
            HeadTarget { pan: plant.head_pan_limits().clamp(toward_goal), tilt: plant.joints().head_tilt };
        Ok(Self {
            scene,
            robot,
            map,
            field,
            volume,
            horizon,
            gaze,
            metrics: Metrics {
                timings: Timings::default(),
                body: BodyVoxels::new(&scene.workspace),
                ages: AgeHistogram::default(),
                planner: PlannerStats::default(),
                collisions: Vec::new(),
                path_length_m: 0.0,
                gaze_decisions: 0,
            },
            phase: Phase::LookAtGoal(look_at_goal),
            head_target: look_at_goal,
            dirty: VoxelBox { min: [0; 3], end: [0; 3] },
            next_gaze_tick: 0,
            plan_failed: false,
            no_route_since: None,
            replan_every: every(1.0 / replan_hz, scene.tick_hz),
            gaze_every: every(scene.gaze.period_s, scene.tick_hz),
            started: Instant::now(),
            plant,
            sensor,
        })
    }

    pub fn plant(&self) -> &P {
        &self.plant
    }

    pub fn map(&self) -> &VoxelMap {
        &self.map
    }

    pub fn horizon(&self) -> &RecedingHorizon {
        &self.horizon
    }

    fn method(&self) -> GazeMethod {
        self.scene.gaze.method
    }

    fn drives_straight(&self) -> bool {
        matches!(self.scene.driver, Driver::StraightLine { .. })
    }

    /// Before the first tick: tells the observer what the episode is, and
    /// where everything starts.
    pub fn start(&mut self, observer: &mut dyn Observer) -> Result<(), RunError> {
        let obstacles = self.plant.obstacles();
        observer
            .setup(&observer::Setup {
                scene: &self.scene.name,
                method: self.method(),
                seed: self.scene.seed,
                robot: self.robot,
                obstacles,
                goal: self.scene.robot.goal,
            })
            .map_err(RunError::Observer)?;
        self.observe(observer)
    }

    /// Sense (at the sensor's rate): capture a frame, integrate it, stamp the
    /// gaze frustum, then read the age of every voxel the body newly entered.
    pub fn sense(&mut self, observer: &mut dyn Observer) -> Result<(), RunError> {
        let tick = self.plant.tick();
        if !self.sensor.is_due(tick, self.scene.tick_hz) {
            return Ok(());
        }
        let metrics = &mut self.metrics;
        let frame = metrics.timings.time("sensor", || self.sensor.capture(&self.plant));
        let camera = self.sensor.camera();
        let frustum =
            Frustum::new(frame.world_from_camera, camera.hfov(), camera.vfov(), self.scene.gaze.view_range_m);
        let map = &mut self.map;
        let report = metrics.timings.time("mapping", || {
            let report = map.integrate(&frame);
            map.stamp_frustum(&frustum);
            report
        });
        self.dirty = self.dirty.union(&report.map_err(RunError::Mapping)?.occupied_changed);
        let base = self.plant.base_pose();
        metrics
            .body
            .update(self.robot, &base, &self.plant.joints(), &self.map, &mut metrics.ages)
            .map_err(RunError::Mapping)?;
        let event =
            observer::Frame { tick, time_s: self.plant.time_s(), frame: &frame, base, map: &self.map };
        metrics.timings.time("observe", || observer.frame(&event)).map_err(RunError::Observer)
    }

    /// End? At the goal (once the method under test drives), when the known
    /// map has walled the goal off for the planner's patience, at the time
    /// limit, or on an interrupt.
    pub fn end(&self, interrupt: &AtomicBool) -> Option<Outcome> {
        if self.phase == Phase::Run
            && crate::at_goal(self.scene, &self.plant.base_pose(), &self.plant.joints().arm)
        {
            return Some(Outcome::Goal);
        }
        let patience = self.scene.planner.guide.unreachable_patience_s;
        if self.no_route_since.is_some_and(|since| self.plant.time_s() - since >= patience) {
            return Some(Outcome::Unreachable);
        }
        if self.plant.tick() >= self.scene.max_ticks() {
            return Some(Outcome::Timeout);
        }
        interrupt.load(Ordering::Relaxed).then_some(Outcome::Interrupted)
    }

    /// Plan (at the planner's rate, from the first tick of the run on): the
    /// distance field catches up with the frames, then the receding horizon
    /// keeps its plan or replans from the measured state.
    pub fn plan(&mut self, observer: &mut dyn Observer) -> Result<(), RunError> {
        let tick = self.plant.tick();
        if let Phase::LookAtGoal(target) = self.phase {
            let joints = self.plant.joints();
            if (joints.head_pan - target.pan).abs() < 1e-6 && (joints.head_tilt - target.tilt).abs() < 1e-6 {
                self.phase = Phase::Run;
                self.next_gaze_tick = tick;
            }
        }
        let due = tick.is_multiple_of(self.replan_every) || self.metrics.planner.checks == 0;
        if self.phase != Phase::Run || self.drives_straight() || !due {
            return Ok(());
        }
        let timings = &mut self.metrics.timings;
        if !self.dirty.is_empty() {
            timings.time("distance_field", || self.field.update(&self.map, &self.dirty));
            if let Some(volume) = &mut self.volume {
                timings.time("distance_field_3d", || volume.update(&self.map, &self.dirty));
            }
            self.dirty = VoxelBox { min: [0; 3], end: [0; 3] };
        }
        let state = self.plant.base_state();
        let arm = self.horizon.goal_arm().map(|_| self.plant.arm_state());
        let time = self.plant.time_s();
        let horizon = &mut self.horizon;
        let update = timings.time("planner", || match (&self.volume, &arm) {
            (Some(volume), Some(arm)) => {
                horizon.update_whole_body(time, &state, arm, &VolumeField { volume, ground: &self.field })
            }
            (Some(volume), None) => {
                horizon.update(time, &state, &VolumeField { volume, ground: &self.field })
            }
            // (Scene validation gives whole-body goals the 3D field.)
            (None, Some(arm)) => horizon.update_whole_body(time, &state, arm, &self.field),
            (None, None) => horizon.update(time, &state, &self.field),
        });
        let stats = &mut self.metrics.planner;
        stats.checks += 1;
        let events = self.horizon.events();
        (stats.guides, stats.stuck_events, stats.guide_as_is) =
            (events.guides, events.stuck, events.guide_as_is);
        self.no_route_since = match &update {
            Update::Failed { error: PlanError::NoRoute, .. } => self.no_route_since.or(Some(time)),
            _ => None,
        };
        match &update {
            Update::Replanned { reason, iterations, .. } => {
                stats.replans += 1;
                self.plan_failed = false;
                let poses = plan_poses(&self.horizon);
                let here = [state.pose.x, state.pose.y];
                let guide = self.horizon.guide().map(|g| g.from(here)).unwrap_or_default();
                let hand = plan_hand(self.robot, &self.horizon);
                let event = observer::Plan::Replanned {
                    reason,
                    iterations: *iterations,
                    poses: &poses,
                    guide: &guide,
                    hand: &hand,
                };
                observer.plan(&event).map_err(RunError::Observer)
            }
            Update::Failed { reason, error } => {
                stats.failures += 1;
                let first = !self.plan_failed;
                self.plan_failed = true;
                observer.plan(&observer::Plan::Failed { reason, error, first }).map_err(RunError::Observer)
            }
            Update::Kept | Update::GoalReached => Ok(()),
        }
    }

    /// Look (once per gaze period, while there is a plan): the controller
    /// decides the head target from the map's stamps and the plan.
    pub fn look(&mut self, observer: &mut dyn Observer) -> Result<(), RunError> {
        let tick = self.plant.tick();
        if self.phase != Phase::Run || tick < self.next_gaze_tick {
            return Ok(());
        }
        let base = self.plant.base_pose();
        let time = self.plant.time_s();
        let (plan, current_index, step_dt) = match (self.drives_straight(), self.horizon.trajectory()) {
            (false, Some(trajectory)) => (
                plan_poses(&self.horizon),
                (((time - trajectory.start_time()) / trajectory.support_dt()).floor().max(0.0) as usize)
                    .min(trajectory.len().saturating_sub(1)),
                trajectory.support_dt(),
            ),
            (true, _) => {
                (straight_plan(&base, &self.scene.robot.goal, self.scene), 0, self.scene.planner.support_dt)
            }
            (false, None) => return Ok(()),
        };
        if plan.is_empty() {
            return Ok(());
        }
        let joints = self.plant.joints();
        // A whole-body plan's arm states, so that the gaze sees where the arm will be.
        let plan_arm: Vec<_> = match (self.drives_straight(), self.horizon.trajectory()) {
            (false, Some(trajectory)) => {
                trajectory.arm_states().unwrap_or_default().iter().map(|a| a.joints).collect()
            }
            _ => Vec::new(),
        };
        let ctx = GazeContext {
            observations: Observations::from(&self.map),
            robot: self.robot,
            plan: &plan,
            current_index,
            step_dt,
            base,
            joints,
            plan_arm: &plan_arm,
            time,
        };
        let metrics = &mut self.metrics;
        let decision = metrics.timings.time("gaze", || self.gaze.decide(&ctx));
        metrics.gaze_decisions += 1;
        self.head_target = decision.target;
        self.next_gaze_tick = tick + self.gaze_every;
        let event = observer::Gaze {
            time_s: time,
            robot: self.robot,
            plan: &plan,
            current_index,
            joints,
            decision: &decision,
            swept: self.gaze.swept_volume(),
        };
        metrics.timings.time("observe", || observer.gaze(&event)).map_err(RunError::Observer)
    }

    /// Act: what the base and the head are told this tick. The base follows
    /// the plan (or stops without one); the head moves to its target so as to
    /// reach it `gaze.head_latency_s` later (at full speed during the start).
    pub fn act(&self) -> Act {
        let time = self.plant.time_s();
        // A whole-body plan moves the arm towards its next state; otherwise the arm is held.
        let arm = match (self.phase, self.horizon.trajectory()) {
            (Phase::Run, Some(trajectory)) => trajectory.arm_at(time + self.scene.dt()).map(|a| a.joints),
            _ => None,
        };
        let base = match (self.phase, self.drives_straight(), self.horizon.trajectory()) {
            (Phase::LookAtGoal(_), _, _) => BaseAct::Stop,
            (Phase::Run, true, _) => BaseAct::StraightTo(self.scene.robot.goal),
            // A failed replan drops the plan: the base stops until the next success.
            (Phase::Run, false, Some(trajectory)) => {
                BaseAct::Follow(trajectory.state_at(time + self.scene.dt()))
            }
            (Phase::Run, false, _) => BaseAct::Stop,
        };
        let joints = self.plant.joints();
        let target = self.head_target;
        let head = match self.phase {
            Phase::LookAtGoal(_) => HeadCommand {
                pan: target.pan,
                tilt: target.tilt,
                pan_speed: f64::INFINITY,
                tilt_speed: f64::INFINITY,
            },
            Phase::Run => {
                let latency = self.scene.gaze.head_latency_s.max(self.scene.dt());
                HeadCommand {
                    pan: target.pan,
                    tilt: target.tilt,
                    pan_speed: (target.pan - joints.head_pan).abs() / latency,
                    tilt_speed: (target.tilt - joints.head_tilt).abs() / latency,
                }
            }
        };
        Act { base, head, arm }
    }

    /// Step: the plant advances one tick under `act`; the observer sees where
    /// everything went. A ground-truth contact ends the episode.
    pub fn step(&mut self, act: &Act, observer: &mut dyn Observer) -> Result<Option<Outcome>, RunError> {
        let before = self.plant.base_pose();
        let contact = self.metrics.timings.time("physics", || self.plant.step(act));
        self.metrics.path_length_m += before.distance_to(&self.plant.base_pose());
        self.observe(observer)?;
        let Some(contact) = contact else { return Ok(None) };
        let event = observer::Contact {
            time_s: contact.time_s,
            base: self.plant.base_pose(),
            obstacle: &contact.obstacle,
        };
        observer.contact(&event).map_err(RunError::Observer)?;
        self.metrics.collisions.push(contact);
        Ok(Some(Outcome::Collision))
    }

    /// Observe: where everything is now, for the observer.
    fn observe(&mut self, observer: &mut dyn Observer) -> Result<(), RunError> {
        let obstacle_poses = self.plant.obstacle_poses();
        let event = observer::Poses {
            tick: self.plant.tick(),
            time_s: self.plant.time_s(),
            robot: self.robot,
            base: self.plant.base_pose(),
            joints: self.plant.joints(),
            obstacles: self.plant.obstacles(),
            obstacle_poses: &obstacle_poses,
            map: &self.map,
            timings: &self.metrics.timings,
        };
        let started = Instant::now();
        let result = observer.poses(&event);
        self.metrics.timings.add("observe", started.elapsed());
        result.map_err(RunError::Observer)
    }

    /// The episode's summary, after the observer has seen how it ended.
    pub fn finish(self, outcome: Outcome, observer: &mut dyn Observer) -> Result<Summary, RunError> {
        let time_s = self.plant.time_s();
        observer.end(&observer::End { outcome, time_s, map: &self.map }).map_err(RunError::Observer)?;
        let wall_time_s = self.started.elapsed().as_secs_f64();
        let region = self.map.coverage_in(&self.room_region());
        let m = self.metrics;
        Ok(Summary {
            scene: self.scene.name.clone(),
            seed: self.scene.seed,
            method: self.scene.gaze.method,
            outcome,
            success: outcome == Outcome::Goal,
            ticks: self.plant.tick(),
            sim_time_s: time_s,
            time_to_goal_s: (outcome == Outcome::Goal).then_some(time_s),
            wall_time_s,
            speed_factor: if wall_time_s > 0.0 { time_s / wall_time_s } else { f64::INFINITY },
            path_length_m: m.path_length_m,
            start_pose: self.scene.robot.start,
            final_pose: self.plant.base_pose(),
            final_arm: self.scene.robot.goal_arm.map(|_| self.plant.joints().arm),
            collisions: m.collisions,
            coverage_percent: self.map.coverage_percent(),
            room_coverage_percent: region.stamped_percent(),
            seen_coverage_percent: region.seen_percent(),
            sensor_updates: self.map.update_count(),
            gaze_decisions: m.gaze_decisions,
            planner: m.planner,
            age_at_occupancy: m.ages,
            timings_ms: m.timings.summarise(),
        })
    }
}

impl<P: Plant, S: Sensor<P>> Episode<'_, P, S> {
    /// The part of the map a robot can care about: the room's interior below
    /// its walls' height, or the whole map without a room.
    fn room_region(&self) -> VoxelBox {
        let grid = self.map.grid();
        match &self.scene.room {
            Some(room) => grid.centres_within(
                &Point3::new(room.min[0], room.min[1], f64::NEG_INFINITY),
                &Point3::new(room.max[0], room.max[1], room.wall_height),
            ),
            None => grid.full_box(),
        }
    }
}

/// The base poses of the current plan's support states.
fn plan_poses(horizon: &RecedingHorizon) -> Vec<BasePose> {
    horizon.trajectory().map(|t| t.states().iter().map(|s| s.pose).collect()).unwrap_or_default()
}

/// Where a whole-body plan's support states put the hand (the URDF's
/// `hand_palm_link`), in the world frame; empty for a base plan or a robot
/// without that link.
fn plan_hand(robot: &RobotModel, horizon: &RecedingHorizon) -> Vec<[f64; 3]> {
    let (Some(trajectory), Some(hand)) = (horizon.trajectory(), robot.link_index("hand_palm_link")) else {
        return Vec::new();
    };
    let Some(arm) = trajectory.arm_states() else { return Vec::new() };
    trajectory
        .states()
        .iter()
        .zip(arm)
        .map(|(base, arm)| {
            let joints =
                robot.clamp_joints(&sightline_core::JointState { arm: arm.joints, ..Default::default() });
            let p = base.pose.world_from_base() * robot.base_from_links(&joints)[hand] * Point3::origin();
            [p.x, p.y, p.z]
        })
        .collect()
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
