//! The gaze section of a scene: which controller and its parameters, and their validation.

use serde::{Deserialize, Serialize};
use sightline_core::field::{self, FieldError};

use crate::LookAhead;
#[cfg(doc)]
use crate::MAX_HORIZON_DECISIONS;
use crate::reward::RewardParams;

/// Longest time between gaze decisions, and longest head latency (s).
pub const MAX_PERIOD_S: f64 = 60.0;

/// Most candidate head poses per decision (pan offsets × tilt offsets): each
/// costs a frustum's worth of row sums.
pub const MAX_CANDIDATES: usize = 1024;

/// Fastest Panning rate (rad/s), two orders of magnitude above any pan joint.
pub const MAX_PANNING_RATE: f64 = 100.0;

/// Largest candidate offset (rad) from the measured head: one full turn.
pub const MAX_CANDIDATE_OFFSET: f64 = std::f64::consts::TAU;

/// Which gaze controller drives the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeMethod {
    Constant,
    Panning,
    LookAhead,
    #[default]
    Optimised,
    Horizon,
    Predictive,
    HorizonPredictive,
}

impl GazeMethod {
    /// Every method, in the order reports list them.
    pub const ALL: [GazeMethod; 7] = [
        GazeMethod::Constant,
        GazeMethod::Panning,
        GazeMethod::LookAhead,
        GazeMethod::Optimised,
        GazeMethod::Horizon,
        GazeMethod::Predictive,
        GazeMethod::HorizonPredictive,
    ];

    /// The paper's four methods: what the benchmarks compare unless told otherwise.
    pub const PAPER: [GazeMethod; 4] =
        [GazeMethod::Constant, GazeMethod::Panning, GazeMethod::LookAhead, GazeMethod::Optimised];

    /// The name used on the command line and in results.
    pub fn as_str(&self) -> &'static str {
        match self {
            GazeMethod::Constant => "constant",
            GazeMethod::Panning => "panning",
            GazeMethod::LookAhead => "look-ahead",
            GazeMethod::Optimised => "optimised",
            GazeMethod::Horizon => "horizon",
            GazeMethod::Predictive => "predictive",
            GazeMethod::HorizonPredictive => "horizon-predictive",
        }
    }
}

impl std::fmt::Display for GazeMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for GazeMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        GazeMethod::ALL.into_iter().find(|m| m.as_str() == s || m.as_str().replace('-', "_") == s).ok_or_else(
            || {
                let names: Vec<&str> = GazeMethod::ALL.iter().map(GazeMethod::as_str).collect();
                format!("unknown gaze method `{s}` ({})", names.join(", "))
            },
        )
    }
}

/// Gaze controller parameters; defaults are the paper's 3D values and the reference code's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GazeConfig {
    pub method: GazeMethod,
    /// Seconds between gaze decisions (the paper: one per plan step).
    pub period_s: f64,
    /// The chosen head target is to be reached this long after the decision (reference: 0.5 s).
    pub head_latency_s: f64,
    /// Reward of an unobserved swept voxel in the near part of the trajectory (Eq. 2).
    pub c1: f64,
    /// Reward of an unobserved swept voxel in the far part.
    pub c2: f64,
    /// Exploration reward per sensor update since a voxel was last observed.
    pub c3: f64,
    /// τs of Eq. (2), a count of plan steps: the last swept step (counted from
    /// the sweep start) that is "near" (3D: 15 steps = 7.5 s).
    pub near_steps: u32,
    /// A voxel observed fewer than this many sensor updates ago counts as recently observed.
    pub tau_c: u32,
    /// Ages (sensor updates) are clipped at this value before the exploration reward.
    pub max_age: u32,
    /// Range of the gaze's field-of-view frustum (m).
    pub view_range_m: f64,
    /// The sweep and the scored camera pose start this many plan steps ahead of the current one.
    pub sweep_offset: u32,
    /// Whether `pan_deltas` and `tilt_deltas` are offsets from the measured
    /// head (the reference code's 3D primitives) or joint positions (the
    /// paper's 2D primitives).
    pub primitives: Primitives,
    /// Candidate pan offsets from the measured head pan (rad), or pans with `primitives: Absolute`.
    pub pan_deltas: Vec<f64>,
    /// Candidate tilt offsets from the measured head tilt (rad), or tilts with `primitives: Absolute`.
    pub tilt_deltas: Vec<f64>,
    /// Candidates outside these pan / tilt ranges score −∞.
    pub candidate_pan_range: [f64; 2],
    pub candidate_tilt_range: [f64; 2],
    /// Look Ahead: how far ahead along the plan to look (s).
    pub look_ahead_s: f64,
    /// Panning: pan speed (rad/s) and the pan interval it sweeps.
    pub panning_rate: f64,
    pub panning_range: [f64; 2],
    /// Horizon: H, the decisions each search plans ahead (1 = the greedy optimiser).
    pub horizon_decisions: u32,
    /// Horizon: the partial sequences its beam search keeps after each decision.
    pub horizon_beam: u32,
    /// Predictive: the reward of a voxel on a moving obstacle's predicted path
    /// to the plan, at full confidence.
    pub predict_reward: f64,
    /// Predictive: path voxels observed fewer sensor updates ago earn nothing.
    pub predict_tau: u32,
    /// Predictive: a predicted position meets the plan where the plan sweeps
    /// one of its columns within this many seconds of it.
    pub predict_conflict_s: f64,
    /// Predictive: tracks slower than this (m/s) count as standing.
    pub predict_min_speed: f64,
}

