//! The receding-horizon gaze: the greedy's decision at H = 1, every planned
//! view's gain equal to the voxel-by-voxel reference, the best sequence of all
//! when the beam keeps every one, and the head's speed limits between views.

mod common;

use common::{context, room_workspace, straight_plan};
use proptest::prelude::*;
use sightline_core::{JointState, PinholeCamera, RobotModel};
use sightline_gaze::{
    CameraPlacement, GazeConfig, GazeContext, GazeController, HeadTarget, Horizon, HorizonConfig,
    Observations, Optimised, OptimisedConfig,
};
use sightline_mapping::{Frustum, VoxelMap};

fn camera() -> PinholeCamera {
    PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.3, 7.0)
}

fn horizon_config(gaze: &GazeConfig, robot: &RobotModel) -> HorizonConfig {
    HorizonConfig::around(OptimisedConfig::from_config(gaze, &camera(), CameraPlacement::Robot), gaze, robot)
}

/// The room map after `updates` stamps of a head sweeping from `plan[0]`, so
/// that ages span fresh, recent and never observed.
fn stamped_map(robot: &RobotModel, updates: u32, sweep: f64) -> VoxelMap {
    let mut map = VoxelMap::new(&room_workspace());
    let base = sightline_core::BasePose::new(-2.0, -0.5, 0.3);
    for n in 0..updates {
        let joints = JointState::head(sweep * (n as f64 * 0.3).sin(), -0.5);
        let pose = robot.world_from_camera(&base, &joints);
        map.stamp_frustum(&Frustum::new(pose, 58f64.to_radians(), 45f64.to_radians(), 3.5));
    }
    map
}

/// A context on the room map: a straight plan of 0.5 s steps.
fn ctx<'a>(
    map: &'a VoxelMap,
    robot: &'a RobotModel,
    plan: &'a [sightline_core::BasePose],
    joints: JointState,
) -> GazeContext<'a> {
    context(Observations::from(map), robot, plan, 0, joints)
}

