//! The world a scene describes, as the crates below the scene file need it:
//! the mapped [`Workspace`], the robot's start, goal, initial joints and base
//! limits ([`RobotConfig`]), a walled [`Room`] and the [`Obstacle`]s (static or
//! moving along timed waypoints), and how the base is driven ([`Driver`]).
//! Each type validates itself into a [`FieldError`] named relative to it.
//!
//! The scene file that holds these with the sensor, gaze and planner sections,
//! and loads and checks it as a whole, is the `sightline-scene` crate's.

use std::path::PathBuf;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::field::{self, FieldError};
use crate::pose::BasePose;
use crate::robot::{ArmJoints, JointState, RobotModel};

/// Largest voxel count a workspace may have (the mapping crate indexes voxels with `u32`).
pub const MAX_VOXELS: u64 = 1 << 31;

/// Largest coordinate or size (m) anywhere in a scene: rapier's `f32` keeps
/// millimetres up to about 10 km.
pub const MAX_COORDINATE: f64 = 1e4;

/// Largest voxel edge (m): coarser maps cannot tell a door from a wall.
pub const MAX_VOXEL_SIZE: f64 = 1.0;

/// The mapped workspace: a box of `nx × ny × nz` voxels of `voxel_size` metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Workspace {
    pub nx: u32,
    pub ny: u32,
    pub nz: u32,
    pub voxel_size: f64,
    /// The workspace's minimum corner in the world; by default centred on the
    /// origin in x and y, with z from the floor.
    pub origin: Option<[f64; 3]>,
}

impl Default for Workspace {
    fn default() -> Self {
        // The paper's 3D map: 256 × 256 × 64 voxels at 5 cm.
        Self { nx: 256, ny: 256, nz: 64, voxel_size: 0.05, origin: None }
    }
}

impl Workspace {
    pub fn min_corner(&self) -> Vector3<f64> {
        match self.origin {
            Some(o) => Vector3::from(o),
            None => Vector3::new(
                -(self.nx as f64) * self.voxel_size / 2.0,
                -(self.ny as f64) * self.voxel_size / 2.0,
                0.0,
            ),
        }
    }

    pub fn max_corner(&self) -> Vector3<f64> {
        self.min_corner() + Vector3::new(self.nx as f64, self.ny as f64, self.nz as f64) * self.voxel_size
    }

    pub fn voxel_count(&self) -> u64 {
        self.nx as u64 * self.ny as u64 * self.nz as u64
    }

    /// Whether a floor position lies inside the workspace's xy extent.
    pub fn contains_xy(&self, x: f64, y: f64) -> bool {
        let (lo, hi) = (self.min_corner(), self.max_corner());
        (lo.x..=hi.x).contains(&x) && (lo.y..=hi.y).contains(&y)
    }
}

/// Limits of a holonomic base, per axis of the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseLimits {
    /// m/s (or m/s²) along the base's x.
    pub x: f64,
    /// m/s (or m/s²) along the base's y.
    pub y: f64,
    /// rad/s (or rad/s²) about z.
    pub theta: f64,
}

fn default_max_velocity() -> BaseLimits {
    RobotConfig::DEFAULT_MAX_VELOCITY
}
fn default_max_acceleration() -> BaseLimits {
    RobotConfig::DEFAULT_MAX_ACCELERATION
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF file, relative to the scene file; the built-in simplified HSR when absent.
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    pub start: BasePose,
    pub goal: BasePose,
    /// Initial head pan (rad).
    #[serde(default)]
    pub head_pan: f64,
    /// Initial head tilt (rad, positive = up).
    #[serde(default)]
    pub head_tilt: f64,
    /// The arm at the start (the torso rises with its lift): stowed (`Go`)
    /// unless said. Held for the episode unless there is a `goal_arm`.
    #[serde(default)]
    pub arm: ArmPose,
    /// A whole-body goal: the arm is to be here when the base is at `goal`
    /// (the planner plans base and arm together). Without it the arm is held.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_arm: Option<ArmPose>,
    #[serde(default = "default_max_velocity")]
    pub max_velocity: BaseLimits,
    #[serde(default = "default_max_acceleration")]
    pub max_acceleration: BaseLimits,
}

impl RobotConfig {
    /// A scene's default base limits. The HSR's base is capable of about
    /// 0.2 m/s and 1 rad/s; the planner uses lower limits.
    pub const DEFAULT_MAX_VELOCITY: BaseLimits = BaseLimits { x: 0.2, y: 0.2, theta: 1.0 };
    pub const DEFAULT_MAX_ACCELERATION: BaseLimits = BaseLimits { x: 0.5, y: 0.5, theta: 1.5 };

