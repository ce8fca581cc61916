//! The voxel map: log-odds occupancy from depth frames, the per-voxel
//! "last observed" stamp, and coverage.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sightline_core::field::FieldError;
use sightline_core::world::Workspace;
use sightline_core::{DepthFrame, DepthImage};

use crate::MappingError;
use crate::bits::RowBits;
use crate::frustum::{Frustum, LayerRows, RowSpan};
use crate::grid::{GridGeometry, VoxelBox};

/// What [`VoxelMap::coverage_in`] counts in a region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionCoverage {
    pub voxels: u64,
    /// Ever inside the FOV frustum.
    pub stamped: u64,
    /// Observed by a ray (free or occupied).
    pub seen: u64,
}

impl RegionCoverage {
    pub fn stamped_percent(&self) -> f64 {
        if self.voxels == 0 { 0.0 } else { 100.0 * self.stamped as f64 / self.voxels as f64 }
    }

    pub fn seen_percent(&self) -> f64 {
        if self.voxels == 0 { 0.0 } else { 100.0 * self.seen as f64 / self.voxels as f64 }
    }
}

/// The scene's `mapping` section: the log-odds occupancy model
/// (OctoMap's default probabilities) and what a ray without a return tells.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccupancyParams {
    /// Probability that a voxel holding a depth return is occupied.
    pub p_hit: f64,
    /// Probability that a voxel a ray passed through is occupied.
    pub p_miss: f64,
    /// Clamping bounds of the accumulated probability, so that a voxel can change
    /// state again after a bounded number of contrary observations (dynamic obstacles).
    pub p_min: f64,
    pub p_max: f64,
    /// Voxels above this probability read [`Occupancy::Occupied`], observed ones
    /// at or below it [`Occupancy::Free`].
    pub p_occupied: f64,
    /// Whether a pixel whose ray met nothing up to the camera's `max_range`
    /// ([`DepthImage::NOTHING_IN_RANGE`]) clears its ray from `min_range` to
    /// `max_range`. Off, free space is learnt only from rays that hit
    /// something (the reference code inserts nothing for such a pixel). A
    /// pixel without a return ([`DepthImage::NO_RETURN`]: too near, dropped
    /// out) never clears anything, whatever this says: its ray may end on an
    /// obstacle just in front of the camera, and what lies behind is unseen.
    pub clear_beyond_range: bool,
}

impl Default for OccupancyParams {
    fn default() -> Self {
        Self { p_hit: 0.7, p_miss: 0.4, p_min: 0.12, p_max: 0.97, p_occupied: 0.5, clear_beyond_range: true }
    }
}

impl OccupancyParams {
    /// Probabilities in (0, 1) with `p_miss < 0.5 < p_hit` and `p_min < p_occupied < p_max`.
    pub fn validate(&self) -> Result<(), FieldError> {
        let probabilities = [
            ("p_hit", self.p_hit),
            ("p_miss", self.p_miss),
            ("p_min", self.p_min),
            ("p_max", self.p_max),
            ("p_occupied", self.p_occupied),
        ];
        for (name, p) in probabilities {
            if !(p > 0.0 && p < 1.0) {
                return Err(FieldError::new(name, format!("must be a probability in (0, 1), got {p}")));
            }
        }
        if self.p_hit <= 0.5 {
            return Err(FieldError::new("p_hit", format!("must exceed 0.5, got {}", self.p_hit)));
        }
        if self.p_miss >= 0.5 {
            return Err(FieldError::new("p_miss", format!("must be below 0.5, got {}", self.p_miss)));
        }
        if !(self.p_min < self.p_occupied && self.p_occupied < self.p_max) {
            return Err(FieldError::new(
                "p_occupied",
                format!(
                    "must lie between p_min = {} and p_max = {}, got {}",
                    self.p_min, self.p_max, self.p_occupied
                ),
            ));
        }
        Ok(())
    }
}

fn logit(p: f64) -> f32 {
    (p / (1.0 - p)).ln() as f32
}

/// The occupancy parameters in log-odds, as stored.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LogOdds {
    hit: f32,
    miss: f32,
    min: f32,
    max: f32,
    occupied: f32,
}

impl LogOdds {
    #[inline]
    fn apply(&self, value: f32, delta: f32) -> f32 {
        let prior = if value.is_nan() { 0.0 } else { value };
        (prior + delta).clamp(self.min, self.max)
    }

    /// Whether a voxel going from `before` to `after` changed whether it
    /// reads [`Occupancy::Occupied`] (NaN, unknown, reads not occupied).
    #[inline]
    fn flips(&self, before: f32, after: f32) -> bool {
        (before > self.occupied) != (after > self.occupied)
    }
}

/// What a voxel's occupancy reads as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Occupancy {
    /// Never updated from a depth frame.
    Unknown,
    Free,
    Occupied,
}

/// What one [`VoxelMap::integrate`] call changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntegrationReport {
    /// Distinct voxels that received a hit (occupied) update.
    pub hit_voxels: usize,
    /// Voxels a miss (free) update changed: every voxel seen through except
    /// those already at the free clamp (`p_min`), which a miss leaves as they are.
    pub free_voxels: usize,
    /// The bounding box of the voxels whose occupied reading changed (log-odds
    /// above `p_occupied` before and not after, or the other way): all that
    /// [`crate::DistanceField::update`] and [`crate::DistanceField3d::update`]
    /// need to re-read, since their obstacles are exactly the occupied
    /// voxels. Empty when none changed, as in most frames of a room seen for
    /// a while.
    pub occupied_changed: VoxelBox,
}

/// The map over the workspace.
///
/// Per voxel it stores a log-odds occupancy (`f32`, NaN = never updated) and
/// the sensor-update count at which the voxel was last inside the observation
/// frustum (`u32`, 0 = never). The update count advances once per
/// [`VoxelMap::stamp_frustum`] call, so `age = update_count − stamp` counts
/// sensor updates, and a never-observed voxel has age `update_count`. A voxel is
/// *ever observed* exactly when its stamp is non-zero; coverage counts those.
///
/// Beside the stamps it keeps, per cube of [`STAMP_CUBE`]³ voxels, the last
/// update that stamped every voxel of the cube ([`VoxelMap::cube_stamps`]): a
/// lower bound on each of their stamps, which lets the gaze bound a view's
/// reward from the cubes alone.
///
/// Memory: 8 bytes per voxel plus two bitsets (hits, free clamp: 1 bit per
/// voxel each) and per-frame scratch: about 36 MiB for the default 256 × 256 × 64 map.
#[derive(Debug, Clone)]
pub struct VoxelMap {
    grid: GridGeometry,
    params: OccupancyParams,
    log: LogOdds,
    log_odds: Vec<f32>,
    stamps: Vec<u32>,
    update_count: u32,
    observed: u64,
    /// Per cube of `STAMP_CUBE`³ voxels ([`VoxelMap::cube_grid`]'s order), the
    /// last update that stamped all its voxels; 0 = none has.
    cube_stamps: Vec<u32>,
    /// Per grid row of the last `stamp_frustum` (layer by layer, `j` fastest),
    /// the voxels it stamped, `first..end` (scratch).
    stamped_rows: Vec<[u32; 2]>,
    /// One bit per voxel: the voxel holds a return of the frame being integrated.
    /// All clear between calls.
    hit_marks: RowBits,
    /// One bit per voxel: its log-odds is at the free clamp (a miss leaves it
    /// as it is), so the free-space pass skips 64 such voxels a word.
    at_free_clamp: RowBits,
    /// Per image row of the frame being integrated: its distinct-in-a-run hit
    /// voxels, packed at the row's start, and how many there are (scratch).
    pixel_voxels: Vec<HitVoxel>,
    row_counts: Vec<usize>,
    /// Per image row and tile column of the frame being integrated: the
    /// largest optical depth its pixels see free space up to (scratch).
    row_reach: Vec<f32>,
    /// Distinct hit voxels of the frame being integrated, per layer (scratch).
    layer_hits: Vec<Vec<HitVoxel>>,
}

/// A voxel holding a return, addressed as the map's bitsets address it: its
/// grid row `k·ny + j` and `i` along it. Marking it takes no division and
/// listing it by layer one (`GridGeometry::coords` takes three, which were
/// most of a 640 × 480 frame's serial hit updates).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct HitVoxel {
    row: u32,
    i: u32,
}

impl HitVoxel {
    /// No voxel: a pixel without a return in the map.
    const NONE: Self = Self { row: u32::MAX, i: u32::MAX };

    fn at(grid: &GridGeometry, [i, j, k]: [u32; 3]) -> Self {
        Self { row: grid_row(grid, j, k) as u32, i }
    }

    /// Its layer `k` (one division, once per distinct hit voxel).
    fn layer(&self, grid: &GridGeometry) -> u32 {
        self.row / grid.ny
    }
}

