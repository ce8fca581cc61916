//! The receding-horizon loop of the reference: a check at the replanning rate
//! keeps the current plan while it is on time, its remaining cost has not
//! risen and it is collision-free on the updated field; otherwise it replans
//! from the current state, warm-started from what is left of the old plan.

use sightline_core::BasePose;
use sightline_core::wrap_angle;

use crate::field::DistanceQuery;
use crate::planner::{Clearance, Plan, PlanError, PlanRequest, Planner};
use crate::trajectory::{BaseState, Trajectory};

/// Why a plan was (re)made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplanReason {
    /// There was no plan: the first one, or the last attempt failed.
    NoPlan,
    /// The plan's time ran out before the goal was reached.
    Expired,
    /// The base is further from the planned pose than the on-time tolerance.
    OffSchedule,
    /// The remaining plan's obstacle cost on the updated field is higher than when planned.
    CostRose { planned: f64, now: f64 },
    /// The remaining plan collides on the updated field.
    Collision(Clearance),
}

/// What one check did, for the episode to act on and record.
#[derive(Debug, Clone, PartialEq)]
pub enum Update {
    /// The base is at the goal; nothing was planned.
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

/// The planner run in receding horizon towards one goal.
#[derive(Debug, Clone)]
pub struct RecedingHorizon {
    planner: Planner,
    goal: BasePose,
    plan: Option<Plan>,
}

impl RecedingHorizon {
    pub fn new(planner: Planner, goal: BasePose) -> Self {
        Self { planner, goal, plan: None }
    }

    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    pub fn goal(&self) -> BasePose {
        self.goal
    }

    /// A new goal drops the current plan; the next check plans afresh.
    pub fn set_goal(&mut self, goal: BasePose) {
        self.goal = goal;
        self.plan = None;
    }

    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    pub fn trajectory(&self) -> Option<&Trajectory> {
        self.plan.as_ref().map(|p| &p.trajectory)
    }

    /// The check, run at the configured rate with the current time, the
    /// measured state and the latest distance field.
    pub fn update(&mut self, time: f64, state: &BaseState, field: &(impl DistanceQuery + ?Sized)) -> Update {
        if self.planner.goal_reached(&state.pose, &self.goal) {
            return Update::GoalReached;
        }
        let reason = match &self.plan {
            None => ReplanReason::NoPlan,
            Some(plan) => match self.invalidated(plan, time, &state.pose, field) {
                None => return Update::Kept,
                Some(reason) => reason,
            },
        };
        let request = PlanRequest {
            warm_start: self.plan.as_ref().map(|p| &p.trajectory),
            ..PlanRequest::new(time, *state, self.goal)
        };
        match self.planner.plan(field, &request) {
            Ok(plan) => {
                let update = Update::Replanned { reason, iterations: plan.iterations, cost: plan.cost };
                self.plan = Some(plan);
                update
            }
            Err(error) => {
                self.plan = None;
                Update::Failed { reason, error }
            }
        }
    }

    fn invalidated(
        &self,
        plan: &Plan,
        time: f64,
        pose: &BasePose,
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
