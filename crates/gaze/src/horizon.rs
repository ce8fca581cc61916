//! A receding-horizon gaze: the best sequence of head views over the next few
//! decisions, not the best single one; the first is executed and the search
//! runs again at the next decision.

use rayon::prelude::*;
use sightline_core::field::FieldError;
use sightline_core::{BasePose, JointState, RobotModel};
use sightline_mapping::{Frustum, GridGeometry, RowSpan, SweptVolume, VoxelBox};

use crate::optimised::{bonus_inside_reference, workspace_of};
use crate::predictive::{PredictionParams, Predictor};
use crate::reward::{RewardMap, score_frustum_reference};
use crate::{
    GazeConfig, GazeContext, GazeController, GazeDecision, GazeError, GazeMethod, HeadTarget, Optimised,
    OptimisedConfig, Rig,
};

/// Most decisions a horizon may plan: each one more multiplies the views scored by the beam.
pub const MAX_HORIZON_DECISIONS: u32 = 8;

/// Parameters of [`Horizon`].
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonConfig {
    /// The greedy optimiser's parameters: candidates, rewards, frustum, sweep offset.
    pub greedy: OptimisedConfig,
    /// H: the decisions planned (1 = the greedy optimiser).
    pub decisions: u32,
    /// Partial sequences kept after each decision.
    pub beam: u32,
    /// Seconds between decisions (the scene's `gaze.period_s`).
    pub period_s: f64,
    /// The head's joint speeds (rad/s): each later view lies within one
    /// period's travel of the one before it.
    pub pan_speed: f64,
    pub tilt_speed: f64,
    /// The prediction term (`horizon-predictive`), if any.
    pub prediction: Option<PredictionParams>,
}

impl HorizonConfig {
    /// The scene's gaze section on a rig, the head speeds from its robot model.
    pub fn from_config(config: &GazeConfig, rig: &Rig) -> Self {
        Self::around(OptimisedConfig::from_config(config, rig.camera, rig.placement), config, rig.robot)
    }

    /// The horizon of `config` (and its prediction term with `horizon-predictive`)
    /// around a greedy configuration, the head speeds from `robot`.
    pub fn around(greedy: OptimisedConfig, config: &GazeConfig, robot: &RobotModel) -> Self {
        Self {
            greedy,
            decisions: config.horizon_decisions,
            beam: config.horizon_beam,
            period_s: config.period_s,
            pan_speed: robot.head_pan_limits().velocity,
            tilt_speed: robot.head_tilt_limits().velocity,
            prediction: (config.method == GazeMethod::HorizonPredictive)
                .then(|| PredictionParams::from_config(config)),
        }
    }

    /// Errors name this type's fields (`greedy.reward.c1`, `decisions`, `beam`, ...).
    pub fn validate(&self) -> Result<(), GazeError> {
        self.greedy.validate().map_err(|GazeError::InvalidConfig(err)| err.within("greedy"))?;
        check_horizon("decisions", self.decisions, "beam", self.beam)?;
        if let Some(prediction) = &self.prediction {
            prediction.validate().map_err(|err| err.within("prediction"))?;
        }
        for (name, x) in
            [("period_s", self.period_s), ("pan_speed", self.pan_speed), ("tilt_speed", self.tilt_speed)]
        {
            if !(x.is_finite() && x > 0.0) {
                return Err(FieldError::new(name, format!("must be finite and > 0, got {x}")).into());
            }
        }
        Ok(())
    }

    /// How far the head can turn between two decisions (pan, tilt), with a
    /// margin for the rounding of the candidates' sums.
    fn reach(&self) -> (f64, f64) {
        let margin = 1e-9;
        (self.pan_speed * self.period_s + margin, self.tilt_speed * self.period_s + margin)
    }

    /// The plan index of decision `d`'s view (and of the robot then), from
    /// decision 0's: `period_s · d` later, on the plan's steps of `step_dt`.
    fn shift(&self, d: usize, step_dt: f64) -> usize {
        (d as f64 * self.period_s / step_dt).round() as usize
    }
}

