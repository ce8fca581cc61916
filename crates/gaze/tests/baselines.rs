//! The three heuristic baselines on hand-made plans.

mod common;

use common::{context, room_workspace, straight_plan};
use nalgebra::{Point3, Vector3};
use sightline_core::{ArmJoints, BasePose, JointState, PinholeCamera, RobotModel};
use sightline_gaze::GazeConfig;
use sightline_gaze::{
    CameraPlacement, Constant, GazeController, HeadTarget, LookAhead, Observations, PANNING_FLOOR_ANGLE,
    Panning, Rig,
};

fn camera() -> PinholeCamera {
    PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0)
}
use sightline_mapping::GridGeometry;

#[test]
fn constant_never_moves() {
    let grid = GridGeometry::new(&room_workspace());
    let stamps = vec![0; grid.len()];
    let observations = Observations::new(grid, &stamps, 0);
    let robot = RobotModel::builtin_hsr();
    let head = HeadTarget { pan: 0.3, tilt: -0.4 };
    let mut gaze = Constant::new(head);
    let plan = straight_plan([-1.0, 0.5], 0.8, 0.1, 20, 0.8);
    for (n, joints) in [(0, 0.0, 0.0), (5, 1.2, -1.0), (19, -2.0, 0.3)].into_iter().map(|(n, pan, tilt)| {
        (n, JointState { arm: ArmJoints { lift: 0.2, ..ArmJoints::GO }, head_pan: pan, head_tilt: tilt })
    }) {
        let decision = gaze.decide(&context(observations, &robot, &plan, n, joints));
        assert_eq!(decision.target, head);
        assert!(decision.candidates.is_empty() && decision.chosen.is_none());
    }
}

#[test]
fn panning_steps_at_its_rate_and_reverses_at_its_limits() {
    let grid = GridGeometry::new(&room_workspace());
    let stamps = vec![0; grid.len()];
    let observations = Observations::new(grid, &stamps, 0);
    let robot = RobotModel::builtin_hsr();
    let config = GazeConfig::default();
    let mut gaze = Panning::from_config(
        &config,
        &Rig {
            robot: &robot,
            camera: &camera(),
            placement: CameraPlacement::Robot,
            initial: JointState::default(),
        },
    )
    .unwrap();
    let plan = straight_plan([0.0, 0.0], 0.0, 0.075, 60, 0.0);
    let [lo, hi] = config.panning_range;
    let step = config.panning_rate * config.period_s;
    assert!((step - 0.55).abs() < 1e-12);

    let mut joints = JointState::default();
    let mut pans = vec![0.0];
    for n in 0..40 {
        let decision = gaze.decide(&context(observations, &robot, &plan, n.min(59), joints));
        assert_eq!(decision.target.tilt, gaze.tilt());
        pans.push(decision.target.pan);
        joints.head_pan = decision.target.pan;
    }
    let (mut top, mut bottom, mut reversals) = (0, 0, 0);
    for w in pans.windows(3) {
        let (a, b, c) = (w[0], w[1], w[2]);
        assert!((lo..=hi).contains(&b), "pan {b} outside [{lo}, {hi}]");
        let d = b - a;
        // Full steps except for the one that stops on a limit.
        assert!((d.abs() - step).abs() < 1e-9 || b == lo || b == hi, "step {d} from {a} to {b}");
        if (c - b).signum() != d.signum() {
            reversals += 1;
            assert!(b == lo || b == hi, "reversed at {b}, not at a limit");
        }
        top += (b == hi) as usize;
        bottom += (b == lo) as usize;
    }
    assert!(top >= 2 && bottom >= 1 && reversals >= 3, "{pans:?}");
    assert_eq!(pans[1], step, "starts from the measured pan towards the upper limit");

    // The optical axis meets the floor at 30°, at any pan.
    for pan in [lo, 0.0, hi] {
        let joints = JointState::head(pan, gaze.tilt());
        let axis = robot.world_from_camera(&BasePose::default(), &joints).rotation * Vector3::z();
        assert!((axis.z.asin() + PANNING_FLOOR_ANGLE).abs() < 1e-9, "{axis:?}");
    }
}

/// The distance from a point to the camera's optical axis (a ray).
fn miss_distance(robot: &RobotModel, base: &BasePose, joints: &JointState, target: &Point3<f64>) -> f64 {
    let pose = robot.world_from_camera(base, joints);
    let axis = pose.rotation * Vector3::z();
    let d = target - Point3::from(pose.translation.vector);
    assert!(d.dot(&axis) > 0.0, "target behind the camera");
    (d - axis * d.dot(&axis)).norm()
}

#[test]
fn look_ahead_aims_at_the_planned_position_four_steps_ahead_on_the_floor() {
    let grid = GridGeometry::new(&room_workspace());
    let stamps = vec![0; grid.len()];
    let observations = Observations::new(grid, &stamps, 0);
    let robot = RobotModel::builtin_hsr();
    let mut gaze = LookAhead::new(GazeConfig::default().look_ahead_s, CameraPlacement::Robot).unwrap();
    // An L-shaped plan: 8 states along +x, then 6 along +y, heading +x throughout.
    let mut plan = straight_plan([-1.0, -1.0], 0.0, 0.25, 8, 0.0);
    let corner = plan[7];
    plan.extend(straight_plan([corner.x, corner.y + 0.3], std::f64::consts::FRAC_PI_2, 0.3, 6, 0.0));
    let last = plan.len() - 1;

    for (current, expected) in [(0, 4), (5, 9), (10, last), (last, last)] {
        let joints =
            JointState { arm: ArmJoints { lift: 0.1, ..ArmJoints::GO }, head_pan: 0.1, head_tilt: -0.2 };
        let ctx = context(observations, &robot, &plan, current, joints);
        assert_eq!(gaze.target_index(&ctx), Some(expected));
        let decision = gaze.decide(&ctx);
        let aimed = JointState { head_pan: decision.target.pan, head_tilt: decision.target.tilt, ..joints };
        let target = Point3::new(plan[expected].x, plan[expected].y, 0.0);
        if current == last {
            // The robot stands on its target: it looks as low as it can.
            assert_eq!(
                decision.target,
                HeadTarget { pan: joints.head_pan, tilt: robot.head_tilt_limits().lower }
            );
            continue;
        }
        let miss = miss_distance(&robot, &ctx.base, &aimed, &target);
        assert!(miss < 1e-6, "current {current}: the axis misses plan[{expected}] by {miss} m");
    }

    // No plan: hold the head.
    let joints = JointState::head(0.4, -0.1);
    let decision = gaze.decide(&context(observations, &robot, &[], 0, joints));
    assert_eq!(decision.target, HeadTarget { pan: 0.4, tilt: -0.1 });
}
