//! `sightline-core`: the vocabulary every other Sightline crate shares.
//!
//! It owns the units and frames ([`BasePose`], `world_from_*` isometries in
//! metres and radians, world z up), the scene schema and its validation
//! ([`scene`]), and the robot model ([`robot`]: the URDF, forward kinematics
//! base → torso → pan → tilt → camera, and the collision shapes per link).
//! It knows nothing about physics, sensing, mapping or visualisation.

pub mod camera;
pub mod pose;
pub mod robot;
pub mod scene;

pub use camera::{DepthFrame, DepthImage, PinholeCamera};
pub use pose::{BasePose, wrap_angle};
pub use robot::{CollisionShape, JointLimits, JointState, LinkCollision, RobotError, RobotModel};
pub use scene::{Scene, SceneError};