/// The horizon's two sizes, for [`GazeConfig::validate`] and [`HorizonConfig::validate`].
pub(crate) fn check_horizon(
    decisions_name: &str,
    decisions: u32,
    beam_name: &str,
    beam: u32,
) -> Result<(), FieldError> {
    if !(1..=MAX_HORIZON_DECISIONS).contains(&decisions) {
        return Err(FieldError::new(
            decisions_name,
            format!("must be 1 to {MAX_HORIZON_DECISIONS} decisions, got {decisions}"),
        ));
    }
    if !(1..=crate::MAX_CANDIDATES as u32).contains(&beam) {
        return Err(FieldError::new(
            beam_name,
            format!("must be 1 to {}, got {beam}", crate::MAX_CANDIDATES),
        ));
    }
    Ok(())
}

/// One view of the sequence the last decision planned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedView {
    pub head: HeadTarget,
    /// The plan index the view was scored at.
    pub view_index: usize,
    /// What the view adds: the reward of its voxels, those an earlier view of
    /// the sequence saw counting as just observed.
    pub gain: f64,
}

/// A receding-horizon gaze controller (`--method horizon`).
///
/// Decision `d = 0..H` of a sequence looks from plan index
/// `s_d = min(s + round(d · period_s / step_dt), N − 1)` (`s` the greedy
/// optimiser's view index) and scores Eq. (2) with the sweep of `plan[s_d..]`
/// (the robot's volume at `current + round(d · period_s / step_dt)` left
/// unswept; decision 0's is the greedy's own). A voxel inside an earlier view
/// of the sequence counts as observed at that decision: its age is 0. Other
/// ages are those of the map now (within a few seconds they change little, and
/// the map's update rate is not the gaze's to know).
///
/// The candidates at decision `d ≥ 1` are the primitives from decision
/// `d − 1`'s head, those the head can reach within one period at the robot
/// model's joint speeds and inside the candidate ranges. A beam search keeps the
/// `beam` best partial sequences after each decision (decision 0: the greedy's
/// best candidates in its own order); the sequence with the highest summed gain
/// wins (ties: the smaller first head motion, then the earlier candidates) and
/// its first view is the target. With H = 1 the decision is the greedy's. The
/// decision's `candidates` carry their one-step (greedy) scores, so the chosen
/// one need not score highest; [`Horizon::sequence`] holds the planned views.
///
/// Each view's gain is exact: its frustum's row spans summed on per-row
/// prefix sums of the reward and of the just-observed reward, the spans it
/// shares with earlier views of its sequence (merged per row) swapped from the
/// one to the other. [`Horizon::sequence_gains_reference`] computes the same
/// gains voxel by voxel. Parallel over views; the result does not depend on
/// the number of threads.
#[derive(Debug)]
pub struct Horizon {
    config: HorizonConfig,
    greedy: Optimised,
    /// The sweeps of decisions 1.. whose view index differs from decision 0's.
    sweeps: Vec<Option<SweptVolume>>,
    rewards: RewardMap,
    just_observed: RewardMap,
    sequence: Vec<PlannedView>,
    predictor: Option<Predictor>,
    /// The prediction bonus of the last decision (voxel index, reward).
    bonus: Vec<(usize, f64)>,
}

/// A view scored at one decision of the search.
#[derive(Debug)]
struct View {
    head: HeadTarget,
    spans: Vec<RowSpan>,
    bounds: VoxelBox,
    /// The reward of its frustum (no voxel observed by an earlier view).
    score: f64,
}

/// A partial sequence: per decision, the index of its view in that decision's views.
#[derive(Debug, Clone)]
struct Node {
    views: Vec<usize>,
    gains: Vec<f64>,
    total: f64,
}

impl Horizon {
    pub fn new(config: HorizonConfig) -> Result<Self, GazeError> {
        config.validate()?;
        let greedy = Optimised::new(config.greedy.clone())?;
        Ok(Self {
            predictor: config.prediction.map(Predictor::new),
            config,
            greedy,
            sweeps: Vec::new(),
            rewards: RewardMap::new(),
            just_observed: RewardMap::new(),
            sequence: Vec::new(),
            bonus: Vec::new(),
        })
    }

    pub fn config(&self) -> &HorizonConfig {
        &self.config
    }

    /// The sequence the last decision planned (empty when it held the head).
    pub fn sequence(&self) -> &[PlannedView] {
        &self.sequence
    }

    /// The prediction bonus of the last decision (empty without the term).
    pub fn bonus(&self) -> &[(usize, f64)] {
        &self.bonus
    }

    /// The plan indices of decision `d`'s view and of the robot then.
    fn indices(&self, ctx: &GazeContext, s: usize, d: usize) -> (usize, usize) {
        let last = ctx.plan.len() - 1;
        let shift = self.config.shift(d, ctx.step_dt);
        ((s + shift).min(last), (ctx.current_index + shift).min(last))
    }