    pub fn initial_joints(&self) -> JointState {
        JointState { arm: self.arm.joints(), head_pan: self.head_pan, head_tilt: self.head_tilt }
    }
}

/// An arm pose in a scene: a named one or the five joints.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum ArmPose {
    /// [`ArmJoints::GO`]: stowed.
    #[default]
    Go,
    /// [`ArmJoints::NEUTRAL`]: the hand forward.
    Neutral,
    Joints(ArmJoints),
}

impl ArmPose {
    pub fn joints(&self) -> ArmJoints {
        match *self {
            ArmPose::Go => ArmJoints::GO,
            ArmPose::Neutral => ArmJoints::NEUTRAL,
            ArmPose::Joints(joints) => joints,
        }
    }
}

/// A rectangular room: four walls around the interior, with optional doors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// Interior minimum corner (x, y).
    pub min: [f64; 2],
    /// Interior maximum corner (x, y).
    pub max: [f64; 2],
    #[serde(default = "default_wall_thickness")]
    pub wall_thickness: f64,
    #[serde(default = "default_wall_height")]
    pub wall_height: f64,
    #[serde(default)]
    pub doors: Vec<Door>,
}

fn default_wall_thickness() -> f64 {
    0.055
}
fn default_wall_height() -> f64 {
    1.99
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Wall {
    North,
    South,
    East,
    West,
}

/// A gap in one wall: its centre along the wall (x for north/south, y for east/west) and its width.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    pub wall: Wall,
    pub centre: f64,
    pub width: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// A box, centred on the obstacle's centre.
    Box { half_extents: [f64; 3] },
    /// A vertical cylinder, centred on the obstacle's centre.
    Cylinder { radius: f64, half_height: f64 },
}

impl Shape {
    /// Half of the vertical extent.
    pub fn half_height(&self) -> f64 {
        match *self {
            Shape::Box { half_extents } => half_extents[2],
            Shape::Cylinder { half_height, .. } => half_height,
        }
    }
}

/// An obstacle: static, or moving along timed waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub name: String,
    pub shape: Shape,
    /// Centre at time 0 (where a motion starts from).
    pub centre: [f64; 3],
    /// Heading about z at time 0 (rad, where a motion starts from).
    #[serde(default)]
    pub yaw: f64,
    #[serde(default)]
    pub motion: Option<Motion>,
}

/// Piecewise-linear motion: from the obstacle's initial pose at t = 0 to each
/// waypoint in turn, arriving at its time; it then stays at the last one, or
/// with `looping` starts over from the initial pose. `delay_s` shifts the
/// whole timeline: the obstacle waits at its initial pose that long before
/// it sets off (negative: it is already that far into its motion at t = 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    pub waypoints: Vec<Waypoint>,
    #[serde(default)]
    pub looping: bool,
    /// Seconds, at most [`MAX_MOTION_DELAY_S`] either way.
    #[serde(default)]
    pub delay_s: f64,
}

/// Largest `|delay_s|` of a [`Motion`] (s).
pub const MAX_MOTION_DELAY_S: f64 = 3600.0;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Arrival time (s), strictly increasing along the list and after 0.
    pub t: f64,
    pub centre: [f64; 3],
    #[serde(default)]
    pub yaw: f64,
}

impl Obstacle {
    pub fn is_static(&self) -> bool {
        self.motion.is_none()
    }

    /// Centre and yaw at simulated time `t` (seconds).
    pub fn pose_at(&self, t: f64) -> (Vector3<f64>, f64) {
        let start = (Vector3::from(self.centre), self.yaw);
        let Some(motion) = &self.motion else { return start };
        let Some(last) = motion.waypoints.last() else { return start };
        let t = t - motion.delay_s;
        if t <= 0.0 {
            return start;
        }
        let t = if motion.looping && last.t > 0.0 { t.rem_euclid(last.t) } else { t };
        let mut from = (0.0, start.0, start.1);
        for w in &motion.waypoints {
            let to = (w.t, Vector3::from(w.centre), w.yaw);
            if t < to.0 {
                let s = ((t - from.0) / (to.0 - from.0)).clamp(0.0, 1.0);
                return (from.1 + (to.1 - from.1) * s, from.2 + (to.2 - from.2) * s);
            }
            from = to;
        }
        (from.1, from.2)
    }

