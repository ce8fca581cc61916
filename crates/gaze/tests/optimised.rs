//! The optimised controller's behaviour on hand-made maps and plans (3D, the HSR).

mod common;

use common::{assert_matches_reference, context, room_workspace, straight_plan, sweep_like_the_controller};
use nalgebra::Point3;
use sightline_core::{BasePose, JointState, PinholeCamera, RobotModel};
use sightline_gaze::GazeConfig;
use sightline_gaze::{
    CameraPlacement, GazeContext, GazeController, GazeDecision, HeadTarget, Observations, Optimised,
    OptimisedConfig, score_frustum_reference,
};
use sightline_mapping::{GridGeometry, SweptVolume};

const NOW: u32 = 1000;

fn config() -> OptimisedConfig {
    let camera = PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0);
    OptimisedConfig::from_config(&GazeConfig::default(), &camera, CameraPlacement::Robot)
}

/// Stamps: every voxel observed just now, except swept voxels, whose stamp
/// `swept_stamp(v)` gives from their time index.
fn stamps_around_the_sweep(swept: &SweptVolume, swept_stamp: impl Fn(u16) -> u32) -> Vec<u32> {
    swept.times().iter().map(|&v| if v == 0 { NOW } else { swept_stamp(v) }).collect()
}

/// How many swept voxels with time index in `times` each candidate's frustum holds.
fn swept_in_view(
    gaze: &Optimised,
    ctx: &GazeContext,
    decision: &GazeDecision,
    swept: &SweptVolume,
    times: std::ops::RangeInclusive<u16>,
) -> Vec<usize> {
    let grid = ctx.observations.grid;
    let view = decision.view_index.unwrap();
    decision
        .candidates
        .iter()
        .map(|c| {
            let frustum = gaze.candidate_frustum(ctx, view, &HeadTarget { pan: c.pan, tilt: c.tilt });
            (0..grid.len())
                .filter(|&n| {
                    times.contains(&swept.time_index(n)) && frustum.contains(&grid.centre_of_index(n))
                })
                .count()
        })
        .collect()
}

fn chosen(decision: &GazeDecision) -> HeadTarget {
    let n = decision.chosen.expect("a candidate in range");
    assert_eq!(
        decision.target,
        HeadTarget { pan: decision.candidates[n].pan, tilt: decision.candidates[n].tilt }
    );
    decision.target
}

#[test]
fn an_unobserved_swept_corridor_to_one_side_draws_the_gaze_to_it() {
    let grid = GridGeometry::new(&room_workspace());
    let robot = RobotModel::builtin_hsr();
    let joints = JointState::head(0.0, -0.4);
    for (direction, left) in [(std::f64::consts::FRAC_PI_2, true), (-std::f64::consts::FRAC_PI_2, false)] {
        // The base drives sideways, facing +x throughout.
        let plan = straight_plan([0.0, 0.0], direction, 0.075, 30, 0.0);
        let fresh = vec![NOW; grid.len()];
        let ctx = context(Observations::new(grid, &fresh, NOW), &robot, &plan, 0, joints);
        let swept = sweep_like_the_controller(&ctx, &grid, 2);
        assert!(swept.swept_count() > 500);
        let stamps = stamps_around_the_sweep(&swept, |_| 0);
        let ctx = context(Observations::new(grid, &stamps, NOW), &robot, &plan, 0, joints);
        let mut gaze = Optimised::new(config()).unwrap();
        let decision = gaze.decide(&ctx);
        let target = chosen(&decision);
        if left {
            assert!(target.pan >= 0.75, "looks left: {target:?}");
        } else {
            assert!(target.pan <= -0.75, "looks right: {target:?}");
        }
        assert_eq!(gaze.swept_volume().unwrap().times(), swept.times());
    }
}

