//! The paper's optimised gaze (Sec. III): greedy search over head poses for the
//! largest total reward inside the field of view.

use sightline_core::field::{self, FieldError};
use sightline_core::world::Workspace;
use sightline_core::{JointState, PinholeCamera};
use sightline_mapping::{Frustum, GridGeometry, SweptVolume};

use crate::reward::{BoundScratch, RewardParams, Score, score_frusta_pruned, score_frustum_reference};
use crate::view::CameraPlacement;
use crate::{
    GazeConfig, GazeContext, GazeController, GazeDecision, GazeError, GazeMethod, HeadTarget, Primitives,
    ScoredCandidate,
};

/// The head poses considered at each decision, in order: every pan with every
/// tilt, pan outermost.
#[derive(Debug, Clone, PartialEq)]
pub enum Candidates {
    /// Offsets from the measured head pan and tilt (the reference code's 3D primitives).
    Relative { pan_deltas: Vec<f64>, tilt_deltas: Vec<f64> },
    /// Absolute pan and tilt joint positions (the paper's 2D primitives).
    Absolute { pans: Vec<f64>, tilts: Vec<f64> },
}

impl Candidates {
    pub fn len(&self) -> usize {
        match self {
            Candidates::Relative { pan_deltas: p, tilt_deltas: t }
            | Candidates::Absolute { pans: p, tilts: t } => p.len() * t.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The candidate head poses for a measured head.
    pub fn head_poses(&self, measured: &JointState) -> Vec<HeadTarget> {
        let (pans, tilts, offset) = match self {
            Candidates::Relative { pan_deltas, tilt_deltas } => {
                (pan_deltas, tilt_deltas, (measured.head_pan, measured.head_tilt))
            }
            Candidates::Absolute { pans, tilts } => (pans, tilts, (0.0, 0.0)),
        };
        pans.iter()
            .flat_map(|&pan| {
                tilts.iter().map(move |&tilt| HeadTarget { pan: offset.0 + pan, tilt: offset.1 + tilt })
            })
            .collect()
    }

    fn values(&self) -> impl Iterator<Item = f64> + '_ {
        let (a, b) = match self {
            Candidates::Relative { pan_deltas: a, tilt_deltas: b }
            | Candidates::Absolute { pans: a, tilts: b } => (a, b),
        };
        a.iter().chain(b).copied()
    }
}

/// Parameters of [`Optimised`].
#[derive(Debug, Clone, PartialEq)]
pub struct OptimisedConfig {
    pub reward: RewardParams,
    pub candidates: Candidates,
    /// Candidates outside these closed pan / tilt intervals score −∞ and are never chosen.
    pub pan_range: [f64; 2],
    pub tilt_range: [f64; 2],
    /// The scoring frustum: full opening angles (rad) and range cut-off (m).
    pub hfov: f64,
    pub vfov: f64,
    pub view_range: f64,
    /// The sweep and the scored camera poses start at plan index
    /// `min(current + sweep_offset, N − 1)`.
    pub sweep_offset: usize,
    pub placement: CameraPlacement,
}

impl OptimisedConfig {
    /// The configured gaze parameters with the depth camera's field of view,
    /// its candidates read as `config.primitives` says, on a camera placement.
    pub fn from_config(config: &GazeConfig, camera: &PinholeCamera, placement: CameraPlacement) -> Self {
        let (pans, tilts) = (config.pan_deltas.clone(), config.tilt_deltas.clone());
        Self {
            reward: RewardParams::from_config(config),
            candidates: match config.primitives {
                Primitives::Relative => Candidates::Relative { pan_deltas: pans, tilt_deltas: tilts },
                Primitives::Absolute => Candidates::Absolute { pans, tilts },
            },
            pan_range: config.candidate_pan_range,
            tilt_range: config.candidate_tilt_range,
            hfov: camera.hfov(),
            vfov: camera.vfov(),
            view_range: config.view_range_m,
            sweep_offset: config.sweep_offset as usize,
            placement,
        }
    }

    /// Errors name this type's fields (`reward.c1`, `candidates`, `pan_range`, `hfov`, ...).
    pub fn validate(&self) -> Result<(), GazeError> {
        self.reward.validate().map_err(|err| err.within("reward"))?;
        if self.candidates.is_empty() || !self.candidates.values().all(f64::is_finite) {
            return Err(FieldError::new(
                "candidates",
                format!("must be non-empty and finite, got {:?}", self.candidates),
            )
            .into());
        }
        field::interval("pan_range", self.pan_range, false)?;
        field::interval("tilt_range", self.tilt_range, false)?;
        let angle = |a: f64, name: &str| {
            if a > 0.0 && a < std::f64::consts::PI {
                Ok(())
            } else {
                Err(FieldError::new(name, format!("must be in (0, π) rad, got {a}")))
            }
        };
        angle(self.hfov, "hfov")?;
        angle(self.vfov, "vfov")?;
        field::non_negative("view_range", self.view_range)?;
        Ok(())
    }

