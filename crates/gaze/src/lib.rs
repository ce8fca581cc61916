//! `sightline-gaze`: where the head camera should look next.
//!
//! It owns the gaze section of a scene ([`GazeConfig`], [`GazeMethod`], checked
//! by [`GazeConfig::validate`]) and the gaze controllers behind one trait,
//! [`GazeController`]:
//! - [`Constant`]: the head stays fixed relative to the base;
//! - [`Panning`]: pans back and forth at a constant rate, tilted so the optical
//!   axis meets the floor at 30°;
//! - [`LookAhead`]: aims at the planned base position a fixed time ahead;
//! - [`Optimised`]: the paper's greedy search (Finean et al., RA-L 2022, Sec. III):
//!   a per-voxel reward (Eq. 2) from the swept volume of the plan and the map's
//!   "last observed" stamps, summed over each candidate head pose's field-of-view
//!   frustum, the best candidate wins;
//! - [`Horizon`]: a receding-horizon search beyond the paper: the best sequence
//!   of views over the next H decisions (beam search over the same primitives,
//!   each view's voxels counted as observed for the views after it, within the
//!   head's joint speeds), the first executed;
//! - [`Predictive`]: the optimised search with moving obstacles in the reward
//!   ([`Predictor`]: clusters of the map tracked under a constant-velocity
//!   model, the voxels of a path that meets the plan soon worth observing);
//!   `horizon-predictive` is the horizon search with the same term.
//!
//! Scoring is exact and fast: the reward map is built as per-row prefix sums
//! ([`RewardMap`]), and each candidate's frustum (the mapping crate's
//! [`Frustum`], the same one that stamps the map) adds up two lookups per grid
//! row it touches ([`score_frustum`]). A decision builds the map one layer at a
//! time and scores every candidate's rows of that layer before the next
//! ([`score_frusta`]), so the lookups hit a layer still in cache. Only the
//! candidates that can still win are scored: each first gets an upper bound
//! from cubes of the map ([`score_bounds`]), and in order of bound the rest
//! are skipped once theirs falls below the best score so far
//! ([`score_frusta_pruned`]). A brute-force scorer ([`score_frustum_reference`],
//! [`Optimised::decide_reference`]) tests every voxel of the map and is tested
//! to give identical scores (bounds no lower for the skipped) and the
//! identical winner.
//!
//! It works from plain data only — the map's stamps, the robot model, the
//! planned base poses and the measured joints ([`GazeContext`]) — so it runs the
//! same on a real robot. It does not integrate depth, plan, move the head or
//! simulate anything.

mod baselines;
mod config;
mod horizon;
mod optimised;
mod predictive;
mod reward;
mod view;

use sightline_core::{ArmJoints, BasePose, FieldError, JointState, PinholeCamera, RobotModel};
use sightline_mapping::{GridGeometry, SweptVolume, VoxelMap};

pub use baselines::{Constant, LookAhead, Panning};
pub use config::{
    GazeConfig, GazeMethod, MAX_CANDIDATE_OFFSET, MAX_CANDIDATES, MAX_PANNING_RATE, MAX_PERIOD_S, Primitives,
};
pub use horizon::{Horizon, HorizonConfig, MAX_HORIZON_DECISIONS, PlannedView};
pub use optimised::{Candidates, Optimised, OptimisedConfig, bonus_inside_reference};
pub use predictive::{PredictionParams, Predictive, Predictor};
pub use reward::{
    BoundScratch, MAX_REWARD, RewardMap, RewardParams, Score, Sweep, score_bounds, score_frusta,
    score_frusta_pruned, score_frustum, score_frustum_reference,
};
pub use sightline_mapping::Frustum;
pub use sightline_mapping::{STAMP_CUBE, Track, TrackerParams};
pub use view::{CameraPlacement, aim_at, tilt_for_elevation};

/// The paper's Panning baseline: the optical axis meets the floor at this angle.
pub const PANNING_FLOOR_ANGLE: f64 = std::f64::consts::FRAC_PI_6;

