//! Moving obstacles in the reward (beyond the paper): the map's moving
//! clusters are tracked, their paths predicted, and the voxels of a path that
//! meets the plan soon are worth observing.

use std::collections::BTreeMap;

use sightline_core::field::{self, FieldError};
use sightline_mapping::{GroundView, MotionTracker, SweptVolume, Track, TrackerParams};

use crate::reward::{MAX_REWARD, RewardParams};
use crate::{
    GazeConfig, GazeContext, GazeController, GazeDecision, GazeError, GazeMethod, MAX_PERIOD_S, Optimised,
    OptimisedConfig,
};

/// Parameters of the prediction term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictionParams {
    /// The reward of a voxel on a threatening mover's predicted path, at full
    /// confidence (scaled by the track's confidence, rounded to a whole number).
    pub reward: f64,
    /// A path voxel observed fewer sensor updates ago than this earns nothing.
    pub tau: u32,
    /// A predicted position meets the plan where a column it covers is swept
    /// within this many seconds of it.
    pub conflict_s: f64,
    /// Tracks slower than this (m/s) count as standing.
    pub min_speed: f64,
    pub tracker: TrackerParams,
}

impl PredictionParams {
    pub fn from_config(config: &GazeConfig) -> Self {
        Self {
            reward: config.predict_reward,
            tau: config.predict_tau,
            conflict_s: config.predict_conflict_s,
            min_speed: config.predict_min_speed,
            tracker: TrackerParams::default(),
        }
    }

    /// A positive reward of at most [`MAX_REWARD`], a conflict window of 0 to
    /// [`MAX_PERIOD_S`] and a finite speed ≥ 0; field names as in the scene file.
    pub fn validate(&self) -> Result<(), FieldError> {
        field::positive_at_most("predict_reward", self.reward, MAX_REWARD)?;
        field::within("predict_conflict_s", self.conflict_s, 0.0, MAX_PERIOD_S)?;
        field::non_negative("predict_min_speed", self.min_speed)?;
        Ok(())
    }
}

/// The tracker and the reward term it feeds, for [`Predictive`] and the horizon.
///
/// At each decision the tracker sees the map's ground view (columns observed
/// since its last update) at the decision's time. A track is threatening when
/// it moves at `min_speed` or more and its predicted footprint (a disc of its
/// radius, every half plan step from now over the near part of the sweep, τs
/// plan steps) covers a column the plan sweeps within `conflict_s` of the
/// same time (a column's time: its earliest swept plan state's, counted from
/// the present's). The voxels of the band over the footprints from now up to
/// the first meeting earn `reward × confidence` (rounded; several tracks
/// add), unless observed in the last `tau` updates.
#[derive(Debug, Clone)]
pub struct Predictor {
    params: PredictionParams,
    tracker: MotionTracker,
    observed_through: u32,
}

impl Predictor {
    pub fn new(params: PredictionParams) -> Self {
        Self { params, tracker: MotionTracker::new(params.tracker), observed_through: 0 }
    }

    pub fn tracks(&self) -> &[Track] {
        self.tracker.tracks()
    }

