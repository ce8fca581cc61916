//! Whole-body plans (base and arm, 8 DoF) on exact 3D fields, checked against
//! the robot's own collision shapes.
//!
//! The overhang scene, designed before it was run: a table top (0.6 × 1.0 m,
//! 0.70–0.74 m high, no legs, so the ground under it is free) with its near
//! edge at x = 1.7, and a 0.3 m box, 0.5 m tall, on the straight line 0.65 m
//! ahead of the start. The robot starts at the origin with the arm stowed and
//! is to end at x = 1.3 facing the table, the lift at 0.56 m and the arm
//! straight out, which puts the hand about 0.15 m above the table top, over
//! it. The base has to go round the box (or the box is in its path) while the
//! arm rises and reaches out over the top without touching it: the base-only
//! planner's column field would see the table top as a wall from the floor up
//! and could not put the base under the reach.

use nalgebra::{Isometry3, Point3, Vector3};
use sightline_core::{ArmJoints, BasePose, CollisionShape, JointState, RobotModel};
use sightline_planner::{
    ArmRequest, ArmState, BaseState, BoxFootprint, Cuboid, CuboidField, DistanceQuery, PlanRequest, Planner,
    PlannerConfig, Trajectory,
};

fn overhang() -> CuboidField {
    let table_top =
        Cuboid { footprint: BoxFootprint::axis_aligned([2.0, 0.0], [0.3, 0.5]), bottom: 0.70, top: 0.74 };
    let crate_on_the_line =
        Cuboid { footprint: BoxFootprint::axis_aligned([0.65, 0.0], [0.15, 0.15]), bottom: 0.0, top: 0.5 };
    CuboidField::new(vec![table_top, crate_on_the_line])
}

const REACH_OUT: ArmJoints =
    ArmJoints { lift: 0.56, flex: -1.57, roll: 0.0, wrist_flex: 0.0, wrist_roll: 0.0 };

fn request() -> PlanRequest<'static> {
    PlanRequest {
        arm: Some(ArmRequest { start: ArmState::at_rest(ArmJoints::GO), goal: REACH_OUT }),
        ..PlanRequest::new(
            0.0,
            BaseState::at_rest(BasePose::new(0.0, 0.0, 0.0)),
            BasePose::new(1.3, 0.0, 0.0),
        )
    }
}

/// `shape` grown by `margin` (a superset of its dilation by `margin`).
fn grown(shape: &CollisionShape, margin: f64) -> CollisionShape {
    match *shape {
        CollisionShape::Box { half_extents } => {
            CollisionShape::Box { half_extents: half_extents.add_scalar(margin) }
        }
        CollisionShape::Cylinder { radius, half_height } => {
            CollisionShape::Cylinder { radius: radius + margin, half_height: half_height + margin }
        }
        CollisionShape::Capsule { radius, half_height } => {
            CollisionShape::Capsule { radius: radius + margin, half_height }
        }
        CollisionShape::Sphere { radius } => CollisionShape::Sphere { radius: radius + margin },
    }
}

/// Whether the shape at `world_from_shape` may touch a cuboid of `field`:
/// conservative, never a miss. Every point of the shape is within h√3/2 of a
/// point of an h lattice inside the shape grown by that much, so the shape is
/// clear if each such lattice point is farther than h√3/2 from every cuboid.
fn may_touch(shape: &CollisionShape, world_from_shape: &Isometry3<f64>, field: &CuboidField) -> bool {
    let reach = shape.bounding_radius();
    if field.distance(&(world_from_shape * Point3::origin())) > reach {
        return false;
    }
    let h = 0.01;
    let margin = h * 3f64.sqrt() / 2.0;
    let cover = grown(shape, margin);
    let n = ((reach + margin) / h).ceil() as i32;
    for i in -n..=n {
        for j in -n..=n {
            for k in -n..=n {
                let local = Point3::from(Vector3::new(f64::from(i), f64::from(j), f64::from(k)) * h);
                if cover.contains_local_point(&local) && field.distance(&(world_from_shape * local)) <= margin
                {
                    return true;
                }
            }
        }
    }
    false
}