    /// The frustum a head pose is scored with, from plan state `view` (its
    /// planned torso lift, or the measured one when the arm is held).
    pub fn candidate_frustum(&self, ctx: &GazeContext, view: usize, head: &HeadTarget) -> Frustum {
        let joints = JointState { head_pan: head.pan, head_tilt: head.tilt, ..ctx.joints_at(view) };
        let world_from_camera = self.placement.world_from_camera(ctx.robot, &ctx.plan[view], &joints);
        Frustum::new(world_from_camera, self.hfov, self.vfov, self.view_range)
    }

    pub fn in_range(&self, head: &HeadTarget) -> bool {
        let within = |r: [f64; 2], x: f64| r[0] <= x && x <= r[1];
        within(self.pan_range, head.pan) && within(self.tilt_range, head.tilt)
    }
}

/// The paper's optimised gaze controller.
///
/// Each decision, with `N` plan states and `s = min(current + sweep_offset, N − 1)`:
/// 1. the swept volume of `plan[s..]` (the mapping crate's [`SweptVolume`]) at
///    the measured joints, the robot's measured current volume left unswept;
///    its time index `v = n − s + 1` for the earliest plan index `n` sweeping a
///    voxel, so `v` counts plan steps from the sweep's start (1 = `plan[s]`);
/// 2. the reward of every voxel by Eq. (2) ([`RewardParams`]);
/// 3. every candidate head pose ([`Candidates`]) in range gets the camera pose
///    at `plan[s]` with its pan and tilt and the measured torso lift, and scores
///    the total reward of the voxels whose centres are inside its [`Frustum`];
///    out-of-range candidates score −∞. With whole-number rewards (the
///    paper's) each first gets an upper bound from the map's cube stamps
///    ([`score_bounds`](crate::score_bounds)); in order of their bounds, only
///    those whose bound reaches the best score so far are scored
///    ([`score_frusta_pruned`]), from per-row prefix sums
///    ([`RewardMap`](crate::RewardMap)) built one layer at a time over their
///    frusta ([`score_frusta`](crate::score_frusta)); the others keep their
///    bound and are marked `pruned`: they could not have won;
/// 4. the highest score wins; ties go to the smaller head motion
///    `|Δpan| + |Δtilt|` from the measured head, then to the earlier candidate.
///    With no candidate in range the head holds.
///
/// Scores and bounds are computed in parallel, each an exact whole number
/// (or, for fractional rewards, every layer's share added in layer order), so
/// the decision does not depend on the number of threads.
#[derive(Debug)]
pub struct Optimised {
    config: OptimisedConfig,
    swept: Option<SweptVolume>,
    bounds: BoundScratch,
}

impl Optimised {
    pub fn new(config: OptimisedConfig) -> Result<Self, GazeError> {
        config.validate()?;
        Ok(Self { config, swept: None, bounds: BoundScratch::default() })
    }

    pub fn config(&self) -> &OptimisedConfig {
        &self.config
    }

    /// The plan index the sweep starts at and the candidates are scored at.
    pub fn view_index(&self, ctx: &GazeContext) -> Option<usize> {
        let last = ctx.plan.len().checked_sub(1)?;
        Some(ctx.current_index.saturating_add(self.config.sweep_offset).min(last))
    }

    /// The frustum a head pose is scored with, from plan state `view`.
    pub fn candidate_frustum(&self, ctx: &GazeContext, view: usize, head: &HeadTarget) -> Frustum {
        self.config.candidate_frustum(ctx, view, head)
    }

    /// Reference for [`GazeController::decide`]: the per-voxel reference sweep,
    /// and every candidate scored by testing every voxel of the map.
    pub fn decide_reference(&mut self, ctx: &GazeContext) -> GazeDecision {
        match self.sweep_reference(ctx) {
            Some(s) => self.decide_swept(ctx, s, &[], 1, true),
            None => GazeDecision::hold(&ctx.joints),
        }
    }

    /// Step 1: the swept volume from `plan[s]` (time index 1 at `plan[s]`),
    /// kept for [`Self::decide_swept`]; `s`, or `None` without a plan.
    pub fn sweep(&mut self, ctx: &GazeContext) -> Option<usize> {
        self.sweep_with(ctx, false)
    }

    /// Reference for [`Self::sweep`]: the per-voxel reference sweep.
    pub fn sweep_reference(&mut self, ctx: &GazeContext) -> Option<usize> {
        self.sweep_with(ctx, true)
    }

    fn sweep_with(&mut self, ctx: &GazeContext, reference: bool) -> Option<usize> {
        let s = self.view_index(ctx)?;
        let grid = ctx.observations.grid;
        let swept = match &mut self.swept {
            Some(swept) if *swept.grid() == grid => swept,
            slot => slot.insert(SweptVolume::new(&workspace_of(&grid))),
        };
        let states = ctx.states_from(s);
        let current = (ctx.base, ctx.joints);
        let computed = if reference {
            swept.compute_reference(ctx.robot, &states, 1, Some(&current))
        } else {
            swept.compute(ctx.robot, &states, 1, Some(&current))
        };
        // The only error is a trajectory longer than u16::MAX states, cut above.
        computed.expect("at most u16::MAX swept states");
        Some(s)
    }

