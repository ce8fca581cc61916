//! The robot model: a URDF (parsed with urdf-rs) reduced to what Sightline
//! needs — a kinematic tree with the HSR's actuated joints (the arm's lift,
//! flex, roll, wrist flex and wrist roll; the torso lift, which mimics the arm
//! lift; head pan and tilt), the depth camera's optical frame, joint limits and
//! velocities read from the file, and primitive collision shapes per link.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::pose::BasePose;

/// The simplified HSR shipped with Sightline (`assets/hsr/hsr.urdf`), built
/// into the library so a scene without a `urdf` field still has a robot.
pub const BUILTIN_HSR_URDF: &str = include_str!("../../../assets/hsr/hsr.urdf");

/// Names of the joints and the camera link the model must contain.
pub const ARM_JOINTS: [&str; 5] =
    ["arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint"];
/// Must `<mimic>` the arm lift (`ARM_JOINTS[0]`): it moves only with it.
pub const TORSO_LIFT_JOINT: &str = "torso_lift_joint";
pub const HEAD_PAN_JOINT: &str = "head_pan_joint";
pub const HEAD_TILT_JOINT: &str = "head_tilt_joint";
pub const CAMERA_LINK: &str = "head_rgbd_sensor_link";

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("robot model {path}: file not found")]
    NotFound { path: PathBuf },
    /// The file exists but cannot be read: an OS failure.
    #[error("robot model {path}: cannot read it")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("robot model {source_name}: cannot parse URDF")]
    Parse {
        source_name: String,
        #[source]
        source: Box<urdf_rs::UrdfError>,
    },
    #[error("robot model {source_name}: {message}")]
    Invalid { source_name: String, message: String },
}

/// Position limits and maximum speed of one joint, as given in the URDF.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    /// Maximum speed (rad/s or m/s).
    pub velocity: f64,
}

impl JointLimits {
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lower, self.upper)
    }

    pub fn contains(&self, value: f64) -> bool {
        (self.lower..=self.upper).contains(&value)
    }
}

/// The arm's five joints, in the order of [`ARM_JOINTS`] (m for the lift, rad otherwise).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmJoints {
    pub lift: f64,
    pub flex: f64,
    pub roll: f64,
    pub wrist_flex: f64,
    pub wrist_roll: f64,
}

impl ArmJoints {
    /// Stowed: the arm folded up beside the body, the hand over the base.
    pub const GO: Self = Self { lift: 0.0, flex: 0.0, roll: -1.57, wrist_flex: -1.57, wrist_roll: 0.0 };
    /// The hand held forward at the shoulder's height.
    pub const NEUTRAL: Self = Self { lift: 0.0, flex: 0.0, roll: 0.0, wrist_flex: -1.57, wrist_roll: 0.0 };

    pub fn to_array(self) -> [f64; 5] {
        [self.lift, self.flex, self.roll, self.wrist_flex, self.wrist_roll]
    }

    pub fn from_array([lift, flex, roll, wrist_flex, wrist_roll]: [f64; 5]) -> Self {
        Self { lift, flex, roll, wrist_flex, wrist_roll }
    }
}

/// The values of the robot's actuated joints (the torso lift follows the
/// arm's lift: [`RobotModel::torso_lift`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointState {
    pub arm: ArmJoints,
    /// Head pan about the torso's z axis (rad, positive = left).
    pub head_pan: f64,
    /// Head tilt (rad, positive = look up).
    pub head_tilt: f64,
}

impl JointState {
    /// The head at `pan`, `tilt` with the arm stowed ([`ArmJoints::GO`]).
    pub fn head(head_pan: f64, head_tilt: f64) -> Self {
        Self { arm: ArmJoints::GO, head_pan, head_tilt }
    }
}

impl Default for JointState {
    /// Head level and forward, arm stowed.
    fn default() -> Self {
        Self::head(0.0, 0.0)
    }
}

/// A primitive collision shape, centred on its own frame; cylinders and
/// capsules are aligned with the frame's z axis (the URDF convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CollisionShape {
    Box { half_extents: Vector3<f64> },
    Cylinder { radius: f64, half_height: f64 },
    Capsule { radius: f64, half_height: f64 },
    Sphere { radius: f64 },
}

impl CollisionShape {
    /// Whether a point given in the shape's own frame lies inside (or on) it.
    pub fn contains_local_point(&self, p: &Point3<f64>) -> bool {
        match *self {
            CollisionShape::Box { half_extents } => {
                p.x.abs() <= half_extents.x && p.y.abs() <= half_extents.y && p.z.abs() <= half_extents.z
            }
            CollisionShape::Cylinder { radius, half_height } => {
                p.z.abs() <= half_height && p.x * p.x + p.y * p.y <= radius * radius
            }
            CollisionShape::Capsule { radius, half_height } => {
                let z = p.z.clamp(-half_height, half_height);
                p.x * p.x + p.y * p.y + (p.z - z) * (p.z - z) <= radius * radius
            }
            CollisionShape::Sphere { radius } => p.coords.norm_squared() <= radius * radius,
        }
    }

