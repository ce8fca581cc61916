//! The receding-horizon check: keeping, replanning, failing, and a closed loop with the tracking controller.

mod common;

use common::{cluttered_room, first_collision, room_walls};
use nalgebra::{Point3, Vector3};
use sightline_core::{BasePose, JointState, RobotModel};
use sightline_planner::PlannerConfig;
use sightline_planner::{
    BaseState, BoxField, BoxFootprint, PlanError, Planner, PlannerOptions, RecedingHorizon, ReplanReason,
    TrackingGains, Trajectory, Update, track,
};

const START: BasePose = BasePose::new(-2.0, 0.0, 0.0);
const GOAL: BasePose = BasePose::new(2.5, 0.3, 0.0);

fn receding() -> RecedingHorizon {
    RecedingHorizon::new(
        Planner::new(PlannerConfig::default(), &RobotModel::builtin_hsr(), &JointState::default()).unwrap(),
        GOAL,
    )
}

/// The state a perfectly tracking base would have at `time`.
fn on_plan(traj: &Trajectory, time: f64) -> BaseState {
    traj.state_at(time)
}

#[test]
fn an_unchanged_field_keeps_the_plan_while_the_base_tracks_it() {
    let mut rh = receding();
    let field = BoxField::new(room_walls());
    let update = rh.update(0.0, &BaseState::at_rest(START), &field);
    assert!(matches!(update, Update::Replanned { reason: ReplanReason::NoPlan, .. }), "{update:?}");
    let planned = rh.trajectory().unwrap().clone();
    for k in 1..=100 {
        let t = k as f64 * 0.1;
        assert_eq!(rh.update(t, &on_plan(&planned, t), &field), Update::Kept, "at t = {t}");
    }
    assert_eq!(rh.trajectory(), Some(&planned));
}

#[test]
fn an_obstacle_appearing_on_the_plan_triggers_a_replan_that_avoids_it() {
    let mut rh = receding();
    let free = BoxField::new(room_walls());
    rh.update(0.0, &BaseState::at_rest(START), &free);
    let old = rh.trajectory().unwrap().clone();
    let t = 5.0;
    assert_eq!(rh.update(t, &on_plan(&old, t), &free), Update::Kept);

    // A box appears on the plan, 2 m ahead of where the base will be.
    let ahead = old.pose_at(t + 2.0 / 0.12);
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([ahead.x, ahead.y + 0.05], [0.2, 0.2]));
    let changed = BoxField::new(boxes);
    assert!(first_collision(&old, changed.boxes(), rh.planner().config()).is_some());
    let state = on_plan(&old, t + 0.1);
    let update = rh.update(t + 0.1, &state, &changed);
    assert!(
        matches!(update, Update::Replanned { reason: ReplanReason::CostRose { planned, now }, .. } if now > planned),
        "{update:?}"
    );
    let new = rh.trajectory().unwrap().clone();
    assert!((new.start_time() - (t + 0.1)).abs() < 1e-12);
    let first = new.states()[0];
    assert!(first.pose.distance_to(&state.pose) < 1e-3);
    assert!((first.velocity_in_world - state.velocity_in_world).norm() < 1e-3);
    assert_eq!(first_collision(&new, changed.boxes(), rh.planner().config()), None);
    // And the new plan stands on the field it was made for.
    assert_eq!(rh.update(t + 0.2, &on_plan(&new, t + 0.2), &changed), Update::Kept);
}

#[test]
fn a_collision_on_the_updated_field_replans_even_when_the_cost_did_not_rise() {
    // With the cost check switched off, the collision check alone must catch the box.
    let options = PlannerOptions { cost_rise_tolerance: f64::INFINITY, ..PlannerOptions::default() };
    let mut rh = RecedingHorizon::new(
        Planner::with_options(
            PlannerConfig::default(),
            options,
            &RobotModel::builtin_hsr(),
            &JointState::default(),
        )
        .unwrap(),
        GOAL,
    );
    rh.update(0.0, &BaseState::at_rest(START), &BoxField::new(room_walls()));
    let plan = rh.trajectory().unwrap().clone();
    let ahead = plan.pose_at(15.0);
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([ahead.x, ahead.y], [0.1, 0.1]));
    let field = BoxField::new(boxes);
    let update = rh.update(1.0, &on_plan(&plan, 1.0), &field);
    assert!(
        matches!(update, Update::Replanned { reason: ReplanReason::Collision(c), .. } if c.clearance < 0.0 && c.time > 1.0),
        "{update:?}"
    );
    assert_eq!(first_collision(rh.trajectory().unwrap(), field.boxes(), rh.planner().config()), None);
}

#[test]
fn falling_behind_the_plan_or_outliving_it_replans() {
    let mut rh = receding();
    let field = BoxField::new(room_walls());
    rh.update(0.0, &BaseState::at_rest(START), &field);
    let plan = rh.trajectory().unwrap().clone();
    let mut behind = on_plan(&plan, 8.0);
    behind.pose.x -= 0.3;
    let update = rh.update(8.0, &behind, &field);
    assert!(matches!(update, Update::Replanned { reason: ReplanReason::OffSchedule, .. }), "{update:?}");
    let plan = rh.trajectory().unwrap().clone();
    let late = plan.end_time() + 1.0;
    let update = rh.update(late, &BaseState::at_rest(BasePose::new(1.0, 0.0, 0.0)), &field);
    assert!(matches!(update, Update::Replanned { reason: ReplanReason::Expired, .. }), "{update:?}");
}