#[test]
fn with_the_near_sweep_recently_observed_it_looks_at_the_far_part() {
    let grid = GridGeometry::new(&room_workspace());
    let robot = RobotModel::builtin_hsr();
    let joints = JointState::head(0.0, -0.4);
    let plan = straight_plan([-1.5, 0.0], 0.0, 0.075, 42, 0.0);
    let fresh = vec![NOW; grid.len()];
    let ctx = context(Observations::new(grid, &fresh, NOW), &robot, &plan, 0, joints);
    let swept = sweep_like_the_controller(&ctx, &grid, 2);
    let cfg = config();
    let (near_steps, tau_c) = (cfg.reward.near_steps as u16, cfg.reward.tau_c);
    let near = 1..=near_steps;
    let far = near_steps + 1..=u16::MAX;

    // Everything unobserved along the plan: the near part (reward c1) wins.
    let unobserved = stamps_around_the_sweep(&swept, |_| 0);
    let ctx_b = context(Observations::new(grid, &unobserved, NOW), &robot, &plan, 0, joints);
    let mut gaze = Optimised::new(cfg.clone()).unwrap();
    let all = gaze.decide(&ctx_b);
    let near_b = swept_in_view(&gaze, &ctx_b, &all, &swept, near.clone());
    let n_b = all.chosen.unwrap();
    assert_eq!(near_b[n_b], *near_b.iter().max().unwrap(), "sees the most of the near part");

    // The near part observed τc − 1 updates ago (still recent), the far part never.
    let stamps = stamps_around_the_sweep(&swept, |v| if v <= near_steps { NOW - (tau_c - 1) } else { 0 });
    let ctx_a = context(Observations::new(grid, &stamps, NOW), &robot, &plan, 0, joints);
    let decision = gaze.decide(&ctx_a);
    let n_a = decision.chosen.unwrap();
    let far_a = swept_in_view(&gaze, &ctx_a, &decision, &swept, far);
    let near_a = swept_in_view(&gaze, &ctx_a, &decision, &swept, near);
    let most_far = *far_a.iter().max().unwrap();
    assert!(far_a[n_a] * 10 >= most_far * 9, "sees the far part: {} of at most {most_far}", far_a[n_a]);
    assert!(far_a[n_a] > far_a[n_b], "sees more of the far part than the near-part view");
    assert!(near_a[n_a] < near_a[n_b], "and less of the near part");
    assert_ne!(chosen(&decision), chosen(&all));

    // One update older, the near part is no longer recent and wins again.
    let stale = stamps_around_the_sweep(&swept, |v| if v <= near_steps { NOW - tau_c } else { 0 });
    let ctx_c = context(Observations::new(grid, &stale, NOW), &robot, &plan, 0, joints);
    assert_eq!(gaze.decide(&ctx_c).target, all.target);
}

#[test]
fn out_of_range_candidates_are_never_chosen() {
    let grid = GridGeometry::new(&room_workspace());
    let robot = RobotModel::builtin_hsr();
    // Near the pan range's upper end; the corridor lies behind on the left, where
    // only pans beyond the candidate range would look.
    let joints = JointState::head(1.5, 0.0);
    let plan = straight_plan([0.0, 0.0], 2.6, 0.075, 30, 0.0);
    let fresh = vec![NOW; grid.len()];
    let ctx = context(Observations::new(grid, &fresh, NOW), &robot, &plan, 0, joints);
    let swept = sweep_like_the_controller(&ctx, &grid, 2);
    let stamps = stamps_around_the_sweep(&swept, |_| 0);
    let ctx = context(Observations::new(grid, &stamps, NOW), &robot, &plan, 0, joints);
    let cfg = config();
    let mut gaze = Optimised::new(cfg.clone()).unwrap();
    let decision = gaze.decide(&ctx);
    let target = chosen(&decision);
    assert!(cfg.in_range(&target), "{target:?}");
    let mut out_of_range = 0;
    for c in &decision.candidates {
        if !cfg.in_range(&HeadTarget { pan: c.pan, tilt: c.tilt }) {
            assert_eq!(c.score, f64::NEG_INFINITY);
            out_of_range += 1;
        }
    }
    assert!(out_of_range > 50, "{out_of_range}");
    // An out-of-range candidate would have scored higher.
    let behind = HeadTarget { pan: 2.5, tilt: -0.5 };
    assert!(!cfg.in_range(&behind));
    let frustum = gaze.candidate_frustum(&ctx, 2, &behind);
    let behind_score = score_frustum_reference(&ctx.observations, swept.times(), &cfg.reward, &frustum);
    let best = decision.candidates[decision.chosen.unwrap()].score;
    assert!(behind_score > best, "{behind_score} vs {best}");

    // With no candidate in range the head holds.
    let tilted_up = JointState { head_tilt: 3.0, ..joints };
    let held = gaze.decide(&context(ctx.observations, &robot, &plan, 0, tilted_up));
    assert_eq!(held.chosen, None);
    assert_eq!(held.target, HeadTarget { pan: 1.5, tilt: 3.0 });
    assert!(held.candidates.iter().all(|c| c.score == f64::NEG_INFINITY));
}