    /// Steps 2–4 on the sweep of the last [`Self::sweep`] from view index `s`,
    /// each voxel's reward raised by `bonus` (voxel index and a whole-number
    /// reward, sorted by index, each index once; empty for the paper's rewards).
    /// Candidates that cannot be among the `keep` best (1 for the winner) are
    /// not scored ([`score_frusta_pruned`]) unless `reference` asks for every
    /// score from the brute-force scorer.
    ///
    /// # Panics
    /// Without a sweep of this grid.
    pub fn decide_swept(
        &mut self,
        ctx: &GazeContext,
        s: usize,
        bonus: &[(usize, f64)],
        keep: usize,
        reference: bool,
    ) -> GazeDecision {
        let grid = ctx.observations.grid;
        let swept = self.swept.as_ref().filter(|w| *w.grid() == grid).expect("a sweep of this grid");
        let config = &self.config;
        let heads = config.candidates.head_poses(&ctx.joints);
        let frusta: Vec<Option<Frustum>> = heads
            .iter()
            .map(|head| config.in_range(head).then(|| config.candidate_frustum(ctx, s, head)))
            .collect();
        let params = config.reward;
        let scores: Vec<Score> = if reference {
            frusta
                .iter()
                .map(|f| {
                    Score::Exact(f.map_or(f64::NEG_INFINITY, |f| {
                        score_frustum_reference(&ctx.observations, swept.times(), &params, &f)
                            + bonus_inside_reference(&grid, bonus, &f)
                    }))
                })
                .collect()
        } else {
            let scored: Vec<Frustum> = frusta.iter().flatten().copied().collect();
            let mut totals = score_frusta_pruned(
                &ctx.observations,
                swept.into(),
                &params,
                bonus,
                &scored,
                keep,
                &mut self.bounds,
            )
            .into_iter();
            frusta
                .iter()
                .map(|f| {
                    f.map_or(Score::Exact(f64::NEG_INFINITY), |_| totals.next().expect("one per frustum"))
                })
                .collect()
        };
        // A pruned candidate's bound is below the winner's score: never chosen.
        let exact = |n: usize| match scores[n] {
            Score::Exact(score) => Some(score),
            Score::Below(_) => None,
        };

        // 4. The winner.
        let motion =
            |h: &HeadTarget| (h.pan - ctx.joints.head_pan).abs() + (h.tilt - ctx.joints.head_tilt).abs();
        let chosen = (0..heads.len())
            .filter(|&n| frusta[n].is_some())
            .filter_map(|n| exact(n).map(|score| (n, score)))
            .max_by(|&(a, score_a), &(b, score_b)| {
                score_a
                    .total_cmp(&score_b)
                    .then(motion(&heads[b]).total_cmp(&motion(&heads[a])))
                    .then(b.cmp(&a))
            })
            .map(|(n, _)| n);
        let candidates = heads
            .iter()
            .zip(&scores)
            .map(|(h, &score)| {
                let (score, pruned) = match score {
                    Score::Exact(score) => (score, false),
                    Score::Below(bound) => (bound, true),
                };
                ScoredCandidate { pan: h.pan, tilt: h.tilt, score, pruned }
            })
            .collect();
        let target =
            chosen.map_or(HeadTarget { pan: ctx.joints.head_pan, tilt: ctx.joints.head_tilt }, |n| heads[n]);
        GazeDecision { target, candidates, chosen, view_index: Some(s) }
    }
}

/// Reference for a bonus's share of a frustum's score: every bonus voxel's
/// centre tested against the frustum.
pub fn bonus_inside_reference(grid: &GridGeometry, bonus: &[(usize, f64)], frustum: &Frustum) -> f64 {
    bonus.iter().filter(|(n, _)| frustum.contains(&grid.centre_of_index(*n))).map(|(_, b)| b).sum()
}

impl GazeController for Optimised {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision {
        match self.sweep(ctx) {
            Some(s) => self.decide_swept(ctx, s, &[], 1, false),
            None => GazeDecision::hold(&ctx.joints),
        }
    }

    /// The swept volume of the last decision (time indices from the sweep's start).
    fn swept_volume(&self) -> Option<&SweptVolume> {
        self.swept.as_ref()
    }

    fn method(&self) -> GazeMethod {
        GazeMethod::Optimised
    }
}

pub(crate) fn workspace_of(grid: &GridGeometry) -> Workspace {
    Workspace {
        nx: grid.nx,
        ny: grid.ny,
        nz: grid.nz,
        voxel_size: grid.voxel_size,
        origin: Some([grid.origin.x, grid.origin.y, grid.origin.z]),
    }
}