    /// Smallest planar distance from `p` to the obstacle's footprint at time `t` (0 inside).
    pub fn footprint_distance(&self, p: Vector2<f64>, t: f64) -> f64 {
        let (centre, yaw) = self.pose_at(t);
        let d = p - centre.xy();
        match self.shape {
            Shape::Box { half_extents } => {
                let (s, c) = yaw.sin_cos();
                let local = Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y);
                let outside = Vector2::new(
                    (local.x.abs() - half_extents[0]).max(0.0),
                    (local.y.abs() - half_extents[1]).max(0.0),
                );
                outside.norm()
            }
            Shape::Cylinder { radius, .. } => (d.norm() - radius).max(0.0),
        }
    }
}

/// How the base is driven.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum Driver {
    /// The GPMP2 planner in receding horizon, on the map built from the camera (the paper's setup).
    #[default]
    Planner,
    /// Turn towards the goal and drive straight to it at `speed` (m/s), then
    /// turn to the goal heading: the proportional driver used before and
    /// beside the planner, e.g. in tests.
    StraightLine { speed: f64 },
}

impl Room {
    /// The four walls, split where doors are, named `wall_north`, `wall_north_1`, ...
    pub fn walls(&self) -> Vec<Obstacle> {
        let t = self.wall_thickness;
        let h = self.wall_height;
        let [x0, y0] = self.min;
        let [x1, y1] = self.max;
        let mut walls = Vec::new();
        // Each wall spans its side plus the corners, as an interval along the wall.
        let sides = [
            (Wall::North, "north", (x0 - t, x1 + t), y1 + t / 2.0, true),
            (Wall::South, "south", (x0 - t, x1 + t), y0 - t / 2.0, true),
            (Wall::East, "east", (y0, y1), x1 + t / 2.0, false),
            (Wall::West, "west", (y0, y1), x0 - t / 2.0, false),
        ];
        for (wall, name, (lo, hi), offset, along_x) in sides {
            let mut doors: Vec<&Door> = self.doors.iter().filter(|d| d.wall == wall).collect();
            doors.sort_by(|a, b| a.centre.total_cmp(&b.centre));
            let mut segments = Vec::new();
            let mut start = lo;
            for door in doors {
                segments.push((start, door.centre - door.width / 2.0));
                start = door.centre + door.width / 2.0;
            }
            segments.push((start, hi));
            let segments: Vec<(f64, f64)> = segments.into_iter().filter(|(a, b)| b - a > 1e-6).collect();
            for (i, (a, b)) in segments.iter().enumerate() {
                let mid = (a + b) / 2.0;
                let half_len = (b - a) / 2.0;
                let (centre, half_extents) = if along_x {
                    ([mid, offset, h / 2.0], [half_len, t / 2.0, h / 2.0])
                } else {
                    ([offset, mid, h / 2.0], [t / 2.0, half_len, h / 2.0])
                };
                walls.push(Obstacle {
                    name: if i == 0 { format!("wall_{name}") } else { format!("wall_{name}_{i}") },
                    shape: Shape::Box { half_extents },
                    centre,
                    yaw: 0.0,
                    motion: None,
                });
            }
        }
        walls
    }
}

/// A position coordinate: finite and within ±[`MAX_COORDINATE`].
fn coordinate(field: &str, value: f64) -> Result<(), FieldError> {
    field::within(field, value, -MAX_COORDINATE, MAX_COORDINATE)
}

fn coordinates(field: &str, values: &[f64]) -> Result<(), FieldError> {
    values.iter().enumerate().try_for_each(|(i, &v)| coordinate(&format!("{field}[{i}]"), v))
}

/// A length: positive and at most [`MAX_COORDINATE`].
fn length(field: &str, value: f64) -> Result<(), FieldError> {
    field::positive_at_most(field, value, MAX_COORDINATE)
}

impl Workspace {
    /// Positive dimensions, at most [`MAX_VOXELS`] voxels of at most
    /// [`MAX_VOXEL_SIZE`], a finite origin.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (n, name) in [(self.nx, "nx"), (self.ny, "ny"), (self.nz, "nz")] {
            if n == 0 {
                return Err(FieldError::new(name, "must be positive, got 0"));
            }
        }
        field::positive_at_most("voxel_size", self.voxel_size, MAX_VOXEL_SIZE)?;
        if self.voxel_count() > MAX_VOXELS {
            return Err(FieldError::new(
                "",
                format!(
                    "of {} × {} × {} = {} voxels exceeds the limit of 2^31 = {MAX_VOXELS}",
                    self.nx,
                    self.ny,
                    self.nz,
                    self.voxel_count()
                ),
            ));
        }
        if let Some(origin) = &self.origin {
            coordinates("origin", origin)?;
        }
        Ok(())
    }
}

impl BaseLimits {
    /// Every limit positive and finite.
    pub fn validate_positive(&self) -> Result<(), FieldError> {
        field::positive("x", self.x)?;
        field::positive("y", self.y)?;
        field::positive("theta", self.theta)
    }
}