    /// Radius of a vertical cylinder about the shape's own z axis that contains it.
    pub fn planar_radius(&self) -> f64 {
        match *self {
            CollisionShape::Box { half_extents } => half_extents.xy().norm(),
            CollisionShape::Cylinder { radius, .. }
            | CollisionShape::Capsule { radius, .. }
            | CollisionShape::Sphere { radius } => radius,
        }
    }

    /// Radius of a sphere around the shape's origin that contains it.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            CollisionShape::Box { half_extents } => half_extents.norm(),
            CollisionShape::Cylinder { radius, half_height } => radius.hypot(half_height),
            CollisionShape::Capsule { radius, half_height } => radius + half_height,
            CollisionShape::Sphere { radius } => radius,
        }
    }
}

/// One collision shape of one link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkCollision {
    /// Index of the link in [`RobotModel::link_names`].
    pub link: usize,
    pub name: String,
    pub shape: CollisionShape,
    pub link_from_shape: Isometry3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Actuation {
    Fixed,
    /// The arm joint at this index of [`ARM_JOINTS`].
    Arm(usize),
    /// `multiplier · arm lift + offset` (the URDF's `<mimic>`).
    Torso {
        multiplier: f64,
        offset: f64,
    },
    Pan,
    Tilt,
}

#[derive(Debug, Clone, PartialEq)]
struct ParentJoint {
    parent_link: usize,
    parent_from_joint: Isometry3<f64>,
    axis: Unit<Vector3<f64>>,
    prismatic: bool,
    actuation: Actuation,
}

/// A robot model loaded from a URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    name: String,
    link_names: Vec<String>,
    /// Links in an order where every parent precedes its children; the root first.
    topological_order: Vec<usize>,
    parent_joint: Vec<Option<ParentJoint>>,
    collisions: Vec<LinkCollision>,
    camera_link: usize,
    arm: [JointLimits; 5],
    torso_lift: JointLimits,
    torso_mimic: (f64, f64),
    head_pan: JointLimits,
    head_tilt: JointLimits,
}

impl RobotModel {
    /// The simplified HSR built into the library.
    pub fn builtin_hsr() -> Self {
        // The built-in file is tested to load (see tests below), so this cannot fail.
        Self::from_urdf_str(BUILTIN_HSR_URDF, "builtin hsr.urdf").expect("the built-in HSR URDF is valid")
    }

    /// Loads a URDF file.
    pub fn from_urdf_file(path: &Path) -> Result<Self, RobotError> {
        let text = std::fs::read_to_string(path).map_err(|err| match err.kind() {
            std::io::ErrorKind::NotFound => RobotError::NotFound { path: path.to_owned() },
            _ => RobotError::Read { path: path.to_owned(), source: err },
        })?;
        Self::from_urdf_str(&text, &path.display().to_string())
    }

    /// Parses URDF text; `source_name` names it in errors.
    pub fn from_urdf_str(text: &str, source_name: &str) -> Result<Self, RobotError> {
        let urdf = urdf_rs::read_from_string(text).map_err(|err| RobotError::Parse {
            source_name: source_name.to_owned(),
            source: Box::new(err),
        })?;
        Self::from_urdf(&urdf, source_name)
    }

