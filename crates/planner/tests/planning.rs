//! One planning call on exact fields: free space, known obstacles, failures, determinism.

mod common;

use common::{cluttered_room, first_collision, max_body_speeds, room_walls};
use sightline_core::{BasePose, JointState, RobotModel};
use sightline_planner::PlannerConfig;
use sightline_planner::{
    BaseState, BoxField, BoxFootprint, DistanceQuery, PlanError, PlanRequest, Planner, SampledField,
};

fn planner() -> Planner {
    Planner::new(PlannerConfig::default(), &RobotModel::builtin_hsr(), &JointState::default())
        .expect("default configuration is valid")
}

#[test]
fn free_space_plan_is_straight_smooth_and_within_limits() {
    let planner = planner();
    let field = BoxField::new(room_walls());
    // Diagonal in the world, along the base's heading: the straight line is the
    // optimum. (Sideways to the heading the per-axis limits of the base frame
    // make a gentle curve cheaper than a straight line: the optimiser uses the
    // lateral allowance to lower its accelerations.)
    let heading = 0.8f64.atan2(4.0);
    let start = BaseState::at_rest(BasePose::new(-2.0, 0.0, heading));
    let goal = BasePose::new(2.0, 0.8, heading);
    let plan = planner.plan(&field, &PlanRequest::new(3.0, start, goal)).expect("free space plans");
    let traj = &plan.trajectory;
    let distance = start.pose.distance_to(&goal);
    assert_eq!(traj.len(), (distance / 0.12 / 0.5).ceil() as usize + 1);
    assert_eq!(traj.len(), planner.horizon_intervals(&start.pose, &goal) + 1);
    assert!((traj.start_time() - 3.0).abs() < 1e-12);
    let first = traj.states()[0];
    assert!((first.pose.x - start.pose.x).abs() < 1e-3 && first.velocity_in_world.norm() < 1e-3);
    let end = traj.goal_state();
    assert!(planner.goal_reached(&end.pose, &goal), "{end:?}");
    assert!(end.velocity_in_world.norm() < 1e-3);

    let (dx, dy) = (goal.x - start.pose.x, goal.y - start.pose.y);
    let samples = (traj.duration() / 0.05) as usize;
    let mut max_acceleration: f64 = 0.0;
    for k in 0..=samples {
        let t = traj.start_time() + k as f64 * 0.05;
        let s = traj.state_at(t);
        let off_line = ((s.pose.x - start.pose.x) * dy - (s.pose.y - start.pose.y) * dx).abs() / distance;
        assert!(off_line < 1e-3, "{off_line} m off the straight line at t = {t}");
        assert!((s.pose.theta - heading).abs() < 1e-3);
        let dv = traj.state_at(t + 0.05).velocity_in_world - s.velocity_in_world;
        max_acceleration = max_acceleration.max(dv.fixed_rows::<2>(0).norm() / 0.05);
    }
    // Smooth: it speeds up and slows down over seconds, well within the base's 0.5 m/s².
    assert!(max_acceleration < 0.25, "max acceleration {max_acceleration} m/s²");
    let [vx, vy, w] = max_body_speeds(traj);
    let limits = planner.config().max_velocity;
    assert!(vx <= limits.x && vy <= limits.y && w <= limits.theta, "{vx} {vy} {w}");
    // It is not crawling either: it uses most of the allowed speed.
    assert!(vx > 0.8 * limits.x, "{vx}");
}

#[test]
fn turning_in_place_respects_the_turn_rate() {
    let planner = planner();
    let field = BoxField::new(room_walls());
    let start = BaseState::at_rest(BasePose::new(0.0, 0.0, 3.0));
    // The short way round is through ±π.
    let goal = BasePose::new(0.0, 0.0, -2.5);
    let plan = planner.plan(&field, &PlanRequest::new(0.0, start, goal)).expect("turning plans");
    let traj = &plan.trajectory;
    assert!(planner.goal_reached(&traj.goal_state().pose, &goal));
    assert!((traj.goal_state().pose.theta - (3.0 + (std::f64::consts::TAU - 5.5))).abs() < 0.01);
    let [vx, vy, w] = max_body_speeds(traj);
    assert!(vx < 1e-3 && vy < 1e-3 && w <= planner.config().max_velocity.theta, "{vx} {vy} {w}");
}

fn clutter_request() -> PlanRequest<'static> {
    PlanRequest::new(0.0, BaseState::at_rest(BasePose::new(-2.0, 0.0, 0.0)), BasePose::new(2.5, 0.0, 0.0))
}

