//! The planner's output: support states at fixed times and the GP mean between them.

use nalgebra::{Vector2, Vector3, Vector6};
use sightline_core::{ArmJoints, BasePose};

use crate::gp::Interpolation;

/// The base's pose and its velocity, both in the world frame: `(ẋ, ẏ, θ̇)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseState {
    pub pose: BasePose,
    pub velocity_in_world: Vector3<f64>,
}

impl BaseState {
    pub fn new(pose: BasePose, velocity_in_world: Vector3<f64>) -> Self {
        Self { pose, velocity_in_world }
    }

    pub fn at_rest(pose: BasePose) -> Self {
        Self { pose, velocity_in_world: Vector3::zeros() }
    }

    /// The velocity in the base frame: forward, left, counter-clockwise.
    pub fn velocity_in_base(&self) -> Vector3<f64> {
        let (s, c) = self.pose.theta.sin_cos();
        let v = &self.velocity_in_world;
        Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
    }

    pub fn is_finite(&self) -> bool {
        self.pose.is_finite() && self.velocity_in_world.iter().all(|v| v.is_finite())
    }

    pub(crate) fn to_vector(self) -> Vector6<f64> {
        let (p, v) = (self.pose, self.velocity_in_world);
        Vector6::new(p.x, p.y, p.theta, v.x, v.y, v.z)
    }

    pub(crate) fn from_vector(x: &Vector6<f64>) -> Self {
        Self { pose: BasePose::new(x[0], x[1], x[2]), velocity_in_world: Vector3::new(x[3], x[4], x[5]) }
    }
}

/// The arm's joints and their speeds (rad/s; m/s for the lift), in the
/// order of [`sightline_core::robot::ARM_JOINTS`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub joints: ArmJoints,
    pub velocity: [f64; 5],
}

impl ArmState {
    pub fn at_rest(joints: ArmJoints) -> Self {
        Self { joints, velocity: [0.0; 5] }
    }

    pub fn is_finite(&self) -> bool {
        self.joints.to_array().iter().chain(&self.velocity).all(|v| v.is_finite())
    }
}

/// A base trajectory: support states every `support_dt` seconds from
/// `start_time`, and between them the constant-velocity GP's posterior mean
/// (the interpolation GPMP2 uses for its collision checks).
///
/// Headings are continuous along the trajectory (not wrapped), so that the
/// interpolation and the velocities agree; wrap them for display if needed.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    start_time: f64,
    support_dt: f64,
    states: Vec<BaseState>,
    /// The arm's support states, for a whole-body plan (one per base state);
    /// without them the arm is held as it is.
    arm: Option<Vec<ArmState>>,
}

impl Trajectory {
    /// # Panics
    /// If `states` is empty or `support_dt` is not positive: a trajectory
    /// always has at least its start state and moves forward in time.
    pub fn new(start_time: f64, support_dt: f64, states: Vec<BaseState>) -> Self {
        assert!(!states.is_empty(), "a trajectory has at least one state");
        assert!(support_dt > 0.0, "support states are spaced forward in time");
        Self { start_time, support_dt, states, arm: None }
    }

    /// The same trajectory with the arm moving through `arm`, one state per base state.
    ///
    /// # Panics
    /// If `arm` does not hold one state per base state.
    pub fn with_arm(self, arm: Vec<ArmState>) -> Self {
        assert_eq!(arm.len(), self.states.len(), "one arm state per base state");
        Self { arm: Some(arm), ..self }
    }

    /// The arm's support states, if the trajectory moves the arm.
    pub fn arm_states(&self) -> Option<&[ArmState]> {
        self.arm.as_deref()
    }

    /// Number of support states.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Always false: a trajectory has at least its start state.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    pub fn start_time(&self) -> f64 {
        self.start_time
    }

    pub fn support_dt(&self) -> f64 {
        self.support_dt
    }

    /// Time from the first to the last support state.
    pub fn duration(&self) -> f64 {
        (self.states.len() - 1) as f64 * self.support_dt
    }

    pub fn end_time(&self) -> f64 {
        self.start_time + self.duration()
    }

    pub fn states(&self) -> &[BaseState] {
        &self.states
    }

    pub fn time_at_index(&self, i: usize) -> f64 {
        self.start_time + i as f64 * self.support_dt
    }

    /// # Panics
    /// If `i >= len()`.
    pub fn state_at_index(&self, i: usize) -> &BaseState {
        &self.states[i]
    }

    /// # Panics
    /// If `i >= len()`.
    pub fn pose_at_index(&self, i: usize) -> BasePose {
        self.states[i].pose
    }

    pub fn goal_state(&self) -> &BaseState {
        // A trajectory is never empty (see `new`).
        self.states.last().expect("non-empty trajectory")
    }

    /// The support interval containing `time` and the time into it, clamped to the trajectory.
    pub(crate) fn locate(&self, time: f64) -> (usize, f64) {
        let intervals = self.states.len() - 1;
        if intervals == 0 {
            return (0, 0.0);
        }
        let since_start = (time - self.start_time).clamp(0.0, self.duration());
        let i = ((since_start / self.support_dt).floor() as usize).min(intervals - 1);
        (i, since_start - i as f64 * self.support_dt)
    }

    /// The GP posterior mean at `time`; before the start it is the first
    /// state, after the end the last.
    pub fn state_at(&self, time: f64) -> BaseState {
        if self.states.len() == 1 || time >= self.end_time() {
            return *self.goal_state();
        }
        let (i, tau) = self.locate(time);
        if tau == 0.0 {
            return self.states[i];
        }
        interpolate(&self.states[i], &self.states[i + 1], &Interpolation::new(self.support_dt, tau))
    }

    pub fn pose_at(&self, time: f64) -> BasePose {
        self.state_at(time).pose
    }

    /// The arm's GP posterior mean at `time` (clamped to the trajectory as
    /// [`Self::state_at`]), if the trajectory moves the arm.
    pub fn arm_at(&self, time: f64) -> Option<ArmState> {
        let arm = self.arm.as_ref()?;
        if arm.len() == 1 || time >= self.end_time() {
            return arm.last().copied();
        }
        let (i, tau) = self.locate(time);
        if tau == 0.0 {
            return Some(arm[i]);
        }
        let at = Interpolation::new(self.support_dt, tau);
        let (a, b) = (&arm[i], &arm[i + 1]);
        let (qa, qb) = (a.joints.to_array(), b.joints.to_array());
        let mut joints = [0.0; 5];
        let mut velocity = [0.0; 5];
        for k in 0..5 {
            let pv =
                at.lambda * Vector2::new(qa[k], a.velocity[k]) + at.psi * Vector2::new(qb[k], b.velocity[k]);
            joints[k] = pv[0];
            velocity[k] = pv[1];
        }
        Some(ArmState { joints: ArmJoints::from_array(joints), velocity })
    }
}

