//! The prediction term: a mover seen crossing towards the plan is tracked
//! from the map alone, the voxels of its predicted path to the plan draw the
//! head where Eq. (2) alone would not look, and the fast scores (greedy and
//! horizon) equal the voxel-by-voxel references with the bonus.

mod common;

use common::{assert_matches_reference, context, room_workspace, straight_plan};
use sightline_core::{BasePose, JointState, PinholeCamera, RobotModel};
use sightline_gaze::{
    CameraPlacement, GazeConfig, GazeController, GazeMethod, HeadTarget, Horizon, HorizonConfig,
    Observations, OccupancyView, Optimised, OptimisedConfig, PredictionParams, Predictive,
};
use sightline_mapping::GridGeometry;

/// Sensor updates per gaze decision (30 Hz, one decision every 0.5 s).
const UPDATES_PER_DECISION: u32 = 15;

fn camera() -> PinholeCamera {
    PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.3, 7.0)
}

/// The room at 10 cm: a plan along +x from (−2, 0) at 0.2 m/s (0.1 m per
/// 0.5 s step), and a 0.4 m box, 1.2 m tall, crossing it: centred on x = 0.5,
/// y = −2.5 + 0.2 t, so that it meets the plan's x = 0.5 column when the robot
/// does (t = 12.5 s).
struct Crossing {
    grid: GridGeometry,
    plan: Vec<BasePose>,
    robot: RobotModel,
}

impl Crossing {
    fn new() -> Self {
        let grid = GridGeometry::new(&room_workspace());
        Self { grid, plan: straight_plan([-2.0, 0.0], 0.0, 0.1, 40, 0.0), robot: RobotModel::builtin_hsr() }
    }

    /// The map at decision `f` (time 0.5 f s): every voxel free except the
    /// box, all observed at this update; at the last decision the two regions
    /// beside the plan at x ∈ [0, 1] were observed long ago (right, y < −0.6:
    /// 60 updates; left, y > 0.6: 170), so the box is unseen there.
    fn map(&self, f: u32, last: bool) -> (Vec<f32>, Vec<u32>, u32) {
        let update_count = UPDATES_PER_DECISION * f;
        let t = 0.5 * f as f64;
        let y_box = -2.5 + 0.2 * t;
        let mut log_odds = vec![-2.0f32; self.grid.len()];
        let mut stamps = vec![update_count; self.grid.len()];
        for n in 0..self.grid.len() {
            let p = self.grid.centre_of_index(n);
            if (p.x - 0.5).abs() <= 0.2 && (p.y - y_box).abs() <= 0.2 && p.z <= 1.2 {
                log_odds[n] = 2.0;
            }
            if last && (0.0..=1.0).contains(&p.x) {
                if (-1.6..=-0.6).contains(&p.y) {
                    stamps[n] = update_count - 60;
                } else if (0.6..=1.6).contains(&p.y) {
                    stamps[n] = update_count - 170;
                }
            }
        }
        if last {
            // The box's last seen place stays occupied where it was not seen since.
            let (before, _, _) = self.map(f - 1, false);
            for n in 0..self.grid.len() {
                if stamps[n] < update_count {
                    log_odds[n] = before[n];
                }
            }
        }
        (log_odds, stamps, update_count)
    }

    fn gaze_config(&self, method: GazeMethod) -> GazeConfig {
        GazeConfig { method, ..GazeConfig::default() }
    }

    /// The predictive controller and the optimised one it extends, on the default gaze.
    fn controllers(&self) -> (Predictive, Optimised) {
        let config = self.gaze_config(GazeMethod::Predictive);
        let greedy = OptimisedConfig::from_config(&config, &camera(), CameraPlacement::Robot);
        (
            Predictive::new(greedy.clone(), PredictionParams::from_config(&config)).unwrap(),
            Optimised::new(greedy).unwrap(),
        )
    }
}