    /// The states a decision's sweep covers and the robot's volume it leaves out.
    fn sweep_states(ctx: &GazeContext, view: usize, now: usize) -> SweepStates {
        (ctx.states_from(view), (ctx.plan[now], ctx.joints_at(now)))
    }

    /// Reference for the gains of sequences of heads (each one head per
    /// decision, from decision 0): every voxel of the map tested against every
    /// view, rewards added one by one, the sweeps recomputed voxel by voxel
    /// (once per decision for all the sequences), the last decision's
    /// prediction bonus added where no earlier view saw the voxel. Speed limits
    /// and ranges are not checked.
    pub fn sequence_gains_reference(
        &self,
        ctx: &GazeContext,
        sequences: &[Vec<HeadTarget>],
    ) -> Vec<Vec<f64>> {
        let Some(s) = self.greedy.view_index(ctx) else { return vec![Vec::new(); sequences.len()] };
        let grid = ctx.observations.grid;
        let params = self.config.greedy.reward;
        let decisions = sequences.iter().map(Vec::len).max().unwrap_or(0);
        let sweeps: Vec<SweptVolume> = (0..decisions)
            .map(|d| {
                let (view, now) = self.indices(ctx, s, d);
                let mut swept = SweptVolume::new(&workspace_of(&grid));
                let (states, robot_now) = Self::sweep_states(ctx, view, now);
                let robot_now = if view == s { (ctx.base, ctx.joints) } else { robot_now };
                swept
                    .compute_reference(ctx.robot, &states, 1, Some(&robot_now))
                    .expect("at most u16::MAX states");
                swept
            })
            .collect();
        let gains = |heads: &Vec<HeadTarget>| {
            let frusta: Vec<Frustum> = heads
                .iter()
                .enumerate()
                .map(|(d, head)| self.config.greedy.candidate_frustum(ctx, self.indices(ctx, s, d).0, head))
                .collect();
            (0..heads.len())
                .map(|d| {
                    let times = sweeps[d].times();
                    if d == 0 {
                        return score_frustum_reference(&ctx.observations, times, &params, &frusta[0])
                            + bonus_inside_reference(&grid, &self.bonus, &frusta[0]);
                    }
                    (0..grid.len())
                        .filter(|&n| frusta[d].contains(&grid.centre_of_index(n)))
                        .map(|n| {
                            let centre = grid.centre_of_index(n);
                            if frusta[..d].iter().any(|f| f.contains(&centre)) {
                                return params.reward(0, times[n]);
                            }
                            let age = params.age(ctx.observations.stamps[n], ctx.observations.update_count);
                            let bonus =
                                self.bonus.binary_search_by_key(&n, |b| b.0).map_or(0.0, |b| self.bonus[b].1);
                            params.reward(age, times[n]) + bonus
                        })
                        .sum()
                })
                .collect()
        };
        sequences.par_iter().map(gains).collect()
    }

    /// Computes the sweep of decision `d` (≥ 1) into `sweeps[d − 1]`, unless
    /// it is decision 0's (false).
    fn sweep_of(&mut self, ctx: &GazeContext, s: usize, d: usize) -> bool {
        let (view, now) = self.indices(ctx, s, d);
        if view == s {
            return false;
        }
        let grid = ctx.observations.grid;
        if self.sweeps.len() < d {
            self.sweeps.resize_with(d, || None);
        }
        let swept = match &mut self.sweeps[d - 1] {
            Some(swept) if *swept.grid() == grid => swept,
            slot => slot.insert(SweptVolume::new(&workspace_of(&grid))),
        };
        let (states, robot_now) = Self::sweep_states(ctx, view, now);
        swept.compute(ctx.robot, &states, 1, Some(&robot_now)).expect("at most u16::MAX swept states");
        true
    }
}

type SweepStates = (Vec<(BasePose, JointState)>, (BasePose, JointState));