/// The free-space pass cuts the image into up to this many tiles a side and
/// visits each tile's voxels only out to the farthest point its pixels see
/// free space to, not to the camera's whole range: most rays end on the floor
/// or a wall well within it. Finer tiles visit fewer voxels, but each
/// tile's frustum costs a setup per layer and per row, while a voxel at the
/// free clamp costs a bit of a word: since the clamp is skipped by words, 4
/// tiles a side integrate a steady-state frame in 0.79× the time of 8 (2, 3
/// and 5 are within about 12 % of 4; 12 take 1.2× of 8). In an episode, whose
/// map is new to much of what it sees, the gain is smaller (0.96×).
const TILES_PER_SIDE: u32 = 4;

/// The side, in voxels, of the cubes [`VoxelMap::cube_stamps`] keeps a stamp
/// for (the grid's cubes from its first voxel; the last of a short axis is cut
/// short by the grid).
pub const STAMP_CUBE: u32 = 4;

impl VoxelMap {
    /// An empty map (all unknown, never observed) with the default occupancy model.
    pub fn new(workspace: &Workspace) -> Self {
        // The defaults are valid (tested), so this cannot fail.
        Self::with_params(workspace, OccupancyParams::default())
            .expect("default occupancy parameters are valid")
    }

    pub fn with_params(workspace: &Workspace, params: OccupancyParams) -> Result<Self, MappingError> {
        params.validate().map_err(MappingError::InvalidOccupancyParams)?;
        let grid = GridGeometry::new(workspace);
        let len = grid.len();
        Ok(Self {
            grid,
            params,
            log: LogOdds {
                hit: logit(params.p_hit),
                miss: logit(params.p_miss),
                min: logit(params.p_min),
                max: logit(params.p_max),
                occupied: logit(params.p_occupied),
            },
            log_odds: vec![f32::NAN; len],
            stamps: vec![0; len],
            update_count: 0,
            observed: 0,
            cube_stamps: vec![0; grid.cubes(STAMP_CUBE).len()],
            stamped_rows: vec![[0, 0]; grid.ny as usize * grid.nz as usize],
            hit_marks: RowBits::for_grid(&grid),
            at_free_clamp: RowBits::for_grid(&grid),
            pixel_voxels: Vec::new(),
            row_counts: Vec::new(),
            row_reach: Vec::new(),
            layer_hits: vec![Vec::new(); grid.nz as usize],
        })
    }

    pub fn grid(&self) -> &GridGeometry {
        &self.grid
    }

    pub fn params(&self) -> &OccupancyParams {
        &self.params
    }

    /// Heap bytes held by the map.
    pub fn memory_bytes(&self) -> usize {
        self.log_odds.capacity() * 4
            + self.stamps.capacity() * 4
            + self.cube_stamps.capacity() * 4
            + self.stamped_rows.capacity() * 8
            + self.hit_marks.memory_bytes()
            + self.at_free_clamp.memory_bytes()
            + self.pixel_voxels.capacity() * std::mem::size_of::<HitVoxel>()
            + self.row_counts.capacity() * 8
            + self.row_reach.capacity() * 4
            + self.layer_hits.iter().map(|l| l.capacity() * std::mem::size_of::<HitVoxel>()).sum::<usize>()
    }

    // ----- observation stamps and coverage -----

    /// Number of sensor updates so far ([`Self::stamp_frustum`] calls).
    pub fn update_count(&self) -> u32 {
        self.update_count
    }

    /// Per-voxel update count at which each voxel was last observed (0 = never).
    pub fn stamps(&self) -> &[u32] {
        &self.stamps
    }

    /// The grid of [`STAMP_CUBE`]³ cubes: the map's origin, `STAMP_CUBE` voxels
    /// a side, as many as cover the map (the cubes' centres are its voxel centres).
    pub fn cube_grid(&self) -> GridGeometry {
        self.grid.cubes(STAMP_CUBE)
    }

    /// Per cube of [`Self::cube_grid`] (its linear order), the last update
    /// that stamped every voxel of the cube, 0 if none has: no voxel of the
    /// cube has an older stamp.
    pub fn cube_stamps(&self) -> &[u32] {
        &self.cube_stamps
    }

    /// Sensor updates since the voxel was last observed; `update_count()` if never.
    pub fn age(&self, index: usize) -> u32 {
        self.update_count - self.stamps[index]
    }

    pub fn ever_observed(&self, index: usize) -> bool {
        self.stamps[index] != 0
    }

    /// Number of voxels ever observed.
    pub fn observed_count(&self) -> u64 {
        self.observed
    }

    /// Ever-observed voxels over all voxels of the map, in percent.
    pub fn coverage_percent(&self) -> f64 {
        100.0 * self.observed as f64 / self.grid.len() as f64
    }

    /// How much of `region` has been looked at: its voxels ever inside the
    /// FOV frustum (stamped, occlusion ignored, the paper's measure) and those
    /// a ray has observed, free or occupied (occlusion included).
    pub fn coverage_in(&self, region: &VoxelBox) -> RegionCoverage {
        let mut coverage = RegionCoverage::default();
        if region.is_empty() {
            return coverage;
        }
        let [i0, j0, k0] = region.min;
        let [i1, j1, k1] = region.end;
        let (i1, j1, k1) = (i1.min(self.grid.nx), j1.min(self.grid.ny), k1.min(self.grid.nz));
        for k in k0..k1 {
            for j in j0..j1 {
                let start = self.grid.row_start(j, k);
                let row = start + i0 as usize..start + i1.max(i0) as usize;
                coverage.voxels += row.len() as u64;
                coverage.stamped += self.stamps[row.clone()].iter().filter(|&&s| s != 0).count() as u64;
                coverage.seen += self.log_odds[row].iter().filter(|l| !l.is_nan()).count() as u64;
            }
        }
        coverage
    }

    /// One sensor update: advances the update count and stamps every voxel
    /// whose centre is inside `frustum` (occlusion ignored, as in the paper).
    /// In parallel by layer.
    pub fn stamp_frustum(&mut self, frustum: &Frustum) {
        self.update_count += 1;
        let now = self.update_count;
        let grid = self.grid;
        let rows = LayerRows::new(*frustum, &grid);
        let bounds = rows.bounds();
        let nx = grid.nx as usize;
        let newly: u64 = self
            .stamps
            .par_chunks_mut(grid.layer_len())
            .zip(self.stamped_rows.par_chunks_mut(grid.ny as usize))
            .enumerate()
            .map(|(k, (layer, stamped))| {
                // Only the rows of the frustum's box are read back (below).
                if (bounds.min[2]..bounds.end[2]).contains(&(k as u32)) {
                    stamped[bounds.min[1] as usize..bounds.end[1] as usize].fill([0, 0]);
                }
                let mut newly = 0;
                for RowSpan { j, first, end, .. } in rows.layer(k as u32) {
                    let row = j as usize * nx;
                    for stamp in &mut layer[row + first as usize..row + end as usize] {
                        newly += (*stamp == 0) as u64;
                        *stamp = now;
                    }
                    stamped[j as usize] = [first, end];
                }
                newly
            })
            .sum();
        self.observed += newly;
        self.stamp_covered_cubes(&bounds);
    }

    /// Gives every cube whose voxels the last stamp covered entirely that
    /// stamp: a cube's voxels are the `b × b` rows of its `(j, k)`, and it is
    /// covered where all of their stamped runs hold its `i`. Only the rows of
    /// the frustum's `bounds` can hold a run, so only cubes whose rows all lie
    /// in them can be covered.
    fn stamp_covered_cubes(&mut self, bounds: &VoxelBox) {
        let (grid, cubes, b) = (self.grid, self.cube_grid(), STAMP_CUBE);
        if bounds.is_empty() {
            return;
        }
        let ny = grid.ny as usize;
        // The cubes whose rows lie in the bounds (clipped to the grid).
        let inside = |a: usize, c: u32| {
            let voxels = grid.cube_voxels(b, a, c);
            bounds.min[a] <= voxels.start && voxels.end <= bounds.end[a]
        };
        for kc in (bounds.min[2] / b..bounds.end[2].div_ceil(b)).filter(|&kc| inside(2, kc)) {
            for jc in (bounds.min[1] / b..bounds.end[1].div_ceil(b)).filter(|&jc| inside(1, jc)) {
                // The run of i every row of the cubes' (j, k) stamped.
                let (mut lo, mut hi) = (0, grid.nx);
                for k in grid.cube_voxels(b, 2, kc) {
                    for j in grid.cube_voxels(b, 1, jc) {
                        let [first, end] = self.stamped_rows[k as usize * ny + j as usize];
                        (lo, hi) = (lo.max(first), hi.min(end));
                    }
                }
                // The cubes from the first that starts in the run to the last that ends in it.
                let mut ic = lo.div_ceil(b);
                while ic < cubes.nx && grid.cube_voxels(b, 0, ic).end <= hi {
                    self.cube_stamps[cubes.index(ic, jc, kc)] = self.update_count;
                    ic += 1;
                }
            }
        }
    }