    /// Updates the tracker from the context's map (nothing without its
    /// occupancy), then the bonus for the sweep from view index `s`: voxel
    /// indices, sorted, with whole-number rewards.
    pub fn update(
        &mut self,
        ctx: &GazeContext,
        swept: &SweptVolume,
        s: usize,
        reward: &RewardParams,
    ) -> Vec<(usize, f64)> {
        let observations = &ctx.observations;
        let Some(occupancy) = observations.occupancy else { return Vec::new() };
        let grid = observations.grid;
        let band = self.params.tracker.band;
        let view = GroundView::of_map(
            &grid,
            occupancy.log_odds,
            occupancy.occupied_above,
            observations.stamps,
            self.observed_through,
            band,
        );
        self.observed_through = observations.update_count;
        self.tracker.update(ctx.time, view);

        // Each ground column's earliest swept time, in seconds from the present.
        let (nx, ny) = (grid.nx as usize, grid.ny as usize);
        let mut column_time = vec![f64::INFINITY; nx * ny];
        let bounds = swept.bounds();
        for k in bounds.min[2]..bounds.end[2] {
            for j in bounds.min[1]..bounds.end[1] {
                let start = grid.row_start(j, k);
                for i in bounds.min[0]..bounds.end[0] {
                    let v = swept.times()[start + i as usize];
                    if v > 0 {
                        let steps = (s + v as usize - 1) as f64 - ctx.current_index as f64;
                        let cell = j as usize * nx + i as usize;
                        column_time[cell] = column_time[cell].min(steps * ctx.step_dt);
                    }
                }
            }
        }

        let horizon = f64::from(reward.near_steps) * ctx.step_dt;
        let sample_dt = 0.5 * ctx.step_dt;
        let samples = (horizon / sample_dt).floor() as usize;
        let mut per_column: BTreeMap<usize, f64> = BTreeMap::new();
        for track in self.tracker.tracks() {
            if track.speed() < self.params.min_speed {
                continue;
            }
            let value = (self.params.reward * track.confidence(ctx.time, &self.params.tracker)).round();
            if value < 1.0 {
                continue;
            }
            let mut path: Vec<usize> = Vec::new();
            let mut meets = false;
            for n in 0..=samples {
                let t = n as f64 * sample_dt;
                let footprint = footprint(&grid, track.position_at(ctx.time + t), track.radius);
                meets = footprint.iter().any(|&c| (column_time[c] - t).abs() <= self.params.conflict_s);
                path.extend(footprint);
                if meets {
                    break;
                }
            }
            if !meets {
                continue;
            }
            path.sort_unstable();
            path.dedup();
            for cell in path {
                *per_column.entry(cell).or_default() += value;
            }
        }

        let mut bonus = Vec::new();
        for k in band.layers(&grid) {
            for (&cell, &value) in &per_column {
                let index = grid.index((cell % nx) as u32, (cell / nx) as u32, k);
                if reward.age(observations.stamps[index], observations.update_count) >= self.params.tau {
                    bonus.push((index, value));
                }
            }
        }
        bonus.sort_unstable_by_key(|&(index, _)| index);
        bonus
    }
}

/// The ground cells whose centres lie within `radius` of `centre`.
fn footprint(grid: &sightline_mapping::GridGeometry, centre: [f64; 2], radius: f64) -> Vec<usize> {
    let xs = grid.centre_range(0, centre[0] - radius, centre[0] + radius);
    let ys = grid.centre_range(1, centre[1] - radius, centre[1] + radius);
    let mut cells = Vec::new();
    for j in ys {
        for i in xs.clone() {
            let (x, y) = (grid.centre_x(i), grid.centre_y(j));
            if (x - centre[0]).hypot(y - centre[1]) <= radius {
                cells.push(j as usize * grid.nx as usize + i as usize);
            }
        }
    }
    cells
}

/// The optimised gaze with the prediction term (`--method predictive`): each
/// decision updates the [`Predictor`] and adds its bonus to Eq. (2)'s
/// rewards; everything else is [`Optimised`]'s.
#[derive(Debug)]
pub struct Predictive {
    greedy: Optimised,
    predictor: Predictor,
    bonus: Vec<(usize, f64)>,
}

impl Predictive {
    pub fn new(config: OptimisedConfig, prediction: PredictionParams) -> Result<Self, GazeError> {
        prediction.validate()?;
        Ok(Self { greedy: Optimised::new(config)?, predictor: Predictor::new(prediction), bonus: Vec::new() })
    }

    pub fn tracks(&self) -> &[Track] {
        self.predictor.tracks()
    }

    /// The bonus of the last decision (voxel index, reward).
    pub fn bonus(&self) -> &[(usize, f64)] {
        &self.bonus
    }

    /// Reference for the last decision, on the same context: the reference
    /// sweep and every candidate scored voxel by voxel, with the last bonus.
    pub fn decide_reference(&mut self, ctx: &GazeContext) -> GazeDecision {
        match self.greedy.sweep_reference(ctx) {
            Some(s) => self.greedy.decide_swept(ctx, s, &self.bonus, 1, true),
            None => GazeDecision::hold(&ctx.joints),
        }
    }
}

impl GazeController for Predictive {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision {
        let Some(s) = self.greedy.sweep(ctx) else { return GazeDecision::hold(&ctx.joints) };
        let swept = self.greedy.swept_volume().expect("swept above");
        self.bonus = self.predictor.update(ctx, swept, s, &self.greedy.config().reward);
        self.greedy.decide_swept(ctx, s, &self.bonus, 1, false)
    }

    fn swept_volume(&self) -> Option<&SweptVolume> {
        self.greedy.swept_volume()
    }

    fn method(&self) -> GazeMethod {
        GazeMethod::Predictive
    }
}