impl Default for GazeConfig {
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            method: GazeMethod::Optimised,
            period_s: 0.5,
            head_latency_s: 0.5,
            c1: 1e6,
            c2: 1e3,
            c3: 1.0,
            near_steps: 15,
            tau_c: 150,
            max_age: 1000,
            view_range_m: 3.5,
            sweep_offset: 2,
            primitives: Primitives::Relative,
            // The reference code's 16 pan × 9 tilt primitives (its ±3.14 are literal values, not π).
            pan_deltas: vec![
                -3.14, -2.0, -1.5, -1.25, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.14,
            ],
            tilt_deltas: vec![-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0],
            candidate_pan_range: [-3.0, 1.7],
            candidate_tilt_range: [-1.2, 0.1],
            look_ahead_s: 2.0,
            panning_rate: 1.1,
            panning_range: [-3.5, 1.6],
            horizon_decisions: 3,
            horizon_beam: 8,
            // As much as an unobserved voxel of the near sweep (c1): a mover on its way is an obstacle to come.
            predict_reward: 1e6,
            // Half a second at 30 Hz: a mover's path is worth a fresh look twice a second.
            predict_tau: 15,
            predict_conflict_s: 2.0,
            predict_min_speed: 0.02,
        }
    }
}

/// How the optimised gaze's candidate lists are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Primitives {
    /// Offsets from the measured head pan and tilt.
    #[default]
    Relative,
    /// Pan and tilt joint positions.
    Absolute,
}

