//! The robot model: a URDF (parsed with urdf-rs) reduced to what Sightline
//! needs — a kinematic tree with three actuated joints (torso lift, head pan,
//! head tilt), the depth camera's optical frame, joint limits and velocities
//! read from the file, and primitive collision shapes per link.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::pose::BasePose;

/// The simplified HSR shipped with Sightline (`assets/hsr/hsr.urdf`), built
/// into the library so a scene without a `urdf` field still has a robot.
pub const BUILTIN_HSR_URDF: &str = include_str!("../../../assets/hsr/hsr.urdf");

/// Names of the joints and the camera link the model must contain.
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

/// The values of the robot's three actuated joints.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct JointState {
    /// Torso lift (m).
    pub torso_lift: f64,
    /// Head pan about the torso's z axis (rad, positive = left).
    pub head_pan: f64,
    /// Head tilt (rad, positive = look up).
    pub head_tilt: f64,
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
    Torso,
    Pan,
    Tilt,
}

#[derive(Debug, Clone)]
struct ParentJoint {
    parent_link: usize,
    parent_from_joint: Isometry3<f64>,
    axis: Unit<Vector3<f64>>,
    prismatic: bool,
    actuation: Actuation,
}

/// A robot model loaded from a URDF.
#[derive(Debug, Clone)]
pub struct RobotModel {
    name: String,
    link_names: Vec<String>,
    /// Links in an order where every parent precedes its children; the root first.
    topological_order: Vec<usize>,
    parent_joint: Vec<Option<ParentJoint>>,
    collisions: Vec<LinkCollision>,
    camera_link: usize,
    torso_lift: JointLimits,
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
        let mut limits = [None; 3];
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
            let actuation = match joint.name.as_str() {
                TORSO_LIFT_JOINT => Actuation::Torso,
                HEAD_PAN_JOINT => Actuation::Pan,
                HEAD_TILT_JOINT => Actuation::Tilt,
                _ => Actuation::Fixed,
            };
            let prismatic = matches!(joint.joint_type, urdf_rs::JointType::Prismatic);
            match (actuation, &joint.joint_type) {
                (Actuation::Fixed, urdf_rs::JointType::Fixed) => {}
                (Actuation::Fixed, other) => {
                    return Err(invalid(format!(
                        "joint `{}` is {other:?}: only `{TORSO_LIFT_JOINT}`, `{HEAD_PAN_JOINT}` and \
                         `{HEAD_TILT_JOINT}` may move, every other joint must be fixed",
                        joint.name
                    )));
                }
                (Actuation::Torso, urdf_rs::JointType::Prismatic)
                | (Actuation::Pan | Actuation::Tilt, urdf_rs::JointType::Revolute) => {}
                (_, other) => {
                    return Err(invalid(format!("joint `{}` has the wrong type {other:?}", joint.name)));
                }
            }
            if actuation != Actuation::Fixed {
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
                let slot = match actuation {
                    Actuation::Torso => 0,
                    Actuation::Pan => 1,
                    _ => 2,
                };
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
        let torso_lift = take(0, TORSO_LIFT_JOINT)?;
        let head_pan = take(1, HEAD_PAN_JOINT)?;
        let head_tilt = take(2, HEAD_TILT_JOINT)?;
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
            torso_lift,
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

    pub fn torso_lift_limits(&self) -> JointLimits {
        self.torso_lift
    }

    pub fn head_pan_limits(&self) -> JointLimits {
        self.head_pan
    }

    pub fn head_tilt_limits(&self) -> JointLimits {
        self.head_tilt
    }

    /// Clamps each joint into its URDF range.
    pub fn clamp_joints(&self, joints: &JointState) -> JointState {
        JointState {
            torso_lift: self.torso_lift.clamp(joints.torso_lift),
            head_pan: self.head_pan.clamp(joints.head_pan),
            head_tilt: self.head_tilt.clamp(joints.head_tilt),
        }
    }

    /// Every link's pose in the base frame (indexed like [`Self::link_names`]).
    pub fn base_from_links(&self, joints: &JointState) -> Vec<Isometry3<f64>> {
        let mut poses = vec![Isometry3::identity(); self.link_names.len()];
        for &link in &self.topological_order {
            if let Some(joint) = &self.parent_joint[link] {
                let q = match joint.actuation {
                    Actuation::Fixed => 0.0,
                    Actuation::Torso => joints.torso_lift,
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
    fn torso_lift_raises_the_camera() {
        let model = hsr();
        let low = model.base_from_camera(&JointState::default()).translation.z;
        let high =
            model.base_from_camera(&JointState { torso_lift: 0.2, ..Default::default() }).translation.z;
        assert!((high - low - 0.2).abs() < 1e-12);
    }

    #[test]
    fn limits_come_from_the_urdf() {
        let model = hsr();
        assert_eq!(model.torso_lift_limits(), JointLimits { lower: 0.0, upper: 0.345, velocity: 0.1 });
        assert_eq!(model.head_pan_limits(), JointLimits { lower: -3.84, upper: 1.75, velocity: 1.0 });
        assert_eq!(model.head_tilt_limits(), JointLimits { lower: -1.57, upper: 0.52, velocity: 1.0 });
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
            BUILTIN_HSR_URDF.replacen(r#"<box size="0.12 0.14 0.53"/>"#, r#"<mesh filename="arm.stl"/>"#, 1);
        let text = RobotModel::from_urdf_str(&mesh, "mesh.urdf").unwrap_err().to_string();
        assert!(text.contains("arm.stl") && text.contains("primitive"), "{text}");

        let missing = RobotModel::from_urdf_file(Path::new("/nonexistent/robot.urdf")).unwrap_err();
        assert!(matches!(missing, RobotError::NotFound { .. }), "{missing}");
    }
}