/// The first time (every 10 ms) at which one of the robot's collision shapes,
/// at the trajectory's base pose and arm joints (stopped at their ranges, as
/// the simulator does), may touch a cuboid; and that shape's name.
fn first_contact(robot: &RobotModel, trajectory: &Trajectory, field: &CuboidField) -> Option<(f64, String)> {
    let samples = (trajectory.duration() / 0.01).ceil() as usize;
    for k in 0..=samples {
        let time = (trajectory.start_time() + k as f64 * 0.01).min(trajectory.end_time());
        let arm = trajectory.arm_at(time).expect("a whole-body trajectory").joints;
        let joints = robot.clamp_joints(&JointState { arm, ..JointState::default() });
        let world_from_base = trajectory.pose_at(time).world_from_base();
        for (collision, base_from_shape) in robot.collisions().iter().zip(robot.base_from_collisions(&joints))
        {
            if may_touch(&collision.shape, &(world_from_base * base_from_shape), field) {
                return Some((time, collision.name.clone()));
            }
        }
    }
    None
}

#[test]
fn the_overhang_is_designed_as_its_header_says() {
    let robot = RobotModel::builtin_hsr();
    let joints = JointState { arm: REACH_OUT, ..JointState::default() };
    let hand = robot.base_from_links(&joints)[robot.link_index("hand_palm_link").unwrap()];
    let hand = BasePose::new(1.3, 0.0, 0.0).world_from_base() * Point3::from(hand.translation.vector);
    let table_top = overhang().cuboids()[0];
    let (across, _) = table_top.footprint.signed_distance(hand.x, hand.y);
    assert!(across < -0.1, "the hand is over the table top, 10 cm inside its edge: {hand}");
    assert!((hand.z - table_top.top - 0.15).abs() < 0.02, "and about 0.15 m above it: {hand}");
}

#[test]
fn a_whole_body_plan_reaches_over_the_overhang_without_touching_it() {
    let robot = RobotModel::builtin_hsr();
    let config = PlannerConfig::default();
    let planner = Planner::new(config.clone(), &robot, &JointState::default()).unwrap();
    let field = overhang();
    let request = request();
    let plan = planner.plan(&field, &request).expect("the overhang plans");
    let trajectory = &plan.trajectory;
    let arm = trajectory.arm_states().expect("a whole-body plan moves the arm");
    assert_eq!(arm.len(), trajectory.len());
    assert_eq!(plan.goal_arm, Some(REACH_OUT));

    let end = trajectory.goal_state();
    let end_arm = arm.last().unwrap();
    assert!(
        planner.whole_body_goal_reached(&end.pose, &end_arm.joints, &request.goal, &REACH_OUT),
        "{end:?} {end_arm:?}"
    );
    assert!(end.velocity_in_world.norm() < 1e-3 && end_arm.velocity.iter().all(|v| v.abs() < 1e-3));

    // Within the joints' ranges, densely; and within the planner's speed
    // limits but for what their soft cost lets through (5 %), well under the
    // URDF's speeds, which the simulator holds the joints to.
    let limits = robot.arm_limits();
    let samples = (trajectory.duration() / 0.05) as usize;
    let mut fastest = [0.0f64; 5];
    for k in 0..=samples {
        let time = k as f64 * 0.05;
        let at = trajectory.arm_at(time).unwrap();
        for (j, q) in at.joints.to_array().into_iter().enumerate() {
            assert!(
                q >= limits[j].lower - 0.01 && q <= limits[j].upper + 0.01,
                "joint {j} at {q}, t = {time}"
            );
            fastest[j] = fastest[j].max(at.velocity[j].abs() / config.max_arm_velocity[j]);
        }
    }
    eprintln!(
        "overhang: {} support states, {} iterations, cost {:.1} -> {:.3}, sphere clearance {:.3} m, from {:?}, \
         fastest share of the arm's limits {fastest:.3?}",
        trajectory.len(),
        plan.iterations,
        plan.initial_cost,
        plan.cost,
        plan.clearance,
        plan.initial
    );
    assert!(fastest.iter().all(|&f| f <= 1.05), "fastest share of each joint's limit {fastest:?}");

    // No part of the robot touches the table or the box (its URDF shapes, not the planner's spheres).
    assert_eq!(first_contact(&robot, trajectory, &field), None);
    assert!(plan.clearance >= 0.0, "{}", plan.clearance);
}