    /// Reference for the cube stamps: every cube whose voxels all hold the
    /// last update's stamp gets it.
    fn stamp_covered_cubes_reference(&mut self) {
        let (grid, cubes, b) = (self.grid, self.cube_grid(), STAMP_CUBE);
        for n in 0..cubes.len() {
            let [ic, jc, kc] = cubes.coords(n);
            let mut voxels = grid.cube_voxels(b, 2, kc).flat_map(|k| {
                grid.cube_voxels(b, 1, jc)
                    .flat_map(move |j| grid.cube_voxels(b, 0, ic).map(move |i| grid.index(i, j, k)))
            });
            if voxels.all(|v| self.stamps[v] == self.update_count) {
                self.cube_stamps[n] = self.update_count;
            }
        }
    }

    /// Reference for [`Self::stamp_frustum`]: a point test on every voxel centre of the map.
    pub fn stamp_frustum_reference(&mut self, frustum: &Frustum) {
        self.update_count += 1;
        for index in 0..self.grid.len() {
            if frustum.contains(&self.grid.centre_of_index(index)) {
                self.observed += (self.stamps[index] == 0) as u64;
                self.stamps[index] = self.update_count;
            }
        }
        self.stamp_covered_cubes_reference();
    }

    // ----- occupancy -----

    /// Per-voxel log-odds occupancy; NaN = unknown.
    pub fn log_odds(&self) -> &[f32] {
        &self.log_odds
    }

    /// Log-odds above which a voxel reads occupied.
    pub fn occupied_log_odds(&self) -> f32 {
        self.log.occupied
    }

    /// The centre of every voxel that reads [`Occupancy::Occupied`], in f32
    /// (for drawing), in increasing index order: the same as filtering
    /// [`Self::occupancy`] over the map and taking each one's
    /// [`GridGeometry::centre_of_index`], in parallel by layer.
    pub fn occupied_centres(&self) -> Vec<[f32; 3]> {
        let (grid, occupied) = (self.grid, self.log.occupied);
        let nx = grid.nx as usize;
        let layers: Vec<Vec<[f32; 3]>> = self
            .log_odds
            .par_chunks(grid.layer_len().max(1))
            .enumerate()
            .map(|(k, layer)| {
                let z = grid.centre_z(k as u32) as f32;
                let mut centres = Vec::new();
                for (j, row) in layer.chunks(nx.max(1)).enumerate() {
                    let y = grid.centre_y(j as u32) as f32;
                    // Most of a map is not occupied: a block of 16 is passed
                    // over on one (vectorised) test. NaN (unknown) compares false.
                    for (b, block) in row.chunks(16).enumerate() {
                        if block.iter().fold(false, |any, &l| any | (l > occupied)) {
                            for (n, _) in block.iter().enumerate().filter(|(_, l)| **l > occupied) {
                                centres.push([grid.centre_x((b * 16 + n) as u32) as f32, y, z]);
                            }
                        }
                    }
                }
                centres
            })
            .collect();
        layers.concat()
    }

    pub fn occupancy(&self, index: usize) -> Occupancy {
        let l = self.log_odds[index];
        if l.is_nan() {
            Occupancy::Unknown
        } else if l > self.log.occupied {
            Occupancy::Occupied
        } else {
            Occupancy::Free
        }
    }

    /// Occupancy of the voxel containing a world point; `None` outside the map.
    pub fn occupancy_at(&self, p: &Point3<f64>) -> Option<Occupancy> {
        self.grid.index_of(p).map(|index| self.occupancy(index))
    }

    /// Sets voxels directly for tests: `occupied` to the clamped maximum, then `free` to the minimum.
    #[cfg(test)]
    pub(crate) fn set_log_odds_for_tests(&mut self, occupied: &[[u32; 3]], free: &[[u32; 3]]) {
        for &[i, j, k] in occupied {
            let index = self.grid.index(i, j, k);
            self.log_odds[index] = self.log.max;
        }
        for &[i, j, k] in free {
            let index = self.grid.index(i, j, k);
            self.log_odds[index] = self.log.min;
        }
        self.at_free_clamp = bits_where(&self.grid, &self.log_odds, self.log.min);
    }

    /// Sets every voxel's log-odds for tests: unknown, either clamp, just
    /// above the free clamp, or a value between, drawn from `seed`.
    #[cfg(test)]
    pub(crate) fn scramble_log_odds_for_tests(&mut self, seed: u64) {
        use proptest::prelude::Rng;
        use proptest::test_runner::{RngAlgorithm, TestRng};
        let mut rng = TestRng::from_seed(RngAlgorithm::ChaCha, &[seed.to_le_bytes(); 4].concat());
        let log = self.log;
        for value in &mut self.log_odds {
            let draw = rng.next_u64();
            let between = (draw >> 11) as f64 / (1u64 << 53) as f64;
            *value = match draw % 5 {
                0 => f32::NAN,
                1 => log.min,
                2 => log.max,
                // The next value above the free clamp (min is negative): one
                // more miss takes it to the clamp.
                3 => f32::from_bits(log.min.to_bits() - 1),
                _ => log.min + (log.max - log.min) * between as f32,
            };
        }
        self.at_free_clamp = bits_where(&self.grid, &self.log_odds, log.min);
    }

    /// Whether the free-clamp bits are exactly the voxels at the free clamp.
    #[cfg(test)]
    pub(crate) fn free_clamp_bits_agree(&self) -> bool {
        bits_where(&self.grid, &self.log_odds, self.log.min) == self.at_free_clamp
    }