/// Runs `decide` at decisions 1..=12 on the crossing and returns the last
/// decision's context data.
fn run_to_the_last_decision(crossing: &Crossing, mut decide: impl FnMut(&sightline_gaze::GazeContext)) {
    for f in 1..=12u32 {
        let (log_odds, stamps, update_count) = crossing.map(f, f == 12);
        let observations = Observations::new(crossing.grid, &stamps, update_count)
            .with_occupancy(OccupancyView { log_odds: &log_odds, occupied_above: 0.0 });
        let ctx =
            context(observations, &crossing.robot, &crossing.plan, f as usize, JointState::head(0.0, -0.5));
        decide(&ctx);
    }
}

#[test]
fn the_mover_is_tracked_and_its_path_to_the_plan_draws_the_head_that_eq_2_sends_elsewhere() {
    let crossing = Crossing::new();
    let (mut predictive, mut optimised) = crossing.controllers();
    let mut last = None;
    run_to_the_last_decision(&crossing, |ctx| {
        let decision = predictive.decide(ctx);
        let reference = predictive.decide_reference(ctx);
        assert_matches_reference(&decision, &reference);
        last = Some((decision, optimised.decide(ctx)));
    });
    let (with_prediction, without) = last.unwrap();

    let tracks = predictive.tracks();
    assert_eq!(tracks.len(), 1, "{tracks:?}");
    let track = &tracks[0];
    assert!(track.moving);
    assert!((track.velocity[0]).abs() < 0.05 && (track.velocity[1] - 0.2).abs() < 0.05, "{track:?}");
    assert!(!predictive.bonus().is_empty(), "the predicted path meets the plan");

    // Eq. (2) alone looks left, at the older region; the prediction looks right, at the mover.
    assert!(without.target.pan > 0.2, "optimised: {:?}", without.target);
    assert!(with_prediction.target.pan < -0.2, "predictive: {:?}", with_prediction.target);
}

#[test]
fn a_standing_box_earns_no_bonus() {
    let crossing = Crossing::new();
    let (mut predictive, mut optimised) = crossing.controllers();
    for f in 1..=12u32 {
        // The box of decision 6 (y = −1.9), standing.
        let (log_odds, _, _) = crossing.map(6, false);
        let stamps = vec![UPDATES_PER_DECISION * f; crossing.grid.len()];
        let observations = Observations::new(crossing.grid, &stamps, UPDATES_PER_DECISION * f)
            .with_occupancy(OccupancyView { log_odds: &log_odds, occupied_above: 0.0 });
        let ctx =
            context(observations, &crossing.robot, &crossing.plan, f as usize, JointState::head(0.0, -0.5));
        assert_eq!(predictive.decide(&ctx), optimised.decide(&ctx));
        assert!(predictive.bonus().is_empty());
    }
    assert!(predictive.tracks().iter().all(|t| t.velocity == [0.0, 0.0]), "{:?}", predictive.tracks());
}

#[test]
fn the_horizon_with_prediction_plans_exact_gains() {
    let crossing = Crossing::new();
    let config = crossing.gaze_config(GazeMethod::HorizonPredictive);
    let config = GazeConfig { horizon_decisions: 3, horizon_beam: 4, ..config };
    let greedy = OptimisedConfig::from_config(&config, &camera(), CameraPlacement::Robot);
    let horizon_config = HorizonConfig::around(greedy, &config, &crossing.robot);
    let mut horizon = Horizon::new(horizon_config).unwrap();
    assert_eq!(horizon.method(), GazeMethod::HorizonPredictive);
    let mut checked = 0;
    run_to_the_last_decision(&crossing, |ctx| {
        horizon.decide(ctx);
        if horizon.bonus().is_empty() {
            return;
        }
        let heads: Vec<HeadTarget> = horizon.sequence().iter().map(|v| v.head).collect();
        let gains: Vec<f64> = horizon.sequence().iter().map(|v| v.gain).collect();
        assert_eq!(gains, horizon.sequence_gains_reference(ctx, std::slice::from_ref(&heads))[0]);
        checked += 1;
    });
    assert!(checked >= 1, "the bonus was never set");
    assert!(horizon.sequence()[0].head.pan < -0.2, "{:?}", horizon.sequence());
}