#[test]
fn known_obstacles_are_avoided_when_checked_densely_against_the_exact_boxes() {
    let planner = planner();
    let field = cluttered_room();
    let request = clutter_request();
    let plan = planner.plan(&field, &request).expect("a way around exists");
    let traj = &plan.trajectory;
    assert_eq!(first_collision(traj, field.boxes(), planner.config()), None);
    assert!(planner.goal_reached(&traj.goal_state().pose, &request.goal));
    assert!(plan.cost < plan.initial_cost && plan.clearance > 0.0);
    // Around, not through: passing the box at x = 0 the base is well to one
    // side of it (box half-width 0.2 m plus a body sphere's 0.22 m).
    let beside: Vec<f64> = (0..=(traj.duration() / 0.05) as usize)
        .map(|k| traj.pose_at(k as f64 * 0.05))
        .filter(|p| p.x.abs() < 0.2)
        .map(|p| (p.y - 0.12).abs())
        .collect();
    assert!(!beside.is_empty() && beside.iter().all(|&d| d > 0.2 + 0.22), "{beside:?}");
    // The obstacle costs can push the GP a little past the soft limits, not far.
    let [vx, vy, w] = max_body_speeds(traj);
    let limits = planner.config().max_velocity;
    assert!(vx <= 1.1 * limits.x && vy <= 1.1 * limits.y && w <= 1.1 * limits.theta, "{vx} {vy} {w}");
}

#[test]
fn plans_on_a_grid_sampled_field_are_collision_free_on_the_exact_geometry() {
    let planner = planner();
    let exact = cluttered_room();
    // The map's resolution: 5 cm over the reference's 12.8 m workspace.
    let sampled = SampledField::sample(&exact, [-6.4, -6.4], 0.05, 257, 257, 3.0);
    let plan = planner.plan(&sampled, &clutter_request()).expect("a way around exists");
    assert_eq!(first_collision(&plan.trajectory, exact.boxes(), planner.config()), None);
}

#[test]
fn planning_is_deterministic_across_calls_and_threads() {
    let planner = planner();
    let field = cluttered_room();
    let first = planner.plan(&field, &clutter_request()).unwrap();
    let again = planner.plan(&field, &clutter_request()).unwrap();
    let elsewhere = std::thread::spawn({
        let (planner, field) = (planner.clone(), field.clone());
        move || planner.plan(&field, &clutter_request()).unwrap()
    })
    .join()
    .unwrap();
    assert_eq!(first, again);
    assert_eq!(first, elsewhere);
}

#[test]
fn start_or_goal_in_collision_is_reported() {
    let planner = planner();
    let field = cluttered_room();
    let inside = BasePose::new(0.0, 0.12, 0.0);
    let request = PlanRequest::new(0.0, BaseState::at_rest(inside), BasePose::new(2.5, 0.0, 0.0));
    assert!(
        matches!(planner.plan(&field, &request), Err(PlanError::StartInCollision { clearance }) if clearance < 0.0)
    );
    let request = PlanRequest { goal: inside, ..clutter_request() };
    assert!(
        matches!(planner.plan(&field, &request), Err(PlanError::GoalInCollision { clearance }) if clearance < 0.0)
    );
}

#[test]
fn a_wall_across_the_room_leaves_no_collision_free_plan() {
    let planner = planner();
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([0.0, 0.2], [0.1, 4.3]));
    let field = BoxField::new(boxes);
    let error = planner.plan(&field, &clutter_request()).unwrap_err();
    assert!(matches!(error, PlanError::NoCollisionFreePlan { clearance, .. } if clearance < 0.0), "{error}");
}

#[test]
fn an_exhausted_iteration_budget_is_not_converging() {
    let config = PlannerConfig { max_iterations: 2, ..PlannerConfig::default() };
    let planner = Planner::new(config, &RobotModel::builtin_hsr(), &JointState::default()).unwrap();
    let error = planner.plan(&cluttered_room(), &clutter_request()).unwrap_err();
    assert!(matches!(error, PlanError::NotConverged { iterations: 2, .. }), "{error}");
}

#[test]
fn invalid_configuration_and_requests_are_errors() {
    let bad = PlannerConfig { qc: 0.0, ..PlannerConfig::default() };
    assert!(matches!(
        Planner::new(bad, &RobotModel::builtin_hsr(), &JointState::default()),
        Err(PlanError::InvalidConfig(_))
    ));
    let bad = PlannerConfig { body_spheres: Vec::new(), ..PlannerConfig::default() };
    assert!(matches!(
        Planner::new(bad, &RobotModel::builtin_hsr(), &JointState::default()),
        Err(PlanError::InvalidConfig(_))
    ));
    let planner = planner();
    let request = PlanRequest { goal: BasePose::new(f64::NAN, 0.0, 0.0), ..clutter_request() };
    assert!(matches!(planner.plan(&cluttered_room(), &request), Err(PlanError::InvalidRequest(_))));
    let request = PlanRequest { intervals: Some(0), ..clutter_request() };
    assert!(matches!(planner.plan(&cluttered_room(), &request), Err(PlanError::InvalidRequest(_))));
}