    /// Integrates one depth frame: every voxel holding a return gets one hit
    /// update; every other voxel whose centre is inside the camera's frustum
    /// (cut off at the camera's `max_range`) and in front of the depth measured
    /// at the pixel its centre projects to gets one miss update (a voxel seen
    /// through becomes free again); voxels behind the measured depth are left
    /// alone. A pixel whose ray met nothing in range clears it (see
    /// [`OccupancyParams::clear_beyond_range`]); one without a return clears
    /// nothing. Does not advance the update count.
    ///
    /// Deterministic and independent of the number of threads: each voxel's
    /// update depends only on its own value and the frame.
    pub fn integrate(&mut self, frame: &DepthFrame) -> Result<IntegrationReport, MappingError> {
        let projector = Projector::new(frame, &self.grid, &self.params)?;
        let frustum = projector.frustum();
        let grid = self.grid;
        let (width, height) = (frame.image.width as usize, frame.image.height as usize);
        let columns = TileEdges::new(frame.image.width);
        let rows = TileEdges::new(frame.image.height);

        // 1. The voxel of each pixel's return, in parallel by image row; each row
        //    keeps only the first of a run of equal voxels (neighbouring pixels
        //    mostly share one), packed at the start of its slice. Beside it, how
        //    deep each tile column of the row sees free space.
        let empty = VoxelBox { min: [0; 3], end: [0; 3] };
        self.pixel_voxels.resize(width * height, HitVoxel::NONE);
        self.row_counts.resize(height, 0);
        self.row_reach.resize(height * columns.count(), 0.0);
        self.pixel_voxels
            .par_chunks_mut(width.max(1))
            .zip(self.row_counts.par_iter_mut())
            .zip(self.row_reach.par_chunks_mut(columns.count().max(1)))
            .enumerate()
            .for_each(|(v, ((row, count), reach))| {
                let mut n = 0;
                let mut previous = HitVoxel::NONE;
                for u in 0..row.len() {
                    let voxel = projector
                        .hit_coords(&grid, u as u32, v as u32)
                        .map_or(HitVoxel::NONE, |c| HitVoxel::at(&grid, c));
                    // Written whether kept or not (n ≤ u, so in the slice), and
                    // counted without a branch: depth noise moves a run's return
                    // between two or three voxels along the ray, which made the
                    // branch on it a coin toss.
                    row[n] = voxel;
                    n += (voxel != HitVoxel::NONE && voxel != previous) as usize;
                    previous = voxel;
                }
                *count = n;
                for (t, reach) in reach.iter_mut().enumerate() {
                    let pixels = v * width..v * width + width;
                    let depth = &frame.image.depth[pixels][columns.range(t)];
                    // The deepest return, and whether a ray clears to its range.
                    let (deepest, clears) = depth.iter().map(|&d| projector.free_reach(d)).fold(
                        (0.0, false),
                        |(deepest, clears), r| {
                            if r == f32::INFINITY { (deepest, true) } else { (f32::max(deepest, r), clears) }
                        },
                    );
                    // A clearing ray sees free space to the end of its range, but
                    // no voxel lies beyond where its pixels' rays leave the grid
                    // (a ray towards the floor, which has no collider, leaves it
                    // within a few metres).
                    *reach = if clears {
                        deepest.max(projector.grid_exit_depth(&grid, columns.range(t), v..v + 1))
                    } else {
                        deepest
                    };
                }
            });

        // 2. Distinct hit voxels, in pixel order, marked in the bitset (packed
        //    in place at the start of the pixels' slice, each written whether
        //    new or not and counted without a branch: noise makes a repeat as
        //    likely as not), then listed by layer.
        let mut hit_voxels = 0;
        for (v, &count) in self.row_counts.iter().enumerate() {
            for entry in v * width..v * width + count {
                let voxel = self.pixel_voxels[entry];
                let new = !self.hit_marks.get(voxel.row as usize, voxel.i);
                self.hit_marks.set(voxel.row as usize, voxel.i, true);
                // hit_voxels ≤ entry: no entry not yet read is overwritten.
                self.pixel_voxels[hit_voxels] = voxel;
                hit_voxels += new as usize;
            }
        }
        self.layer_hits.iter_mut().for_each(Vec::clear);
        for &voxel in &self.pixel_voxels[..hit_voxels] {
            self.layer_hits[voxel.layer(&grid) as usize].push(voxel);
        }

        // 3. Miss updates over the frustum's voxels, tile by tile of the image,
        //    in parallel by layer. Each tile's voxels are visited out to the
        //    farthest free depth of its pixels, and a voxel is updated by the
        //    tile its centre projects into (tiles overlap by a rounding margin).
        //    A voxel already at the free clamp is skipped without projecting
        //    it: a miss would leave it as it is, and in a room seen for a while
        //    most of the frustum is such voxels.
        let bounds = frustum.bounding_box(&grid);
        let tiles: Vec<Tile> = (0..rows.count())
            .flat_map(|tv| (0..columns.count()).map(move |tu| (tu, tv)))
            .filter_map(|(tu, tv)| {
                let reach =
                    rows.range(tv).map(|v| self.row_reach[v * columns.count() + tu]).fold(0.0, f32::max);
                Tile::new(&projector, &grid, columns.range(tu), rows.range(tv), reach)
            })
            .collect();
        //    Then, in the same pass (the layer's values and bits still in
        //    cache), 4. the layer's hit updates, each voxel's clamp bit set
        //    from its new value, and its marks cleared for the next frame.
        let log = self.log;
        let nx = grid.nx as usize;
        let words_per_row = self.at_free_clamp.words_per_row();
        let layer_words = words_per_row * grid.ny as usize;
        let (free_voxels, occupied_changed) = self
            .log_odds
            .par_chunks_mut(grid.layer_len())
            .zip(self.at_free_clamp.words_mut().par_chunks_mut(layer_words))
            .zip(self.hit_marks.words_mut().par_chunks_mut(layer_words))
            .zip(self.layer_hits.par_iter())
            .enumerate()
            .filter(|(k, (_, hits))| {
                (bounds.min[2] as usize..bounds.end[2] as usize).contains(k) || !hits.is_empty()
            })
            .map(|(k, (((layer, clamped), marks), layer_hits))| {
                let k = k as u32;
                let mut freed = 0;
                // The voxels of the layer whose occupied reading changed.
                let mut flipped = empty;
                for tile in tiles.iter() {
                    for RowSpan { j, first, end, .. } in tile.rows.layer_candidates(k) {
                        let row = j as usize * nx;
                        let row_words = j as usize * words_per_row;
                        let hits = &marks[row_words..row_words + words_per_row];
                        let view = projector.row_view(&grid, j, k);
                        for w in first as usize / 64..=(end as usize - 1) / 64 {
                            // The span's voxels of this word, less those at the
                            // free clamp and those holding a return.
                            let (lo, hi) = ((w * 64).max(first as usize), ((w + 1) * 64).min(end as usize));
                            let span = (u64::MAX >> (64 - (hi - lo))) << (lo - w * 64);
                            let mut todo = span & !clamped[row_words + w] & !hits[w];
                            while todo != 0 {
                                let i = w * 64 + todo.trailing_zeros() as usize;
                                todo &= todo - 1;
                                let q = view.in_camera(grid.centre_x(i as u32));
                                let Some(pixel) = projector.pixel_of(q) else { continue };
                                // The reference's third test, `frustum.contains`,
                                // holds here without being made, but in a tile
                                // whose range is the covering frustum's: the centre
                                // projects into the image, whose window the
                                // covering frustum's side planes clear by
                                // 5·10⁻¹⁰ rad, far beyond any rounding; and seen
                                // free through a pixel of the tile, it lies in
                                // front of the tile's reach, so within the
                                // tile's range of the apex, short of the covering
                                // one by a millionth. (It was about a quarter of
                                // `bench 2d`'s sensor update.)
                                if tile.owns(pixel)
                                    && projector.passes_in_front(pixel, q[2])
                                    && (!tile.full_range || frustum.contains(&grid.centre(i as u32, j, k)))
                                {
                                    debug_assert!(frustum.contains(&grid.centre(i as u32, j, k)));
                                    let before = layer[row + i];
                                    let value = log.apply(before, log.miss);
                                    layer[row + i] = value;
                                    if value == log.min {
                                        clamped[row_words + w] |= 1 << (i % 64);
                                    }
                                    if log.flips(before, value) {
                                        flipped = flipped.union(&VoxelBox::of_voxel([i as u32, j, k]));
                                    }
                                    freed += 1;
                                }
                            }
                        }
                    }
                }
                for voxel in layer_hits {
                    let (i, j) = (voxel.i as usize, (voxel.row - k * grid.ny) as usize);
                    let (index, word, bit) = (j * nx + i, j * words_per_row + i / 64, 1u64 << (i % 64));
                    let before = layer[index];
                    let value = log.apply(before, log.hit);
                    layer[index] = value;
                    if value == log.min {
                        clamped[word] |= bit;
                    } else {
                        clamped[word] &= !bit;
                    }
                    marks[word] &= !bit;
                    if log.flips(before, value) {
                        flipped = flipped.union(&VoxelBox::of_voxel([voxel.i, j as u32, k]));
                    }
                }
                (freed, flipped)
            })
            .reduce(|| (0, empty), |(n, a), (m, b)| (n + m, a.union(&b)));

        Ok(IntegrationReport { hit_voxels, free_voxels, occupied_changed })
    }

    /// Reference for [`Self::integrate`]: the same per-voxel rule applied by a
    /// plain loop over every voxel of the map, with a sorted set of hit voxels.
    pub fn integrate_reference(&mut self, frame: &DepthFrame) -> Result<IntegrationReport, MappingError> {
        let projector = Projector::new(frame, &self.grid, &self.params)?;
        let frustum = projector.frustum();
        let mut hits = std::collections::BTreeSet::new();
        for v in 0..frame.image.height {
            for u in 0..frame.image.width {
                if let Some([i, j, k]) = projector.hit_coords(&self.grid, u, v) {
                    hits.insert(self.grid.index(i, j, k));
                }
            }
        }
        let before = self.log_odds.clone();
        let mut free_voxels = 0;
        for (index, &was) in before.iter().enumerate() {
            let centre = self.grid.centre_of_index(index);
            if !hits.contains(&index) && frustum.contains(&centre) && projector.sees_free(&centre) {
                self.log_odds[index] = self.log.apply(was, self.log.miss);
                free_voxels += (self.log_odds[index].to_bits() != was.to_bits()) as usize;
            }
        }
        for &index in &hits {
            self.log_odds[index] = self.log.apply(self.log_odds[index], self.log.hit);
        }
        self.at_free_clamp = bits_where(&self.grid, &self.log_odds, self.log.min);
        // Every voxel of the map compared before and after, by `Occupancy`.
        let occupied = |l: f32| l > self.log.occupied;
        let occupied_changed = (0..self.grid.len())
            .filter(|&n| occupied(before[n]) != occupied(self.log_odds[n]))
            .fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, n| {
                b.union(&VoxelBox::of_voxel(self.grid.coords(n)))
            });
        Ok(IntegrationReport { hit_voxels: hits.len(), free_voxels, occupied_changed })
    }
}

/// The per-voxel and per-pixel geometry of one depth frame.
///
/// Both the fast and the reference integration evaluate exactly these
/// expressions; they are grouped so that the terms constant along a grid row
/// (or an image row) can be hoisted out of the inner loops.
#[derive(Debug)]
struct Projector<'a> {
    frame: &'a DepthFrame,
    frustum: Frustum,
    /// Rows of the camera-from-world rotation.
    camera_from_world: Matrix3<f64>,
    /// The world direction of the ray through pixel (0, 0)'s centre (optical
    /// z = 1), and its change per pixel step in u and in v.
    ray_00: Vector3<f64>,
    ray_du: Vector3<f64>,
    ray_dv: Vector3<f64>,
    apex: Point3<f64>,
    inv_voxel_size: f64,
    clear_beyond_range: bool,
}