impl GazeConfig {
    /// The paper's 2D benchmark (Sec. V-A) on a flat map: 17 pans every π/16
    /// over [−π/2, π/2] from the base front (joint positions), tilt 0,
    /// c1 = 1e6, c2 = 1e3, c3 = 1, τs = 3, τc = 3, Panning over the same pan
    /// range, the gaze frustum's range `view_range_m` (the paper: 200 cells).
    pub fn paper_2d(view_range_m: f64) -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        Self {
            c1: 1e6,
            c2: 1e3,
            c3: 1.0,
            near_steps: 3,
            tau_c: 3,
            view_range_m,
            primitives: Primitives::Absolute,
            pan_deltas: (0..17).map(|n| (n as f64 - 8.0) * (PI / 16.0)).collect(),
            tilt_deltas: vec![0.0],
            candidate_pan_range: [-FRAC_PI_2, FRAC_PI_2],
            candidate_tilt_range: [0.0, 0.0],
            panning_range: [-FRAC_PI_2, FRAC_PI_2],
            ..Self::default()
        }
    }

    /// Every parameter, whatever the method: positive periods of at most
    /// [`MAX_PERIOD_S`], the reward parameters of Eq. (2) ([`RewardParams::validate`]),
    /// a finite view range ≥ 0, finite candidate offsets of at most
    /// [`MAX_CANDIDATE_OFFSET`] with at most [`MAX_CANDIDATES`] candidates,
    /// ordered finite ranges, a finite look-ahead ≥ 0, and a positive panning
    /// rate of at most [`MAX_PANNING_RATE`], 1 to [`MAX_HORIZON_DECISIONS`]
    /// horizon decisions and a beam of 1 to [`MAX_CANDIDATES`], and the
    /// prediction term's ([`crate::PredictionParams::validate`]).
    pub fn validate(&self) -> Result<(), FieldError> {
        field::positive_at_most("period_s", self.period_s, MAX_PERIOD_S)?;
        field::within("head_latency_s", self.head_latency_s, 0.0, MAX_PERIOD_S)?;
        RewardParams::from_config(self).validate()?;
        field::non_negative("view_range_m", self.view_range_m)?;
        for (deltas, name) in [(&self.pan_deltas, "pan_deltas"), (&self.tilt_deltas, "tilt_deltas")] {
            if deltas.is_empty() {
                return Err(FieldError::new(name, "must hold at least one offset"));
            }
            for (i, &delta) in deltas.iter().enumerate() {
                field::within(&format!("{name}[{i}]"), delta, -MAX_CANDIDATE_OFFSET, MAX_CANDIDATE_OFFSET)?;
            }
        }
        let candidates = self.pan_deltas.len().saturating_mul(self.tilt_deltas.len());
        if candidates > MAX_CANDIDATES {
            return Err(FieldError::new(
                "pan_deltas",
                format!(
                    "× tilt_deltas make {} × {} = {candidates} candidates, more than {MAX_CANDIDATES}",
                    self.pan_deltas.len(),
                    self.tilt_deltas.len()
                ),
            ));
        }
        field::interval("candidate_pan_range", self.candidate_pan_range, false)?;
        field::interval("candidate_tilt_range", self.candidate_tilt_range, false)?;
        LookAhead::check(self.look_ahead_s)?;
        field::positive_at_most("panning_rate", self.panning_rate, MAX_PANNING_RATE)?;
        field::interval("panning_range", self.panning_range, true)?;
        crate::horizon::check_horizon(
            "horizon_decisions",
            self.horizon_decisions,
            "horizon_beam",
            self.horizon_beam,
        )?;
        crate::PredictionParams::from_config(self).validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(config: GazeConfig) -> String {
        config.validate().expect_err("a bad value").field
    }

    #[test]
    fn every_method_parses_from_its_name_and_its_snake_case() {
        for method in GazeMethod::ALL {
            assert_eq!(method.as_str().parse::<GazeMethod>(), Ok(method));
            assert_eq!(method.as_str().replace('-', "_").parse::<GazeMethod>(), Ok(method));
        }
        let err = "greedy".parse::<GazeMethod>().unwrap_err();
        assert!(err.contains("horizon-predictive"), "{err}");
    }

    #[test]
    fn the_paper_2d_configuration_is_valid() {
        assert_eq!(GazeConfig::paper_2d(10.0).validate(), Ok(()));
    }

    #[test]
    fn the_default_is_valid_and_every_bad_value_is_named_whatever_the_method() {
        let d = GazeConfig { method: GazeMethod::Constant, ..GazeConfig::default() };
        assert_eq!(d.validate(), Ok(()));
        let with = |f: &dyn Fn(&mut GazeConfig)| {
            let mut c = d.clone();
            f(&mut c);
            field_of(c)
        };
        assert_eq!(with(&|c| c.view_range_m = -1.0), "view_range_m");
        assert_eq!(with(&|c| c.period_s = 1e12), "period_s");
        assert_eq!(with(&|c| c.head_latency_s = f64::NAN), "head_latency_s");
        assert_eq!(with(&|c| c.c2 = f64::INFINITY), "c2");
        assert_eq!(with(&|c| c.c1 = 1e12), "c1");
        assert_eq!(with(&|c| c.tau_c = 5000), "tau_c");
        assert_eq!(with(&|c| c.tilt_deltas[3] = f64::NAN), "tilt_deltas[3]");
        assert_eq!(with(&|c| c.pan_deltas.clear()), "pan_deltas");
        assert_eq!(with(&|c| c.pan_deltas = vec![0.0; 200]), "pan_deltas");
        assert_eq!(with(&|c| c.candidate_tilt_range = [0.5, -0.5]), "candidate_tilt_range");
        assert_eq!(with(&|c| c.look_ahead_s = f64::NEG_INFINITY), "look_ahead_s");
        assert_eq!(with(&|c| c.panning_rate = 1e12), "panning_rate");
        assert_eq!(with(&|c| c.panning_range = [1.0, 1.0]), "panning_range");
        assert_eq!(with(&|c| c.horizon_decisions = 0), "horizon_decisions");
        assert_eq!(with(&|c| c.horizon_decisions = 9), "horizon_decisions");
        assert_eq!(with(&|c| c.horizon_beam = 0), "horizon_beam");
        assert_eq!(with(&|c| c.predict_reward = 0.0), "predict_reward");
        assert_eq!(with(&|c| c.predict_conflict_s = f64::NAN), "predict_conflict_s");
        assert_eq!(with(&|c| c.predict_min_speed = -1.0), "predict_min_speed");
    }
}
