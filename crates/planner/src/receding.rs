//! The receding-horizon loop of the reference: a check at the replanning rate
//! keeps the current plan while it is on time, its remaining cost has not
//! risen and it is collision-free on the updated field; otherwise it replans
//! from the current state, warm-started from what is left of the old plan.
//!
//! Beside the plan it keeps a global [`Guide`] to the goal, recomputed only
//! when the map blocks it. A replan tries the reference's starts first (the
//! warm start, or a straight line without one, then detours bowed off the
//! line); then GPMP2 from the guide; then the guide as it is. A guide that
//! strays farther from the straight line than the detours reach is tried
//! before them (they could not follow it). After a stuck event it
//! starts from the guide: the old plan's way is what kept the robot there. Without a guide (the known map walls the
//! goal off) it does not optimise at all: the check fails at once with
//! [`PlanError::NoRoute`]. And it watches the progress along the guide and towards the goal: no
//! progress for `guide.stuck_checks` checks is a stuck event, answered with a
//! fresh guide on a wider search and a replan that ignores the old plan.

use sightline_core::wrap_angle;
use sightline_core::{ArmJoints, BasePose};

use crate::field::DistanceQuery;
use crate::guide::Guide;
use crate::planner::{ArmRequest, Clearance, Plan, PlanError, PlanRequest, Planner};
use crate::trajectory::{ArmState, BaseState, Trajectory};

/// Why a plan was (re)made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplanReason {
    /// There was no plan: the first one, or the last attempt failed.
    NoPlan,
    /// The plan's time ran out before the goal was reached.
    Expired,
    /// The base is further from the planned pose than the on-time tolerance
    /// (or, for a whole-body goal, an arm joint from its planned position).
    OffSchedule,
    /// The remaining plan's obstacle cost on the updated field is higher than when planned.
    CostRose { planned: f64, now: f64 },
    /// The remaining plan collides on the updated field.
    Collision(Clearance),
    /// No progress (along the guide or towards the goal) for `guide.stuck_checks` checks: a fresh
    /// guide, and a plan from it rather than from the old plan.
    Stuck,
}

/// What one check did, for the episode to act on and record.
#[derive(Debug, Clone, PartialEq)]
pub enum Update {
    /// The base (and, for a whole-body goal, the arm) is at the goal; nothing was planned.
    GoalReached,
    /// The current plan stands.
    Kept,
    Replanned {
        reason: ReplanReason,
        iterations: u32,
        cost: f64,
    },
    /// Replanning failed; there is no plan until a later check succeeds.
    Failed {
        reason: ReplanReason,
        error: PlanError,
    },
}

/// What the guide did so far, for the episode's summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GuideEvents {
    /// Guides computed (the first, and each after the old one was blocked or the robot stuck).
    pub guides: u64,
    /// Stuck events: `guide.stuck_checks` checks in a row without progress (along the guide or towards the goal).
    pub stuck: u64,
    /// Plans that are the guide as it is, every optimisation having failed.
    pub guide_as_is: u64,
}

/// How far towards the goal the robot has come.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Progress {
    /// The least remaining guide length seen since the last progress.
    best_remaining: f64,
    /// The least straight distance to the goal since the last progress: the
    /// plan need not follow the guide (the reference's starts come first), and
    /// a plan that closes in on the goal another way is progress too.
    best_distance: f64,
    checks_without: u32,
    /// Stuck events since the last progress: how much wider the next search is.
    widen: u32,
}

impl Default for Progress {
    fn default() -> Self {
        Self { best_remaining: f64::INFINITY, best_distance: f64::INFINITY, checks_without: 0, widen: 0 }
    }
}

/// Most widening steps of the guide search after stuck events.
const MAX_WIDEN: u32 = 2;

/// The planner run in receding horizon towards one goal.
#[derive(Debug, Clone)]
pub struct RecedingHorizon {
    planner: Planner,
    goal: BasePose,
    /// The arm's goal, for whole-body plans.
    goal_arm: Option<ArmJoints>,
    plan: Option<Plan>,
    guide: Option<Guide>,
    progress: Progress,
    events: GuideEvents,
}

