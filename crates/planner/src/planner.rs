//! One planning call: build the GPMP2 problem from the current state, the
//! goal and the distance field, optimise it, and check the result.

use std::f64::consts::TAU;

use nalgebra::{Point3, SVector};
use rayon::prelude::*;
use sightline_core::world::BaseLimits;
use sightline_core::{ArmJoints, BasePose, FieldError, JointState, RobotModel, wrap_angle};

use crate::body::{Body, WholeBody};
use crate::config::{MAX_HORIZON_INTERVALS, PlannerConfig, SphereInBase, link_spheres, place_spheres};
use crate::field::DistanceQuery;
use crate::guide::{Guide, GuideSearch};
use crate::problem::{Problem, Weights};
use crate::solver::{LmSettings, Stop, levenberg_marquardt};
use crate::trajectory::{ArmState, BaseState, Trajectory};

/// Planner knobs that the scene's [`PlannerConfig`] does not carry. The
/// defaults follow GPMP2 and GTSAM where those have one.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerOptions {
    /// σ of the start and goal priors (GPMP2's "fix" σ).
    pub fix_sigma: f64,
    /// σ of the velocity-limit hinge (m/s, rad/s).
    pub velocity_limit_sigma: f64,
    /// The velocity hinge starts this far inside the limits, so that the soft
    /// cost keeps the optimum within them.
    pub velocity_limit_margin: f64,
    /// σ of the whole body's arm-speed hinges (m/s, rad/s) and joint-limit
    /// hinges (m, rad): ten times tighter than the base's, since two dozen
    /// spheres on the arm push against them where the base has nine.
    pub arm_velocity_limit_sigma: f64,
    pub joint_limit_sigma: f64,
    /// The joint-limit hinge starts this far inside each arm joint's URDF range (m, rad).
    pub joint_limit_margin: f64,
    /// Apply the velocity limits to the GP mean at the interpolated collision
    /// checks as well as at the support states (the reference: supports only).
    /// Without it the optimiser can satisfy the limits at the supports while
    /// the trajectory between them jumps past an obstacle.
    pub interpolated_velocity_limits: bool,
    /// Levenberg–Marquardt: λ is multiplied or divided by this (GTSAM: 10)…
    pub lambda_factor: f64,
    /// …and the optimiser gives up improving once λ exceeds this (GTSAM: 1e5)…
    pub lambda_upper_bound: f64,
    /// …or this for a whole-body plan: its arm hinges' σ is a tenth of the
    /// base's, their curvature a hundred times, and so is the damping that
    /// bounds a step (at 1e5 the overhang test stalls after two steps).
    pub whole_body_lambda_upper_bound: f64,
    pub lambda_lower_bound: f64,
    /// Stop once the cost, or its decrease in one step, is below this (GTSAM: 1e-5).
    pub absolute_threshold: f64,
    /// Time step (s) of the dense collision check of a plan on the field.
    pub collision_check_dt: f64,
    /// The clearance (m) between the body spheres and the field's obstacles
    /// below which a pose counts as in collision.
    pub min_clearance: f64,
    /// The plan is on time while the base is within this of the planned pose
    /// (|x|, |y| in m, |θ| in rad)…
    pub on_time_tolerance: BaseLimits,
    /// …and, for a whole-body plan, every arm joint within this of its planned position (m, rad).
    pub arm_on_time_tolerance: f64,
    /// The remaining plan's obstacle cost may rise this much on an updated
    /// field before it counts as risen (absorbs rounding only).
    pub cost_rise_tolerance: f64,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        Self {
            fix_sigma: 1e-4,
            velocity_limit_sigma: 1e-2,
            velocity_limit_margin: 0.01,
            arm_velocity_limit_sigma: 1e-3,
            joint_limit_sigma: 1e-3,
            joint_limit_margin: 0.01,
            interpolated_velocity_limits: true,
            lambda_factor: 10.0,
            lambda_upper_bound: 1e5,
            whole_body_lambda_upper_bound: 1e7,
            lambda_lower_bound: 0.0,
            absolute_threshold: 1e-5,
            // Within the velocity limits no body sphere centre moves more than 1 cm between checks.
            collision_check_dt: 0.03,
            min_clearance: 0.0,
            on_time_tolerance: BaseLimits { x: 0.1, y: 0.1, theta: 0.2 },
            arm_on_time_tolerance: 0.1,
            cost_rise_tolerance: 1e-6,
        }
    }
}