impl<'a> Projector<'a> {
    fn new(
        frame: &'a DepthFrame,
        grid: &GridGeometry,
        params: &OccupancyParams,
    ) -> Result<Self, MappingError> {
        let camera = &frame.camera;
        let image = &frame.image;
        if image.width != camera.width
            || image.height != camera.height
            || image.depth.len() != image.width as usize * image.height as usize
        {
            return Err(MappingError::ImageSize {
                camera: (camera.width, camera.height),
                image: (image.width, image.height),
                pixels: image.depth.len(),
            });
        }
        let valid_camera = camera.fx > 0.0
            && camera.fy > 0.0
            && camera.max_range.is_finite()
            && camera.max_range >= 0.0
            && [camera.cx, camera.cy, camera.min_range].iter().all(|v| v.is_finite());
        if !valid_camera {
            return Err(MappingError::InvalidCamera(*camera));
        }
        let world_from_camera = *frame.world_from_camera.rotation.to_rotation_matrix().matrix();
        Ok(Self {
            frame,
            frustum: Frustum::covering_image(frame.world_from_camera, camera, camera.max_range),
            camera_from_world: world_from_camera.transpose(),
            ray_00: world_from_camera * camera.ray_in_camera(0, 0),
            ray_du: world_from_camera * Vector3::new(1.0 / camera.fx, 0.0, 0.0),
            ray_dv: world_from_camera * Vector3::new(0.0, 1.0 / camera.fy, 0.0),
            apex: Point3::from(frame.world_from_camera.translation.vector),
            inv_voxel_size: 1.0 / grid.voxel_size,
            clear_beyond_range: params.clear_beyond_range,
        })
    }

    fn frustum(&self) -> Frustum {
        self.frustum
    }

    /// The coordinates of the map voxel holding pixel (u, v)'s return, if any.
    #[inline]
    fn hit_coords(&self, grid: &GridGeometry, u: u32, v: u32) -> Option<[u32; 3]> {
        let depth = self.frame.image.depth[v as usize * self.frame.image.width as usize + u as usize];
        if !(depth.is_finite() && depth > 0.0) {
            return None;
        }
        let (uf, vf) = (u as f64, v as f64);
        let ray = Vector3::new(
            (self.ray_00.x + vf * self.ray_dv.x) + uf * self.ray_du.x,
            (self.ray_00.y + vf * self.ray_dv.y) + uf * self.ray_du.y,
            (self.ray_00.z + vf * self.ray_dv.z) + uf * self.ray_du.z,
        );
        let hit_in_world = self.apex + ray * depth as f64;
        grid.voxel_of_scaled(&hit_in_world, self.inv_voxel_size)
    }

    /// [`Self::sees_free`] for the centres of row `(j, k)`, with the row's
    /// share of the projection computed once (the same operations in the same
    /// order, so the same results).
    fn row_view(&self, grid: &GridGeometry, j: u32, k: u32) -> RowView<'_> {
        let r = &self.camera_from_world;
        let (dy, dz) = (grid.centre_y(j) - self.apex.y, grid.centre_z(k) - self.apex.z);
        RowView {
            projector: self,
            along: [r[(0, 0)], r[(1, 0)], r[(2, 0)]],
            rest: [
                r[(0, 1)] * dy + r[(0, 2)] * dz,
                r[(1, 1)] * dy + r[(1, 2)] * dz,
                r[(2, 1)] * dy + r[(2, 2)] * dz,
            ],
        }
    }

    /// Whether the ray through the pixel a point projects to passes in front of
    /// it: the point is closer (along the optical axis) than that pixel's return,
    /// or the pixel's ray met nothing in range and the point is beyond the
    /// minimum range (when such rays clear).
    #[inline]
    fn sees_free(&self, p: &Point3<f64>) -> bool {
        let r = &self.camera_from_world;
        let (dx, dy, dz) = (p.x - self.apex.x, p.y - self.apex.y, p.z - self.apex.z);
        let qz = r[(2, 0)] * dx + (r[(2, 1)] * dy + r[(2, 2)] * dz);
        let qx = r[(0, 0)] * dx + (r[(0, 1)] * dy + r[(0, 2)] * dz);
        let qy = r[(1, 0)] * dx + (r[(1, 1)] * dy + r[(1, 2)] * dz);
        self.sees_free_in_camera([qx, qy, qz])
    }

    /// [`Self::sees_free`] for a point at `q = (qx, qy, qz)` in the optical frame.
    #[inline]
    fn sees_free_in_camera(&self, q: [f64; 3]) -> bool {
        self.pixel_of(q).is_some_and(|pixel| self.passes_in_front(pixel, q[2]))
    }

    /// The pixel `(u, v)` a point at `q` in the optical frame projects to, if
    /// it is in front of the camera and inside the image.
    #[inline]
    fn pixel_of(&self, [qx, qy, qz]: [f64; 3]) -> Option<(u32, u32)> {
        if qz.is_nan() || qz <= 0.0 {
            return None;
        }
        let camera = &self.frame.camera;
        let inv = 1.0 / qz;
        let u = camera.fx * (qx * inv) + camera.cx;
        let v = camera.fy * (qy * inv) + camera.cy;
        let inside = u >= 0.0 && v >= 0.0 && u < camera.width as f64 && v < camera.height as f64;
        inside.then_some((u as u32, v as u32))
    }

    /// Whether `pixel`'s ray passes in front of optical depth `qz`: the pixel's
    /// return is farther, or its ray met nothing in range, `qz` is beyond the
    /// minimum range and such rays clear.
    #[inline]
    fn passes_in_front(&self, (u, v): (u32, u32), qz: f64) -> bool {
        let camera = &self.frame.camera;
        let depth = self.frame.image.depth[v as usize * camera.width as usize + u as usize];
        if depth.is_finite() && depth > 0.0 {
            qz < depth as f64
        } else if depth == DepthImage::NOTHING_IN_RANGE {
            self.clear_beyond_range && qz >= camera.min_range
        } else {
            false
        }
    }

    /// The bounds of x/z and of y/z (in the optical frame) of the points that
    /// project into the pixels `u` × `v`, widened against rounding: a centre
    /// projecting to pixel column u has x/z in [(u − cx)/fx, (u + 1 − cx)/fx)
    /// up to rounding, and the window is widened far beyond it.
    fn image_window(&self, u: std::ops::Range<usize>, v: std::ops::Range<usize>) -> [[f64; 2]; 2] {
        let camera = &self.frame.camera;
        let widen = |[lo, hi]: [f64; 2]| [lo - 1e-7 * (1.0 + lo.abs()), hi + 1e-7 * (1.0 + hi.abs())];
        [
            widen([(u.start as f64 - camera.cx) / camera.fx, (u.end as f64 - camera.cx) / camera.fx]),
            widen([(v.start as f64 - camera.cy) / camera.fy, (v.end as f64 - camera.cy) / camera.fy]),
        ]
    }

    /// A bound on the optical depth of every voxel centre of `grid` that
    /// projects into the pixels `u` × `v` ([`Self::image_window`]), next to 0 if none can: where the window's pyramid
    /// has left the box of the grid's centres along some axis. A point of the
    /// pyramid at optical depth `s` is `apex + s·r` with `r` a camera ray
    /// (optical z = 1) through the window, and each world coordinate of `r` is
    /// linear in the window's x and y, so its extremes are at the window's
    /// corners: if every corner ray descends along an axis (at least as
    /// steeply as the least steep corner), every point beyond the bound lies
    /// below the lowest centre along it; likewise above the highest.
    fn grid_exit_depth(
        &self,
        grid: &GridGeometry,
        u: std::ops::Range<usize>,
        v: std::ops::Range<usize>,
    ) -> f32 {
        let [x, y] = self.image_window(u, v);
        let lowest = grid.centre(0, 0, 0);
        let highest = grid.centre(grid.nx - 1, grid.ny - 1, grid.nz - 1);
        let r = &self.camera_from_world;
        let mut bound = f64::INFINITY;
        for a in 0..3 {
            // World coordinate `a` of the ray (x, y, 1): row `a` of world-from-camera.
            let (along_x, along_y, at_axis) = (r[(0, a)], r[(1, a)], r[(2, a)]);
            let extremes = |pick: fn(f64, f64) -> f64| {
                at_axis + pick(along_x * x[0], along_x * x[1]) + pick(along_y * y[0], along_y * y[1])
            };
            let (least, most) = (extremes(f64::min), extremes(f64::max));
            // Slopes within a billionth of level are left alone: their rounding
            // (a few 1e-16) could flip their sign, and the bound they would give
            // is beyond any camera's range.
            if most < -1e-9 {
                bound = bound.min((self.apex[a] - lowest[a]) / -most);
            } else if least > 1e-9 {
                bound = bound.min((highest[a] - self.apex[a]) / least);
            }
        }
        // A millionth against the rounding of the corners and of the division
        // (a tile's range adds its own).
        let bound = bound.max(0.0) * (1.0 + 1e-6) + 1e-9;
        if bound.is_finite() { bound as f32 } else { f32::INFINITY }
    }

    /// The largest optical depth a pixel reading `depth` sees free space to
    /// ([`Self::passes_in_front`]): its return, infinity for a clearing ray
    /// that met nothing in range, and 0 when it clears nothing.
    #[inline]
    fn free_reach(&self, depth: f32) -> f32 {
        if depth.is_finite() && depth > 0.0 {
            depth
        } else if depth == DepthImage::NOTHING_IN_RANGE && self.clear_beyond_range {
            f32::INFINITY
        } else {
            0.0
        }
    }
}

