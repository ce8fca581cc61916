//! `sightline-core`: the vocabulary every other Sightline crate shares.
//!
//! It owns the units and frames ([`BasePose`], `world_from_*` isometries in
//! metres and radians, world z up), the world a scene describes and its
//! validation ([`world`]: workspace, robot start and limits, room, obstacles,
//! driver), the robot model ([`robot`]: the URDF, forward kinematics
//! base → torso → pan → tilt → camera, and the collision shapes per link), the
//! pinhole camera and depth image types ([`camera`]), and the one error type
//! every configuration check reports ([`FieldError`]).
//!
//! It knows nothing about physics, sensing, mapping or visualisation, nor the
//! scene file as a whole (`sightline-scene` owns that).

pub mod camera;
pub mod field;
pub mod pose;
pub mod robot;
pub mod world;

pub use camera::{DepthFrame, DepthImage, PinholeCamera};
pub use field::FieldError;
pub use pose::{BasePose, wrap_angle};
pub use robot::{ArmJoints, CollisionShape, JointLimits, JointState, LinkCollision, RobotError, RobotModel};