#[test]
fn a_failed_replan_drops_the_plan_until_a_later_check_succeeds() {
    let mut rh = receding();
    let free = BoxField::new(room_walls());
    rh.update(0.0, &BaseState::at_rest(START), &free);
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([START.x + 0.1, START.y], [0.1, 0.1]));
    let blocked = BoxField::new(boxes);
    let state = on_plan(rh.trajectory().unwrap(), 0.1);
    let update = rh.update(0.1, &state, &blocked);
    assert!(matches!(update, Update::Failed { error: PlanError::StartInCollision { .. }, .. }), "{update:?}");
    assert!(rh.trajectory().is_none());
    let update = rh.update(0.2, &state, &free);
    assert!(matches!(update, Update::Replanned { reason: ReplanReason::NoPlan, .. }), "{update:?}");
}

#[test]
fn at_the_goal_nothing_is_planned() {
    let mut rh = receding();
    let near = BasePose::new(GOAL.x + 0.03, GOAL.y - 0.04, GOAL.theta + 0.05);
    assert_eq!(rh.update(0.0, &BaseState::at_rest(near), &BoxField::new(room_walls())), Update::GoalReached);
    assert!(rh.trajectory().is_none());
}

/// A kinematic holonomic base driven by `track` at 100 Hz with the check at
/// 10 Hz reaches the goal through the clutter without touching a box.
#[test]
fn closed_loop_tracking_reaches_the_goal_without_collision() {
    let mut rh = receding();
    let field = cluttered_room();
    let config = rh.planner().config().clone();
    let limits = config.max_velocity;
    let (mut pose, mut velocity_in_world) = (START, Vector3::zeros());
    let dt = 0.01;
    let mut replans = 0;
    let mut reached = None;
    for tick in 0..8000 {
        let t = tick as f64 * dt;
        if tick % 10 == 0 {
            match rh.update(t, &BaseState::new(pose, velocity_in_world), &field) {
                Update::GoalReached => {
                    reached = Some(t);
                    break;
                }
                Update::Replanned { .. } => replans += 1,
                Update::Kept => {}
                Update::Failed { error, .. } => panic!("planning failed at t = {t}: {error}"),
            }
        }
        let command = track(rh.trajectory().unwrap(), t, &pose, &TrackingGains::default(), &limits);
        assert!(command.vx.abs() <= limits.x + 1e-12 && command.vy.abs() <= limits.y + 1e-12);
        let (s, c) = pose.theta.sin_cos();
        velocity_in_world =
            Vector3::new(c * command.vx - s * command.vy, s * command.vx + c * command.vy, command.omega);
        pose = BasePose::new(
            pose.x + velocity_in_world.x * dt,
            pose.y + velocity_in_world.y * dt,
            pose.theta + velocity_in_world.z * dt,
        );
        for sphere in &config.body_spheres {
            let centre = pose.world_from_base() * Point3::from(sphere.centre);
            assert!(
                !field.boxes().iter().any(|b| common::disc_overlaps_box(
                    centre.x,
                    centre.y,
                    sphere.radius,
                    b
                )),
                "collision at t = {t}"
            );
        }
    }
    let reached = reached.expect("the goal is reached");
    assert!(reached < 60.0, "took {reached} s");
    assert!(replans <= 5, "{replans} replans for a static, known field");
}

/// A base that does not move along its plan (held in place) counts as stuck
/// after `guide.stuck_checks` checks: a fresh guide and a replan that does not
/// start from the old plan, reported as such, and counted.
#[test]
fn a_base_that_makes_no_progress_along_the_guide_is_stuck_and_replans_from_a_fresh_guide() {
    let mut rh = receding();
    let field = BoxField::new(room_walls());
    let held = BaseState::at_rest(START);
    let stuck_checks = rh.planner().config().guide.stuck_checks;
    assert!(matches!(rh.update(0.0, &held, &field), Update::Replanned { reason: ReplanReason::NoPlan, .. }));
    assert_eq!(rh.events().guides, 1);
    let mut stuck_at = None;
    for k in 1..=stuck_checks + 5 {
        let update = rh.update(k as f64 * 0.1, &held, &field);
        if matches!(update, Update::Replanned { reason: ReplanReason::Stuck, .. }) {
            stuck_at = Some(k);
            break;
        }
    }
    // The first check set the guide's progress mark; `stuck_checks` more without progress.
    assert_eq!(stuck_at, Some(stuck_checks));
    assert_eq!(rh.events().stuck, 1);
    assert_eq!(rh.events().guides, 2);
    assert!(rh.guide().is_some() && rh.trajectory().is_some());
}

/// When the map blocks the guide, the next plan is made from the new guide:
/// a wall across the straight route makes the guide go round it, and so does
/// the plan, although a warm start from the old one was available.
#[test]
fn a_blocked_guide_is_recomputed_and_the_replan_follows_the_new_one() {
    let mut rh = receding();
    let free = BoxField::new(room_walls());
    rh.update(0.0, &BaseState::at_rest(START), &free);
    let old_guide = rh.guide().unwrap().clone();
    assert_eq!(old_guide.points().len(), 2, "the free room's guide is the straight line");
    let plan = rh.trajectory().unwrap().clone();
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([0.3, 0.2], [0.1, 1.2]));
    let walled = BoxField::new(boxes);
    let state = on_plan(&plan, 1.0);
    let update = rh.update(1.0, &state, &walled);
    assert!(matches!(update, Update::Replanned { .. }), "{update:?}");
    assert_eq!(rh.events().guides, 2);
    let guide = rh.guide().unwrap();
    assert!(guide.length() > old_guide.length() + 0.5, "the new guide goes round the wall");
    assert_eq!(first_collision(rh.trajectory().unwrap(), walled.boxes(), rh.planner().config()), None);
}
