//! Following a plan: the goal test and the base's tracking controller.

use nalgebra::Vector3;
use sightline_core::world::BaseLimits;
use sightline_core::{ArmJoints, BasePose, wrap_angle};

use crate::trajectory::{BaseState, Trajectory};

/// Whether `pose` is within `tolerance` of `goal` (|Δx|, |Δy| in m, |Δθ| wrapped, in rad).
pub fn goal_reached(pose: &BasePose, goal: &BasePose, tolerance: &BaseLimits) -> bool {
    (pose.x - goal.x).abs() <= tolerance.x
        && (pose.y - goal.y).abs() <= tolerance.y
        && wrap_angle(pose.theta - goal.theta).abs() <= tolerance.theta
}

/// Whether every arm joint is within `tolerance` (m, rad) of its goal.
pub fn arm_goal_reached(arm: &ArmJoints, goal: &ArmJoints, tolerance: f64) -> bool {
    arm.to_array().iter().zip(&goal.to_array()).all(|(q, g)| (q - g).abs() <= tolerance)
}

/// A velocity command for the base, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyVelocity {
    /// Forward (m/s).
    pub vx: f64,
    /// Left (m/s).
    pub vy: f64,
    /// Counter-clockwise about z (rad/s).
    pub omega: f64,
}

/// Proportional gains of the pose feedback (1/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingGains {
    pub position: f64,
    pub heading: f64,
}

impl Default for TrackingGains {
    fn default() -> Self {
        // Corrects a pose error with a 1 s time constant, well inside the 10 Hz replanning check.
        Self { position: 1.0, heading: 1.0 }
    }
}

/// The command that tracks `trajectory` at `time` from the `measured` pose:
/// [`track_state`] of the plan's state at that time.
pub fn track(
    trajectory: &Trajectory,
    time: f64,
    measured: &BasePose,
    gains: &TrackingGains,
    limits: &BaseLimits,
) -> BodyVelocity {
    track_state(&trajectory.state_at(time), measured, gains, limits)
}

/// The command that tracks the `desired` state from the `measured` pose: the
/// desired velocity plus feedback on the pose error, rotated into the base
/// frame and scaled down uniformly (keeping its direction) to fit `limits`.
pub fn track_state(
    desired: &BaseState,
    measured: &BasePose,
    gains: &TrackingGains,
    limits: &BaseLimits,
) -> BodyVelocity {
    let feedback = Vector3::new(
        gains.position * (desired.pose.x - measured.x),
        gains.position * (desired.pose.y - measured.y),
        gains.heading * wrap_angle(desired.pose.theta - measured.theta),
    );
    let v = desired.velocity_in_world + feedback;
    let (s, c) = measured.theta.sin_cos();
    let command = BodyVelocity { vx: c * v.x + s * v.y, vy: -s * v.x + c * v.y, omega: v.z };
    let excess = (command.vx.abs() / limits.x)
        .max(command.vy.abs() / limits.y)
        .max(command.omega.abs() / limits.theta);
    if excess > 1.0 {
        BodyVelocity { vx: command.vx / excess, vy: command.vy / excess, omega: command.omega / excess }
    } else {
        command
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    const LIMITS: BaseLimits = BaseLimits { x: 0.15, y: 0.15, theta: 0.5 };

    fn moving_along_x() -> Trajectory {
        let v = Vector3::new(0.1, 0.0, 0.0);
        let states = (0..4).map(|i| BaseState::new(BasePose::new(0.05 * i as f64, 0.0, 0.0), v)).collect();
        Trajectory::new(0.0, 0.5, states)
    }

    #[test]
    fn goal_test_uses_each_tolerance_and_wraps_heading() {
        let goal = BasePose::new(1.0, 2.0, PI - 0.02);
        let tol = BaseLimits { x: 0.05, y: 0.05, theta: 0.1 };
        assert!(goal_reached(&BasePose::new(1.04, 1.96, -PI + 0.05), &goal, &tol));
        assert!(!goal_reached(&BasePose::new(1.06, 2.0, goal.theta), &goal, &tol));
        assert!(!goal_reached(&BasePose::new(1.0, 2.06, goal.theta), &goal, &tol));
        assert!(!goal_reached(&BasePose::new(1.0, 2.0, goal.theta + 0.11), &goal, &tol));
    }

    #[test]
    fn on_the_plan_the_command_is_the_feed_forward_in_the_base_frame() {
        let traj = moving_along_x();
        let on_plan = traj.pose_at(0.7);
        let cmd = track(&traj, 0.7, &on_plan, &TrackingGains::default(), &LIMITS);
        assert!((cmd.vx - 0.1).abs() < 1e-12 && cmd.vy.abs() < 1e-12 && cmd.omega.abs() < 1e-12);
        // The same world motion seen by a base turned left by 90°: it drives to its right.
        let turned = BasePose { theta: FRAC_PI_2, ..on_plan };
        let cmd = track(&traj, 0.7, &turned, &TrackingGains { position: 1.0, heading: 0.0 }, &LIMITS);
        assert!(cmd.vx.abs() < 1e-12 && (cmd.vy + 0.1).abs() < 1e-12);
    }

    #[test]
    fn feedback_corrects_the_error_and_the_command_respects_the_limits() {
        let traj = moving_along_x();
        let behind = BasePose::new(traj.pose_at(0.5).x - 0.02, 0.01, 0.0);
        let cmd = track(&traj, 0.5, &behind, &TrackingGains::default(), &LIMITS);
        assert!(cmd.vx > 0.1 && cmd.vy < 0.0);
        let far = BasePose::new(-2.0, 1.0, 1.0);
        let cmd = track(&traj, 0.5, &far, &TrackingGains::default(), &LIMITS);
        let ratio = [cmd.vx.abs() / LIMITS.x, cmd.vy.abs() / LIMITS.y, cmd.omega.abs() / LIMITS.theta];
        assert!(ratio.iter().all(|&r| r <= 1.0 + 1e-12) && ratio.iter().any(|&r| (r - 1.0).abs() < 1e-12));
    }
}
