//! The episode's two seams: the plant (what moves the robot and finds its
//! contacts) and the sensor (what turns the plant's state into depth frames).
//!
//! The 3D loop uses [`SimPlant`] (the rapier world, with the base tracking
//! the plan under its limits) and the raycast [`DepthCamera`]; the 2D
//! benchmark puts its own plant (the base follows the plan exactly, footprint
//! collision against rectangles) and its flat ray cast behind the same two
//! traits, so both run through one [`Episode`](crate::Episode).

use nalgebra::Vector3;
use sightline_core::robot::{ArmJoints, JointLimits, JointState};
use sightline_core::world::{BaseLimits, Obstacle};
use sightline_core::{BasePose, DepthFrame, PinholeCamera};
use sightline_gaze::CameraPlacement;
use sightline_planner::{ArmState, BaseState, TrackingGains, track_state};
use sightline_sensor::DepthCamera;
use sightline_sim::{BaseVelocity, Command, HeadCommand, StraightLineDriver, World};

use crate::CollisionRecord;

/// What the base is told for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BaseAct {
    /// Stand still (no plan, or the start's look at the goal).
    Stop,
    /// Follow the plan: this is the planned state one tick from now.
    Follow(BaseState),
    /// The scene's straight-line driver: head for this goal, ignoring the map.
    StraightTo(BasePose),
}

/// Everything the plant is told for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Act {
    pub base: BaseAct,
    /// The head's target and the speeds to approach it at.
    pub head: HeadCommand,
    /// Where the arm's joints are to be (a whole-body plan's next state); `None` holds the arm.
    pub arm: Option<ArmJoints>,
}

/// What moves the robot: the simulated world, or a simpler model of it.
pub trait Plant {
    fn tick(&self) -> u64;
    fn time_s(&self) -> f64;
    fn base_pose(&self) -> BasePose;
    /// The measured base state for the planner, velocity in the world frame.
    fn base_state(&self) -> BaseState;
    fn joints(&self) -> JointState;
    /// Each arm joint's speed; zero unless the plant moves the arm.
    fn arm_velocity(&self) -> [f64; 5] {
        [0.0; 5]
    }
    /// The arm's measured state, for a whole-body planner.
    fn arm_state(&self) -> ArmState {
        ArmState { joints: self.joints().arm, velocity: self.arm_velocity() }
    }
    /// The head pan range the plant enforces.
    fn head_pan_limits(&self) -> JointLimits;
    /// Advances one tick; the first ground-truth contact of the tick, if any.
    fn step(&mut self, act: &Act) -> Option<CollisionRecord>;
    /// The obstacles, for observers (the order of [`Plant::obstacle_poses`]).
    fn obstacles(&self) -> &[Obstacle];
    /// Centre and yaw of each obstacle now.
    fn obstacle_poses(&self) -> Vec<(Vector3<f64>, f64)>;
}

/// What sees the plant: a depth camera on the robot's head.
pub trait Sensor<P: ?Sized> {
    fn camera(&self) -> &PinholeCamera;
    /// How head joints place the camera, for the gaze controllers.
    fn placement(&self) -> CameraPlacement;
    /// Whether a frame is taken on `tick` of a loop at `tick_hz`.
    fn is_due(&self, tick: u64, tick_hz: f64) -> bool;
    fn capture(&self, plant: &P) -> DepthFrame;
}

/// The 3D plant: the rapier world, the base tracking the plan (feed-forward
/// velocity plus pose feedback) under the robot's velocity limits.
#[derive(Debug)]
pub struct SimPlant {
    pub world: World,
    pub gains: TrackingGains,
    /// The base's velocity limits the tracking command is scaled into.
    pub limits: BaseLimits,
    pub driver: StraightLineDriver,
}

impl Plant for SimPlant {
    fn tick(&self) -> u64 {
        self.world.tick()
    }

    fn time_s(&self) -> f64 {
        self.world.time_s()
    }

    fn base_pose(&self) -> BasePose {
        self.world.base_pose()
    }

    fn base_state(&self) -> BaseState {
        let pose = self.world.base_pose();
        let v = self.world.base_velocity();
        let (s, c) = pose.theta.sin_cos();
        BaseState::new(pose, Vector3::new(c * v.vx - s * v.vy, s * v.vx + c * v.vy, v.omega))
    }

    fn joints(&self) -> JointState {
        self.world.joints()
    }

    fn arm_velocity(&self) -> [f64; 5] {
        self.world.arm_velocity()
    }

    fn head_pan_limits(&self) -> JointLimits {
        self.world.robot().head_pan_limits()
    }

    fn step(&mut self, act: &Act) -> Option<CollisionRecord> {
        let pose = self.world.base_pose();
        let base = match act.base {
            BaseAct::Stop => BaseVelocity::default(),
            BaseAct::Follow(desired) => {
                let v = track_state(&desired, &pose, &self.gains, &self.limits);
                BaseVelocity { vx: v.vx, vy: v.vy, omega: v.omega }
            }
            BaseAct::StraightTo(goal) => self.driver.command(&pose, &goal),
        };
        let contact = self.world.step(&Command { base, head: Some(act.head), arm: act.arm }).first()?.clone();
        let obstacle = &self.world.obstacles()[contact.obstacle];
        Some(CollisionRecord {
            tick: contact.tick,
            time_s: contact.time_s,
            obstacle: obstacle.name.clone(),
            moving: !obstacle.is_static(),
        })
    }

    fn obstacles(&self) -> &[Obstacle] {
        self.world.obstacles()
    }

    fn obstacle_poses(&self) -> Vec<(Vector3<f64>, f64)> {
        self.world.obstacle_poses()
    }
}

impl Sensor<SimPlant> for DepthCamera {
    fn camera(&self) -> &PinholeCamera {
        self.model()
    }

    fn placement(&self) -> CameraPlacement {
        CameraPlacement::Robot
    }

    fn is_due(&self, tick: u64, tick_hz: f64) -> bool {
        DepthCamera::is_due(self, tick, tick_hz)
    }

    fn capture(&self, plant: &SimPlant) -> DepthFrame {
        DepthCamera::capture(self, &plant.world)
    }
}