#[test]
fn swept_time_indices_count_plan_steps_from_the_sweep_start() {
    let grid = GridGeometry::new(&room_workspace());
    let robot = RobotModel::builtin_hsr();
    // 0.5 m apart so the bodies of consecutive states do not overlap.
    let plan = straight_plan([-2.5, 0.0], 0.0, 0.5, 10, 0.0);
    let stamps = vec![0; grid.len()];
    let (current, offset) = (3, GazeConfig::default().sweep_offset as usize);
    let ctx = context(Observations::new(grid, &stamps, NOW), &robot, &plan, current, JointState::default());
    let mut gaze = Optimised::new(config()).unwrap();
    let decision = gaze.decide(&ctx);
    assert_eq!(decision.view_index, Some(current + offset));
    let swept = gaze.swept_volume().unwrap();
    let at = |pose: &BasePose| swept.time_index(grid.index_of(&Point3::new(pose.x, pose.y, 0.1)).unwrap());
    assert_eq!(at(&plan[current]), 0, "the current volume");
    assert_eq!(at(&plan[current + 1]), 0, "before the sweep's start");
    assert_eq!(at(&plan[current + offset]), 1);
    assert_eq!(at(&plan[9]), (9 - current - offset + 1) as u16);

    // Near the plan's end the view index stops at the last state.
    let ctx = context(Observations::new(grid, &stamps, NOW), &robot, &plan, 9, JointState::default());
    assert_eq!(gaze.decide(&ctx).view_index, Some(9));
    // And an empty plan holds the head.
    let joints = JointState::head(0.3, -0.2);
    let held = gaze.decide(&context(Observations::new(grid, &stamps, NOW), &robot, &[], 0, joints));
    assert_eq!(held, GazeDecision::hold(&joints));
}

/// The 2D benchmark's gaze: its configuration, a one-row π/2 camera, a planar placement.
fn paper_2d(grid: &GridGeometry) -> OptimisedConfig {
    use std::f64::consts::FRAC_PI_2;
    let camera = PinholeCamera::from_fov(512, 1, FRAC_PI_2, FRAC_PI_2, 0.0, 200.0 * grid.voxel_size);
    let placement = CameraPlacement::Planar { eye_height: grid.centre_z(0) };
    OptimisedConfig::from_config(&GazeConfig::paper_2d(200.0 * grid.voxel_size), &camera, placement)
}