impl RecedingHorizon {
    pub fn new(planner: Planner, goal: BasePose) -> Self {
        Self {
            planner,
            goal,
            goal_arm: None,
            plan: None,
            guide: None,
            progress: Progress::default(),
            events: GuideEvents::default(),
        }
    }

    /// The current guide to the goal, if the known map has a route.
    pub fn guide(&self) -> Option<&Guide> {
        self.guide.as_ref()
    }

    pub fn events(&self) -> GuideEvents {
        self.events
    }

    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    pub fn goal(&self) -> BasePose {
        self.goal
    }

    /// Towards a whole-body goal: the base at `goal` and the arm at
    /// `goal_arm`, planned together (checked with [`Self::update_whole_body`]).
    pub fn with_arm_goal(self, goal_arm: ArmJoints) -> Self {
        Self { goal_arm: Some(goal_arm), ..self }
    }

    pub fn goal_arm(&self) -> Option<ArmJoints> {
        self.goal_arm
    }

    /// A new goal drops the current plan and guide; the next check plans afresh.
    pub fn set_goal(&mut self, goal: BasePose) {
        self.goal = goal;
        self.plan = None;
        self.guide = None;
        self.progress = Progress::default();
    }

    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    pub fn trajectory(&self) -> Option<&Trajectory> {
        self.plan.as_ref().map(|p| &p.trajectory)
    }

    /// The check, run at the configured rate with the current time, the
    /// measured state and the latest distance field, towards a base goal
    /// (the arm held).
    ///
    /// # Panics
    /// If the goal is a whole-body one ([`Self::with_arm_goal`]): its checks
    /// need the arm's state ([`Self::update_whole_body`]).
    pub fn update(&mut self, time: f64, state: &BaseState, field: &(impl DistanceQuery + ?Sized)) -> Update {
        assert!(self.goal_arm.is_none(), "a whole-body goal is checked with the arm's state");
        self.check(time, state, None, field)
    }

    /// [`Self::update`] towards a whole-body goal, with the arm's measured state.
    ///
    /// # Panics
    /// If the goal is not a whole-body one.
    pub fn update_whole_body(
        &mut self,
        time: f64,
        state: &BaseState,
        arm: &ArmState,
        field: &(impl DistanceQuery + ?Sized),
    ) -> Update {
        assert!(self.goal_arm.is_some(), "a base goal is checked without the arm");
        self.check(time, state, Some(arm), field)
    }

    fn check(
        &mut self,
        time: f64,
        state: &BaseState,
        arm: Option<&ArmState>,
        field: &(impl DistanceQuery + ?Sized),
    ) -> Update {
        let reached = match (arm, &self.goal_arm) {
            (Some(arm), Some(goal_arm)) => {
                self.planner.whole_body_goal_reached(&state.pose, &arm.joints, &self.goal, goal_arm)
            }
            _ => self.planner.goal_reached(&state.pose, &self.goal),
        };
        if reached {
            return Update::GoalReached;
        }
        let here = [state.pose.x, state.pose.y];
        let stuck = self.stuck(here);
        if stuck {
            // The old plan (and the warm start it gives) is what kept the robot here.
            self.events.stuck += 1;
            self.progress.widen = (self.progress.widen + 1).min(MAX_WIDEN);
            self.guide = None;
            self.plan = None;
        }
        self.maintain_guide(field, &state.pose);
        let reason = match &self.plan {
            None if stuck => ReplanReason::Stuck,
            None => ReplanReason::NoPlan,
            Some(plan) => match self.invalidated(plan, time, &state.pose, arm, field) {
                None => return Update::Kept,
                Some(reason) => reason,
            },
        };
        let Some(guide) = &self.guide else {
            self.plan = None;
            return Update::Failed { reason, error: PlanError::NoRoute };
        };
        let path = guide.from(here);
        let request = PlanRequest {
            warm_start: self.plan.as_ref().map(|p| &p.trajectory),
            guide: Some(&path),
            guide_first: stuck,
            arm: arm.zip(self.goal_arm).map(|(&start, goal)| ArmRequest { start, goal }),
            ..PlanRequest::new(time, *state, self.goal)
        };
        match self.planner.plan(field, &request) {
            Ok(plan) => {
                let update = Update::Replanned { reason, iterations: plan.iterations, cost: plan.cost };
                if plan.initial == crate::InitialPath::GuideAsIs {
                    self.events.guide_as_is += 1;
                }
                self.plan = Some(plan);
                update
            }
            Err(error) => {
                self.plan = None;
                Update::Failed { reason, error }
            }
        }
    }

