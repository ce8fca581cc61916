//! The planner that gets through (#14): with the room fully known it crosses
//! the corridor's bend and backs out of the dead end's pocket, where GPMP2
//! from a straight line cannot; in the closed loop, with the map built from
//! the camera, the optimised head reaches both goals; a goal walled off in the
//! known map ends the episode `unreachable`, not `timeout`; with the body on
//! the 3D field (#13) the robot passes under an overhang it clears.

use std::sync::atomic::AtomicBool;

use rayon::prelude::*;
use sightline_core::world::{Obstacle, Shape};
use sightline_core::{JointState, RobotModel};
use sightline_gaze::GazeMethod;
use sightline_planner::{BaseState, BoxField, BoxFootprint, PlanRequest, Planner, RecedingHorizon, Update};
use sightline_runner::{NoObserver, Outcome, RunOptions, Summary, run_episode};
use sightline_scene::Scene;
use sightline_tests::scene_path;

/// The exact ground field of a scene's boxes (room walls included).
fn known_field(obstacles: &[Obstacle]) -> BoxField {
    BoxField::new(
        obstacles
            .iter()
            .map(|o| match o.shape {
                Shape::Box { half_extents } => BoxFootprint {
                    centre: [o.centre[0], o.centre[1]],
                    half_extents: [half_extents[0], half_extents[1]],
                    yaw: o.yaw,
                },
                Shape::Cylinder { .. } => panic!("{}: these scenes are made of boxes", o.name),
            })
            .collect(),
    )
}