/// The reward of the voxels of `view` that an earlier view of the sequence
/// saw, minus what they are worth just observed: the row spans the views
/// share, merged per row (both lists are sorted by layer, then row, one span a row).
fn overlap(view: &View, earlier: &[&View], rewards: &RewardMap, just_observed: &RewardMap) -> f64 {
    let earlier: Vec<&View> =
        earlier.iter().copied().filter(|e| !e.bounds.intersection(&view.bounds).is_empty()).collect();
    if earlier.is_empty() {
        return 0.0;
    }
    let mut cursors = vec![0usize; earlier.len()];
    let mut shared: Vec<(u32, u32)> = Vec::with_capacity(earlier.len());
    let mut total = 0.0;
    for span in &view.spans {
        shared.clear();
        for (e, cursor) in earlier.iter().zip(&mut cursors) {
            let spans = &e.spans;
            while *cursor < spans.len() && (spans[*cursor].k, spans[*cursor].j) < (span.k, span.j) {
                *cursor += 1;
            }
            if let Some(other) = spans.get(*cursor).filter(|o| (o.k, o.j) == (span.k, span.j)) {
                let (first, end) = (span.first.max(other.first), span.end.min(other.end));
                if first < end {
                    shared.push((first, end));
                }
            }
        }
        shared.sort_unstable();
        let mut sum_of = |(first, end): (u32, u32)| {
            let part = RowSpan { j: span.j, k: span.k, first, end };
            // Inside both maps' region: a part of a span of `view`.
            total += rewards.span_sum_inside(&part) - just_observed.span_sum_inside(&part);
        };
        let mut run: Option<(u32, u32)> = None;
        for &(first, end) in &shared {
            match &mut run {
                Some((_, run_end)) if first <= *run_end => *run_end = (*run_end).max(end),
                _ => {
                    if let Some(done) = run.replace((first, end)) {
                        sum_of(done);
                    }
                }
            }
        }
        if let Some(done) = run {
            sum_of(done);
        }
    }
    total
}

fn view_of(
    config: &OptimisedConfig,
    ctx: &GazeContext,
    grid: &GridGeometry,
    index: usize,
    head: HeadTarget,
) -> View {
    let frustum = config.candidate_frustum(ctx, index, &head);
    View { head, spans: frustum.rows(grid).collect(), bounds: frustum.bounding_box(grid), score: 0.0 }
}

/// In range and scored: what the beam starts from (a pruned candidate is
/// below the `beam` best).
fn is_scored(candidate: &crate::ScoredCandidate) -> bool {
    candidate.score.is_finite() && !candidate.pruned
}

impl GazeController for Horizon {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision {
        self.sequence.clear();
        let Some(s) = self.greedy.sweep(ctx) else { return GazeDecision::hold(&ctx.joints) };
        self.bonus = match &mut self.predictor {
            Some(predictor) => {
                let swept = self.greedy.swept_volume().expect("swept above");
                predictor.update(ctx, swept, s, &self.config.greedy.reward)
            }
            None => Vec::new(),
        };
        // The beam's first views are the greedy's best `beam`: only those need scores.
        let keep = if self.config.decisions == 1 { 1 } else { self.config.beam as usize };
        let first = self.greedy.decide_swept(ctx, s, &self.bonus, keep, false);
        let Some(chosen) = first.chosen else { return first };
        let head_of = |n: usize| HeadTarget { pan: first.candidates[n].pan, tilt: first.candidates[n].tilt };
        if self.config.decisions == 1 {
            let gain = first.candidates[chosen].score;
            self.sequence.push(PlannedView { head: head_of(chosen), view_index: s, gain });
            return first;
        }
        let grid = ctx.observations.grid;
        let config = &self.config.greedy.clone();
        let motion =
            |h: &HeadTarget| (h.pan - ctx.joints.head_pan).abs() + (h.tilt - ctx.joints.head_tilt).abs();

        // Decision 0: the greedy's best candidates, in its order (score, then motion, then index).
        let mut order: Vec<usize> =
            (0..first.candidates.len()).filter(|&n| is_scored(&first.candidates[n])).collect();
        order.sort_by(|&a, &b| {
            let (ha, hb) = (head_of(a), head_of(b));
            first.candidates[b]
                .score
                .total_cmp(&first.candidates[a].score)
                .then(motion(&ha).total_cmp(&motion(&hb)))
                .then(a.cmp(&b))
        });
        order.truncate(self.config.beam as usize);
        let mut views: Vec<Vec<View>> = vec![
            order
                .par_iter()
                .map(|&n| View {
                    score: first.candidates[n].score,
                    ..view_of(config, ctx, &grid, s, head_of(n))
                })
                .collect(),
        ];
        let first_index: Vec<usize> = order.clone();
        let mut nodes: Vec<Node> = (0..order.len())
            .map(|v| Node { views: vec![v], gains: vec![views[0][v].score], total: views[0][v].score })
            .collect();