/// Why planning failed; the episode stops, waits and retries.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("invalid planner configuration")]
    InvalidConfig(#[from] FieldError),
    #[error("invalid planning request: {0}")]
    InvalidRequest(String),
    #[error("the horizon of {intervals} support intervals is longer than {MAX_HORIZON_INTERVALS}")]
    HorizonTooLong { intervals: usize },
    #[error("the start pose is in collision (clearance {clearance:.3} m)")]
    StartInCollision { clearance: f64 },
    #[error("the goal pose is in collision (clearance {clearance:.3} m)")]
    GoalInCollision { clearance: f64 },
    #[error("the optimiser did not converge in {iterations} iterations (cost {cost})")]
    NotConverged { iterations: u32, cost: f64 },
    #[error("the optimised trajectory collides at t = {time:.2} s (clearance {clearance:.3} m)")]
    NoCollisionFreePlan { time: f64, clearance: f64 },
    #[error("no route to the goal in the known map")]
    NoRoute,
}

/// The arm's part of a whole-body plan: where it is and where it is to come to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmRequest {
    pub start: ArmState,
    pub goal: ArmJoints,
}

/// What to plan: from `start` at `time` to `goal` at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanRequest<'a> {
    pub time: f64,
    pub start: BaseState,
    pub goal: BasePose,
    /// A whole-body plan, the arm's joints planned with the base (8 DoF);
    /// without it the arm is held as the planner was made with (3 DoF).
    pub arm: Option<ArmRequest>,
    /// Support intervals; by default distance / horizon speed in support steps.
    pub intervals: Option<usize>,
    /// A previous plan to start the optimisation from first.
    pub warm_start: Option<&'a Trajectory>,
    /// A path from the start's position to the goal's (a [`crate::Guide`]):
    /// the optimisation starts from it when the reference's starts (the warm
    /// start, or a straight line, then the detours bowed off the line) fail,
    /// and it is the plan as it is when every optimisation fails. When the
    /// guide strays farther from the straight line than the detours reach,
    /// it is tried before the detours.
    pub guide: Option<&'a [[f64; 2]]>,
    /// Skip the reference's starts and begin from the guide: the old plan's
    /// way is known to be wrong (the robot got stuck on it).
    pub guide_first: bool,
}

impl PlanRequest<'_> {
    pub fn new(time: f64, start: BaseState, goal: BasePose) -> Self {
        Self {
            time,
            start,
            goal,
            arm: None,
            intervals: None,
            warm_start: None,
            guide: None,
            guide_first: false,
        }
    }
}

/// What the optimisation that produced a plan started from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitialPath {
    WarmStart,
    Guide,
    StraightLine,
    /// A path bowed sideways off the straight line.
    Detour,
    /// No optimisation succeeded: the plan is the guide itself, at the horizon
    /// speed, checked collision-free like any plan.
    GuideAsIs,
}

/// An optimised, collision-checked plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub trajectory: Trajectory,
    pub goal: BasePose,
    /// The arm's goal, for a whole-body plan.
    pub goal_arm: Option<ArmJoints>,
    /// Levenberg–Marquardt iterations (linearisations).
    pub iterations: u32,
    pub initial_cost: f64,
    pub cost: f64,
    /// The smallest clearance of the body spheres along the plan (m).
    pub clearance: f64,
    /// What the optimisation started from (or the guide as it is).
    pub initial: InitialPath,
    obstacle_cost_by_interval: Vec<f64>,
}

impl Plan {
    /// The obstacle cost of each support interval on the field it was planned on.
    pub fn obstacle_cost_by_interval(&self) -> &[f64] {
        &self.obstacle_cost_by_interval
    }
}

/// Where a trajectory comes closest to the obstacles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// Smallest distance from a body sphere's surface to an obstacle (m).
    pub clearance: f64,
    pub time: f64,
}

/// The GPMP2 planner for the holonomic base, or for the whole body (base and arm).
#[derive(Debug, Clone, PartialEq)]
pub struct Planner {
    config: PlannerConfig,
    options: PlannerOptions,
    /// The configuration's body spheres placed on the robot at its held joints.
    body: Vec<SphereInBase>,
    /// The body's and the arm's spheres on their links, for whole-body plans.
    whole_body: WholeBody,
}

impl Planner {
    /// The planner for `robot` holding `joints` (its arm and torso carried as they are).
    pub fn new(config: PlannerConfig, robot: &RobotModel, joints: &JointState) -> Result<Self, PlanError> {
        Self::with_options(config, PlannerOptions::default(), robot, joints)
    }