/// Drives the receding horizon on the known field, the base following its
/// plan exactly; returns the time the goal was reached, or why not.
fn drive_known(scene: &str) -> Result<f64, String> {
    let loaded = Scene::load(&scene_path(scene)).unwrap();
    let scene = &loaded.scene;
    let field = known_field(&scene.all_obstacles());
    let planner =
        Planner::new(scene.planner.clone(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap();
    let mut horizon = RecedingHorizon::new(planner.clone(), scene.robot.goal);
    let mut state = BaseState::at_rest(scene.robot.start);
    let dt = 1.0 / scene.planner.replan_hz;
    let checks = (scene.time_limit_s / dt) as usize;
    for k in 0..checks {
        let time = k as f64 * dt;
        match horizon.update(time, &state, &field) {
            Update::GoalReached => return Ok(time),
            Update::Failed { error, .. } => return Err(format!("failed at t = {time:.1} s: {error}")),
            Update::Kept | Update::Replanned { .. } => {}
        }
        state = horizon.trajectory().expect("a plan").state_at(time + dt);
        let clearance = planner.pose_clearance(&field, &state.pose);
        if clearance < 0.0 {
            return Err(format!("collided at t = {:.1} s at {:?}", time + dt, state.pose));
        }
    }
    Err(format!("timed out at {:?}", state.pose))
}

/// GPMP2 from the straight line alone (no guide, no warm start), on the known field.
fn straight_line_plan_fails(scene: &str) -> bool {
    let loaded = Scene::load(&scene_path(scene)).unwrap();
    let scene = &loaded.scene;
    let field = known_field(&scene.all_obstacles());
    let planner =
        Planner::new(scene.planner.clone(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap();
    let request = PlanRequest::new(0.0, BaseState::at_rest(scene.robot.start), scene.robot.goal);
    planner.plan(&field, &request).is_err()
}

#[test]
fn with_the_room_known_the_planner_gets_through_where_the_straight_line_does_not() {
    for scene in ["corridor.ron", "dead_end.ron"] {
        assert!(straight_line_plan_fails(scene), "{scene}: the straight line already gets through");
        let reached = drive_known(scene).unwrap_or_else(|why| panic!("{scene}: {why}"));
        println!("{scene}: known map, goal at t = {reached:.1} s");
    }
}

fn run_seed(scene: &str, method: GazeMethod, seed: u64) -> Summary {
    let loaded = Scene::load(&scene_path(scene)).unwrap();
    let options = RunOptions { method: Some(method), seed: Some(seed) };
    run_episode(&loaded, &options, &mut NoObserver, &AtomicBool::new(false), &mut |_| {}).unwrap()
}

#[test]
fn in_the_closed_loop_the_optimised_head_reaches_both_goals_over_four_seeds() {
    let tasks: Vec<(&str, u64)> = ["corridor.ron", "dead_end.ron"]
        .into_iter()
        .flat_map(|s| (1..=4).map(move |seed| (s, seed)))
        .collect();
    let runs: Vec<Summary> =
        tasks.into_par_iter().map(|(scene, seed)| run_seed(scene, GazeMethod::Optimised, seed)).collect();
    for run in &runs {
        println!("{}", run.human());
    }
    assert!(runs.iter().all(|s| s.success), "{:#?}", runs.iter().map(Summary::human).collect::<Vec<_>>());
}

/// The goal stands inside a closed ring of walls 2 m high.
const WALLED_OFF: &str = r#"(
    time_limit_s: 170.0,
    obstacles: [
        (name: "ring_west", shape: Box(half_extents: (0.05, 1.0, 1.0)), centre: (1.0, 0.0, 1.0)),
        (name: "ring_east", shape: Box(half_extents: (0.05, 1.0, 1.0)), centre: (3.0, 0.0, 1.0)),
        (name: "ring_north", shape: Box(half_extents: (1.05, 0.05, 1.0)), centre: (2.0, 1.0, 1.0)),
        (name: "ring_south", shape: Box(half_extents: (1.05, 0.05, 1.0)), centre: (2.0, -1.0, 1.0)),
    ],
    robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: 2.0, y: 0.0, theta: 0.0), head_tilt: -0.3),
)"#;

#[test]
fn a_goal_walled_off_in_the_known_map_has_no_route_and_costs_no_optimisation() {
    let loaded = Scene::load_str(WALLED_OFF, std::path::Path::new("walled_off.ron")).unwrap();
    let scene = &loaded.scene;
    let field = known_field(&scene.all_obstacles());
    let mut horizon = RecedingHorizon::new(
        Planner::new(scene.planner.clone(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap(),
        scene.robot.goal,
    );
    let state = BaseState::at_rest(scene.robot.start);
    for k in 0..3 {
        let update = horizon.update(k as f64 * 0.1, &state, &field);
        assert!(
            matches!(update, Update::Failed { error: sightline_planner::PlanError::NoRoute, .. }),
            "{update:?}"
        );
        assert!(horizon.plan().is_none() && horizon.guide().is_none());
    }
}

#[test]
fn in_the_closed_loop_a_walled_off_goal_ends_unreachable_not_timeout() {
    let loaded = Scene::load_str(WALLED_OFF, std::path::Path::new("walled_off.ron")).unwrap();
    let scene = &loaded.scene;
    let summary =
        run_episode(&loaded, &RunOptions::default(), &mut NoObserver, &AtomicBool::new(false), &mut |_| {})
            .unwrap();
    println!("{}", summary.human());
    // Unknown space is free: the robot goes to look round the ring until the
    // map closes it, then stops and waits out the patience.
    assert_eq!(summary.outcome, Outcome::Unreachable, "{}", summary.human());
    assert!(summary.collisions.is_empty());
    assert!(summary.sim_time_s < scene.time_limit_s);
    let patience_checks = scene.planner.guide.unreachable_patience_s * scene.planner.replan_hz;
    assert!(summary.planner.failures as f64 >= patience_checks - 1.0, "{:?}", summary.planner);
}

/// The underpass (#13): the only gap in a wall across the room is bridged by
/// a shelf board at 1.30 m, above the body. With the spheres on the 3D field
/// the robot drives under it to the goal; on the 2D ground band (0.05–1.5 m)
/// the board walls the gap off once the level camera has seen it. Both read
/// the same frames (the constant head, level, sees the board from the start).
#[test]
fn under_a_board_the_body_clears_the_volume_field_gets_through_and_the_ground_band_does_not() {
    use sightline_planner::ObstacleField;
    let run = |field: ObstacleField| {
        let mut loaded = Scene::load(&scene_path("underpass.ron")).unwrap();
        loaded.scene.planner.obstacle_field = field;
        // The volume run reaches the goal at 41 s; the ground run has no route by design.
        loaded.scene.time_limit_s = 60.0;
        let options = RunOptions { method: Some(GazeMethod::Constant), seed: None };
        run_episode(&loaded, &options, &mut NoObserver, &AtomicBool::new(false), &mut |_| {}).unwrap()
    };
    let (ground, volume) = rayon::join(|| run(ObstacleField::Ground), || run(ObstacleField::Volume));
    assert_eq!(volume.outcome, Outcome::Goal, "volume: {volume:?}");
    assert!(volume.collisions.is_empty(), "volume: {:?}", volume.collisions);
    assert!(volume.final_pose.x > 2.9, "through the gap at x = 0.6: {:?}", volume.final_pose);
    assert_ne!(ground.outcome, Outcome::Goal, "ground: {ground:?}");
    assert!(
        ground.final_pose.x < 0.5,
        "the ground band's robot stays west of the wall: {:?}",
        ground.final_pose
    );
    assert!(ground.collisions.is_empty(), "ground: {:?}", ground.collisions);
}
