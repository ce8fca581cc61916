//! `sightline-mapping`: what the robot knows about its surroundings, on a voxel
//! grid over the scene's workspace.
//!
//! It owns:
//! - [`GridGeometry`]: the grid's dimensions, indexing (x fastest) and voxel centres;
//! - [`Frustum`]: THE field-of-view definition (pinhole pyramid with a spherical
//!   range cut-off), with exact per-row voxel intervals for fast consumers such as
//!   the gaze controller's scoring;
//! - [`VoxelMap`]: log-odds occupancy integrated from depth frames, the per-voxel
//!   "last observed" stamp set by the observation frustum, and coverage;
//! - [`RowBits`]: one bit per cell of a grid's rows, a row's run of cells a few
//!   words (the map's clamp and hit flags; the 2D bench's reachable cells);
//! - [`DistanceField`]: the planner's signed distance to occupied space, a 2D
//!   ground field over the occupied voxels in the robot's height band;
//! - [`DistanceField3d`]: the whole-body planner's signed distance to occupied
//!   space, a 3D field over every occupied voxel;
//! - [`SweptVolume`]: the earliest time index at which a planned trajectory's
//!   body occupies each voxel (the paper's Eq. 1);
//! - [`MotionTracker`]: moving obstacles tracked from the map alone (clusters of
//!   occupied ground cells that appear and vanish, constant-velocity tracks).
//!
//! It does not cast rays into the scene (the sensor does), score gaze
//! candidates (the gaze crate does) or plan (the planner does). Every fast
//! path has a plain reference implementation beside it, tested to agree exactly.

mod bits;
mod distance;
mod distance3d;
mod frustum;
mod grid;
mod map;
mod swept;
mod tracking;

pub use bits::RowBits;
pub use distance::{DistanceField, HeightBand};
pub use distance3d::DistanceField3d;
pub use frustum::{Frustum, LayerRows, RowSpan};
pub use grid::{GridGeometry, VoxelBox};
pub use map::{IntegrationReport, Occupancy, OccupancyParams, RegionCoverage, STAMP_CUBE, VoxelMap};
pub use swept::SweptVolume;
pub use tracking::{GroundView, MotionTracker, Track, TrackerParams};

/// Errors of the mapping operations.
#[derive(Debug, thiserror::Error)]
pub enum MappingError {
    #[error("invalid occupancy parameters")]
    InvalidOccupancyParams(#[source] sightline_core::field::FieldError),
    #[error("depth image {image:?} with {pixels} pixels does not match the camera's {camera:?}")]
    ImageSize { camera: (u32, u32), image: (u32, u32), pixels: usize },
    #[error("invalid camera {0:?}: focal lengths must be positive and all values finite")]
    InvalidCamera(sightline_core::PinholeCamera),
    #[error("trajectory of {0} states exceeds the swept volume's 65535 time indices")]
    TrajectoryTooLong(usize),
}