    /// Checks the configuration ([`PlannerConfig::validate_with`]), places its
    /// spheres ([`place_spheres`]; an arm sphere's unknown link is an error at
    /// `arm_spheres[i].link`) and checks the options (errors name them
    /// `options.fix_sigma`, ...).
    pub fn with_options(
        config: PlannerConfig,
        options: PlannerOptions,
        robot: &RobotModel,
        joints: &JointState,
    ) -> Result<Self, PlanError> {
        config.validate_with(&options)?;
        let body = place_spheres(&config.body_spheres, robot, joints)?;
        let mut spheres = link_spheres("body_spheres", &config.body_spheres, robot)?;
        spheres.extend(link_spheres("arm_spheres", &config.arm_spheres, robot)?);
        let margin = options.velocity_limit_margin;
        let whole_body = WholeBody::new(
            robot.clone(),
            spheres,
            robot.arm_limits().map(|l| {
                let margin = options.joint_limit_margin.min(0.5 * (l.upper - l.lower));
                [l.lower + margin, l.upper - margin]
            }),
            config.max_arm_velocity.map(|v| v - margin),
        );
        let positive = [
            ("fix_sigma", options.fix_sigma),
            ("velocity_limit_sigma", options.velocity_limit_sigma),
            ("arm_velocity_limit_sigma", options.arm_velocity_limit_sigma),
            ("joint_limit_sigma", options.joint_limit_sigma),
            ("collision_check_dt", options.collision_check_dt),
            ("arm_on_time_tolerance", options.arm_on_time_tolerance),
        ];
        for (name, value) in positive {
            sightline_core::field::positive(name, value).map_err(|e| e.within("options"))?;
        }
        sightline_core::field::non_negative("joint_limit_margin", options.joint_limit_margin)
            .map_err(|e| e.within("options"))?;
        if options.lambda_factor.is_nan() || options.lambda_factor <= 1.0 {
            return Err(FieldError::new(
                "options.lambda_factor",
                format!("must exceed 1, got {}", options.lambda_factor),
            )
            .into());
        }
        Ok(Self { config, options, body, whole_body })
    }

    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// The body's spheres in the base frame.
    pub fn body(&self) -> &[SphereInBase] {
        &self.body
    }

    pub fn options(&self) -> &PlannerOptions {
        &self.options
    }

    /// The reference's horizon ([`PlannerConfig::horizon_intervals`]).
    pub fn horizon_intervals(&self, start: &BasePose, goal: &BasePose) -> usize {
        self.config.horizon_intervals(start, goal)
    }

    /// Whether `pose` is within the goal tolerance of `goal`.
    pub fn goal_reached(&self, pose: &BasePose, goal: &BasePose) -> bool {
        crate::control::goal_reached(pose, goal, &self.config.goal_tolerance)
    }

    /// Whether a whole-body goal is reached: the base within the goal
    /// tolerance and every arm joint within `arm_goal_tolerance` of its goal.
    pub fn whole_body_goal_reached(
        &self,
        pose: &BasePose,
        arm: &ArmJoints,
        goal: &BasePose,
        goal_arm: &ArmJoints,
    ) -> bool {
        self.goal_reached(pose, goal)
            && crate::control::arm_goal_reached(arm, goal_arm, self.config.arm_goal_tolerance)
    }

    /// The largest distance (metres) the planner's costs and collision checks
    /// tell apart: a field whose values are exact up to here gives the same
    /// plans as an exact one (its hinge costs are zero, and its checks pass,
    /// beyond). A bilinearly interpolated field needs its cells exact up to
    /// this plus √2 cells.
    pub fn distance_range(&self) -> f64 {
        let widest = self.whole_body.spheres.iter().map(|s| s.radius).fold(0.0, f64::max);
        widest + self.config.epsilon.max(self.options.min_clearance).max(0.0)
    }

    /// The height of the body's top: the highest point of any body sphere
    /// above the floor (m).
    pub fn body_height(&self) -> f64 {
        self.body.iter().map(|s| s.centre[2] + s.radius).fold(0.0, f64::max)
    }

    /// The radius of the base's footprint: the largest horizontal reach of a
    /// body sphere from the base centre. Where the field at the base centre is
    /// at least this, every sphere is clear, whatever the heading.
    pub fn footprint_radius(&self) -> f64 {
        self.body.iter().map(|s| s.centre[0].hypot(s.centre[1]) + s.radius).fold(0.0, f64::max)
    }

    /// The guide search from `start` to `goal` on `field`: over the field's
    /// bounds, or the start–goal box grown by the configured margin times
    /// `2^widen` for a field without bounds. Each step of `widen` (after a
    /// stuck event) also asks for ε/2 more clearance, so that the new guide
    /// prefers a roomier route to the one the robot could not get along.
    pub fn guide_search(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        start: &BasePose,
        goal: &BasePose,
        widen: u32,
    ) -> GuideSearch {
        let g = &self.config.guide;
        let (min, max) = field.xy_bounds().unwrap_or_else(|| {
            let margin = g.search_margin_m * f64::from(1u32 << widen.min(8));
            (
                [start.x.min(goal.x) - margin, start.y.min(goal.y) - margin],
                [start.x.max(goal.x) + margin, start.y.max(goal.y) + margin],
            )
        });
        let radius = self.footprint_radius() + f64::from(widen) * 0.5 * self.config.epsilon;
        GuideSearch { min, max, cell: g.cell_m, radius, band: self.config.epsilon }
    }