/// The grid row of voxel `(·, j, k)` in a [`RowBits::for_grid`].
#[inline]
fn grid_row(grid: &GridGeometry, j: u32, k: u32) -> usize {
    k as usize * grid.ny as usize + j as usize
}

/// Bits set exactly at the voxels whose value equals `value`.
fn bits_where(grid: &GridGeometry, values: &[f32], value: f32) -> RowBits {
    let mut bits = RowBits::for_grid(grid);
    for (n, &v) in values.iter().enumerate() {
        if v == value {
            let [i, j, k] = grid.coords(n);
            bits.set(grid_row(grid, j, k), i, true);
        }
    }
    bits
}

/// Where the tiles of one image side start and end: `count` near-equal runs of
/// pixels (fewer when the side is shorter than [`TILES_PER_SIDE`]).
#[derive(Debug, Clone, Copy)]
struct TileEdges {
    pixels: u32,
    count: u32,
}

impl TileEdges {
    fn new(pixels: u32) -> Self {
        Self { pixels, count: TILES_PER_SIDE.min(pixels) }
    }

    fn count(&self) -> usize {
        self.count as usize
    }

    /// The pixels of tile `t`.
    fn range(&self, t: usize) -> std::ops::Range<usize> {
        let edge = |t: usize| t * self.pixels as usize / self.count as usize;
        edge(t)..edge(t + 1)
    }
}

/// One image tile of the free-space pass: a frustum that holds every voxel
/// centre projecting into the tile's pixels and in front of their farthest
/// free depth.
#[derive(Debug)]
struct Tile {
    u: std::ops::Range<u32>,
    v: std::ops::Range<u32>,
    rows: LayerRows,
    /// The tile's range is the covering frustum's: what it frees needs the
    /// covering frustum's range test.
    full_range: bool,
}

impl Tile {
    /// The tile of pixels `u` × `v` whose pixels see free space to optical
    /// depth `reach` at most, or `None` if it frees nothing.
    fn new(
        projector: &Projector,
        grid: &GridGeometry,
        u: std::ops::Range<usize>,
        v: std::ops::Range<usize>,
        reach: f32,
    ) -> Option<Self> {
        if reach <= 0.0 || u.is_empty() || v.is_empty() {
            return None;
        }
        let [x, y] = projector.image_window(u.clone(), v.clone());
        // A point at optical depth z inside the window is at most z·spread from the apex.
        let spread = (1.0 + x[0].abs().max(x[1].abs()).powi(2) + y[0].abs().max(y[1].abs()).powi(2)).sqrt();
        let covering = projector.frustum.range();
        let range = f64::from(reach) * spread * (1.0 + 1e-6);
        let full_range = range >= covering;
        let frustum = Frustum::window(projector.frame.world_from_camera, x, y, range.min(covering));
        let to_u32 = |r: std::ops::Range<usize>| r.start as u32..r.end as u32;
        Some(Self { u: to_u32(u), v: to_u32(v), rows: LayerRows::new(frustum, grid), full_range })
    }

    /// Whether the tile holds `pixel`.
    #[inline]
    fn owns(&self, (u, v): (u32, u32)) -> bool {
        self.u.contains(&u) && self.v.contains(&v)
    }
}

/// One grid row's share of a [`Projector`]'s camera transform.
struct RowView<'a> {
    projector: &'a Projector<'a>,
    /// The camera-from-world rotation's first column (how x moves the point in the optical frame).
    along: [f64; 3],
    /// The rotation applied to the row's (dy, dz), per optical axis.
    rest: [f64; 3],
}