pub(crate) fn interpolate(a: &BaseState, b: &BaseState, at: &Interpolation) -> BaseState {
    let (xa, xb) = (a.to_vector(), b.to_vector());
    let mut x = Vector6::zeros();
    for axis in 0..3 {
        let pv =
            at.lambda * Vector2::new(xa[axis], xa[axis + 3]) + at.psi * Vector2::new(xb[axis], xb[axis + 3]);
        x[axis] = pv[0];
        x[axis + 3] = pv[1];
    }
    BaseState::from_vector(&x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Trajectory {
        let v = Vector3::new(0.1, -0.05, 0.2);
        let states = (0..5)
            .map(|i| {
                let t = i as f64 * 0.5;
                BaseState::new(BasePose::new(1.0 + v.x * t, 2.0 + v.y * t, 0.3 + v.z * t), v)
            })
            .collect();
        Trajectory::new(10.0, 0.5, states)
    }

    #[test]
    fn constant_velocity_trajectory_interpolates_exactly() {
        let traj = line();
        assert_eq!(traj.len(), 5);
        assert!((traj.duration() - 2.0).abs() < 1e-12 && (traj.end_time() - 12.0).abs() < 1e-12);
        for k in 0..=40 {
            let t = 10.0 + k as f64 * 0.05;
            let s = traj.state_at(t);
            let dt = t - 10.0;
            assert!((s.pose.x - (1.0 + 0.1 * dt)).abs() < 1e-12, "{t}");
            assert!((s.pose.theta - (0.3 + 0.2 * dt)).abs() < 1e-12);
            assert!((s.velocity_in_world - Vector3::new(0.1, -0.05, 0.2)).norm() < 1e-12);
        }
        assert_eq!(traj.state_at(5.0), traj.states()[0]);
        assert_eq!(traj.state_at(20.0), traj.states()[4]);
        assert_eq!(traj.pose_at_index(2), traj.pose_at(11.0));
    }

    #[test]
    fn interpolation_is_continuous_across_supports() {
        let mut traj = line();
        traj.states[2].velocity_in_world = Vector3::new(0.3, 0.1, -0.4);
        traj.states[2].pose.y += 0.05;
        for i in 1..4 {
            let t = traj.time_at_index(i);
            let (before, after) = (traj.state_at(t - 1e-9), traj.state_at(t + 1e-9));
            assert!((before.to_vector() - after.to_vector()).norm() < 1e-6);
            assert!((traj.state_at(t).to_vector() - traj.states()[i].to_vector()).norm() < 1e-12);
        }
    }

    #[test]
    fn the_arm_interpolates_like_the_base_and_is_absent_unless_given() {
        let traj = line();
        assert_eq!(traj.arm_at(11.0), None);
        let velocity = [0.1, -0.2, 0.3, 0.0, -0.05];
        let arm: Vec<_> = (0..5)
            .map(|i| {
                let t = i as f64 * 0.5;
                let joints = std::array::from_fn(|k| 0.2 * k as f64 + velocity[k] * t);
                ArmState { joints: ArmJoints::from_array(joints), velocity }
            })
            .collect();
        let traj = traj.with_arm(arm.clone());
        assert_eq!(traj.arm_states(), Some(&arm[..]));
        for k in 0..=40 {
            let t = 10.0 + k as f64 * 0.05;
            let at = traj.arm_at(t).unwrap();
            for (j, q) in at.joints.to_array().iter().enumerate() {
                assert!((q - (0.2 * j as f64 + velocity[j] * (t - 10.0))).abs() < 1e-12, "{t}");
                assert!((at.velocity[j] - velocity[j]).abs() < 1e-12);
            }
        }
        assert_eq!(traj.arm_at(5.0), Some(arm[0]));
        assert_eq!(traj.arm_at(20.0), Some(arm[4]));
    }

    #[test]
    #[should_panic(expected = "one arm state per base state")]
    fn an_arm_of_the_wrong_length_is_refused() {
        let _ = line().with_arm(vec![ArmState::at_rest(ArmJoints::GO)]);
    }

    #[test]
    fn base_frame_velocity_rotates_world_velocity() {
        let s =
            BaseState::new(BasePose::new(0.0, 0.0, std::f64::consts::FRAC_PI_2), Vector3::new(0.0, 0.1, 0.2));
        assert!((s.velocity_in_base() - Vector3::new(0.1, 0.0, 0.2)).norm() < 1e-12);
    }
}