#[test]
fn a_whole_body_plan_is_the_same_bits_every_time() {
    let planner =
        Planner::new(PlannerConfig::default(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap();
    let (field, request) = (overhang(), request());
    let first = planner.plan(&field, &request).unwrap();
    assert_eq!(planner.plan(&field, &request).unwrap(), first);
}

#[test]
fn a_whole_body_goal_in_the_table_is_refused() {
    let planner =
        Planner::new(PlannerConfig::default(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap();
    // The lift down with the arm out: the hand in the table top's edge.
    let into_the_table = ArmJoints { lift: 0.36, ..REACH_OUT };
    let into = PlanRequest {
        arm: Some(ArmRequest { start: ArmState::at_rest(ArmJoints::GO), goal: into_the_table }),
        ..request()
    };
    let error = planner.plan(&overhang(), &into).unwrap_err();
    assert!(matches!(error, sightline_planner::PlanError::GoalInCollision { .. }), "{error}");
    let nan = PlanRequest {
        arm: Some(ArmRequest {
            start: ArmState::at_rest(ArmJoints::GO),
            goal: ArmJoints { flex: f64::NAN, ..REACH_OUT },
        }),
        ..request()
    };
    assert!(matches!(planner.plan(&overhang(), &nan), Err(sightline_planner::PlanError::InvalidRequest(_))));
}

#[test]
fn bad_whole_body_options_are_named() {
    use sightline_planner::{PlanError, PlannerOptions};
    let robot = RobotModel::builtin_hsr();
    let field_of = |options: PlannerOptions| match Planner::with_options(
        PlannerConfig::default(),
        options,
        &robot,
        &JointState::default(),
    ) {
        Err(PlanError::InvalidConfig(e)) => e.field,
        other => panic!("{other:?}"),
    };
    let default = PlannerOptions::default;
    assert_eq!(field_of(PlannerOptions { joint_limit_sigma: 0.0, ..default() }), "options.joint_limit_sigma");
    assert_eq!(
        field_of(PlannerOptions { arm_velocity_limit_sigma: f64::NAN, ..default() }),
        "options.arm_velocity_limit_sigma"
    );
    assert_eq!(
        field_of(PlannerOptions { joint_limit_margin: -0.1, ..default() }),
        "options.joint_limit_margin"
    );
    let unknown = PlannerConfig {
        arm_spheres: vec![sightline_planner::BodySphere {
            link: "forearm".into(),
            centre: [0.0; 3],
            radius: 0.1,
        }],
        ..PlannerConfig::default()
    };
    let error = Planner::new(unknown, &robot, &JointState::default()).unwrap_err();
    assert!(matches!(&error, PlanError::InvalidConfig(e) if e.field == "arm_spheres[0].link"), "{error:?}");
}

#[test]
fn a_whole_body_replan_warm_starts_from_the_old_plan_and_its_arm() {
    let robot = RobotModel::builtin_hsr();
    let planner = Planner::new(PlannerConfig::default(), &robot, &JointState::default()).unwrap();
    let field = overhang();
    let old = planner.plan(&field, &request()).unwrap();
    // 3 s in, from where the old plan has the base and the arm.
    let time = 3.0;
    let (state, arm) = (old.trajectory.state_at(time), old.trajectory.arm_at(time).unwrap());
    let replan = PlanRequest {
        time,
        start: state,
        arm: Some(ArmRequest { start: arm, goal: REACH_OUT }),
        warm_start: Some(&old.trajectory),
        ..request()
    };
    let plan = planner.plan(&field, &replan).expect("the replan plans");
    assert_eq!(plan.initial, sightline_planner::InitialPath::WarmStart);
    let first = plan.trajectory.arm_states().unwrap()[0];
    for (q, q0) in first.joints.to_array().iter().zip(arm.joints.to_array()) {
        assert!((q - q0).abs() < 1e-3, "the replan starts where the arm is: {first:?} vs {arm:?}");
    }
    assert_eq!(first_contact(&robot, &plan.trajectory, &field), None);
    // Its obstacle cost per interval is the whole body's (the arm's spheres
    // counted), on the field it was planned on.
    let costs = planner.obstacle_cost_by_interval(&field, &plan.trajectory);
    assert_eq!(costs, plan.obstacle_cost_by_interval());
    let held = Trajectory::new(time, plan.trajectory.support_dt(), plan.trajectory.states().to_vec());
    assert_ne!(planner.obstacle_cost_by_interval(&field, &held), costs, "the base-only body costs otherwise");
}

#[test]
fn a_whole_body_plan_follows_a_guide_with_its_arm() {
    let robot = RobotModel::builtin_hsr();
    let planner = Planner::new(PlannerConfig::default(), &robot, &JointState::default()).unwrap();
    let field = overhang();
    // Round the crate's left, as the guide search would go.
    let guide = [[0.0, 0.0], [0.65, 0.55], [1.3, 0.0]];
    let request = PlanRequest { guide: Some(&guide), guide_first: true, ..request() };
    let plan = planner.plan(&field, &request).expect("the guided plan plans");
    assert_eq!(plan.initial, sightline_planner::InitialPath::Guide);
    let end = plan.trajectory.arm_states().unwrap().last().copied().unwrap();
    let goal = plan.trajectory.goal_state();
    assert!(planner.whole_body_goal_reached(&goal.pose, &end.joints, &request.goal, &REACH_OUT));
    assert_eq!(first_contact(&robot, &plan.trajectory, &field), None);
}

/// The hardware experiment's situation at the planner's level, designed
/// before it was run: the same table top moved to x = 3.2 (near edge 2.9)
/// and the whole-body goal 2.5 m ahead (base at x = 2.5, arm reaching out
/// over the top). 4 s in, when the robot has come a few tenths of a metre, a
/// case of 0.5 × 0.4 × 0.6 m appears on the straight line with its near face
/// at x = 1.05, and stays. The robot follows its plan exactly, checked every
/// 0.2 s (the reference's whole-body rate).
#[test]
fn a_whole_body_receding_horizon_goes_round_a_case_put_in_its_way() {
    use sightline_planner::{RecedingHorizon, ReplanReason, Update};
    let robot = RobotModel::builtin_hsr();
    let planner = Planner::new(PlannerConfig::default(), &robot, &JointState::default()).unwrap();
    let table_top =
        Cuboid { footprint: BoxFootprint::axis_aligned([3.2, 0.0], [0.3, 0.5]), bottom: 0.70, top: 0.74 };
    let case =
        Cuboid { footprint: BoxFootprint::axis_aligned([1.3, 0.0], [0.25, 0.2]), bottom: 0.0, top: 0.6 };
    let (before, after) = (CuboidField::new(vec![table_top]), CuboidField::new(vec![table_top, case]));
    let goal = BasePose::new(2.5, 0.0, 0.0);
    let mut horizon = RecedingHorizon::new(planner, goal).with_arm_goal(REACH_OUT);
    let (mut state, mut arm) =
        (BaseState::at_rest(BasePose::new(0.0, 0.0, 0.0)), ArmState::at_rest(ArmJoints::GO));
    let mut replans_for_the_case = 0;
    let mut time = 0.0;
    let reached = loop {
        assert!(time < 90.0, "no goal in 90 s");
        let field = if time >= 4.0 { &after } else { &before };
        match horizon.update_whole_body(time, &state, &arm, field) {
            Update::GoalReached => break time,
            Update::Replanned { reason, .. } if time >= 4.0 && reason != ReplanReason::NoPlan => {
                replans_for_the_case += 1
            }
            Update::Failed { reason, error } => panic!("t = {time}: {reason:?}: {error}"),
            _ => {}
        }
        let trajectory = horizon.trajectory().expect("a plan after a successful check");
        for _ in 0..4 {
            time += 0.05;
            (state, arm) = (trajectory.state_at(time), trajectory.arm_at(time).unwrap());
            let joints = robot.clamp_joints(&JointState { arm: arm.joints, ..JointState::default() });
            let world_from_base = state.pose.world_from_base();
            let field = if time >= 4.0 { &after } else { &before };
            for (collision, base_from_shape) in
                robot.collisions().iter().zip(robot.base_from_collisions(&joints))
            {
                assert!(
                    !may_touch(&collision.shape, &(world_from_base * base_from_shape), field),
                    "{} may touch at t = {time}",
                    collision.name
                );
            }
        }
    };
    eprintln!(
        "whole-body receding horizon: goal at {reached:.1} s, {replans_for_the_case} replans for the case"
    );
    assert!(replans_for_the_case >= 1, "the case put in the way is noticed");
}