impl RobotConfig {
    /// Start and goal finite and inside the workspace, the initial joints
    /// within the robot's limits, the base limits positive.
    pub fn validate(&self, workspace: &Workspace, robot: &RobotModel) -> Result<(), FieldError> {
        for (pose, name) in [(&self.start, "start"), (&self.goal, "goal")] {
            coordinate("x", pose.x).and_then(|()| coordinate("y", pose.y)).map_err(|e| e.within(name))?;
            field::finite("theta", pose.theta).map_err(|e| e.within(name))?;
            if !workspace.contains_xy(pose.x, pose.y) {
                let (lo, hi) = (workspace.min_corner(), workspace.max_corner());
                return Err(FieldError::new(
                    name,
                    format!(
                        "({}, {}) is outside the workspace x {:.2}…{:.2}, y {:.2}…{:.2}",
                        pose.x, pose.y, lo.x, hi.x, lo.y, hi.y
                    ),
                ));
            }
        }
        self.max_velocity.validate_positive().map_err(|e| e.within("max_velocity"))?;
        self.max_acceleration.validate_positive().map_err(|e| e.within("max_acceleration"))?;
        let joints = self.initial_joints();
        let arm_limits = robot.arm_limits();
        let names = ["lift", "flex", "roll", "wrist_flex", "wrist_roll"];
        let arm_joints = |pose: &ArmPose, within: &'static str| {
            let arm = pose.joints().to_array();
            (0..5).map(move |k| (arm[k], arm_limits[k], format!("{within}.{}", names[k])))
        };
        let head = [
            (joints.head_pan, robot.head_pan_limits(), "head_pan".to_owned()),
            (joints.head_tilt, robot.head_tilt_limits(), "head_tilt".to_owned()),
        ];
        let goal_arm = self.goal_arm.iter().flat_map(|pose| arm_joints(pose, "goal_arm"));
        for (value, limits, name) in arm_joints(&self.arm, "arm").chain(head).chain(goal_arm) {
            if !limits.contains(value) {
                return Err(FieldError::new(
                    name,
                    format!("{value} is outside the joint range {}…{}", limits.lower, limits.upper),
                ));
            }
        }
        Ok(())
    }
}

impl Room {
    /// Finite corners with the maximum above the minimum, positive wall sizes and door widths.
    pub fn validate(&self) -> Result<(), FieldError> {
        coordinates("min", &self.min)?;
        coordinates("max", &self.max)?;
        for (axis, name) in ["x", "y"].iter().enumerate() {
            if self.max[axis] <= self.min[axis] {
                return Err(FieldError::new(
                    format!("max[{axis}]"),
                    format!(
                        "must exceed min[{axis}] = {} (the room's {name} extent), got {}",
                        self.min[axis], self.max[axis]
                    ),
                ));
            }
        }
        length("wall_thickness", self.wall_thickness)?;
        length("wall_height", self.wall_height)?;
        for (i, door) in self.doors.iter().enumerate() {
            coordinate("centre", door.centre)
                .and_then(|()| length("width", door.width))
                .map_err(|e| e.within(format!("doors[{i}]")))?;
        }
        Ok(())
    }
}

impl Obstacle {
    /// Positive sizes, finite poses, waypoint times increasing from 0.
    pub fn validate(&self) -> Result<(), FieldError> {
        match self.shape {
            Shape::Box { half_extents } => {
                for (i, &v) in half_extents.iter().enumerate() {
                    length(&format!("shape.Box.half_extents[{i}]"), v)?;
                }
            }
            Shape::Cylinder { radius, half_height } => {
                length("shape.Cylinder.radius", radius)?;
                length("shape.Cylinder.half_height", half_height)?;
            }
        }
        coordinates("centre", &self.centre)?;
        field::finite("yaw", self.yaw)?;
        if let Some(motion) = &self.motion {
            if motion.waypoints.is_empty() {
                return Err(FieldError::new("motion.waypoints", "must hold at least one waypoint"));
            }
            field::within("motion.delay_s", motion.delay_s, -MAX_MOTION_DELAY_S, MAX_MOTION_DELAY_S)?;
            let mut previous = 0.0;
            for (i, w) in motion.waypoints.iter().enumerate() {
                let within = |e: FieldError| e.within(format!("motion.waypoints[{i}]"));
                if !(w.t.is_finite() && w.t > previous) {
                    return Err(within(FieldError::new(
                        "t",
                        format!("must increase from 0, but waypoint {i} has t = {} after {previous}", w.t),
                    )));
                }
                previous = w.t;
                coordinates("centre", &w.centre)
                    .and_then(|()| field::finite("yaw", w.yaw))
                    .map_err(within)?;
            }
        }
        Ok(())
    }
}