#[test]
fn the_2d_configuration_picks_among_17_absolute_pans() {
    use sightline_core::world::Workspace;
    let ws = Workspace { nx: 120, ny: 120, nz: 1, voxel_size: 0.05, origin: None };
    let grid = GridGeometry::new(&ws);
    let robot = RobotModel::builtin_hsr();
    let cfg = paper_2d(&grid);
    assert_eq!(cfg.candidates.len(), 17);
    assert_eq!(cfg.view_range, 10.0);
    // The plan goes diagonally forward-left: 3π/16 off the base front.
    let direction = 3.0 * std::f64::consts::PI / 16.0;
    let plan = straight_plan([-1.5, -1.5], direction, 0.075, 30, 0.0);
    let fresh = vec![NOW; grid.len()];
    let ctx = context(Observations::new(grid, &fresh, NOW), &robot, &plan, 0, JointState::default());
    let swept = sweep_like_the_controller(&ctx, &grid, 2);
    assert!(swept.swept_count() > 100, "the base's cylinder sweeps the flat layer");
    let stamps = stamps_around_the_sweep(&swept, |_| 0);
    let ctx = context(Observations::new(grid, &stamps, NOW), &robot, &plan, 0, JointState::default());
    let mut gaze = Optimised::new(cfg).unwrap();
    let decision = gaze.decide(&ctx);
    assert!(decision.candidates.iter().all(|c| c.score.is_finite() && c.tilt == 0.0));
    assert!((chosen(&decision).pan - direction).abs() < 0.4, "{:?}", decision.target);
    assert_matches_reference(&decision, &gaze.decide_reference(&ctx));
}

#[test]
fn a_whole_body_plan_sweeps_where_its_arm_will_be() {
    use sightline_core::ArmJoints;
    // At 5 cm, fine enough for voxel centres to fall inside the hand and the upper arm.
    let fine = sightline_core::world::Workspace {
        nx: 64,
        ny: 64,
        nz: 40,
        voxel_size: 0.05,
        origin: Some([-1.6, -1.6, 0.0]),
    };
    let grid = GridGeometry::new(&fine);
    let robot = RobotModel::builtin_hsr();
    let joints = JointState::head(0.0, -0.4);
    let plan = straight_plan([-1.2, 0.0], 0.0, 0.05, 30, 0.0);
    let fresh = vec![NOW; grid.len()];
    // The arm rises and reaches forward along the plan, stowed at its start.
    let reach = ArmJoints { lift: 0.56, flex: -1.57, roll: 0.0, wrist_flex: 0.0, wrist_roll: 0.0 };
    let plan_arm: Vec<ArmJoints> = (0..plan.len())
        .map(|i| {
            let s = i as f64 / (plan.len() - 1) as f64;
            let (go, to) = (ArmJoints::GO.to_array(), reach.to_array());
            ArmJoints::from_array(std::array::from_fn(|k| go[k] + s * (to[k] - go[k])))
        })
        .collect();
    let held = context(Observations::new(grid, &fresh, NOW), &robot, &plan, 0, joints);
    let whole_body = GazeContext { plan_arm: &plan_arm, ..held };
    let sweep = |ctx: &GazeContext| {
        let mut gaze = Optimised::new(config()).unwrap();
        gaze.decide(ctx);
        gaze.swept_volume().unwrap().clone()
    };
    let (by_held, by_whole_body) = (sweep(&held), sweep(&whole_body));
    assert_eq!(by_whole_body.times(), sweep_like_the_controller(&whole_body, &grid, 2).times());
    // The hand at the plan's end, 0.63 m ahead of the base and 0.9 m up: swept
    // (late in the plan) only when the plan's arm is followed.
    let last = plan[plan.len() - 1];
    let hand = robot.base_from_links(&JointState { arm: reach, ..joints })
        [robot.link_index("hand_palm_link").unwrap()];
    let hand = last.world_from_base() * Point3::from(hand.translation.vector);
    let near_the_hand = |swept: &SweptVolume| {
        (0..grid.len())
            .filter(|&n| swept.time_index(n) > 20 && (grid.centre_of_index(n) - hand).norm() < 0.15)
            .count()
    };
    assert_eq!(near_the_hand(&by_held), 0, "a held arm never goes there");
    assert!(near_the_hand(&by_whole_body) > 0, "the plan's arm does, late in the plan");
}
