//! Where the camera is for given joints, and the head joints that aim it.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sightline_core::{BasePose, JointState, RobotModel, wrap_angle};

/// How the camera's optical frame follows from the base pose and the joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraPlacement {
    /// Forward kinematics of the robot model (base → torso → pan → tilt → camera).
    Robot,
    /// The paper's 2D camera: at the base position, `eye_height` above the
    /// floor (in a flat map: the height of the layer's voxel centres), optical
    /// axis at heading `θ + pan` and elevation `tilt`, no offsets.
    Planar { eye_height: f64 },
}

impl CameraPlacement {
    pub fn world_from_camera(
        &self,
        robot: &RobotModel,
        base: &BasePose,
        joints: &JointState,
    ) -> Isometry3<f64> {
        match *self {
            CameraPlacement::Robot => robot.world_from_camera(base, joints),
            CameraPlacement::Planar { eye_height } => {
                // Optical (z forward, x right, y down) to a level body frame (x forward, y left, z up).
                let body_from_optical = Rotation3::from_matrix_unchecked(Matrix3::new(
                    0.0, 0.0, 1.0, //
                    -1.0, 0.0, 0.0, //
                    0.0, -1.0, 0.0,
                ));
                let rotation =
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), base.theta + joints.head_pan)
                        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -joints.head_tilt)
                        * UnitQuaternion::from_rotation_matrix(&body_from_optical);
                Isometry3::from_parts(Translation3::new(base.x, base.y, eye_height), rotation)
            }
        }
    }
}

fn heading_and_elevation(v: &Vector3<f64>) -> (f64, f64) {
    (v.y.atan2(v.x), v.z.atan2(v.x.hypot(v.y)))
}

/// The head pan and tilt (within the robot's joint limits) whose optical axis
/// passes through `target_in_world`, from the base pose and torso lift of
/// `joints`; its pan and tilt are the initial guess. Unreachable targets give
/// joints on the limits, as close to an aim as the search got.
///
/// The camera sits off the pan and tilt axes (and swings forward as the HSR's
/// head tilts down), so the aim is the root of the axis's heading and elevation
/// errors towards the target, as seen from the moving optical centre: Newton
/// steps with a finite-difference Jacobian and backtracking.
pub fn aim_at(
    placement: &CameraPlacement,
    robot: &RobotModel,
    base: &BasePose,
    joints: &JointState,
    target_in_world: &Point3<f64>,
) -> JointState {
    let pan_limits = robot.head_pan_limits();
    let tilt_limits = robot.head_tilt_limits();
    let residual = |pan: f64, tilt: f64| {
        let joints = JointState { head_pan: pan, head_tilt: tilt, ..*joints };
        let world_from_camera = placement.world_from_camera(robot, base, &joints);
        let to_target = target_in_world - Point3::from(world_from_camera.translation.vector);
        let (heading, elevation) = heading_and_elevation(&(world_from_camera.rotation * Vector3::z()));
        let (want_heading, want_elevation) = heading_and_elevation(&to_target);
        // Straight above or below the camera every heading is as good.
        let heading_error =
            if to_target.xy().norm() > 1e-9 { wrap_angle(want_heading - heading) } else { 0.0 };
        [heading_error, want_elevation - elevation]
    };
    let norm = |r: [f64; 2]| r[0].hypot(r[1]);
    // Of the pans equal to `pan` mod 2π, the one within the limits nearest `from`.
    let wrap_into_limits = |pan: f64, from: f64| {
        [pan, pan - std::f64::consts::TAU, pan + std::f64::consts::TAU]
            .into_iter()
            .filter(|p| pan_limits.contains(*p))
            .min_by(|a, b| (a - from).abs().total_cmp(&(b - from).abs()))
            .unwrap_or_else(|| pan_limits.clamp(pan))
    };

    let clamped = robot.clamp_joints(joints);
    let (mut pan, mut tilt) = (clamped.head_pan, clamped.head_tilt);
    let mut r = residual(pan, tilt);
    for _ in 0..50 {
        if norm(r) < 1e-13 {
            break;
        }
        let h = 1e-7;
        let (rp, rt) = (residual(pan + h, tilt), residual(pan, tilt + h));
        let jacobian = [[(rp[0] - r[0]) / h, (rt[0] - r[0]) / h], [(rp[1] - r[1]) / h, (rt[1] - r[1]) / h]];
        let det = jacobian[0][0] * jacobian[1][1] - jacobian[0][1] * jacobian[1][0];
        // Newton's step; where the Jacobian is singular, turn by the errors themselves.
        let step = if det.abs() > 1e-9 {
            [
                -(jacobian[1][1] * r[0] - jacobian[0][1] * r[1]) / det,
                -(-jacobian[1][0] * r[0] + jacobian[0][0] * r[1]) / det,
            ]
        } else {
            [r[0], r[1]]
        };
        let mut scale = 1.0;
        let mut improved = false;
        for _ in 0..20 {
            let next_pan = wrap_into_limits(pan + scale * step[0], pan);
            let next_tilt = tilt_limits.clamp(tilt + scale * step[1]);
            let next = residual(next_pan, next_tilt);
            if norm(next) < norm(r) {
                (pan, tilt, r) = (next_pan, next_tilt, next);
                improved = true;
                break;
            }
            scale *= 0.5;
        }
        if !improved {
            break;
        }
    }
    JointState { head_pan: pan, head_tilt: tilt, ..clamped }
}