    /// The guide from `start` to `goal` on `field` ([`crate::find_guide`]).
    pub fn find_guide(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        start: &BasePose,
        goal: &BasePose,
        widen: u32,
    ) -> Option<Guide> {
        let search = self.guide_search(field, start, goal, widen);
        crate::guide::find_guide(field, &search, [start.x, start.y], [goal.x, goal.y])
    }

    /// The smallest distance from a body sphere's surface to an obstacle at `pose`.
    pub fn pose_clearance(&self, field: &(impl DistanceQuery + ?Sized), pose: &BasePose) -> f64 {
        let world_from_base = pose.world_from_base();
        self.body
            .iter()
            .map(|s| field.distance(&(world_from_base * Point3::from(s.centre))) - s.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// The smallest distance from a sphere's surface to an obstacle with the
    /// whole body at `pose` and the arm at `arm` (each joint stopped at its range).
    pub fn whole_body_clearance(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        pose: &BasePose,
        arm: &ArmJoints,
    ) -> f64 {
        let robot = &self.whole_body.robot;
        let base_from_links = robot
            .base_from_links(&robot.clamp_joints(&JointState { arm: *arm, ..JointState::head(0.0, 0.0) }));
        let world_from_base = pose.world_from_base();
        self.whole_body
            .spheres
            .iter()
            .map(|s| field.distance(&(world_from_base * (base_from_links[s.link] * s.centre))) - s.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// The clearance of support state `x`: the base's held body, or the whole body's.
    fn state_clearance<const S: usize>(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        x: &SVector<f64, S>,
    ) -> f64 {
        let state = base_of(x);
        match arm_of(x) {
            None => self.pose_clearance(field, &state.pose),
            Some(arm) => self.whole_body_clearance(field, &state.pose, &arm.joints),
        }
    }

    /// Whether a clearance counts as a collision (NaN does).
    pub fn collides(&self, clearance: f64) -> bool {
        clearance.is_nan() || clearance < self.options.min_clearance
    }

    /// The trajectory's clearance from `from_time` to its end, checked every
    /// `collision_check_dt` and at every support state: each time's in
    /// parallel, the worst then taken in time order as
    /// [`Self::clearance_reference`] takes it, so the same.
    pub fn clearance(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        trajectory: &Trajectory,
        from_time: f64,
    ) -> Clearance {
        let (from, times) = self.clearance_times(trajectory, from_time);
        let times: Vec<f64> = times.collect();
        let clearances: Vec<f64> =
            times.par_iter().map(|&time| self.clearance_at(field, trajectory, time)).collect();
        worst_clearance(from, times.into_iter().zip(clearances))
    }

    /// Reference for [`Self::clearance`]: one time after the other.
    pub fn clearance_reference(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        trajectory: &Trajectory,
        from_time: f64,
    ) -> Clearance {
        let (from, times) = self.clearance_times(trajectory, from_time);
        worst_clearance(from, times.map(|time| (time, self.clearance_at(field, trajectory, time))))
    }

    /// The clamped start and the times [`Self::clearance`] checks, in order.
    fn clearance_times<'t>(
        &self,
        trajectory: &'t Trajectory,
        from_time: f64,
    ) -> (f64, impl Iterator<Item = f64> + 't) {
        let from = from_time.clamp(trajectory.start_time(), trajectory.end_time());
        let step = self.options.collision_check_dt;
        let samples = ((trajectory.end_time() - from) / step).ceil() as usize;
        let times = (0..=samples)
            .map(move |k| (from + k as f64 * step).min(trajectory.end_time()))
            .chain((0..trajectory.len()).map(|i| trajectory.time_at_index(i)).filter(move |&t| t >= from));
        (from, times)
    }

    fn clearance_at(&self, field: &(impl DistanceQuery + ?Sized), trajectory: &Trajectory, time: f64) -> f64 {
        let pose = trajectory.pose_at(time);
        match trajectory.arm_at(time) {
            None => self.pose_clearance(field, &pose),
            Some(arm) => self.whole_body_clearance(field, &pose, &arm.joints),
        }
    }

    /// The obstacle cost of each support interval of `trajectory` on `field`
    /// (see [`Plan::obstacle_cost_by_interval`]).
    pub fn obstacle_cost_by_interval(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        trajectory: &Trajectory,
    ) -> Vec<f64> {
        if trajectory.len() < 2 {
            return Vec::new();
        }
        match trajectory.arm_states() {
            None => self.costs_by_interval::<6>(field, trajectory),
            Some(_) => self.costs_by_interval::<16>(field, trajectory),
        }
    }

    fn costs_by_interval<const S: usize>(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        trajectory: &Trajectory,
    ) -> Vec<f64> {
        let arm = trajectory.arm_states();
        let x: Vec<SVector<f64, S>> = (0..trajectory.len())
            .map(|i| support_state(trajectory.state_at_index(i), arm.map(|a| &a[i])))
            .collect();
        let problem = self.problem(field, trajectory.support_dt(), x.len(), x[0], x[x.len() - 1]);
        problem.obstacle_cost_by_interval(&x)
    }

    fn weights(&self) -> Weights {
        let c = &self.config;
        let margin = self.options.velocity_limit_margin;
        Weights {
            qc: c.qc,
            fix_sigma: self.options.fix_sigma,
            epsilon: c.epsilon,
            sigma_obstacle: c.sigma_obstacle,
            velocity_sigma: self.options.velocity_limit_sigma,
            velocity_limits: [
                c.max_velocity.x - margin,
                c.max_velocity.y - margin,
                c.max_velocity.theta - margin,
            ],
            interpolated_velocity_limits: self.options.interpolated_velocity_limits,
            interpolation: c.interpolation as usize,
            arm_velocity_sigma: self.options.arm_velocity_limit_sigma,
            joint_limit_sigma: self.options.joint_limit_sigma,
        }
    }

    /// The problem over support states of `S`: the base's (6) or the whole body's (16).
    pub(crate) fn problem<'a, F: DistanceQuery + ?Sized, const S: usize>(
        &'a self,
        field: &'a F,
        dt: f64,
        states: usize,
        start: SVector<f64, S>,
        goal: SVector<f64, S>,
    ) -> Problem<'a, F, S> {
        let body = if S == 6 { Body::Base(&self.body) } else { Body::WholeBody(&self.whole_body) };
        Problem::new(field, body, self.weights(), dt, states, start, goal)
    }

    /// The optimiser's settings for support states of `S`.
    fn settings<const S: usize>(&self) -> LmSettings {
        let (c, o) = (&self.config, &self.options);
        LmSettings {
            initial_lambda: c.initial_lambda,
            lambda_factor: o.lambda_factor,
            lambda_upper_bound: if S == 6 { o.lambda_upper_bound } else { o.whole_body_lambda_upper_bound },
            lambda_lower_bound: o.lambda_lower_bound,
            relative_threshold: c.relative_threshold,
            absolute_threshold: o.absolute_threshold,
            max_iterations: c.max_iterations,
        }
    }

    /// Plans from the request's start state to its goal on `field`.
    pub fn plan(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        request: &PlanRequest<'_>,
    ) -> Result<Plan, PlanError> {
        if !(request.start.is_finite() && request.goal.is_finite() && request.time.is_finite()) {
            return Err(PlanError::InvalidRequest("start, goal and time must be finite".into()));
        }
        if request.intervals == Some(0) {
            return Err(PlanError::InvalidRequest("a plan needs at least one support interval".into()));
        }
        match &request.arm {
            None => self.plan_as::<6>(field, request),
            Some(arm) if arm.start.is_finite() && ArmState::at_rest(arm.goal).is_finite() => {
                self.plan_as::<16>(field, request)
            }
            Some(_) => Err(PlanError::InvalidRequest("the arm's start and goal must be finite".into())),
        }
    }

    /// [`Self::plan`] over support states of `S`: the base's 6, or the whole body's 16.
    fn plan_as<const S: usize>(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        request: &PlanRequest<'_>,
    ) -> Result<Plan, PlanError> {
        let start_pose = request.start.pose;
        // The goal heading nearest the start's, so the plan turns the short way.
        let goal_pose = BasePose {
            theta: start_pose.theta + wrap_angle(request.goal.theta - start_pose.theta),
            ..request.goal
        };
        let arm = request.arm.as_ref();
        let start: SVector<f64, S> = support_state(&request.start, arm.map(|a| &a.start));
        let goal_arm = arm.map(|a| ArmState::at_rest(a.goal));
        let goal: SVector<f64, S> = support_state(&BaseState::at_rest(goal_pose), goal_arm.as_ref());
        let clearance = self.state_clearance(field, &start);
        if self.collides(clearance) {
            return Err(PlanError::StartInCollision { clearance });
        }
        let clearance = self.state_clearance(field, &goal);
        if self.collides(clearance) {
            return Err(PlanError::GoalInCollision { clearance });
        }

        // The reference's horizon for its own starts (and time for the arm's
        // joints to get to theirs); the guide's length at the horizon speed
        // (at least that) for the guide's.
        let intervals = request
            .intervals
            .unwrap_or_else(|| self.horizon_intervals(&start_pose, &goal_pose).max(self.arm_intervals(arm)));
        let guide = request.guide.filter(|path| path.len() >= 2).map(|path| Guide::through(path.to_vec()));
        let guide_intervals = match &guide {
            Some(guide) => request.intervals.unwrap_or_else(|| {
                let c = &self.config;
                let by_length = (guide.length() / c.horizon_speed / c.support_dt).ceil() as usize;
                by_length.max(intervals)
            }),
            None => intervals,
        };
        for intervals in [intervals, guide_intervals] {
            if intervals > MAX_HORIZON_INTERVALS {
                return Err(PlanError::HorizonTooLong { intervals });
            }
        }
        let dt = self.config.support_dt;
        let guide_offset = guide
            .as_ref()
            .map_or(0.0, |g| g.max_offset([start_pose.x, start_pose.y], [goal_pose.x, goal_pose.y]));
        let guided = guide.map(|guide| along_path(&guide, &start, &goal, guide_intervals, dt));
        // The reference's start: the warm start, or a straight line without one.
        let reference = match request.warm_start.filter(|old| old.end_time() > request.time) {
            Some(old) => (InitialPath::WarmStart, warm_start(old, request.time, &start, intervals, dt)),
            None => (InitialPath::StraightLine, straight_line(&start, &goal, intervals, dt)),
        };
        let reference = (!(request.guide_first && guided.is_some())).then_some(reference);
        let mut error = None;
        let mut attempt = |initial: InitialPath, x: Vec<SVector<f64, S>>, intervals: usize| match self
            .solve(field, request, dt, intervals, &start, &goal, x, initial)
        {
            Ok(plan) => Some(Ok(plan)),
            Err(e @ (PlanError::NoCollisionFreePlan { .. } | PlanError::NotConverged { .. })) => {
                error.get_or_insert(e);
                None
            }
            Err(e) => Some(Err(e)),
        };
        // A detour reaches at most its largest offset from the straight line:
        // when the guide strays farther (round a bend, out of a pocket) the
        // detours cannot follow it, so the guide is tried before them.
        let detour_reach = DETOUR_OFFSETS.iter().fold(0.0, |reach: f64, offset| reach.max(offset.abs()));
        let guide_beyond_detours = guide_offset > detour_reach;
        let tried_reference = reference.is_some();
        let detours = |attempt: &mut dyn FnMut(InitialPath, Vec<SVector<f64, S>>, usize) -> Option<_>| {
            // A start can sit on a symmetric saddle (an obstacle dead ahead
            // pushes neither left nor right): retry from paths bowed to either side.
            DETOUR_OFFSETS.iter().find_map(|&offset| {
                let x = bowed(&straight_line(&start, &goal, intervals, dt), offset, intervals, dt);
                attempt(InitialPath::Detour, x, intervals)
            })
        };
        if let Some((initial, x)) = reference {
            if let Some(result) = attempt(initial, x, intervals) {
                return result;
            }
            if !guide_beyond_detours && let Some(result) = detours(&mut attempt) {
                return result;
            }
        }
        if let Some(x) = &guided
            && let Some(result) = attempt(InitialPath::Guide, x.clone(), guide_intervals)
        {
            return result;
        }
        if tried_reference
            && guide_beyond_detours
            && let Some(result) = detours(&mut attempt)
        {
            return result;
        }
        if let Some(x) = guided
            && let Ok(plan) = self.accept(field, request, dt, &start, &goal, x, None, InitialPath::GuideAsIs)
        {
            return Ok(plan);
        }
        Err(error.expect("at least one optimisation ran"))
    }

    /// The time the arm's joints need to reach their goal at their speed
    /// limits, in whole support steps (none without an arm request).
    fn arm_intervals(&self, arm: Option<&ArmRequest>) -> usize {
        let Some(arm) = arm else { return 0 };
        let (from, to) = (arm.start.joints.to_array(), arm.goal.to_array());
        let slowest =
            (0..5).map(|k| (to[k] - from[k]).abs() / self.whole_body.velocity_limits[k]).fold(0.0, f64::max);
        (slowest / self.config.support_dt).ceil() as usize
    }

    #[allow(clippy::too_many_arguments)]
    fn solve<const S: usize>(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        request: &PlanRequest<'_>,
        dt: f64,
        intervals: usize,
        start: &SVector<f64, S>,
        goal: &SVector<f64, S>,
        x: Vec<SVector<f64, S>>,
        initial: InitialPath,
    ) -> Result<Plan, PlanError> {
        let problem = self.problem(field, dt, intervals + 1, *start, *goal);
        let collision_free = |x: &[SVector<f64, S>]| {
            !self.collides(self.clearance(field, &trajectory_of(request.time, dt, x), request.time).clearance)
        };
        let outcome = levenberg_marquardt(&problem, x, &self.settings::<S>(), collision_free);
        if matches!(outcome.stop, Stop::MaxIterations | Stop::NonFinite) || !outcome.cost.is_finite() {
            return Err(PlanError::NotConverged { iterations: outcome.iterations, cost: outcome.cost });
        }
        let optimised = Some((outcome.iterations, outcome.initial_cost, outcome.cost));
        self.accept(field, request, dt, start, goal, outcome.x, optimised, initial)
    }

    /// The plan of support states `x` if it is collision-free; `optimised`
    /// holds the optimisation's iterations and initial and final costs, else
    /// they are `x`'s own cost and no iteration.
    #[allow(clippy::too_many_arguments)]
    fn accept<const S: usize>(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        request: &PlanRequest<'_>,
        dt: f64,
        start: &SVector<f64, S>,
        goal: &SVector<f64, S>,
        x: Vec<SVector<f64, S>>,
        optimised: Option<(u32, f64, f64)>,
        initial: InitialPath,
    ) -> Result<Plan, PlanError> {
        let problem = self.problem(field, dt, x.len(), *start, *goal);
        let (iterations, initial_cost, cost) = optimised.unwrap_or_else(|| {
            let cost = problem.cost(&x);
            (0, cost, cost)
        });
        let obstacle_cost_by_interval = problem.obstacle_cost_by_interval(&x);
        let trajectory = trajectory_of(request.time, dt, &x);
        let worst = self.clearance(field, &trajectory, request.time);
        if self.collides(worst.clearance) {
            return Err(PlanError::NoCollisionFreePlan { time: worst.time, clearance: worst.clearance });
        }
        Ok(Plan {
            trajectory,
            goal: request.goal,
            goal_arm: request.arm.map(|a| a.goal),
            iterations,
            initial_cost,
            cost,
            clearance: worst.clearance,
            initial,
            obstacle_cost_by_interval,
        })
    }
}

/// Lateral offsets (m, left positive) of the detour starts tried when the first start fails.
const DETOUR_OFFSETS: [f64; 4] = [0.75, -0.75, 1.5, -1.5];

/// The support state of `S` values: the base's pose and velocity and, for
/// the whole body (S = 16), the arm's joints and speeds after the pose's and
/// the velocity's (the arm at rest at zero if not given).
fn support_state<const S: usize>(base: &BaseState, arm: Option<&ArmState>) -> SVector<f64, S> {
    let dof = S / 2;
    let v = base.to_vector();
    let mut x = SVector::zeros();
    for k in 0..3 {
        x[k] = v[k];
        x[dof + k] = v[3 + k];
    }
    if let Some(arm) = arm.filter(|_| dof == 8) {
        let joints = arm.joints.to_array();
        for k in 0..5 {
            x[3 + k] = joints[k];
            x[dof + 3 + k] = arm.velocity[k];
        }
    }
    x
}

/// The base's part of a support state.
fn base_of<const S: usize>(x: &SVector<f64, S>) -> BaseState {
    let dof = S / 2;
    BaseState::new(BasePose::new(x[0], x[1], x[2]), nalgebra::Vector3::new(x[dof], x[dof + 1], x[dof + 2]))
}

/// The arm's part of a whole-body support state (none of a base state).
fn arm_of<const S: usize>(x: &SVector<f64, S>) -> Option<ArmState> {
    let dof = S / 2;
    (dof == 8).then(|| ArmState {
        joints: ArmJoints::from_array(std::array::from_fn(|k| x[3 + k])),
        velocity: std::array::from_fn(|k| x[dof + 3 + k]),
    })
}

/// The trajectory through support states `x`, the arm's with them for the whole body.
fn trajectory_of<const S: usize>(time: f64, dt: f64, x: &[SVector<f64, S>]) -> Trajectory {
    let trajectory = Trajectory::new(time, dt, x.iter().map(base_of).collect());
    match x.iter().map(arm_of).collect::<Option<Vec<_>>>() {
        Some(arm) => trajectory.with_arm(arm),
        None => trajectory,
    }
}

/// `path` displaced sideways (perpendicular to its start–goal line) by
/// `offset · sin(π s)` at progress `s`, with the matching velocities; the ends stay put.
fn bowed<const S: usize>(
    path: &[SVector<f64, S>],
    offset: f64,
    intervals: usize,
    dt: f64,
) -> Vec<SVector<f64, S>> {
    let dof = S / 2;
    let (first, last) = (path[0], path[intervals]);
    let along = nalgebra::Vector2::new(last[0] - first[0], last[1] - first[1]);
    let Some(along) = along.try_normalize(1e-9) else { return path.to_vec() };
    let normal = nalgebra::Vector2::new(-along.y, along.x);
    let duration = intervals as f64 * dt;
    let mut x = path.to_vec();
    for (k, state) in x.iter_mut().enumerate().take(intervals).skip(1) {
        let s = k as f64 / intervals as f64;
        let lateral = offset * (std::f64::consts::PI * s).sin();
        let rate = offset * std::f64::consts::PI / duration * (std::f64::consts::PI * s).cos();
        state[0] += normal.x * lateral;
        state[1] += normal.y * lateral;
        state[dof] += normal.x * rate;
        state[dof + 1] += normal.y * rate;
    }
    x
}

/// The support states along `path` (from the start's position to the goal's)
/// at constant speed, the heading (and the arm's joints) turning at a
/// constant rate from the start's to the goal's; velocities by central
/// differences. The end states are the start and the goal themselves.
fn along_path<const S: usize>(
    guide: &Guide,
    start: &SVector<f64, S>,
    goal: &SVector<f64, S>,
    intervals: usize,
    dt: f64,
) -> Vec<SVector<f64, S>> {
    let dof = S / 2;
    let configuration = |k: usize| {
        let s = k as f64 / intervals as f64;
        let [x, y] = guide.point_at(s * guide.length());
        let mut q = [0.0; 8];
        q[0] = x;
        q[1] = y;
        for j in 2..dof {
            q[j] = start[j] + s * (goal[j] - start[j]);
        }
        q
    };
    let mut x: Vec<_> = (0..=intervals)
        .map(|k| {
            let (before, after) = (configuration(k.saturating_sub(1)), configuration((k + 1).min(intervals)));
            let span = ((k + 1).min(intervals) - k.saturating_sub(1)) as f64 * dt;
            let q = configuration(k);
            SVector::from_fn(
                |row, _| if row < dof { q[row] } else { (after[row - dof] - before[row - dof]) / span },
            )
        })
        .collect();
    x[0] = *start;
    x[intervals] = *goal;
    x
}

/// Constant velocity from the start to the goal; the end states keep their
/// own velocities (the measured one, and rest).
fn straight_line<const S: usize>(
    start: &SVector<f64, S>,
    goal: &SVector<f64, S>,
    intervals: usize,
    dt: f64,
) -> Vec<SVector<f64, S>> {
    let dof = S / 2;
    let duration = intervals as f64 * dt;
    let mut x: Vec<_> = (0..=intervals)
        .map(|k| {
            let s = k as f64 / intervals as f64;
            SVector::from_fn(|row, _| {
                let j = row % dof;
                let delta = goal[j] - start[j];
                if row < dof { start[j] + delta * s } else { delta / duration }
            })
        })
        .collect();
    x[0] = *start;
    x[intervals] = *goal;
    x
}

/// The remaining part of `old` from `time`, stretched over the new horizon,
/// with its headings shifted onto the start's branch and the start replaced
/// by the current state. For the whole body, the arm follows `old`'s arm (or
/// is held at the start's where `old` has none).
fn warm_start<const S: usize>(
    old: &Trajectory,
    time: f64,
    start: &SVector<f64, S>,
    intervals: usize,
    dt: f64,
) -> Vec<SVector<f64, S>> {
    let remaining = old.end_time() - time;
    let scale = remaining / (intervals as f64 * dt);
    let turns = ((start[2] - old.pose_at(time).theta) / TAU).round();
    let held = arm_of(start).map(|a| ArmState::at_rest(a.joints));
    let mut x: Vec<_> = (0..=intervals)
        .map(|k| {
            let at = time + k as f64 * dt * scale;
            let mut s = old.state_at(at);
            s.pose.theta += turns * TAU;
            s.velocity_in_world *= scale;
            let arm = old.arm_at(at).map(|mut a| {
                a.velocity = a.velocity.map(|v| v * scale);
                a
            });
            support_state(&s, arm.or(held).as_ref())
        })
        .collect();
    x[0] = *start;
    x
}

/// The first time of the smallest clearance, from `from` on; a NaN clearance
/// (a broken field) counts as the worst, the last one found.
fn worst_clearance(from: f64, clearances: impl IntoIterator<Item = (f64, f64)>) -> Clearance {
    let mut worst = Clearance { clearance: f64::INFINITY, time: from };
    for (time, clearance) in clearances {
        if clearance.is_nan() || clearance < worst.clearance {
            worst = Clearance { clearance, time };
        }
    }
    worst
}