        let (pan_reach, tilt_reach) = self.config.reach();
        for d in 1..self.config.decisions as usize {
            let (index, _) = self.indices(ctx, s, d);
            // The children of every node: reachable candidates in range, each head scored once.
            let mut heads: Vec<HeadTarget> = Vec::new();
            let mut children: Vec<(usize, usize)> = Vec::new();
            for (n, node) in nodes.iter().enumerate() {
                let last = views[d - 1][*node.views.last().expect("a view per decision")].head;
                let from = JointState { head_pan: last.pan, head_tilt: last.tilt, ..ctx.joints };
                for head in config.candidates.head_poses(&from) {
                    let reachable = (head.pan - last.pan).abs() <= pan_reach
                        && (head.tilt - last.tilt).abs() <= tilt_reach;
                    if !(reachable && config.in_range(&head)) {
                        continue;
                    }
                    let same = |h: &HeadTarget| {
                        h.pan.to_bits() == head.pan.to_bits() && h.tilt.to_bits() == head.tilt.to_bits()
                    };
                    let v = heads.iter().position(same).unwrap_or_else(|| {
                        heads.push(head);
                        heads.len() - 1
                    });
                    children.push((n, v));
                }
            }
            if children.is_empty() {
                break;
            }
            let mut scored: Vec<View> =
                heads.par_iter().map(|&h| view_of(config, ctx, &grid, index, h)).collect();
            let region = scored.iter().fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, v| b.union(&v.bounds));
            // The sweep of this decision (decision 0's where the view has not moved on).
            let params = config.reward;
            let own = self.sweep_of(ctx, s, d);
            let times = if own {
                self.sweeps[d - 1].as_ref().expect("computed above").times()
            } else {
                self.greedy.swept_volume().expect("the greedy swept").times()
            };
            self.rewards.build(&ctx.observations, times, &params, region);
            self.rewards.add_bonus(&self.bonus);
            self.just_observed.build_just_observed(&ctx.observations, times, &params, region);
            let rewards = &self.rewards;
            scored.par_iter_mut().for_each(|v| v.score = rewards.total(v.spans.iter().copied()));

            let just_observed = &self.just_observed;
            let earlier_views = &views;
            let gains: Vec<f64> = children
                .par_iter()
                .map(|&(n, v)| {
                    let earlier: Vec<&View> =
                        nodes[n].views.iter().enumerate().map(|(e, &i)| &earlier_views[e][i]).collect();
                    scored[v].score - overlap(&scored[v], &earlier, rewards, just_observed)
                })
                .collect();
            // Nodes without a reachable child are carried as they are.
            let mut next: Vec<Node> = nodes
                .iter()
                .enumerate()
                .filter(|(n, _)| !children.iter().any(|c| c.0 == *n))
                .map(|(_, node)| node.clone())
                .collect();
            for (&(n, v), &gain) in children.iter().zip(&gains) {
                let mut node = nodes[n].clone();
                node.views.push(v);
                node.gains.push(gain);
                node.total += gain;
                next.push(node);
            }
            next.sort_by(|a, b| {
                let (fa, fb) = (head_of(first_index[a.views[0]]), head_of(first_index[b.views[0]]));
                b.total
                    .total_cmp(&a.total)
                    .then(motion(&fa).total_cmp(&motion(&fb)))
                    .then(first_index[a.views[0]].cmp(&first_index[b.views[0]]))
                    .then(a.views[1..].cmp(&b.views[1..]))
            });
            next.truncate(self.config.beam as usize);
            nodes = next;
            views.push(scored);
        }

        let best = &nodes[0];
        self.sequence = best
            .views
            .iter()
            .zip(&best.gains)
            .enumerate()
            .map(|(d, (&v, &gain))| PlannedView {
                head: views[d][v].head,
                view_index: self.indices(ctx, s, d).0,
                gain,
            })
            .collect();
        let chosen = first_index[best.views[0]];
        GazeDecision {
            target: head_of(chosen),
            candidates: first.candidates,
            chosen: Some(chosen),
            view_index: Some(s),
        }
    }

    /// The sweep decision 0 scored (time indices from the sweep's start).
    fn swept_volume(&self) -> Option<&SweptVolume> {
        self.greedy.swept_volume()
    }

    fn method(&self) -> GazeMethod {
        if self.predictor.is_some() { GazeMethod::HorizonPredictive } else { GazeMethod::Horizon }
    }
}