#[test]
fn one_decision_is_the_greedy_optimiser() {
    let robot = RobotModel::builtin_hsr();
    let map = stamped_map(&robot, 40, 1.2);
    let plan = straight_plan([-2.0, -0.5], 0.3, 0.12, 30, 0.3);
    let gaze = GazeConfig { horizon_decisions: 1, ..GazeConfig::default() };
    let mut horizon = Horizon::new(horizon_config(&gaze, &robot)).unwrap();
    let mut greedy =
        Optimised::new(OptimisedConfig::from_config(&gaze, &camera(), CameraPlacement::Robot)).unwrap();
    for joints in [JointState::head(0.0, -0.4), JointState::head(-1.3, -0.9), JointState::head(1.0, 0.0)] {
        let ctx = ctx(&map, &robot, &plan, joints);
        let (h, g) = (horizon.decide(&ctx), greedy.decide(&ctx));
        assert_eq!(h, g);
        assert_eq!(horizon.sequence().len(), 1);
        assert_eq!(horizon.sequence()[0].gain, g.candidates[g.chosen.unwrap()].score);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// Every view of the planned sequence gains exactly what the reference
    /// counts voxel by voxel, the first view is the target, each view is
    /// within one period's head travel of the one before, and in range.
    #[test]
    fn planned_gains_equal_the_reference_and_views_respect_the_head_speed(
        decisions in 2u32..5,
        beam in 1u32..6,
        period_s in prop_oneof![Just(0.1), Just(0.5), 0.05f64..1.5],
        heading in -3.0f64..3.0,
        pan in -2.5f64..1.5,
        tilt in -1.0f64..0.0,
        updates in 0u32..60,
    ) {
        let robot = RobotModel::builtin_hsr();
        let map = stamped_map(&robot, updates, 1.5);
        let plan = straight_plan([-2.0, -0.5], heading, 0.1, 24, heading);
        let gaze = GazeConfig { horizon_decisions: decisions, horizon_beam: beam, period_s, ..GazeConfig::default() };
        let config = horizon_config(&gaze, &robot);
        let mut horizon = Horizon::new(config.clone()).unwrap();
        let ctx = ctx(&map, &robot, &plan, JointState::head(pan, tilt));
        let decision = horizon.decide(&ctx);
        let sequence = horizon.sequence().to_vec();
        prop_assert_eq!(sequence.len(), decisions as usize, "the default primitives always hold a reachable view");
        prop_assert_eq!(sequence[0].head, decision.target);
        let heads: Vec<HeadTarget> = sequence.iter().map(|v| v.head).collect();
        let gains: Vec<f64> = sequence.iter().map(|v| v.gain).collect();
        prop_assert_eq!(&gains, &horizon.sequence_gains_reference(&ctx, std::slice::from_ref(&heads))[0]);
        for pair in heads.windows(2) {
            prop_assert!((pair[1].pan - pair[0].pan).abs() <= config.pan_speed * period_s + 1e-9);
            prop_assert!((pair[1].tilt - pair[0].tilt).abs() <= config.tilt_speed * period_s + 1e-9);
        }
        for head in &heads {
            prop_assert!(config.greedy.in_range(head));
        }
    }
}

/// Every sequence of `decisions` heads from the candidates, each within reach
/// of the one before and in range.
fn feasible_sequences(
    config: &HorizonConfig,
    measured: &JointState,
    decisions: usize,
) -> Vec<Vec<HeadTarget>> {
    let (pan_reach, tilt_reach) =
        (config.pan_speed * config.period_s + 1e-9, config.tilt_speed * config.period_s + 1e-9);
    let mut sequences: Vec<Vec<HeadTarget>> = config
        .greedy
        .candidates
        .head_poses(measured)
        .into_iter()
        .filter(|h| config.greedy.in_range(h))
        .map(|h| vec![h])
        .collect();
    for _ in 1..decisions {
        sequences = sequences
            .into_iter()
            .flat_map(|seq| {
                let last = *seq.last().unwrap();
                let from = JointState { head_pan: last.pan, head_tilt: last.tilt, ..*measured };
                config
                    .greedy
                    .candidates
                    .head_poses(&from)
                    .into_iter()
                    .filter(move |h| {
                        (h.pan - last.pan).abs() <= pan_reach && (h.tilt - last.tilt).abs() <= tilt_reach
                    })
                    .filter(|h| config.greedy.in_range(h))
                    .map(move |h| {
                        let mut next = seq.clone();
                        next.push(h);
                        next
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
    }
    sequences
}

#[test]
fn with_every_sequence_kept_the_plan_is_the_best_of_all() {
    let robot = RobotModel::builtin_hsr();
    let map = stamped_map(&robot, 30, 0.8);
    for (heading, joints) in [(0.3, JointState::head(0.0, -0.5)), (2.2, JointState::head(-1.0, -0.25))] {
        let plan = straight_plan([-2.0, -0.5], heading, 0.15, 24, heading);
        let gaze = GazeConfig {
            horizon_decisions: 3,
            horizon_beam: 1024,
            pan_deltas: vec![-1.0, -0.5, 0.0, 0.5, 1.0],
            tilt_deltas: vec![-0.5, 0.0],
            ..GazeConfig::default()
        };
        let config = horizon_config(&gaze, &robot);
        let mut horizon = Horizon::new(config.clone()).unwrap();
        let ctx = ctx(&map, &robot, &plan, joints);
        horizon.decide(&ctx);
        let planned: f64 = horizon.sequence().iter().map(|v| v.gain).sum();
        let sequences = feasible_sequences(&config, &joints, 3);
        assert!(sequences.len() > 50, "{} sequences", sequences.len());
        let best = horizon
            .sequence_gains_reference(&ctx, &sequences)
            .iter()
            .map(|gains| gains.iter().sum::<f64>())
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(planned, best);
    }
}

#[test]
fn a_second_view_goes_where_the_first_did_not_look() {
    // Nothing observed yet, the plan straight ahead: once the first view has
    // seen part of the plan, the second gains more by turning where the first
    // did not look than by looking there again.
    let robot = RobotModel::builtin_hsr();
    let map = VoxelMap::new(&room_workspace());
    let plan = straight_plan([-2.0, 0.0], 0.0, 0.1, 30, 0.0);
    let gaze = GazeConfig { horizon_decisions: 2, ..GazeConfig::default() };
    let mut horizon = Horizon::new(horizon_config(&gaze, &robot)).unwrap();
    let ctx = ctx(&map, &robot, &plan, JointState::head(0.0, -0.5));
    horizon.decide(&ctx);
    let views = horizon.sequence();
    assert_eq!(views.len(), 2);
    assert_ne!(views[0].head, views[1].head, "the second view looks elsewhere");
    let heads: Vec<HeadTarget> = views.iter().map(|v| v.head).collect();
    let repeated = &horizon.sequence_gains_reference(&ctx, &[vec![heads[0], heads[0]]])[0];
    assert!(views[1].gain > repeated[1], "{} against looking again: {}", views[1].gain, repeated[1]);
}

#[test]
fn a_bad_configuration_names_its_field() {
    let robot = RobotModel::builtin_hsr();
    let good = horizon_config(&GazeConfig::default(), &robot);
    assert!(Horizon::new(good.clone()).is_ok());
    let field = |config: HorizonConfig| match Horizon::new(config) {
        Err(sightline_gaze::GazeError::InvalidConfig(err)) => err.field,
        other => panic!("expected an error, got {other:?}"),
    };
    assert_eq!(field(HorizonConfig { decisions: 0, ..good.clone() }), "decisions");
    assert_eq!(field(HorizonConfig { beam: 0, ..good.clone() }), "beam");
    assert_eq!(field(HorizonConfig { period_s: f64::NAN, ..good.clone() }), "period_s");
    assert_eq!(field(HorizonConfig { pan_speed: 0.0, ..good.clone() }), "pan_speed");
    let mut greedy = good.greedy.clone();
    greedy.reward.c1 = -1.0;
    assert_eq!(field(HorizonConfig { greedy, ..good }), "greedy.reward.c1");
}