#[test]
fn an_explicit_horizon_is_used() {
    let planner = planner();
    let request = PlanRequest { intervals: Some(39), ..clutter_request() };
    let plan = planner.plan(&BoxField::new(room_walls()), &request).unwrap();
    assert_eq!(plan.trajectory.len(), 40);
    assert!((plan.trajectory.duration() - 19.5).abs() < 1e-12);
}

#[test]
fn the_exact_field_and_the_independent_overlap_test_agree() {
    // The dense check above relies on `disc_overlaps_box`; pin it to the field.
    let field = cluttered_room();
    for i in 0..200 {
        for j in 0..200 {
            let (x, y) = (-3.0 + i as f64 * 0.03, -2.0 + j as f64 * 0.02);
            let d = field.distance(&nalgebra::Point3::new(x, y, 0.0));
            let overlaps = field.boxes().iter().any(|b| common::disc_overlaps_box(x, y, 0.22, b));
            if (d - 0.22).abs() > 1e-9 {
                assert_eq!(overlaps, d < 0.22, "({x}, {y}): d = {d}");
            }
        }
    }
}

#[test]
fn plans_on_the_voxel_maps_distance_field() {
    use sightline_core::world::Workspace;
    use sightline_mapping::{DistanceField, GridGeometry, HeightBand, VoxelMap};
    let workspace = Workspace::default();
    let map = VoxelMap::new(&workspace);
    let mut field = DistanceField::new(&GridGeometry::new(&workspace), HeightBand::default());
    field.rebuild(&map);
    let planner = planner();
    // Nothing observed yet: all free, the plan is straight.
    let plan = planner.plan(&field, &clutter_request()).expect("an empty map is free");
    assert!(plan.trajectory.states().iter().all(|s| s.pose.y.abs() < 1e-6));
    assert_eq!(plan.obstacle_cost_by_interval().iter().sum::<f64>(), 0.0);
    // Beyond the map's edge (6.4 m) the field reads blocked.
    let request = PlanRequest { goal: BasePose::new(7.0, 0.0, 0.0), ..clutter_request() };
    assert!(matches!(planner.plan(&field, &request), Err(PlanError::GoalInCollision { .. })));
}

/// Distances that are NaN beyond `x = broken` (a broken field), the clutter's elsewhere.
struct BrokenBeyond {
    field: BoxField,
    broken: f64,
}

impl DistanceQuery for BrokenBeyond {
    fn distance_and_gradient(&self, p: &nalgebra::Point3<f64>) -> (f64, nalgebra::Vector3<f64>) {
        if p.x > self.broken {
            (f64::NAN, nalgebra::Vector3::zeros())
        } else {
            self.field.distance_and_gradient(p)
        }
    }
}

#[test]
fn a_trajectorys_clearance_read_in_parallel_is_the_one_read_in_order() {
    let planner = planner();
    let field = cluttered_room();
    let plan = planner.plan(&field, &clutter_request()).expect("a way around exists");
    let trajectory = &plan.trajectory;
    let (start, end) = (trajectory.start_time(), trajectory.end_time());
    let broken = BrokenBeyond { field: field.clone(), broken: 1.0 };
    for from in [start - 1.0, start, start + 0.37, (start + end) / 2.0, end, end + 1.0] {
        for field in [&field as &dyn DistanceQuery, &broken] {
            let fast = planner.clearance(field, trajectory, from);
            let reference = planner.clearance_reference(field, trajectory, from);
            let bits = |c: sightline_planner::Clearance| (c.clearance.to_bits(), c.time.to_bits());
            assert_eq!(bits(fast), bits(reference), "from {from}");
        }
    }
    // Where the whole body reads NaN its clearance is unbounded (the spheres'
    // minimum passes over NaN): the broken field's worst is elsewhere.
    let (whole, cut) =
        (planner.clearance(&field, trajectory, start), planner.clearance(&broken, trajectory, start));
    assert!(whole.clearance.is_finite() && cut.clearance >= whole.clearance, "{whole:?} {cut:?}");
    assert!(trajectory.pose_at(cut.time).x < 1.0, "{cut:?}");
}