/// The tilt (within the joint limits) at which the optical axis has elevation
/// `elevation` (rad, negative = below the horizon), at the pan and torso lift
/// of `joints`; found by bisection, the axis's elevation rising with the tilt.
pub fn tilt_for_elevation(
    placement: &CameraPlacement,
    robot: &RobotModel,
    joints: &JointState,
    elevation: f64,
) -> f64 {
    let limits = robot.head_tilt_limits();
    let axis_elevation = |tilt: f64| {
        let joints = JointState { head_tilt: tilt, ..*joints };
        let axis = placement.world_from_camera(robot, &BasePose::default(), &joints).rotation * Vector3::z();
        heading_and_elevation(&axis).1
    };
    let (mut lo, mut hi) = (limits.lower, limits.upper);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if axis_elevation(mid) < elevation {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_core::ArmJoints;

    fn axis_miss_distance(
        placement: &CameraPlacement,
        robot: &RobotModel,
        base: &BasePose,
        joints: &JointState,
        target: &Point3<f64>,
    ) -> f64 {
        let pose = placement.world_from_camera(robot, base, joints);
        let apex = Point3::from(pose.translation.vector);
        let axis = pose.rotation * Vector3::z();
        let d = target - apex;
        assert!(d.dot(&axis) > 0.0, "the target is in front");
        (d - axis * d.dot(&axis)).norm()
    }

    #[test]
    fn aiming_puts_the_target_on_the_optical_axis() {
        let robot = RobotModel::builtin_hsr();
        let base = BasePose::new(0.3, -0.2, 0.7);
        let start =
            JointState { arm: ArmJoints { lift: 0.2, ..ArmJoints::GO }, head_pan: 0.0, head_tilt: 0.0 };
        for target in [
            Point3::new(2.0, 1.0, 0.0),
            Point3::new(-1.5, -1.5, 0.0),
            Point3::new(0.3, -2.0, 1.5),
            Point3::new(1.2, 0.9, 0.0),
            // Just beyond the base's footprint, straight ahead and to the side.
            Point3::new(0.3 + 0.3 * 0.7f64.cos(), -0.2 + 0.3 * 0.7f64.sin(), 0.0),
            Point3::new(0.3 - 0.3 * 0.7f64.sin(), -0.2 + 0.3 * 0.7f64.cos(), 0.0),
        ] {
            for placement in [CameraPlacement::Robot, CameraPlacement::Planar { eye_height: 1.0 }] {
                let aimed = aim_at(&placement, &robot, &base, &start, &target);
                assert!(robot.head_pan_limits().contains(aimed.head_pan));
                assert_eq!(aimed.arm, start.arm);
                let miss = axis_miss_distance(&placement, &robot, &base, &aimed, &target);
                assert!(miss < 1e-9, "{placement:?} {target:?}: misses by {miss}");
            }
        }
    }

    #[test]
    fn unreachable_targets_saturate_at_the_joint_limits() {
        let robot = RobotModel::builtin_hsr();
        // Straight up: beyond the tilt's upper limit.
        let above = Point3::new(0.5, 0.0, 10.0);
        let aimed =
            aim_at(&CameraPlacement::Robot, &robot, &BasePose::default(), &JointState::default(), &above);
        assert_eq!(aimed.head_tilt, robot.head_tilt_limits().upper);
        assert!(aimed.head_pan.abs() < 0.1, "{}", aimed.head_pan);
    }

    #[test]
    fn the_tilt_for_an_elevation_tilts_the_axis_by_it() {
        let robot = RobotModel::builtin_hsr();
        let joints =
            JointState { arm: ArmJoints { lift: 0.4, ..ArmJoints::GO }, head_pan: 0.4, head_tilt: 0.0 };
        for placement in [CameraPlacement::Robot, CameraPlacement::Planar { eye_height: 0.5 }] {
            let tilt = tilt_for_elevation(&placement, &robot, &joints, -crate::PANNING_FLOOR_ANGLE);
            // The HSR's optical axis is parallel to the tilt link's x axis.
            assert!((tilt + crate::PANNING_FLOOR_ANGLE).abs() < 1e-12, "{tilt}");
        }
    }
}