impl RowView<'_> {
    /// The row's centre with world x coordinate `x` in the optical frame, as
    /// [`Projector::sees_free`] computes it.
    #[inline]
    fn in_camera(&self, x: f64) -> [f64; 3] {
        let dx = x - self.projector.apex.x;
        let [ax, ay, az] = self.along;
        let [rx, ry, rz] = self.rest;
        [ax * dx + rx, ay * dx + ry, az * dx + rz]
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frustum::tests::{camera_pose, frustum_strategy};
    use nalgebra::{Isometry3, Vector3};
    use proptest::prelude::*;
    use sightline_core::{DepthImage, PinholeCamera};

    /// An axis-aligned box obstacle.
    #[derive(Debug, Clone, Copy)]
    pub(crate) struct Aabb {
        pub(crate) min: Point3<f64>,
        pub(crate) max: Point3<f64>,
    }

    /// Ray parameter of the first intersection of `origin + t·dir` with a box, t > 0.
    fn hit_box(b: &Aabb, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            let inv = 1.0 / dir[a];
            let (mut near, mut far) = ((b.min[a] - origin[a]) * inv, (b.max[a] - origin[a]) * inv);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            t0 = t0.max(near);
            t1 = t1.min(far);
        }
        (t0 <= t1 && t0 > 0.0).then_some(t0)
    }

    /// A depth frame of the given boxes, rendered analytically: since the
    /// camera ray has optical z = 1, the ray parameter at the hit is its depth.
    pub(crate) fn render(
        world_from_camera: Isometry3<f64>,
        camera: PinholeCamera,
        boxes: &[Aabb],
    ) -> DepthFrame {
        let origin = Point3::from(world_from_camera.translation.vector);
        let mut depth = Vec::with_capacity((camera.width * camera.height) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                let ray = camera.ray_in_camera(u, v);
                let dir = world_from_camera.rotation * ray;
                let t = boxes.iter().filter_map(|b| hit_box(b, &origin, &dir)).fold(f64::INFINITY, f64::min);
                let range = t * ray.norm();
                depth.push(if range > camera.max_range {
                    DepthImage::NOTHING_IN_RANGE
                } else if range < camera.min_range {
                    DepthImage::NO_RETURN
                } else {
                    t as f32
                });
            }
        }
        DepthFrame {
            tick: 0,
            world_from_camera,
            camera,
            image: DepthImage { width: camera.width, height: camera.height, depth },
        }
    }

    fn room_workspace() -> Workspace {
        Workspace { nx: 80, ny: 80, nz: 40, voxel_size: 0.05, origin: Some([-1.0, -2.0, 0.0]) }
    }

    fn wall(x: f64) -> Aabb {
        Aabb { min: Point3::new(x, -10.0, -1.0), max: Point3::new(x + 0.1, 10.0, 5.0) }
    }

    fn xtion(width: u32, height: u32) -> PinholeCamera {
        PinholeCamera::from_fov(width, height, 58f64.to_radians(), 45f64.to_radians(), 0.3, 7.0)
    }

    #[test]
    fn default_parameters_are_valid_and_bad_ones_are_rejected() {
        assert!(VoxelMap::with_params(&room_workspace(), OccupancyParams::default()).is_ok());
        let bad = OccupancyParams { p_hit: 0.4, ..Default::default() };
        assert!(matches!(
            VoxelMap::with_params(&room_workspace(), bad),
            Err(MappingError::InvalidOccupancyParams(_))
        ));
    }

    #[test]
    fn nothing_in_range_clears_only_when_asked_and_no_return_never_does() {
        let pose = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, 0.0, 0.0);
        let camera = xtion(16, 12);
        let frame = |depth: f32| DepthFrame {
            tick: 0,
            world_from_camera: pose,
            camera,
            image: DepthImage { width: 16, height: 12, depth: vec![depth; 16 * 12] },
        };
        let observed = |clear_beyond_range: bool, depth: f32| {
            let params = OccupancyParams { clear_beyond_range, ..Default::default() };
            let mut map = VoxelMap::with_params(&room_workspace(), params).unwrap();
            let report = map.integrate(&frame(depth)).unwrap();
            let free = (0..map.grid().len()).filter(|&i| map.occupancy(i) == Occupancy::Free).count();
            assert_eq!(report.hit_voxels, 0);
            assert_eq!(report.free_voxels, free);
            free
        };
        assert!(observed(true, DepthImage::NOTHING_IN_RANGE) > 1000);
        assert_eq!(observed(false, DepthImage::NOTHING_IN_RANGE), 0);
        assert_eq!(observed(true, DepthImage::NO_RETURN), 0);
        assert_eq!(observed(false, DepthImage::NO_RETURN), 0);
    }

    #[test]
    fn bad_parameters_name_their_field() {
        let field = |p: OccupancyParams| p.validate().unwrap_err().field;
        let d = OccupancyParams::default();
        assert_eq!(field(OccupancyParams { p_hit: 0.4, ..d }), "p_hit");
        assert_eq!(field(OccupancyParams { p_miss: f64::NAN, ..d }), "p_miss");
        assert_eq!(field(OccupancyParams { p_max: 1.0, ..d }), "p_max");
        assert_eq!(field(OccupancyParams { p_occupied: 0.99, p_max: 0.97, ..d }), "p_occupied");
    }

    #[test]
    fn a_wall_is_occupied_within_one_voxel_free_in_front_and_unknown_behind() {
        let mut map = VoxelMap::new(&room_workspace());
        let wall_x = 2.02;
        let pose = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, 0.0, 0.0);
        let frame = render(pose, xtion(64, 48), &[wall(wall_x)]);
        let report = map.integrate(&frame).unwrap();
        assert!(report.hit_voxels > 100 && report.free_voxels > 1000, "{report:?}");
        let frustum = Frustum::new(pose, 58f64.to_radians(), 45f64.to_radians(), 7.0);
        let grid = *map.grid();
        let (mut occupied, mut free) = (0, 0);
        for index in 0..grid.len() {
            let c = grid.centre_of_index(index);
            match map.occupancy(index) {
                Occupancy::Occupied => {
                    occupied += 1;
                    assert!((c.x - wall_x).abs() <= grid.voxel_size, "occupied voxel at {c:?}");
                }
                Occupancy::Free => free += 1,
                Occupancy::Unknown => {}
            }
            // Away from the image border (where a voxel centre may project just outside).
            let well_inside = |p: Point3<f64>| {
                let q = pose.inverse() * p;
                q.x.abs() < 0.95 * q.z * 29f64.to_radians().tan()
                    && q.y.abs() < 0.95 * q.z * 22.5f64.to_radians().tan()
            };
            if c.x < wall_x - grid.voxel_size && frustum.contains(&c) && well_inside(c) {
                assert_eq!(map.occupancy(index), Occupancy::Free, "in front of the wall at {c:?}");
            }
            if c.x > wall_x + grid.voxel_size {
                assert_eq!(map.occupancy(index), Occupancy::Unknown, "behind the wall at {c:?}");
            }
        }
        assert_eq!(occupied, report.hit_voxels);
        assert!(free >= report.free_voxels - report.hit_voxels && free > 1000);
        // The wall's voxels became occupied, and nothing in front of it did:
        // the changed box is the wall's, at most two voxels deep in x.
        let changed = report.occupied_changed;
        assert!(changed.contains(grid.voxel_of(&Point3::new(wall_x, 0.0, 1.0)).unwrap()), "{changed:?}");
        assert!(changed.end[0] - changed.min[0] <= 2, "{changed:?}");
        // Seen again, the wall stays occupied and the space in front free: no flag changes.
        let again = map.integrate(&frame).unwrap();
        assert!(again.occupied_changed.is_empty() && again.free_voxels > 1000, "{again:?}");
    }

    #[test]
    fn clearing_rays_reach_only_as_deep_as_the_grid() {
        // The room's grid: x from -1 to 3 m, centres 2.5 cm inside; z from 0 to 2 m.
        let grid = GridGeometry::new(&room_workspace());
        let params = OccupancyParams::default();
        let exit = |pose, u: std::ops::Range<usize>, v: std::ops::Range<usize>| {
            let frame = render(pose, xtion(64, 48), &[]);
            Projector::new(&frame, &grid, &params).unwrap().grid_exit_depth(&grid, u, v) as f64
        };
        // Straight down from 1 m: no centre lies deeper than the lowest layer's (z = 2.5 cm).
        let down = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, -std::f64::consts::FRAC_PI_2, 0.0);
        let centre = exit(down, 31..33, 23..25);
        assert!((0.975..0.975 * (1.0 + 1e-5)).contains(&centre), "{centre}");
        // The image's corner pixels look down at an angle: still within a few metres.
        assert!((0.975..1.5).contains(&exit(down, 0..1, 0..1)));
        // Level along +x from x = 0, the whole image: every ray's optical depth is its
        // distance along x, so none reaches a centre deeper than the last one's, 2.975 m.
        let level = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, 0.0, 0.0);
        let whole = exit(level, 0..64, 0..48);
        assert!((2.975..2.975 * (1.0 + 1e-5)).contains(&whole), "{whole}");
        // A camera below the grid looking down sees no centre at all.
        let below = camera_pose(Point3::new(0.0, 0.0, -0.5), 0.0, -1.2, 0.0);
        assert!(exit(below, 0..64, 0..48) < 1e-6);
    }

    #[test]
    fn an_obstacle_that_moves_away_reads_free_after_the_clamped_number_of_misses() {
        let mut map = VoxelMap::new(&room_workspace());
        let pose = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, -0.2, 0.0);
        let camera = xtion(80, 60);
        let obstacle = Aabb { min: Point3::new(1.5, -0.2, 0.0), max: Point3::new(1.7, 0.2, 1.2) };
        let with_box = render(pose, camera, &[wall(3.0), obstacle]);
        for _ in 0..6 {
            map.integrate(&with_box).unwrap();
        }
        let box_voxels: Vec<usize> = (0..map.grid().len())
            .filter(|&n| map.occupancy(n) == Occupancy::Occupied)
            .filter(|&n| {
                let c = map.grid().centre_of_index(n);
                c.x < 2.0
            })
            .collect();
        assert!(box_voxels.len() > 50, "the box's front face is mapped: {}", box_voxels.len());

        // From the clamped maximum, each frame seeing through the box subtracts one miss.
        let log = map.log;
        let frames = ((log.max - log.occupied) / -log.miss).floor() as usize + 1;
        let without = render(pose, camera, &[wall(3.0)]);
        for n in 1..=frames {
            map.integrate(&without).unwrap();
            let still = box_voxels.iter().filter(|&&v| map.occupancy(v) == Occupancy::Occupied).count();
            if n < frames {
                assert!(still > 0, "after {n} of {frames} frames the box should still read occupied");
            } else {
                assert_eq!(still, 0, "after {frames} frames every old box voxel reads free");
            }
        }
        assert!(box_voxels.iter().all(|&v| map.occupancy(v) == Occupancy::Free));
    }

    #[test]
    fn a_flat_map_integrates_a_one_row_camera_through_the_same_code() {
        let ws = Workspace { nx: 100, ny: 100, nz: 1, voxel_size: 0.05, origin: Some([-1.0, -2.5, 0.0]) };
        let mut map = VoxelMap::new(&ws);
        let grid = *map.grid();
        let eye = Point3::new(0.0, 0.0, grid.centre_z(0));
        let pose = camera_pose(eye, 0.0, 0.0, 0.0);
        let camera = PinholeCamera::from_fov(120, 1, std::f64::consts::FRAC_PI_2, 0.05, 0.0, 10.0);
        map.integrate(&render(pose, camera, &[wall(2.02)])).unwrap();
        let at = |x: f64, y: f64| map.occupancy_at(&Point3::new(x, y, eye.z)).unwrap();
        assert_eq!(at(2.025, 0.025), Occupancy::Occupied);
        assert_eq!(at(2.025, 1.525), Occupancy::Occupied, "wedge edge at 45°: y up to 2.02");
        assert_eq!(at(1.0, 0.5), Occupancy::Free);
        assert_eq!(at(1.975, -1.525), Occupancy::Free);
        assert_eq!(at(1.0, 1.5), Occupancy::Unknown, "outside the 90° wedge");
        assert_eq!(at(2.3, 0.0), Occupancy::Unknown, "behind the wall");
    }

    #[test]
    fn occupied_centres_are_those_of_the_voxels_reading_occupied() {
        // Rows of 83: five blocks of 16 and a part block.
        let ws = Workspace { nx: 83, ny: 30, nz: 12, voxel_size: 0.05, origin: Some([-1.0, -2.0, 0.0]) };
        let mut map = VoxelMap::new(&ws);
        map.scramble_log_odds_for_tests(3);
        let grid = *map.grid();
        let expected: Vec<[f32; 3]> = (0..grid.len())
            .filter(|&n| map.occupancy(n) == Occupancy::Occupied)
            .map(|n| grid.centre_of_index(n).coords.map(|c| c as f32).into())
            .collect();
        assert!(!expected.is_empty() && expected.len() < grid.len() / 2);
        assert_eq!(map.occupied_centres(), expected);
    }

    #[test]
    fn coverage_and_ages_follow_the_stamps() {
        let ws = Workspace { nx: 40, ny: 40, nz: 20, voxel_size: 0.1, origin: Some([-2.0, -2.0, 0.0]) };
        let mut map = VoxelMap::new(&ws);
        assert_eq!(map.coverage_percent(), 0.0);
        let eye = Point3::new(0.0, 0.0, 1.0);
        let f = Frustum::new(camera_pose(eye, 0.0, 0.0, 0.0), 1.0, 0.8, 1.5);
        map.stamp_frustum(&f);
        map.stamp_frustum(&Frustum::new(camera_pose(eye, 3.0, 0.0, 0.0), 1.0, 0.8, 1.5));
        map.stamp_frustum(&f);
        let seen_front = map.grid().index_of(&Point3::new(1.0, 0.0, 1.0)).unwrap();
        let seen_back = map.grid().index_of(&Point3::new(-1.0, 0.1, 1.0)).unwrap();
        let never = map.grid().index_of(&Point3::new(0.0, 1.5, 0.2)).unwrap();
        assert_eq!(map.update_count(), 3);
        assert_eq!((map.age(seen_front), map.age(seen_back), map.age(never)), (0, 1, 3));
        assert!(map.ever_observed(seen_back) && !map.ever_observed(never));
        let observed = map.stamps().iter().filter(|&&s| s != 0).count();
        assert_eq!(map.observed_count(), observed as u64);
        assert!((map.coverage_percent() - 100.0 * observed as f64 / 32000.0).abs() < 1e-12);
        assert!(observed > 500);
    }

    #[test]
    fn a_cube_keeps_the_last_update_that_stamped_all_its_voxels() {
        // 10 × 8 × 6 voxels: cubes of 4, the last of each axis cut short.
        let ws = Workspace { nx: 10, ny: 8, nz: 6, voxel_size: 0.1, origin: Some([0.0, 0.0, 0.0]) };
        let mut map = VoxelMap::new(&ws);
        assert_eq!(map.cube_grid().dims(), [3, 2, 2]);
        // From well behind the map, a wide view holds every voxel.
        let everything =
            Frustum::new(camera_pose(Point3::new(-5.0, 0.4, 0.3), 0.0, 0.0, 0.0), 2.0, 2.0, 20.0);
        map.stamp_frustum(&everything);
        assert!(map.cube_stamps().iter().all(|&s| s == 1), "{:?}", map.cube_stamps());
        // A narrow view of a few voxels covers no whole cube: the cubes keep 1.
        let narrow = Frustum::new(camera_pose(Point3::new(-0.05, 0.45, 0.35), 0.0, 0.0, 0.0), 0.1, 0.1, 0.5);
        map.stamp_frustum(&narrow);
        assert!(map.stamps().contains(&2));
        assert!(map.cube_stamps().iter().all(|&s| s == 1));
        for n in 0..map.grid().len() {
            let [i, j, k] = map.grid().coords(n);
            let cube = map.cube_grid().index(i / STAMP_CUBE, j / STAMP_CUBE, k / STAMP_CUBE);
            assert!(map.cube_stamps()[cube] <= map.stamps()[n]);
        }
    }

    #[test]
    fn region_coverage_counts_stamped_and_ray_seen_voxels_with_centres_inside() {
        let mut map = VoxelMap::new(&room_workspace());
        let pose = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, 0.0, 0.0);
        map.integrate(&render(pose, xtion(64, 48), &[wall(2.02)])).unwrap();
        map.stamp_frustum(&Frustum::new(pose, 58f64.to_radians(), 45f64.to_radians(), 1.5));
        let grid = *map.grid();
        assert_eq!(map.coverage_in(&grid.full_box()).stamped, map.observed_count());
        let (min, max) = (Point3::new(0.5, -1.0, 0.0), Point3::new(1.9, 1.0, 1.2));
        let region = grid.centres_within(&min, &max);
        let inside = |c: &Point3<f64>| (0..3).all(|a| c[a] >= min[a] && c[a] <= max[a]);
        let mut expected = RegionCoverage::default();
        for index in 0..grid.len() {
            if inside(&grid.centre_of_index(index)) {
                expected.voxels += 1;
                expected.stamped += map.ever_observed(index) as u64;
                expected.seen += (map.occupancy(index) != Occupancy::Unknown) as u64;
            }
        }
        assert_eq!(map.coverage_in(&region), expected);
        // The ray sees to the wall at 2 m, the stamp reaches 1.5 m.
        assert!(expected.seen > expected.stamped && expected.stamped > 100, "{expected:?}");
    }

    #[test]
    fn the_default_map_with_a_full_frame_fits_in_64_mib() {
        let mut map = VoxelMap::new(&Workspace::default());
        let pose = camera_pose(Point3::new(-2.0, 0.0, 0.97), 0.0, -0.4, 0.0);
        map.integrate(&render(pose, xtion(640, 480), &[wall(2.0)])).unwrap();
        let swept = crate::SweptVolume::new(&Workspace::default());
        let total = map.memory_bytes() + swept.times().len() * 2;
        assert!(total <= 64 << 20, "{} MiB", total >> 20);
    }

    fn small_grid() -> impl Strategy<Value = Workspace> {
        // Some grids have rows of several bitset words (nx > 64) of fine voxels,
        // so that the cameras' views cross word boundaries.
        let shape = prop_oneof![
            3 => (2u32..12, 2u32..12, 0.08f64..0.3),
            1 => (60u32..150, 10u32..60, 0.01f64..0.03),
        ];
        (shape, 1u32..8).prop_map(|((nx, ny, voxel_size), nz)| Workspace {
            nx,
            ny,
            nz,
            voxel_size,
            origin: Some([-0.5, -0.6, -0.2]),
        })
    }

    fn bits(map: &VoxelMap) -> Vec<u32> {
        map.log_odds().iter().map(|l| l.to_bits()).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn fast_stamping_equals_the_per_voxel_reference(
            (ws, frustums) in small_grid().prop_flat_map(|ws| {
                let g = GridGeometry::new(&ws);
                (Just(ws), prop::collection::vec(frustum_strategy(g), 1..4))
            })
        ) {
            let mut fast = VoxelMap::new(&ws);
            let mut reference = VoxelMap::new(&ws);
            for f in &frustums {
                fast.stamp_frustum(f);
                reference.stamp_frustum_reference(f);
                prop_assert_eq!(fast.stamps(), reference.stamps());
                prop_assert_eq!(fast.cube_stamps(), reference.cube_stamps());
                prop_assert_eq!(fast.observed_count(), reference.observed_count());
                prop_assert_eq!(fast.update_count(), reference.update_count());
            }
        }

        #[test]
        fn fast_integration_equals_the_per_voxel_reference_for_any_thread_count(
            ws in small_grid(),
            prior in prop::option::of(any::<u64>()),
            frames in prop::collection::vec(
                (
                    (-0.6f64..1.6, -0.6f64..1.6, -0.2f64..1.2, -3.2f64..3.2, -1.4f64..1.4, -0.5f64..0.5),
                    (2u32..10, 1u32..8, 0.2f64..2.6, 0.05f64..2.0, 0.0f64..0.5, 0.5f64..3.0),
                    prop_oneof![
                        prop::collection::vec(
                            prop_oneof![
                                3 => 0.05f32..3.0,
                                1 => Just(DepthImage::NO_RETURN),
                                1 => Just(DepthImage::NOTHING_IN_RANGE),
                                // What a camera never stores, but a frame may hold: no return.
                                1 => prop_oneof![Just(0.0f32), Just(-0.0), -1.0f32..0.0, Just(f32::NEG_INFINITY)],
                            ],
                            80,
                        ),
                        // A flat return everywhere: every row's free run ends at the same depth.
                        (0.05f32..3.0).prop_map(|d| vec![d; 80]),
                    ],
                    any::<bool>(),
                ),
                1..4,
            ),
        ) {
            let build = |clear_beyond_range: bool| {
                let params = OccupancyParams { clear_beyond_range, ..Default::default() };
                VoxelMap::with_params(&ws, params).unwrap()
            };
            let clear = frames[0].3;
            let (mut reference, mut one, mut two) = (build(clear), build(clear), build(clear));
            // A map that has seen frames before: voxels at either clamp, unknown or in between.
            if let Some(seed) = prior {
                for map in [&mut reference, &mut one, &mut two] {
                    map.scramble_log_odds_for_tests(seed);
                }
            }
            let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
            let (pool1, pool2) = (pool(1), pool(2));
            for ((x, y, z, yaw, pitch, roll), (w, h, hfov, vfov, min_range, max_range), depths, _) in &frames {
                let mut camera = PinholeCamera::from_fov(*w, *h, *hfov, *vfov, *min_range, *max_range);
                camera.cx *= 0.9; // an off-centre principal point
                let pose = camera_pose(Point3::new(*x, *y, *z), *yaw, *pitch, *roll);
                let depth = depths[..(w * h) as usize].to_vec();
                let frame = DepthFrame { tick: 0, world_from_camera: pose, camera, image: DepthImage { width: *w, height: *h, depth } };
                let expected = reference.integrate_reference(&frame).unwrap();
                let got1 = pool1.install(|| one.integrate(&frame)).unwrap();
                let got2 = pool2.install(|| two.integrate(&frame)).unwrap();
                prop_assert_eq!(bits(&one), bits(&reference));
                prop_assert_eq!(bits(&two), bits(&reference));
                prop_assert!(one.free_clamp_bits_agree() && two.free_clamp_bits_agree());
                prop_assert_eq!((got1.hit_voxels, got1.free_voxels), (expected.hit_voxels, expected.free_voxels));
                prop_assert_eq!(got1, got2);
                prop_assert_eq!(got1, expected);
            }
        }
    }
}
