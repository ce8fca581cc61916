//! `sightline-planner`: the GPMP2-style receding-horizon trajectory optimiser
//! for the holonomic base.
//!
//! It owns its section of the scene ([`PlannerConfig`], checked by
//! [`PlannerConfig::validate`]), the trajectory problem (support states of pose and world-frame
//! velocity every `support_dt`, a constant-velocity GP prior, start and goal
//! priors, hinge costs on the body spheres' distance at support and
//! GP-interpolated states, and velocity-limit hinges), its Levenberg–Marquardt
//! solve with a block-banded Cholesky, the [`Trajectory`] it produces, the
//! receding-horizon check that decides when to replan ([`RecedingHorizon`]),
//! the goal test and the base's tracking controller ([`track`]).
//!
//! It does not own the map: it reads any signed distance field through
//! [`DistanceQuery`] (unknown space is free, as the field reports it), and it
//! never sees the simulator or the sensor. [`BoxField`] and [`SampledField`]
//! are map-free fields for tests, benches and scripted scenes.

mod banded;
mod body;
mod config;
mod control;
mod field;
mod gp;
mod guide;
mod planner;
mod problem;
mod receding;
mod solver;
mod trajectory;

pub use config::{
    BodySphere, GuideConfig, MAX_BODY_EXTENT, MAX_BODY_SPHERES, MAX_HORIZON_INTERVALS, MAX_INTERPOLATION,
    MAX_ITERATIONS, MAX_PATIENCE_S, MAX_STUCK_CHECKS, ObstacleField, PlannerConfig, SUPPORT_DT_RANGE,
    SphereInBase, place_spheres,
};
pub use control::{BodyVelocity, TrackingGains, arm_goal_reached, goal_reached, track, track_state};
pub use field::{BoxField, BoxFootprint, Cuboid, CuboidField, DistanceQuery, SampledField, VolumeField};
pub use guide::{Guide, GuideSearch, MAX_GUIDE_CELLS, find_guide};
pub use planner::{
    ArmRequest, Clearance, InitialPath, Plan, PlanError, PlanRequest, Planner, PlannerOptions,
};
pub use receding::{RecedingHorizon, ReplanReason, Update};
pub use trajectory::{ArmState, BaseState, Trajectory};