    fn from_urdf(urdf: &urdf_rs::Robot, source_name: &str) -> Result<Self, RobotError> {
        let invalid = |message: String| RobotError::Invalid { source_name: source_name.to_owned(), message };
        if urdf.links.is_empty() {
            return Err(invalid("the URDF has no links".into()));
        }
        let link_names: Vec<String> = urdf.links.iter().map(|l| l.name.clone()).collect();
        let link_index = |name: &str| link_names.iter().position(|n| n == name);

        let mut parent_joint: Vec<Option<ParentJoint>> = vec![None; link_names.len()];
        // Slots: the five arm joints, then torso, pan, tilt.
        let mut limits = [None; 8];
        for joint in &urdf.joints {
            let child = link_index(&joint.child.link).ok_or_else(|| {
                invalid(format!("joint `{}` names unknown child link `{}`", joint.name, joint.child.link))
            })?;
            let parent = link_index(&joint.parent.link).ok_or_else(|| {
                invalid(format!("joint `{}` names unknown parent link `{}`", joint.name, joint.parent.link))
            })?;
            if parent_joint[child].is_some() {
                return Err(invalid(format!("link `{}` has two parent joints", joint.child.link)));
            }
            let (actuation, slot) = match joint.name.as_str() {
                TORSO_LIFT_JOINT => {
                    let mimic = joint.mimic.as_ref().filter(|m| m.joint == ARM_JOINTS[0]).ok_or_else(|| {
                        invalid(format!(
                            "joint `{TORSO_LIFT_JOINT}` must <mimic joint=\"{}\"> (the torso rises with the arm)",
                            ARM_JOINTS[0]
                        ))
                    })?;
                    let (multiplier, offset) = (mimic.multiplier.unwrap_or(1.0), mimic.offset.unwrap_or(0.0));
                    if !(multiplier.is_finite() && offset.is_finite()) {
                        return Err(invalid(format!("joint `{TORSO_LIFT_JOINT}` has a non-finite mimic")));
                    }
                    (Actuation::Torso { multiplier, offset }, Some(5))
                }
                HEAD_PAN_JOINT => (Actuation::Pan, Some(6)),
                HEAD_TILT_JOINT => (Actuation::Tilt, Some(7)),
                name => match ARM_JOINTS.iter().position(|&n| n == name) {
                    Some(k) => (Actuation::Arm(k), Some(k)),
                    None => (Actuation::Fixed, None),
                },
            };
            let prismatic = matches!(joint.joint_type, urdf_rs::JointType::Prismatic);
            let wanted_prismatic = matches!(actuation, Actuation::Torso { .. } | Actuation::Arm(0));
            match (actuation, &joint.joint_type) {
                (Actuation::Fixed, urdf_rs::JointType::Fixed) => {}
                (Actuation::Fixed, other) => {
                    return Err(invalid(format!(
                        "joint `{}` is {other:?}: only {ARM_JOINTS:?}, `{TORSO_LIFT_JOINT}`, `{HEAD_PAN_JOINT}` \
                         and `{HEAD_TILT_JOINT}` may move, every other joint must be fixed",
                        joint.name
                    )));
                }
                (_, urdf_rs::JointType::Prismatic) if wanted_prismatic => {}
                (_, urdf_rs::JointType::Revolute) if !wanted_prismatic => {}
                (_, other) => {
                    return Err(invalid(format!("joint `{}` has the wrong type {other:?}", joint.name)));
                }
            }
            if let Some(slot) = slot {
                let l = &joint.limit;
                if !(l.lower.is_finite() && l.upper.is_finite() && l.velocity.is_finite())
                    || l.lower > l.upper
                    || l.velocity <= 0.0
                {
                    return Err(invalid(format!(
                        "joint `{}` needs <limit lower <= upper and velocity > 0> (got lower {}, upper {}, velocity {})",
                        joint.name, l.lower, l.upper, l.velocity
                    )));
                }
                limits[slot] = Some(JointLimits { lower: l.lower, upper: l.upper, velocity: l.velocity });
            }
            let axis = Vector3::from(joint.axis.xyz.0);
            let axis = Unit::try_new(axis, 1e-9)
                .ok_or_else(|| invalid(format!("joint `{}` has a zero axis", joint.name)))?;
            parent_joint[child] = Some(ParentJoint {
                parent_link: parent,
                parent_from_joint: isometry_from_urdf(&joint.origin),
                axis,
                prismatic,
                actuation,
            });
        }

        let roots: Vec<usize> = (0..link_names.len()).filter(|&i| parent_joint[i].is_none()).collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|&i| link_names[i].as_str()).collect();
            return Err(invalid(format!("the links must form one tree, found roots {names:?}")));
        }
        let topological_order = topological_order(roots[0], &parent_joint)
            .ok_or_else(|| invalid("the joints form a cycle".into()))?;

        let take =
            |slot: usize, name: &str| limits[slot].ok_or_else(|| invalid(format!("missing joint `{name}`")));
        let mut arm = [JointLimits { lower: 0.0, upper: 0.0, velocity: 1.0 }; 5];
        for (k, name) in ARM_JOINTS.iter().enumerate() {
            arm[k] = take(k, name)?;
        }
        let torso_lift = take(5, TORSO_LIFT_JOINT)?;
        let head_pan = take(6, HEAD_PAN_JOINT)?;
        let head_tilt = take(7, HEAD_TILT_JOINT)?;
        let torso_mimic = parent_joint
            .iter()
            .flatten()
            .find_map(|j| match j.actuation {
                Actuation::Torso { multiplier, offset } => Some((multiplier, offset)),
                _ => None,
            })
            .expect("the torso joint was found above");
        // The mimic must keep the torso in its own range over the whole lift range.
        for lift in [arm[0].lower, arm[0].upper] {
            let torso = torso_mimic.0 * lift + torso_mimic.1;
            if !(torso_lift.lower - 1e-9..=torso_lift.upper + 1e-9).contains(&torso) {
                return Err(invalid(format!(
                    "`{TORSO_LIFT_JOINT}` mimics the arm lift {lift} as {torso}, outside its range {}…{}",
                    torso_lift.lower, torso_lift.upper
                )));
            }
        }
        let camera_link =
            link_index(CAMERA_LINK).ok_or_else(|| invalid(format!("missing link `{CAMERA_LINK}`")))?;

        let mut collisions = Vec::new();
        for (link, urdf_link) in urdf.links.iter().enumerate() {
            for (k, collision) in urdf_link.collision.iter().enumerate() {
                let shape = shape_from_urdf(&collision.geometry)
                    .map_err(|what| invalid(format!("link `{}` collision {k}: {what}", urdf_link.name)))?;
                collisions.push(LinkCollision {
                    link,
                    name: collision.name.clone().unwrap_or_else(|| format!("{}_{k}", urdf_link.name)),
                    shape,
                    link_from_shape: isometry_from_urdf(&collision.origin),
                });
            }
        }

        Ok(Self {
            name: urdf.name.clone(),
            link_names,
            topological_order,
            parent_joint,
            collisions,
            camera_link,
            arm,
            torso_lift,
            torso_mimic,
            head_pan,
            head_tilt,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn link_names(&self) -> &[String] {
        &self.link_names
    }

    /// The index of the link called `name` in [`Self::link_names`].
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.link_names.iter().position(|n| n == name)
    }

    /// The arm's joints, in the order of [`ARM_JOINTS`].
    pub fn arm_limits(&self) -> [JointLimits; 5] {
        self.arm
    }

    pub fn torso_lift_limits(&self) -> JointLimits {
        self.torso_lift
    }

    /// The torso lift (m) the arm's lift gives (the URDF's mimic).
    pub fn torso_lift(&self, joints: &JointState) -> f64 {
        let (multiplier, offset) = self.torso_mimic;
        self.torso_lift.clamp(multiplier * joints.arm.lift + offset)
    }

    pub fn head_pan_limits(&self) -> JointLimits {
        self.head_pan
    }

    pub fn head_tilt_limits(&self) -> JointLimits {
        self.head_tilt
    }

    /// Clamps each joint into its URDF range.
    pub fn clamp_joints(&self, joints: &JointState) -> JointState {
        let arm = joints.arm.to_array();
        JointState {
            arm: ArmJoints::from_array(std::array::from_fn(|k| self.arm[k].clamp(arm[k]))),
            head_pan: self.head_pan.clamp(joints.head_pan),
            head_tilt: self.head_tilt.clamp(joints.head_tilt),
        }
    }

    /// Every link's pose in the base frame (indexed like [`Self::link_names`]).
    pub fn base_from_links(&self, joints: &JointState) -> Vec<Isometry3<f64>> {
        self.base_from_links_among(joints, &vec![true; self.link_names.len()])
    }

    /// `links` and every link they hang from, as the flags
    /// [`Self::base_from_links_among`] takes (indexed like [`Self::link_names`]).
    pub fn links_and_ancestors(&self, links: impl IntoIterator<Item = usize>) -> Vec<bool> {
        let mut wanted = vec![false; self.link_names.len()];
        for mut link in links {
            wanted[link] = true;
            while let Some(joint) = &self.parent_joint[link] {
                link = joint.parent_link;
                wanted[link] = true;
            }
        }
        wanted
    }

    /// [`Self::base_from_links`] for the links flagged in `wanted` (from
    /// [`Self::links_and_ancestors`]), the same bits; the others are left at
    /// the identity. A planner placing spheres on the arm skips the head.
    pub fn base_from_links_among(&self, joints: &JointState, wanted: &[bool]) -> Vec<Isometry3<f64>> {
        assert_eq!(wanted.len(), self.link_names.len(), "one flag per link");
        let mut poses = vec![Isometry3::identity(); self.link_names.len()];
        let arm = joints.arm.to_array();
        for &link in self.topological_order.iter().filter(|&&link| wanted[link]) {
            if let Some(joint) = &self.parent_joint[link] {
                debug_assert!(wanted[joint.parent_link], "a wanted link's parent is wanted");
                let q = match joint.actuation {
                    Actuation::Fixed => 0.0,
                    Actuation::Arm(k) => arm[k],
                    Actuation::Torso { .. } => self.torso_lift(joints),
                    Actuation::Pan => joints.head_pan,
                    Actuation::Tilt => joints.head_tilt,
                };
                let motion = if joint.prismatic {
                    Isometry3::from_parts(
                        Translation3::from(joint.axis.into_inner() * q),
                        UnitQuaternion::identity(),
                    )
                } else {
                    Isometry3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::from_axis_angle(&joint.axis, q),
                    )
                };
                poses[link] = poses[joint.parent_link] * joint.parent_from_joint * motion;
            }
        }
        poses
    }

    /// Whether `link` moves with the head's pan or tilt (the camera, the head).
    pub fn moves_with_head(&self, link: usize) -> bool {
        let mut child = link;
        while let Some(joint) = &self.parent_joint[child] {
            if matches!(joint.actuation, Actuation::Pan | Actuation::Tilt) {
                return true;
            }
            child = joint.parent_link;
        }
        false
    }

    /// How a point fixed on `link` moves with the arm: the derivative of its
    /// base-frame position with respect to each arm joint (in the order of
    /// [`ARM_JOINTS`]), the torso's share of the lift included. `point_in_base`
    /// is where the point is and `base_from_links` the links' poses, both at
    /// the same joints (from [`Self::base_from_links`]).
    pub fn arm_jacobian(
        &self,
        link: usize,
        point_in_base: &Point3<f64>,
        base_from_links: &[Isometry3<f64>],
    ) -> [Vector3<f64>; 5] {
        let mut jacobian = [Vector3::zeros(); 5];
        let mut child = link;
        while let Some(joint) = &self.parent_joint[child] {
            let (slot, share) = match joint.actuation {
                Actuation::Arm(k) => (k, 1.0),
                Actuation::Torso { multiplier, .. } => (0, multiplier),
                Actuation::Fixed | Actuation::Pan | Actuation::Tilt => {
                    child = joint.parent_link;
                    continue;
                }
            };
            // The joint's frame moves with its child link; its axis is fixed in that frame.
            let frame = &base_from_links[child];
            let axis = frame.rotation * joint.axis.into_inner();
            let motion = if joint.prismatic {
                axis
            } else {
                axis.cross(&(point_in_base - Point3::from(frame.translation.vector)))
            };
            jacobian[slot] += share * motion;
            child = joint.parent_link;
        }
        jacobian
    }

    /// The camera's optical frame (z forward, x right, y down) in the base frame.
    pub fn base_from_camera(&self, joints: &JointState) -> Isometry3<f64> {
        self.base_from_links(joints)[self.camera_link]
    }

    /// The camera's optical frame in the world.
    pub fn world_from_camera(&self, base: &BasePose, joints: &JointState) -> Isometry3<f64> {
        base.world_from_base() * self.base_from_camera(joints)
    }

    /// All collision shapes of all links.
    pub fn collisions(&self) -> &[LinkCollision] {
        &self.collisions
    }

    /// The pose of every collision shape (indexed like [`Self::collisions`]) in the base frame.
    pub fn base_from_collisions(&self, joints: &JointState) -> Vec<Isometry3<f64>> {
        let links = self.base_from_links(joints);
        self.collisions.iter().map(|c| links[c.link] * c.link_from_shape).collect()
    }

    /// Radius of a vertical cylinder about the base's z axis that contains every
    /// collision shape at the given joints (the robot's footprint).
    pub fn footprint_radius(&self, joints: &JointState) -> f64 {
        self.collisions
            .iter()
            .zip(self.base_from_collisions(joints))
            .map(|(c, pose)| {
                let upright = (pose.rotation * Vector3::z()).z > 1.0 - 1e-9;
                let reach = if upright { c.shape.planar_radius() } else { c.shape.bounding_radius() };
                pose.translation.vector.xy().norm() + reach
            })
            .fold(0.0, f64::max)
    }
}