impl Driver {
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            Driver::Planner => Ok(()),
            Driver::StraightLine { speed } => field::positive("StraightLine.speed", speed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_obstacle_interpolates_and_loops() {
        let obstacle = Obstacle {
            name: "m".into(),
            shape: Shape::Box { half_extents: [0.1; 3] },
            centre: [0.0, 0.0, 0.1],
            yaw: 0.0,
            motion: Some(Motion {
                waypoints: vec![
                    Waypoint { t: 2.0, centre: [2.0, 0.0, 0.1], yaw: 0.0 },
                    Waypoint { t: 4.0, centre: [2.0, 4.0, 0.1], yaw: 1.0 },
                ],
                looping: false,
                delay_s: 0.0,
            }),
        };
        assert!((obstacle.pose_at(1.0).0 - Vector3::new(1.0, 0.0, 0.1)).norm() < 1e-12);
        let (centre, yaw) = obstacle.pose_at(3.0);
        assert!((centre - Vector3::new(2.0, 2.0, 0.1)).norm() < 1e-12 && (yaw - 0.5).abs() < 1e-12);
        assert!((obstacle.pose_at(10.0).0 - Vector3::new(2.0, 4.0, 0.1)).norm() < 1e-12);
        let looping = Obstacle {
            motion: Some(Motion { looping: true, ..obstacle.motion.clone().unwrap() }),
            ..obstacle.clone()
        };
        assert!((looping.pose_at(5.0).0 - Vector3::new(1.0, 0.0, 0.1)).norm() < 1e-12);
        // A delay waits at the start, then runs the same timeline later; a negative one is ahead.
        let delayed = |delay_s: f64| Obstacle {
            motion: Some(Motion { delay_s, ..obstacle.motion.clone().unwrap() }),
            ..obstacle.clone()
        };
        assert_eq!(delayed(1.5).pose_at(1.0).0, Vector3::new(0.0, 0.0, 0.1));
        assert!((delayed(1.5).pose_at(2.5).0 - obstacle.pose_at(1.0).0).norm() < 1e-12);
        assert!((delayed(-1.0).pose_at(0.0).0 - obstacle.pose_at(1.0).0).norm() < 1e-12);
        assert!((delayed(-1.0).pose_at(2.0).0 - obstacle.pose_at(3.0).0).norm() < 1e-12);
    }

    #[test]
    fn room_walls_leave_the_door_open() {
        let room = Room {
            min: [-1.0, -1.0],
            max: [1.0, 1.0],
            wall_thickness: 0.1,
            wall_height: 2.0,
            doors: vec![Door { wall: Wall::North, centre: 0.0, width: 0.8 }],
        };
        let walls = room.walls();
        assert_eq!(walls.len(), 5);
        let north: Vec<&Obstacle> = walls.iter().filter(|w| w.name.starts_with("wall_north")).collect();
        assert_eq!(north.len(), 2);
        for wall in &walls {
            assert!(wall.footprint_distance(Vector2::new(0.0, 1.05), 0.0) > 0.35, "{}", wall.name);
        }
        assert!(walls.iter().any(|w| w.footprint_distance(Vector2::new(1.05, 0.0), 0.0) == 0.0));
    }

    #[test]
    fn validation_names_the_field_relative_to_its_type() {
        let workspace = Workspace { voxel_size: f64::NAN, ..Workspace::default() };
        assert_eq!(workspace.validate().unwrap_err().field, "voxel_size");
        let workspace = Workspace { origin: Some([0.0, f64::INFINITY, 0.0]), ..Workspace::default() };
        assert_eq!(workspace.validate().unwrap_err().field, "origin[1]");
        let obstacle = Obstacle {
            name: "b".into(),
            shape: Shape::Cylinder { radius: 0.1, half_height: 1e12 },
            centre: [0.0; 3],
            yaw: 0.0,
            motion: None,
        };
        let err = obstacle.validate().unwrap_err();
        assert_eq!(err.field, "shape.Cylinder.half_height");
        assert!(err.problem.contains("at most"), "{err}");
        let room =
            Room { min: [0.0, 0.0], max: [1.0, 0.0], wall_thickness: 0.1, wall_height: 1.0, doors: vec![] };
        assert_eq!(room.validate().unwrap_err().field, "max[1]");
        assert_eq!(Driver::StraightLine { speed: -1.0 }.validate().unwrap_err().field, "StraightLine.speed");
    }
}
