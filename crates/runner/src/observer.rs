//! What an episode tells whoever watches it: plain data, borrowed for the
//! length of one call. The runner never knows who listens; `viz` records it
//! into rerun, the benchmarks measure from it, and [`NoObserver`] ignores it.

use nalgebra::Vector3;
use sightline_core::robot::{JointState, RobotModel};
use sightline_core::world::Obstacle;
use sightline_core::{BasePose, DepthFrame};
use sightline_gaze::GazeDecision;
use sightline_gaze::GazeMethod;
use sightline_mapping::{SweptVolume, VoxelMap};
use sightline_planner::{PlanError, ReplanReason};

use crate::Outcome;
use crate::metrics::Timings;

/// An observer's failure (e.g. a recording that cannot be written); it ends the episode.
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// The episode before its first tick.
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    pub scene: &'a str,
    pub method: GazeMethod,
    pub seed: u64,
    pub robot: &'a RobotModel,
    /// Every obstacle of the plant, in the order [`Poses::obstacle_poses`] uses.
    pub obstacles: &'a [Obstacle],
    pub goal: BasePose,
}

/// Where everything is after a step of the plant.
#[derive(Debug, Clone, Copy)]
pub struct Poses<'a> {
    pub tick: u64,
    pub time_s: f64,
    pub robot: &'a RobotModel,
    pub base: BasePose,
    pub joints: JointState,
    pub obstacles: &'a [Obstacle],
    /// Centre and yaw of each obstacle now.
    pub obstacle_poses: &'a [(Vector3<f64>, f64)],
    /// The map as it is now, and every stage's timings so far.
    pub map: &'a VoxelMap,
    pub timings: &'a Timings,
}

/// A depth frame, after the map has integrated it and stamped its frustum.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub tick: u64,
    pub time_s: f64,
    pub frame: &'a DepthFrame,
    /// The base pose the frame was taken from.
    pub base: BasePose,
    pub map: &'a VoxelMap,
}

/// What a replanning check changed.
#[derive(Debug, Clone, Copy)]
pub enum Plan<'a> {
    /// A new plan: its support states' base poses, the guide it was made
    /// with (the route to the goal on the known map, from the base) and, for
    /// a whole-body plan, where its states put the hand (world frame; empty
    /// for a base plan).
    Replanned {
        reason: &'a ReplanReason,
        iterations: u32,
        poses: &'a [BasePose],
        guide: &'a [[f64; 2]],
        hand: &'a [[f64; 3]],
    },
    /// Replanning failed; the base stops until a later check succeeds.
    /// `first` is true for the first failure after a success.
    Failed { reason: &'a ReplanReason, error: &'a PlanError, first: bool },
}

/// One gaze decision and what it was made from.
#[derive(Debug, Clone, Copy)]
pub struct Gaze<'a> {
    pub time_s: f64,
    pub robot: &'a RobotModel,
    /// The plan's base poses the controller was given.
    pub plan: &'a [BasePose],
    pub current_index: usize,
    /// The measured joints at the decision.
    pub joints: JointState,
    pub decision: &'a GazeDecision,
    /// The swept volume the controller scored the candidates with, if it uses one.
    pub swept: Option<&'a SweptVolume>,
}

/// A ground-truth contact: the episode ends with it.
#[derive(Debug, Clone, Copy)]
pub struct Contact<'a> {
    pub time_s: f64,
    pub base: BasePose,
    pub obstacle: &'a str,
}

/// How the episode ended.
#[derive(Debug, Clone, Copy)]
pub struct End<'a> {
    pub outcome: Outcome,
    pub time_s: f64,
    pub map: &'a VoxelMap,
}

/// Watches an episode. Every method has an empty default, so an observer
/// implements only what it needs; an error from any of them ends the run.
pub trait Observer {
    fn setup(&mut self, _setup: &Setup) -> Result<(), ObserverError> {
        Ok(())
    }
    fn poses(&mut self, _poses: &Poses) -> Result<(), ObserverError> {
        Ok(())
    }
    fn frame(&mut self, _frame: &Frame) -> Result<(), ObserverError> {
        Ok(())
    }
    fn plan(&mut self, _plan: &Plan) -> Result<(), ObserverError> {
        Ok(())
    }
    fn gaze(&mut self, _gaze: &Gaze) -> Result<(), ObserverError> {
        Ok(())
    }
    fn contact(&mut self, _contact: &Contact) -> Result<(), ObserverError> {
        Ok(())
    }
    fn end(&mut self, _end: &End) -> Result<(), ObserverError> {
        Ok(())
    }
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl Observer for NoObserver {}
