//! The body the obstacle costs check, and what a configuration places it by.

use sightline_core::RobotModel;

use crate::config::{LinkSphere, SphereInBase};

/// The body's spheres and the part of a support state that places them.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Body<'a> {
    /// Spheres fixed in the base frame (the arm and torso held): placed by
    /// the base pose `(x, y, θ)`, support states of 6.
    Base(&'a [SphereInBase]),
    /// Spheres on the links, placed by the base pose and the five arm joints
    /// `(x, y, θ, lift, flex, roll, wrist_flex, wrist_roll)`, support states of 16.
    WholeBody(&'a WholeBody),
}

impl Body<'_> {
    /// Entries of the configuration (half a support state).
    pub(crate) fn dof(&self) -> usize {
        match self {
            Body::Base(_) => 3,
            Body::WholeBody(_) => 8,
        }
    }

    /// How many spheres the obstacle costs check at each state.
    pub(crate) fn len(&self) -> usize {
        match self {
            Body::Base(spheres) => spheres.len(),
            Body::WholeBody(body) => body.spheres.len(),
        }
    }
}

/// The whole body: spheres on the robot's links, moved by its arm joints
/// (the torso's mimic share included), and the ranges and speeds a plan
/// keeps the arm joints within.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WholeBody {
    pub(crate) robot: RobotModel,
    pub(crate) spheres: Vec<LinkSphere>,
    /// Lower and upper bound of each arm joint's position.
    pub(crate) ranges: [[f64; 2]; 5],
    /// Largest speed of each arm joint.
    pub(crate) velocity_limits: [f64; 5],
    /// The links the spheres ride on and those they hang from: the only
    /// ones the kinematics place (the head's are not).
    pub(crate) links: Vec<bool>,
}

impl WholeBody {
    pub(crate) fn new(
        robot: RobotModel,
        spheres: Vec<LinkSphere>,
        ranges: [[f64; 2]; 5],
        velocity_limits: [f64; 5],
    ) -> Self {
        let links = robot.links_and_ancestors(spheres.iter().map(|s| s.link));
        Self { robot, spheres, ranges, velocity_limits, links }
    }
}