fn isometry_from_urdf(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF's rpy is extrinsic x-y-z, i.e. R = Rz(yaw)·Ry(pitch)·Rx(roll), as nalgebra's from_euler_angles.
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

fn shape_from_urdf(geometry: &urdf_rs::Geometry) -> Result<CollisionShape, String> {
    let positive = |v: f64, what: &str| {
        if v > 0.0 && v.is_finite() { Ok(v) } else { Err(format!("{what} must be positive, got {v}")) }
    };
    Ok(match geometry {
        urdf_rs::Geometry::Box { size } => {
            let [x, y, z] = size.0;
            CollisionShape::Box {
                half_extents: Vector3::new(
                    positive(x, "box size x")? / 2.0,
                    positive(y, "box size y")? / 2.0,
                    positive(z, "box size z")? / 2.0,
                ),
            }
        }
        urdf_rs::Geometry::Cylinder { radius, length } => CollisionShape::Cylinder {
            radius: positive(*radius, "cylinder radius")?,
            half_height: positive(*length, "cylinder length")? / 2.0,
        },
        urdf_rs::Geometry::Capsule { radius, length } => CollisionShape::Capsule {
            radius: positive(*radius, "capsule radius")?,
            half_height: positive(*length, "capsule length")? / 2.0,
        },
        urdf_rs::Geometry::Sphere { radius } => {
            CollisionShape::Sphere { radius: positive(*radius, "sphere radius")? }
        }
        urdf_rs::Geometry::Mesh { filename, .. } => {
            return Err(format!(
                "mesh `{filename}`: only primitive shapes (box, cylinder, capsule, sphere) are supported"
            ));
        }
    })
}

fn topological_order(root: usize, parent_joint: &[Option<ParentJoint>]) -> Option<Vec<usize>> {
    let mut order = vec![root];
    let mut placed = vec![false; parent_joint.len()];
    placed[root] = true;
    let mut cursor = 0;
    while cursor < order.len() {
        let current = order[cursor];
        for (child, joint) in parent_joint.iter().enumerate() {
            if let Some(joint) = joint
                && joint.parent_link == current
                && !placed[child]
            {
                placed[child] = true;
                order.push(child);
            }
        }
        cursor += 1;
    }
    (order.len() == parent_joint.len()).then_some(order)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn hsr() -> RobotModel {
        RobotModel::builtin_hsr()
    }

    fn optical_axis_in_base(model: &RobotModel, joints: &JointState) -> Vector3<f64> {
        model.base_from_camera(joints) * Vector3::z()
    }

    #[test]
    fn camera_origin_at_zero_joints_matches_the_hsr() {
        let origin = hsr().base_from_camera(&JointState::default()).translation.vector;
        assert!((origin - Vector3::new(-0.060, 0.022, 0.967)).norm() < 1e-3, "camera origin {origin:?}");
    }

    #[test]
    fn optical_frame_looks_forward_with_x_right_and_y_down() {
        let camera = hsr().base_from_camera(&JointState::default());
        assert!((camera * Vector3::z() - Vector3::x()).norm() < 1e-9);
        assert!((camera * Vector3::x() + Vector3::y()).norm() < 1e-9);
        assert!((camera * Vector3::y() + Vector3::z()).norm() < 1e-9);
    }

    #[test]
    fn positive_tilt_looks_up() {
        let model = hsr();
        let up = optical_axis_in_base(&model, &JointState { head_tilt: 0.4, ..Default::default() });
        let down = optical_axis_in_base(&model, &JointState { head_tilt: -0.4, ..Default::default() });
        assert!(up.z > 0.3 && down.z < -0.3, "up {up:?}, down {down:?}");
        assert!((up.z - 0.4f64.sin()).abs() < 1e-9);
    }

    #[test]
    fn pan_rotates_the_view_about_z() {
        let model = hsr();
        let left = optical_axis_in_base(
            &model,
            &JointState { head_pan: std::f64::consts::FRAC_PI_2, ..Default::default() },
        );
        assert!((left - Vector3::y()).norm() < 1e-9, "{left:?}");
        let tilted = JointState { head_pan: 0.7, head_tilt: -0.3, ..Default::default() };
        let axis = optical_axis_in_base(&model, &tilted);
        assert!((axis.y.atan2(axis.x) - 0.7).abs() < 1e-9);
        assert!((axis.z - (-0.3f64).sin()).abs() < 1e-9);
    }

    #[test]
    fn the_arm_lift_raises_the_camera_by_half_through_the_torso() {
        let model = hsr();
        let low = model.base_from_camera(&JointState::default()).translation.z;
        let lifted = JointState { arm: ArmJoints { lift: 0.4, ..ArmJoints::GO }, ..Default::default() };
        assert!((model.torso_lift(&lifted) - 0.2).abs() < 1e-12);
        let high = model.base_from_camera(&lifted).translation.z;
        assert!((high - low - 0.2).abs() < 1e-12);
    }

    /// The axis-aligned box (min, max corners) around `shape` placed at `pose`.
    fn aabb(shape: &CollisionShape, pose: &Isometry3<f64>) -> (Point3<f64>, Point3<f64>) {
        let r = pose.rotation.to_rotation_matrix();
        let axis = r * Vector3::z();
        let half = match *shape {
            CollisionShape::Box { half_extents } => r.matrix().abs() * half_extents,
            CollisionShape::Cylinder { radius, half_height } => {
                axis.map(|a| a.abs() * half_height + radius * (1.0 - a * a).max(0.0).sqrt())
            }
            CollisionShape::Capsule { radius, half_height } => axis.map(|a| a.abs() * half_height + radius),
            CollisionShape::Sphere { radius } => Vector3::repeat(radius),
        };
        let centre = Point3::from(pose.translation.vector);
        (centre - half, centre + half)
    }

    fn arm_shapes(model: &RobotModel, joints: &JointState) -> Vec<(String, Point3<f64>, Point3<f64>)> {
        let arm_links =
            ["arm_lift_link", "arm_flex_link", "arm_roll_link", "wrist_roll_link", "hand_palm_link"];
        model
            .collisions()
            .iter()
            .zip(model.base_from_collisions(joints))
            .filter(|(c, _)| arm_links.contains(&model.link_names()[c.link].as_str()))
            .map(|(c, pose)| {
                let (lo, hi) = aabb(&c.shape, &pose);
                (c.name.clone(), lo, hi)
            })
            .collect()
    }

    #[test]
    fn the_stowed_arm_stays_inside_the_published_envelope() {
        let model = hsr();
        let shapes = arm_shapes(&model, &JointState::default());
        assert_eq!(shapes.len(), 5, "{shapes:?}");
        let (lo, hi) = (Point3::new(0.047, -0.120, 0.200), Point3::new(0.206, 0.144, 0.732));
        for (name, a, b) in &shapes {
            for k in 0..3 {
                assert!(a[k] >= lo[k] - 1e-9 && b[k] <= hi[k] + 1e-9, "{name}: {a:?}..{b:?}");
            }
        }
    }

    #[test]
    fn in_neutral_the_hand_reaches_forward_and_the_lift_carries_it() {
        let model = hsr();
        let neutral = JointState { arm: ArmJoints::NEUTRAL, ..Default::default() };
        let hand = arm_shapes(&model, &neutral).into_iter().find(|(n, ..)| n == "hand").unwrap();
        // The published hand reach in neutral: x ≈ 0.344 m.
        assert!((hand.2.x - 0.344).abs() < 0.005, "{hand:?}");
        let raised = JointState { arm: ArmJoints { lift: 0.5, ..ArmJoints::NEUTRAL }, ..Default::default() };
        let high = arm_shapes(&model, &raised).into_iter().find(|(n, ..)| n == "hand").unwrap();
        assert!((high.1.z - hand.1.z - 0.5).abs() < 1e-12);
        // Flexing the arm down to the horizontal (flex −π/2) puts the wrist forward of the shoulder.
        let flexed =
            JointState { arm: ArmJoints { flex: -FRAC_PI_2, ..ArmJoints::NEUTRAL }, ..Default::default() };
        let wrist = model.base_from_links(&flexed)
            [model.link_names().iter().position(|n| n == "arm_roll_link").unwrap()];
        let expected = Vector3::new(0.141 + 0.345, 0.078, 0.340 - 0.005);
        assert!((wrist.translation.vector - expected).norm() < 1e-9, "{:?}", wrist.translation);
    }

    proptest::proptest! {
        #[test]
        fn the_arm_jacobian_matches_finite_differences_of_the_kinematics(
            arm in proptest::array::uniform5(-1.5..1.5f64),
            link in 0usize..64,
            offset in proptest::array::uniform3(-0.2..0.2f64),
        ) {
            let model = hsr();
            let link = link % model.link_names().len();
            // Inside the lift's range, where the torso's mimic is not clamped.
            let mut arm = arm;
            arm[0] = 0.01 + (arm[0] + 1.5) / 3.0 * 0.67;
            let joints = JointState { arm: ArmJoints::from_array(arm), head_pan: 0.3, head_tilt: -0.2 };
            let point = |joints: &JointState| model.base_from_links(joints)[link] * Point3::from(offset);
            let jacobian = model.arm_jacobian(link, &point(&joints), &model.base_from_links(&joints));
            let h = 1e-6;
            for (k, column) in jacobian.iter().enumerate() {
                let nudged = |delta: f64| {
                    let mut a = arm;
                    a[k] += delta;
                    JointState { arm: ArmJoints::from_array(a), ..joints }
                };
                let numeric = (point(&nudged(h)) - point(&nudged(-h))) / (2.0 * h);
                proptest::prop_assert!((numeric - column).norm() < 1e-6,
                    "link {} joint {k}: {numeric:?} vs {column:?}", model.link_names()[link]);
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn the_links_placed_among_a_few_are_the_same_bits_as_all_of_them(
            arm in proptest::array::uniform5(-2.0..2.0f64),
            head in proptest::array::uniform2(-2.0..2.0f64),
            links in proptest::collection::vec(0usize..64, 0..4),
        ) {
            let model = hsr();
            let n = model.link_names().len();
            let joints = JointState { arm: ArmJoints::from_array(arm), head_pan: head[0], head_tilt: head[1] };
            let wanted = model.links_and_ancestors(links.iter().map(|l| l % n));
            for l in &links {
                proptest::prop_assert!(wanted[l % n] && wanted[model.link_index("base_link").unwrap()]);
            }
            let all = model.base_from_links(&joints);
            let some = model.base_from_links_among(&joints, &wanted);
            for (link, (a, b)) in all.iter().zip(&some).enumerate() {
                let bits = |p: &Isometry3<f64>| p.to_homogeneous().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                if wanted[link] {
                    proptest::prop_assert_eq!(bits(a), bits(b), "{}", model.link_names()[link]);
                } else {
                    proptest::prop_assert_eq!(*b, Isometry3::identity());
                }
            }
        }
    }

    #[test]
    fn the_hands_ancestors_leave_the_head_out() {
        let model = hsr();
        let hand = model.link_index("hand_palm_link").unwrap();
        let wanted = model.links_and_ancestors([hand]);
        let names: Vec<&str> =
            (0..wanted.len()).filter(|&l| wanted[l]).map(|l| model.link_names()[l].as_str()).collect();
        assert!(names.contains(&"arm_flex_link") && names.contains(&"base_link"), "{names:?}");
        assert!(!names.iter().any(|n| n.starts_with("head")), "{names:?}");
    }

    #[test]
    fn only_the_head_and_the_camera_move_with_the_head() {
        let model = hsr();
        let moving: Vec<&str> = (0..model.link_names().len())
            .filter(|&l| model.moves_with_head(l))
            .map(|l| model.link_names()[l].as_str())
            .collect();
        assert_eq!(moving, ["head_pan_link", "head_tilt_link", "head_rgbd_sensor_link"]);
    }

    #[test]
    fn limits_come_from_the_urdf() {
        let model = hsr();
        assert_eq!(model.torso_lift_limits(), JointLimits { lower: 0.0, upper: 0.345, velocity: 0.1 });
        assert_eq!(model.head_pan_limits(), JointLimits { lower: -3.84, upper: 1.75, velocity: 1.0 });
        assert_eq!(model.head_tilt_limits(), JointLimits { lower: -1.57, upper: 0.52, velocity: 1.0 });
        let arm = model.arm_limits();
        assert_eq!(arm[0], JointLimits { lower: 0.0, upper: 0.69, velocity: 0.2 });
        assert_eq!(arm[1], JointLimits { lower: -2.62, upper: 0.0, velocity: 1.2 });
        assert_eq!(arm[2], JointLimits { lower: -2.09, upper: 3.84, velocity: 2.0 });
        assert_eq!(arm[3], JointLimits { lower: -1.92, upper: 1.22, velocity: 1.5 });
        assert_eq!(arm[4], JointLimits { lower: -1.92, upper: 3.67, velocity: 1.5 });
        let edited = BUILTIN_HSR_URDF.replace(r#"lower="-3.84" upper="1.75""#, r#"lower="-2.5" upper="2.5""#);
        let model = RobotModel::from_urdf_str(&edited, "edited").unwrap();
        assert_eq!(model.head_pan_limits().lower, -2.5);
        assert_eq!(model.head_pan_limits().upper, 2.5);
    }

    #[test]
    fn world_from_camera_composes_the_base_pose() {
        let model = hsr();
        let base = BasePose::new(1.0, -2.0, std::f64::consts::FRAC_PI_2);
        let camera = model.world_from_camera(&base, &JointState::default());
        assert!((camera.translation.vector - Vector3::new(1.0 - 0.022, -2.0 - 0.0598, 0.9672)).norm() < 1e-9);
        assert!((camera * Vector3::z() - Vector3::y()).norm() < 1e-9);
    }

    #[test]
    fn collision_shapes_stay_inside_the_published_footprint() {
        let model = hsr();
        assert!(model.collisions().len() >= 4);
        let radius = model.footprint_radius(&JointState::default());
        assert!(radius > 0.2 && radius < 0.3, "footprint radius {radius}");
    }

    #[test]
    fn malformed_urdf_gives_a_clear_error() {
        let err = RobotModel::from_urdf_str("<robot name=\"x\"><link name=", "broken.urdf").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("broken.urdf") && text.contains("cannot parse"), "{text}");

        let no_pan = BUILTIN_HSR_URDF.replace("head_pan_joint", "renamed_joint");
        let text = RobotModel::from_urdf_str(&no_pan, "no_pan.urdf").unwrap_err().to_string();
        assert!(text.contains("renamed_joint") || text.contains("head_pan_joint"), "{text}");

        let mesh =
            BUILTIN_HSR_URDF.replacen(r#"<box size="0.06 0.10 0.11"/>"#, r#"<mesh filename="arm.stl"/>"#, 1);
        let text = RobotModel::from_urdf_str(&mesh, "mesh.urdf").unwrap_err().to_string();
        assert!(text.contains("arm.stl") && text.contains("primitive"), "{text}");

        let no_mimic =
            BUILTIN_HSR_URDF.replace(r#"<mimic joint="arm_lift_joint" multiplier="0.5" offset="0.0"/>"#, "");
        let text = RobotModel::from_urdf_str(&no_mimic, "no_mimic.urdf").unwrap_err().to_string();
        assert!(text.contains("torso_lift_joint") && text.contains("mimic"), "{text}");
        let too_far = BUILTIN_HSR_URDF.replace(r#"multiplier="0.5""#, r#"multiplier="1.0""#);
        let text = RobotModel::from_urdf_str(&too_far, "too_far.urdf").unwrap_err().to_string();
        assert!(text.contains("outside its range"), "{text}");
        let no_wrist = BUILTIN_HSR_URDF.replace("wrist_roll_joint", "wrist_joint");
        let text = RobotModel::from_urdf_str(&no_wrist, "no_wrist.urdf").unwrap_err().to_string();
        assert!(text.contains("wrist_joint"), "{text}");

        let missing = RobotModel::from_urdf_file(Path::new("/nonexistent/robot.urdf")).unwrap_err();
        assert!(matches!(missing, RobotError::NotFound { .. }), "{missing}");
    }
}