    /// Counts a check without progress (neither along the guide nor in
    /// straight distance to the goal); true when they reach
    /// `guide.stuck_checks` (the count restarts).
    fn stuck(&mut self, here: [f64; 2]) -> bool {
        let Some(guide) = &self.guide else { return false };
        let config = &self.planner.config().guide;
        let remaining = guide.remaining(here);
        let distance = (self.goal.x - here[0]).hypot(self.goal.y - here[1]);
        let progress = &mut self.progress;
        if remaining < progress.best_remaining - config.progress_m
            || distance < progress.best_distance - config.progress_m
        {
            *progress =
                Progress { best_remaining: remaining, best_distance: distance, ..Progress::default() };
            return false;
        }
        // The last turn on the spot at the goal is not a lack of progress.
        if remaining <= config.progress_m {
            return false;
        }
        progress.checks_without += 1;
        if progress.checks_without < config.stuck_checks {
            return false;
        }
        *progress = Progress { widen: progress.widen, ..Progress::default() };
        true
    }

    /// Keeps the guide while it is clear on `field`; otherwise searches a new
    /// one (at the widest search that finds one, down to the plain search).
    fn maintain_guide(&mut self, field: &(impl DistanceQuery + ?Sized), start: &BasePose) {
        let here = [start.x, start.y];
        if let Some(guide) = &self.guide {
            let search = self.planner.guide_search(field, start, &self.goal, 0);
            if guide.is_clear(field, &search, here) {
                return;
            }
        }
        self.events.guides += 1;
        self.guide = (0..=self.progress.widen)
            .rev()
            .find_map(|widen| self.planner.find_guide(field, start, &self.goal, widen));
        if let Some(guide) = &self.guide {
            // A new route has its own length: progress is measured along it from
            // here (the count of checks without progress goes on, so that
            // switching between routes without moving still ends in a stuck event).
            self.progress.best_remaining = guide.remaining(here);
            let distance = (self.goal.x - here[0]).hypot(self.goal.y - here[1]);
            self.progress.best_distance = self.progress.best_distance.min(distance);
        }
    }

    fn invalidated(
        &self,
        plan: &Plan,
        time: f64,
        pose: &BasePose,
        arm: Option<&ArmState>,
        field: &(impl DistanceQuery + ?Sized),
    ) -> Option<ReplanReason> {
        let trajectory = &plan.trajectory;
        if time > trajectory.end_time() {
            return Some(ReplanReason::Expired);
        }
        let planned = trajectory.pose_at(time);
        let tol = &self.planner.options().on_time_tolerance;
        if (planned.x - pose.x).abs() > tol.x
            || (planned.y - pose.y).abs() > tol.y
            || wrap_angle(planned.theta - pose.theta).abs() > tol.theta
        {
            return Some(ReplanReason::OffSchedule);
        }
        if let (Some(arm), Some(planned)) = (arm, trajectory.arm_at(time)) {
            let tolerance = self.planner.options().arm_on_time_tolerance;
            let (measured, planned) = (arm.joints.to_array(), planned.joints.to_array());
            if measured.iter().zip(&planned).any(|(m, p)| (m - p).abs() > tolerance) {
                return Some(ReplanReason::OffSchedule);
            }
        }
        let (current, _) = trajectory.locate(time);
        let now: f64 = self.planner.obstacle_cost_by_interval(field, trajectory)[current..].iter().sum();
        let then: f64 = plan.obstacle_cost_by_interval()[current..].iter().sum();
        if now > then + self.planner.options().cost_rise_tolerance {
            return Some(ReplanReason::CostRose { planned: then, now });
        }
        let clearance = self.planner.clearance(field, trajectory, time);
        if self.planner.collides(clearance.clearance) {
            return Some(ReplanReason::Collision(clearance));
        }
        None
    }
}