/// What the map knows about when each voxel was last observed: plain data, so
/// any map (or a test) can provide it.
#[derive(Debug, Clone, Copy)]
pub struct Observations<'a> {
    pub grid: GridGeometry,
    /// Per voxel (the grid's linear order), the sensor-update count at which it
    /// was last inside the observation frustum; 0 = never observed.
    pub stamps: &'a [u32],
    /// Sensor updates so far; a voxel's age is `update_count − stamp`.
    pub update_count: u32,
    /// The map's occupancy, for controllers that track moving obstacles.
    pub occupancy: Option<OccupancyView<'a>>,
    /// Per cube of [`STAMP_CUBE`]³ voxels (`grid.cubes(STAMP_CUBE)`, its
    /// linear order), a stamp no voxel of the cube is older than
    /// ([`VoxelMap::cube_stamps`](sightline_mapping::VoxelMap::cube_stamps));
    /// without them, bounds on a view's reward ([`score_bounds`]) take every
    /// voxel as the oldest.
    pub cube_stamps: Option<&'a [u32]>,
}

/// A map's occupancy as plain data.
#[derive(Debug, Clone, Copy)]
pub struct OccupancyView<'a> {
    /// Per voxel, log-odds occupancy; NaN = unknown.
    pub log_odds: &'a [f32],
    /// Above this a voxel is occupied.
    pub occupied_above: f32,
}

impl<'a> Observations<'a> {
    /// Stamps without occupancy.
    ///
    /// # Panics
    /// If `stamps` does not hold one value per voxel of `grid`.
    pub fn new(grid: GridGeometry, stamps: &'a [u32], update_count: u32) -> Self {
        assert_eq!(stamps.len(), grid.len(), "one stamp per voxel");
        Self { grid, stamps, update_count, occupancy: None, cube_stamps: None }
    }

    /// # Panics
    /// If `cube_stamps` does not hold one value per cube of `grid.cubes(STAMP_CUBE)`.
    pub fn with_cube_stamps(self, cube_stamps: &'a [u32]) -> Self {
        assert_eq!(cube_stamps.len(), self.grid.cubes(STAMP_CUBE).len(), "one stamp per cube");
        Self { cube_stamps: Some(cube_stamps), ..self }
    }

    /// # Panics
    /// If `occupancy` does not hold one value per voxel.
    pub fn with_occupancy(self, occupancy: OccupancyView<'a>) -> Self {
        assert_eq!(occupancy.log_odds.len(), self.grid.len(), "one log-odds per voxel");
        Self { occupancy: Some(occupancy), ..self }
    }
}

impl<'a> From<&'a VoxelMap> for Observations<'a> {
    fn from(map: &'a VoxelMap) -> Self {
        Self::new(*map.grid(), map.stamps(), map.update_count())
            .with_occupancy(OccupancyView {
                log_odds: map.log_odds(),
                occupied_above: map.occupied_log_odds(),
            })
            .with_cube_stamps(map.cube_stamps())
    }
}

/// Everything a controller may use for one decision.
#[derive(Debug, Clone, Copy)]
pub struct GazeContext<'a> {
    pub observations: Observations<'a>,
    pub robot: &'a RobotModel,
    /// The planned base poses (support states), `step_dt` seconds apart; `plan[0]`
    /// is the plan's start.
    pub plan: &'a [BasePose],
    /// The plan index of the present (the state the robot is at or just past).
    pub current_index: usize,
    /// Seconds between plan states (the paper: 0.5 s).
    pub step_dt: f64,
    /// The measured base pose.
    pub base: BasePose,
    /// The measured arm (with the torso lift it gives) and head pan/tilt.
    pub joints: JointState,
    /// The arm's planned joints at each plan state, for a whole-body plan
    /// (one per pose of `plan`); empty when the arm is held at `joints`.
    pub plan_arm: &'a [ArmJoints],
    /// Seconds since the start of the episode.
    pub time: f64,
}

impl GazeContext<'_> {
    /// The robot's joints at plan state `i`: the planned arm, or the held one,
    /// with the measured head.
    pub fn joints_at(&self, i: usize) -> JointState {
        JointState { arm: self.plan_arm.get(i).copied().unwrap_or(self.joints.arm), ..self.joints }
    }

    /// The plan's states from index `first` on, the whole body where the plan
    /// has it (at most `u16::MAX`: the swept volume's time indices).
    pub fn states_from(&self, first: usize) -> Vec<(BasePose, JointState)> {
        (first..self.plan.len()).take(u16::MAX as usize).map(|i| (self.plan[i], self.joints_at(i))).collect()
    }
}

/// A head goal: pan and tilt joint positions (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadTarget {
    pub pan: f64,
    pub tilt: f64,
}

/// One candidate head pose the optimised controller scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredCandidate {
    pub pan: f64,
    pub tilt: f64,
    /// The total reward inside its frustum; −∞ when outside the candidate
    /// ranges; when `pruned`, an upper bound on it.
    pub score: f64,
    /// Not scored, since its bound ([`score_bounds`]) fell below the winner's
    /// score (below the `keep`-th best, [`Optimised::decide_swept`]): it
    /// could not have won.
    pub pruned: bool,
}

/// What a controller decided.
#[derive(Debug, Clone, PartialEq)]
pub struct GazeDecision {
    pub target: HeadTarget,
    /// Every candidate in the controller's order (empty for the baselines).
    pub candidates: Vec<ScoredCandidate>,
    /// Index of the winner in `candidates`; `None` when no candidate was in
    /// range (the target then holds the measured head).
    pub chosen: Option<usize>,
    /// The plan index whose state the candidates were scored at.
    pub view_index: Option<usize>,
}

impl GazeDecision {
    /// A decision that only names a target.
    pub fn target(target: HeadTarget) -> Self {
        Self { target, candidates: Vec::new(), chosen: None, view_index: None }
    }

    /// Keep the head where it is.
    pub fn hold(joints: &JointState) -> Self {
        Self::target(HeadTarget { pan: joints.head_pan, tilt: joints.head_tilt })
    }
}

/// A gaze controller: called once per gaze period with the current context.
pub trait GazeController: Send + std::fmt::Debug {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision;

    fn method(&self) -> GazeMethod;

    /// The swept volume the last decision scored, for controllers that use one.
    fn swept_volume(&self) -> Option<&SweptVolume> {
        None
    }
}

/// Why a gaze controller cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GazeError {
    #[error("invalid gaze configuration")]
    InvalidConfig(#[from] FieldError),
}

/// What a controller needs to know of the robot and its camera.
#[derive(Debug, Clone, Copy)]
pub struct Rig<'a> {
    pub robot: &'a RobotModel,
    /// The depth camera (its field of view is the scoring frustum's).
    pub camera: &'a PinholeCamera,
    /// How head joints place the camera.
    pub placement: CameraPlacement,
    /// The head pose the episode starts with (what [`Constant`] keeps).
    pub initial: JointState,
}

/// The controller a configuration asks for, on a rig: the one factory every
/// experiment uses.
pub fn controller(config: &GazeConfig, rig: &Rig) -> Result<Box<dyn GazeController>, GazeError> {
    config.validate()?;
    Ok(match config.method {
        GazeMethod::Constant => {
            Box::new(Constant::new(HeadTarget { pan: rig.initial.head_pan, tilt: rig.initial.head_tilt }))
        }
        GazeMethod::Panning => Box::new(Panning::from_config(config, rig)?),
        GazeMethod::LookAhead => Box::new(LookAhead::new(config.look_ahead_s, rig.placement)?),
        GazeMethod::Optimised => {
            Box::new(Optimised::new(OptimisedConfig::from_config(config, rig.camera, rig.placement))?)
        }
        GazeMethod::Horizon | GazeMethod::HorizonPredictive => {
            Box::new(Horizon::new(HorizonConfig::from_config(config, rig))?)
        }
        GazeMethod::Predictive => Box::new(Predictive::new(
            OptimisedConfig::from_config(config, rig.camera, rig.placement),
            PredictionParams::from_config(config),
        )?),
    })
}
