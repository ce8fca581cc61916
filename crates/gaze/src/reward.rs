//! The paper's per-voxel reward (Eq. 2), and the per-row prefix sums of it that
//! turn a frustum's total reward into two lookups per grid row.

use rayon::prelude::*;
use sightline_core::field::{self, FieldError};

use crate::GazeConfig;
use sightline_mapping::{Frustum, GridGeometry, LayerRows, RowSpan, SweptVolume, VoxelBox};

use crate::{Observations, STAMP_CUBE};

/// Largest reward of one voxel: whole-number rewards up to this keep the sum
/// over a frustum of a million voxels exact in `f64` (below 2⁵³).
pub const MAX_REWARD: f64 = 1e9;

/// The parameters of Eq. (2).
///
/// With `t` the voxel's age in sensor updates (`update_count − stamp`, clipped
/// at `max_age`; a voxel never observed has `t = max_age`) and `v` its swept
/// time index *counted from the sweep's start* (`v = 1` for the first swept
/// plan state, `0` = not swept):
///
/// ```text
/// r = c1              if 0 < v ≤ τs and t ≥ τc
///     c2              if     v > τs and t ≥ τc
///     max(c3·t, 1)    otherwise
/// ```
///
/// With whole-number `c1`, `c2` and `c3` every reward is a whole number, and
/// all sums below are exact in `f64` (they stay far below 2⁵³).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardParams {
    pub c1: f64,
    pub c2: f64,
    pub c3: f64,
    /// τs, a count of plan steps: the last swept time index (from the sweep's start) that is "near".
    pub near_steps: u32,
    /// Ages below this (sensor updates) count as recently observed.
    pub tau_c: u32,
    /// Ages are clipped here; it is also the age of a never-observed voxel.
    pub max_age: u32,
}

impl RewardParams {
    pub fn from_config(config: &GazeConfig) -> Self {
        Self {
            c1: config.c1,
            c2: config.c2,
            c3: config.c3,
            near_steps: config.near_steps,
            tau_c: config.tau_c,
            max_age: config.max_age,
        }
    }

    /// `t_i` of a voxel with this stamp.
    #[inline]
    pub fn age(&self, stamp: u32, update_count: u32) -> u32 {
        // A voxel never observed has not been observed for as long as can be
        // told; counting it as `update_count` old would make the whole unseen
        // plan "recently observed" during the first τc updates of an episode.
        if stamp == 0 { self.max_age } else { update_count.saturating_sub(stamp).min(self.max_age) }
    }

    /// `r_i` for age `t` and swept time index `v` (from the sweep's start).
    #[inline]
    pub fn reward(&self, t: u32, v: u16) -> f64 {
        self.reward_as(t, v, [self.c1, self.c2], |t| (self.c3 * t as f64).max(1.0))
    }

    /// Eq. (2)'s cases, in one place for every number type the rewards are
    /// kept in: `c1` or `c2` (`near_far`) for a swept voxel not recently
    /// observed, else `explore(t)`.
    #[inline]
    fn reward_as<T>(&self, t: u32, v: u16, near_far: [T; 2], explore: impl Fn(u32) -> T) -> T {
        let v = u32::from(v);
        let [near, far] = near_far;
        // Every case computed and one selected, with `&` rather than `&&`: no
        // branch, so a row of rewards runs on vector lanes (`prefix_sums`).
        let swept_unseen = (v > 0) & (t >= self.tau_c);
        let swept = if v <= self.near_steps { near } else { far };
        let explore = explore(t);
        if swept_unseen { swept } else { explore }
    }

    /// Whether every reward is a whole number and a row of `width` voxels sums
    /// to at most `u32::MAX`: then [`RewardMap`] keeps its sums in 32 bits.
    fn whole_rows_fit_u32(&self, width: usize) -> bool {
        let largest = self.c1.max(self.c2).max((self.c3 * self.max_age as f64).max(1.0));
        self.is_whole() && largest * width as f64 <= u32::MAX as f64
    }

    /// Whether every reward is a whole number (`c1`, `c2` and `c3` are).
    fn is_whole(&self) -> bool {
        [self.c1, self.c2, self.c3].iter().all(|c| c.fract() == 0.0)
    }

    /// Positive rewards of at most [`MAX_REWARD`], and `tau_c ≤ max_age`.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (name, c) in [("c1", self.c1), ("c2", self.c2), ("c3", self.c3)] {
            field::positive_at_most(name, c, MAX_REWARD)?;
        }
        if self.tau_c > self.max_age {
            return Err(FieldError::new(
                "tau_c",
                format!("must be at most max_age = {}, got {}", self.max_age, self.tau_c),
            ));
        }
        Ok(())
    }
}

/// [`RewardParams::reward`] in whole numbers, for parameters whose rewards are
/// whole and fit 32 bits ([`RewardParams::whole_rows_fit_u32`]): the same
/// values, without a conversion per voxel.
#[derive(Debug, Clone, Copy)]
struct WholeRewards {
    params: RewardParams,
    c1: u32,
    c2: u32,
    c3: u32,
}

impl WholeRewards {
    fn new(params: &RewardParams) -> Self {
        let whole = |c: f64| c as u32;
        Self { params: *params, c1: whole(params.c1), c2: whole(params.c2), c3: whole(params.c3) }
    }

    /// `t ≤ max_age`, so `c3 · t` fits (it is at most the largest reward).
    #[inline]
    fn reward(&self, t: u32, v: u16) -> u32 {
        self.params.reward_as(t, v, [self.c1, self.c2], |t| (self.c3 * t).max(1))
    }
}

/// Per-row prefix sums of the reward over a box of the grid.
///
/// For row `(j, k)` of the box and `n = 0..=width`, `prefix` holds the sum of
/// the rewards of voxels `min_x ≤ i < min_x + n`, so the voxels `first ≤ i < end`
/// of the row sum to `prefix[end − min_x] − prefix[first − min_x]`. Built once per
/// decision over the box that holds every candidate's frustum; the buffers are
/// reused across decisions.
///
/// When every reward is a whole number and a row's total fits 32 bits (the
/// paper's constants on its map), the sums are kept as `u32`: scoring is
/// mostly these lookups, and half the bytes are half the cache misses. Either
/// way every score is the same exact whole number.
#[derive(Debug, Clone)]
pub struct RewardMap {
    grid: Option<GridGeometry>,
    region: VoxelBox,
    stride: usize,
    rows_per_layer: usize,
    /// Which of the two buffers holds the sums.
    whole: bool,
    prefix_whole: Vec<u32>,
    prefix: Vec<f64>,
    /// Every reward of the region is 1, so a span sums to its length and
    /// neither buffer is built ([`Self::build_just_observed`]).
    ones: bool,
}

impl Default for RewardMap {
    fn default() -> Self {
        Self::new()
    }
}

impl RewardMap {
    pub fn new() -> Self {
        Self {
            grid: None,
            region: VoxelBox { min: [0; 3], end: [0; 3] },
            stride: 1,
            rows_per_layer: 0,
            whole: false,
            prefix_whole: Vec::new(),
            prefix: Vec::new(),
            ones: false,
        }
    }

    /// The grid and box of the last build.
    pub fn grid(&self) -> Option<&GridGeometry> {
        self.grid.as_ref()
    }

    pub fn region(&self) -> VoxelBox {
        self.region
    }

    /// Rebuilds the prefix sums over `region` (clamped to the grid) from the
    /// observation stamps and the swept time indices `swept` (one per voxel,
    /// counted from the sweep's start). Parallel over layers; the result does
    /// not depend on the number of threads.
    ///
    /// # Panics
    /// If `swept` does not hold one value per voxel.
    pub fn build(
        &mut self,
        observations: &Observations,
        swept: &[u16],
        params: &RewardParams,
        region: VoxelBox,
    ) {
        let (update_count, p) = (observations.update_count, *params);
        self.build_with(observations, swept, region, None, params, move |stamp| p.age(stamp, update_count));
    }

    /// As [`Self::build`], with every voxel just observed (age 0): what a
    /// voxel is worth once a view has seen it.
    pub fn build_just_observed(
        &mut self,
        observations: &Observations,
        swept: &[u16],
        params: &RewardParams,
        region: VoxelBox,
    ) {
        // Just observed, no voxel is "not recently observed" unless τc = 0:
        // every reward is then max(c3·0, 1) = 1, and a span sums to its
        // length, with no sums to build.
        if params.tau_c > 0 {
            assert_eq!(swept.len(), observations.grid.len(), "one swept time index per voxel");
            self.place(observations.grid, region);
            self.ones = true;
            return;
        }
        self.build_with(observations, swept, region, None, params, |_| 0);
    }

    /// As [`Self::build`], but of each row of the region only the voxels
    /// `region.min[0] + hull.start ≤ i < region.min[0] + hull.end` of its
    /// entry in `hulls` (one per row, `j` fastest): only spans inside a row's
    /// hull may be summed afterwards. The decision's frusta cover about 60 %
    /// of the box that holds them.
    ///
    /// # Panics
    /// If `hulls` does not hold one range inside the region's width per row.
    fn build_hulls(
        &mut self,
        observations: &Observations,
        swept: &[u16],
        params: &RewardParams,
        region: VoxelBox,
        hulls: &[std::ops::Range<u32>],
    ) {
        let (update_count, p) = (observations.update_count, *params);
        self.build_with(observations, swept, region, Some(hulls), params, move |stamp| {
            p.age(stamp, update_count)
        });
    }

    /// Takes `grid` and `region` (clamped to the grid) for a build, and lays
    /// out its sums; false if the region is empty (nothing to build).
    fn place(&mut self, grid: GridGeometry, region: VoxelBox) -> bool {
        let region = VoxelBox { min: region.min, end: [0, 1, 2].map(|a| region.end[a].min(grid.dims()[a])) };
        self.grid = Some(grid);
        self.region = region;
        self.ones = false;
        if region.is_empty() {
            self.whole = false;
            self.prefix.clear();
            return false;
        }
        self.stride = (region.end[0] - region.min[0]) as usize + 1;
        self.rows_per_layer = (region.end[1] - region.min[1]) as usize;
        true
    }

    /// The prefix sums of `params.reward(age(stamp), swept time index)` over
    /// `region`, or over the `hulls` of its rows.
    fn build_with(
        &mut self,
        observations: &Observations,
        swept: &[u16],
        region: VoxelBox,
        hulls: Option<&[std::ops::Range<u32>]>,
        params: &RewardParams,
        age: impl Fn(u32) -> u32 + Sync + Copy,
    ) {
        let (grid, stamps) = (observations.grid, observations.stamps);
        assert_eq!(swept.len(), grid.len(), "one swept time index per voxel");
        if !self.place(grid, region) {
            return;
        }
        let region = self.region;
        let [x0, y0, z0] = region.min.map(|m| m as usize);
        let [x1, _, z1] = region.end.map(|e| e as usize);
        let width = x1 - x0;
        let layer_len = self.stride * self.rows_per_layer;
        let len = layer_len * (z1 - z0);
        let stride = self.stride;
        if let Some(hulls) = hulls {
            assert_eq!(hulls.len(), self.rows_per_layer * (z1 - z0), "one hull per row");
            assert!(
                hulls.iter().all(|h| h.start <= h.end && h.end as usize <= width),
                "hulls inside the region"
            );
        }
        let rows_per_layer = self.rows_per_layer;
        let row_inputs = |dj: usize, dk: usize| {
            let hull = hulls.map_or(0..width, |h| {
                let h = &h[dk * rows_per_layer + dj];
                h.start as usize..h.end as usize
            });
            let start = grid.row_start((y0 + dj) as u32, (z0 + dk) as u32) + x0;
            let inputs = start + hull.start..start + hull.end;
            (hull, &stamps[inputs.clone()], &swept[inputs])
        };
        self.whole = params.whole_rows_fit_u32(width);
        if self.whole {
            // The rows' totals fit (checked above).
            let whole = WholeRewards::new(params);
            prefix_sums(&mut self.prefix_whole, len, layer_len, stride, row_inputs, move |stamp, v| {
                whole.reward(age(stamp), v)
            });
        } else {
            let p = *params;
            prefix_sums(&mut self.prefix, len, layer_len, stride, row_inputs, move |stamp, v| {
                p.reward(age(stamp), v)
            });
        }
    }

    /// Raises the rewards of single voxels: `bonus` holds voxel indices (sorted,
    /// each once) and whole-number rewards to add; voxels outside the region
    /// are left out (no frustum scored on this map reaches them).
    pub fn add_bonus(&mut self, bonus: &[(usize, f64)]) {
        let Some(grid) = self.grid else { return };
        let r = self.region;
        if r.is_empty() || bonus.is_empty() {
            return;
        }
        if self.ones {
            // The sums a map of ones would hold, in f64 for the bonus.
            self.prefix.clear();
            let len = self.stride * self.rows_per_layer * (r.end[2] - r.min[2]) as usize;
            self.prefix.extend((0..len).map(|n| (n % self.stride) as f64));
            (self.ones, self.whole) = (false, false);
        }
        if self.whole {
            // A bonus may be any size: the sums go on in f64.
            self.prefix.clear();
            self.prefix.extend(self.prefix_whole.iter().map(|&sum| f64::from(sum)));
            self.whole = false;
        }
        let (nx, layer) = (grid.nx as usize, grid.layer_len());
        let width = self.stride - 1;
        let mut n = 0;
        while n < bonus.len() {
            // The entries of one grid row, and the running sum along it.
            let row_of = |index: usize| index / nx;
            let row = row_of(bonus[n].0);
            let end = n + bonus[n..].iter().take_while(|(index, _)| row_of(*index) == row).count();
            let (j, k) = ((row % (layer / nx)) as u32, (row / (layer / nx)) as u32);
            if r.contains([r.min[0], j, k]) {
                let start =
                    ((k - r.min[2]) as usize * self.rows_per_layer + (j - r.min[1]) as usize) * self.stride;
                let prefix = &mut self.prefix[start..start + self.stride];
                let mut entries = bonus[n..end]
                    .iter()
                    .map(|&(index, b)| ((index % nx) as u32, b))
                    .filter(|&(i, _)| r.min[0] <= i && i < r.end[0])
                    .peekable();
                let mut added = 0.0;
                for x in 0..width {
                    while let Some((_, b)) = entries.next_if(|&(i, _)| (i - r.min[0]) as usize == x) {
                        added += b;
                    }
                    prefix[x + 1] += added;
                }
            }
            n = end;
        }
    }

    /// The total reward of one row span inside the region.
    ///
    /// # Panics
    /// If the span is not inside the region of the last build.
    #[inline]
    pub fn span_sum(&self, span: &RowSpan) -> f64 {
        let r = &self.region;
        assert!(
            span.first >= r.min[0] && span.end <= r.end[0] && r.contains([span.first, span.j, span.k]),
            "row span {span:?} outside the reward map's region {r:?}"
        );
        self.span_sum_inside(span)
    }

    /// [`Self::span_sum`] of a span its caller knows to be inside the region
    /// (checked in debug builds only): the lookups of a search that sums
    /// parts of spans it has already placed.
    #[inline]
    pub(crate) fn span_sum_inside(&self, span: &RowSpan) -> f64 {
        let [first, end] = self.span_offsets(span);
        if self.ones {
            return (end - first) as f64;
        }
        if self.whole {
            f64::from(self.prefix_whole[end] - self.prefix_whole[first])
        } else {
            self.prefix[end] - self.prefix[first]
        }
    }

    /// The total reward of row spans inside the region. The sums are exact
    /// whole numbers (below 2⁵³) in a whole-number map, so adding them as u64
    /// gives the f64 sum's value.
    pub(crate) fn total(&self, spans: impl Iterator<Item = RowSpan>) -> f64 {
        // Every voxel's reward is at least 1, so only spans without a voxel
        // sum to 0: the f64 sum of nothing, −0.
        let exact = |total: u64| if total == 0 { -0.0 } else { total as f64 };
        let spans = spans.map(|span| self.span_offsets(&span));
        if self.ones {
            exact(spans.map(|[first, end]| (end - first) as u64).sum())
        } else if self.whole {
            let prefix = &self.prefix_whole;
            exact(spans.map(|[first, end]| u64::from(prefix[end] - prefix[first])).sum())
        } else {
            let prefix = &self.prefix;
            spans.map(|[first, end]| prefix[end] - prefix[first]).sum()
        }
    }

    /// Where a span inside the region starts and ends in the prefix buffer.
    #[inline]
    fn span_offsets(&self, span: &RowSpan) -> [usize; 2] {
        let r = &self.region;
        debug_assert!(
            span.first >= r.min[0] && span.end <= r.end[0] && r.contains([span.first, span.j, span.k])
        );
        let row =
            ((span.k - r.min[2]) as usize * self.rows_per_layer + (span.j - r.min[1]) as usize) * self.stride;
        [row + (span.first - r.min[0]) as usize, row + (span.end - r.min[0]) as usize]
    }
}

/// Fills `prefix` (`len` values, layers of `layer_len`, rows of `stride`) with
/// each row's running sums of `reward(stamp, swept time index)`: from
/// `row_inputs(row, layer)`, the voxels `hull` of the row (from the region's
/// first x) and their stamps and sweep times, the row's entries `hull.start`
/// (0) to `hull.end` (the hull's total); the others are left as they were.
/// Parallel over layers, each row summed in order.
///
/// Each row is two passes: every voxel's reward, then the running sum. The
/// first has no dependence between voxels, so (with `reward` free of
/// branches, as Eq. (2)'s selects are) it runs on vector lanes; one pass doing
/// both is a chain of dependent, branching steps.
fn prefix_sums<'a, T>(
    prefix: &mut Vec<T>,
    len: usize,
    layer_len: usize,
    stride: usize,
    row_inputs: impl Fn(usize, usize) -> (std::ops::Range<usize>, &'a [u32], &'a [u16]) + Sync,
    reward: impl Fn(u32, u16) -> T + Sync + Copy,
) where
    T: Copy + Default + std::ops::AddAssign + Send,
{
    prefix.resize(len, T::default());
    prefix.par_chunks_mut(layer_len).enumerate().for_each(|(dk, layer)| {
        for (dj, row) in layer.chunks_exact_mut(stride).enumerate() {
            let (hull, row_stamps, row_swept) = row_inputs(dj, dk);
            let (start, sums) =
                row[hull.start..=hull.end].split_first_mut().expect("a hull holds its leading 0");
            *start = T::default();
            row_rewards(sums, row_stamps, row_swept, reward);
            let mut sum = T::default();
            for out in sums {
                sum += *out;
                *out = sum;
            }
        }
    });
}

/// `out[i] = reward(stamps[i], swept[i])`, on equal-length slices.
#[inline]
fn row_rewards<T>(out: &mut [T], stamps: &[u32], swept: &[u16], reward: impl Fn(u32, u16) -> T) {
    let n = out.len();
    let (stamps, swept) = (&stamps[..n], &swept[..n]);
    for i in 0..n {
        out[i] = reward(stamps[i], swept[i]);
    }
}

/// The buffers [`score_frusta`] works one layer in, reused across its layers.
#[derive(Debug, Default)]
struct LayerScratch {
    rewards: RewardMap,
    /// Every frustum's spans in the layer, frustum after frustum; frustum `n`'s end at `ends[n]`.
    spans: Vec<RowSpan>,
    ends: Vec<usize>,
    /// Per row of the layer, the voxels some span holds (from the region's first x).
    hulls: Vec<std::ops::Range<u32>>,
}

/// The total reward of the voxels whose centres are inside `frustum`: the sum,
/// over the frustum's row spans, of two prefix-sum lookups each.
///
/// # Panics
/// If `rewards` was built for another grid or a region that does not contain
/// the frustum's bounding box.
pub fn score_frustum(rewards: &RewardMap, frustum: &Frustum) -> f64 {
    let grid = rewards.grid.as_ref().expect("the reward map is built before scoring");
    let bounds = frustum.bounding_box(grid);
    assert!(
        bounds.is_empty() || bounds.union(&rewards.region) == rewards.region,
        "frustum box {bounds:?} outside the reward map's region {:?}",
        rewards.region
    );
    rewards.total(frustum.rows(grid))
}

/// [`score_frustum`] of every frustum, with each voxel's reward raised by
/// `bonus` ([`RewardMap::add_bonus`]), on a reward map built layer by layer:
/// each layer of the box holding every frustum is built and every frustum's
/// spans in it summed before the next, so the layer's sums are still in cache
/// when they are read (one layer of the paper's box is 83 kB; the whole box,
/// 3.4 MB, is not). Parallel over layers, the layers' totals added in layer
/// order, so the scores do not depend on the number of threads; with
/// whole-number rewards they equal [`score_frustum`]'s exactly.
///
/// # Panics
/// If `swept` does not hold one value per voxel.
pub fn score_frusta(
    observations: &Observations,
    swept: &[u16],
    params: &RewardParams,
    bonus: &[(usize, f64)],
    frusta: &[Frustum],
) -> Vec<f64> {
    let grid = observations.grid;
    let walks: Vec<LayerRows> = frusta.iter().map(|f| LayerRows::new(*f, &grid)).collect();
    let region = walks.iter().fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, w| b.union(&w.bounds()));
    let layers = region.min[2]..region.end[2].min(grid.nz);
    let width = region.end[0] - region.min[0];
    let rows = region.end[1] - region.min[1];
    let per_layer: Vec<Vec<f64>> = layers
        .into_par_iter()
        .map_init(LayerScratch::default, |scratch, k| {
            let LayerScratch { rewards, spans, ends, hulls } = scratch;
            spans.clear();
            ends.clear();
            for walk in &walks {
                walk.layer(k).for_each(|span| spans.push(span));
                ends.push(spans.len());
            }
            // Each row's hull of the spans, from the region's first x.
            hulls.clear();
            hulls.resize(rows as usize, width..0);
            for span in spans.iter() {
                let hull = &mut hulls[(span.j - region.min[1]) as usize];
                hull.start = hull.start.min(span.first - region.min[0]);
                hull.end = hull.end.max(span.end - region.min[0]);
            }
            for hull in hulls.iter_mut().filter(|h| h.start > h.end) {
                *hull = 0..0;
            }
            let layer = VoxelBox {
                min: [region.min[0], region.min[1], k],
                end: [region.end[0], region.end[1], k + 1],
            };
            rewards.build_hulls(observations, swept, params, layer, hulls);
            rewards.add_bonus(bonus);
            let starts = std::iter::once(0).chain(ends.iter().copied());
            starts
                .zip(ends.iter())
                .map(|(start, &end)| rewards.total(spans[start..end].iter().copied()))
                .collect()
        })
        .collect();
    // An f64 sum of nothing is −0: the score of a frustum without a voxel.
    (0..frusta.len()).map(|n| per_layer.iter().map(|layer| layer[n]).sum()).collect()
}

/// A sweep's time indices as plain data: one per voxel (counted from the
/// sweep's start, 0 = not swept), every non-zero one inside `bounds`.
#[derive(Debug, Clone, Copy)]
pub struct Sweep<'a> {
    pub times: &'a [u16],
    pub bounds: VoxelBox,
}

impl<'a> From<&'a SweptVolume> for Sweep<'a> {
    fn from(swept: &'a SweptVolume) -> Self {
        Self { times: swept.times(), bounds: swept.bounds() }
    }
}

/// A frustum's score from [`score_frusta_pruned`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Score {
    /// The total reward inside, as [`score_frusta`] gives it.
    Exact(f64),
    /// Not scored: an upper bound on the total ([`score_bounds`]) below the
    /// `keep`-th best exact score, so it cannot be among the `keep` best.
    Below(f64),
}

/// [`score_frusta`] of the frusta that can be among the `keep` best (at least
/// one): the others get their bound ([`score_bounds`]). In order of their
/// bounds, highest first (ties to the earlier), the first `keep` are scored
/// one by one from their voxels' rewards (no sums to build for a single
/// view; measured, a pass of [`score_frusta`] over just one view's voxels
/// is no faster); then every frustum whose bound reaches the `keep`-th best
/// of their scores is scored in one [`score_frusta`] pass. A frustum left
/// has a bound, so a score, below the `keep` best, which (ties included) are
/// the same as [`score_frusta`]'s. Without bounds (rewards not whole
/// numbers) every frustum is scored in one pass.
///
/// # Panics
/// If the sweep does not hold one time index per voxel.
pub fn score_frusta_pruned(
    observations: &Observations,
    sweep: Sweep,
    params: &RewardParams,
    bonus: &[(usize, f64)],
    frusta: &[Frustum],
    keep: usize,
    scratch: &mut BoundScratch,
) -> Vec<Score> {
    let times = sweep.times;
    let Some(bounds) = score_bounds(observations, sweep, params, bonus, frusta, scratch) else {
        return score_frusta(observations, times, params, bonus, frusta)
            .into_iter()
            .map(Score::Exact)
            .collect();
    };
    let keep = keep.max(1);
    let mut order: Vec<usize> = (0..frusta.len()).collect();
    order.sort_by(|&a, &b| bounds[b].cmp(&bounds[a]).then(a.cmp(&b)));
    let mut scores: Vec<Option<f64>> = vec![None; frusta.len()];
    // The `keep` best scores so far, highest first.
    let mut best: Vec<f64> = Vec::with_capacity(keep + 1);
    // Scores are whole numbers (bounds exist only then), so comparing one
    // with an integer bound is exact; no bound falls below a score of ±0.
    let reaches = |best: &[f64], bound: u64| {
        best.len() < keep || best[keep - 1] <= 0.0 || bound >= best[keep - 1] as u64
    };
    let mut next = 0;
    while next < order.len() && next < keep {
        let n = order[next];
        let score = score_frustum_direct(observations, times, params, bonus, &frusta[n]);
        scores[n] = Some(score);
        let at = best.partition_point(|&b| b >= score);
        best.insert(at, score);
        best.truncate(keep);
        next += 1;
    }
    let rest: Vec<usize> = order[next..].iter().copied().filter(|&n| reaches(&best, bounds[n])).collect();
    let picked: Vec<Frustum> = rest.iter().map(|&n| frusta[n]).collect();
    for (&n, score) in rest.iter().zip(score_frusta(observations, times, params, bonus, &picked)) {
        scores[n] = Some(score);
    }
    scores
        .into_iter()
        .zip(bounds)
        .map(|(score, bound)| score.map_or(Score::Below(bound as f64), Score::Exact))
        .collect()
}

/// A frustum's exact score from its voxels' rewards, one span at a time, for
/// whole-number rewards and bonuses: [`score_frusta`]'s value (−0 for a
/// frustum without a voxel) without building sums. Parallel over layers; an
/// integer total is the same in any order.
fn score_frustum_direct(
    observations: &Observations,
    swept: &[u16],
    params: &RewardParams,
    bonus: &[(usize, f64)],
    frustum: &Frustum,
) -> f64 {
    let (grid, update_count) = (observations.grid, observations.update_count);
    let walk = LayerRows::new(*frustum, &grid);
    let bounds = walk.bounds();
    // A row's rewards summed in 32 bits where its total fits (the paper's
    // constants), as the sums are built: what runs on vector lanes.
    let narrow = params.whole_rows_fit_u32(grid.nx as usize).then(|| WholeRewards::new(params));
    let [c1, c2, c3] = [params.c1, params.c2, params.c3].map(|c| c as u64);
    let wide = |stamp: u32, v: u16| {
        params.reward_as(params.age(stamp, update_count), v, [c1, c2], |t| (c3 * u64::from(t)).max(1))
    };
    let total: u64 = (bounds.min[2]..bounds.end[2])
        .into_par_iter()
        .map(|k| {
            let mut total = 0u64;
            for span in walk.layer(k) {
                let start = grid.row_start(span.j, k);
                let voxels = start + span.first as usize..start + span.end as usize;
                let (stamps, times) = (&observations.stamps[voxels.clone()], &swept[voxels.clone()]);
                total += match &narrow {
                    Some(whole) => u64::from(
                        stamps
                            .iter()
                            .zip(times)
                            .map(|(&stamp, &v)| whole.reward(whole.params.age(stamp, update_count), v))
                            .sum::<u32>(),
                    ),
                    None => stamps.iter().zip(times).map(|(&stamp, &v)| wide(stamp, v)).sum::<u64>(),
                };
                let from = bonus.partition_point(|&(n, _)| n < voxels.start);
                total += bonus[from..]
                    .iter()
                    .take_while(|&&(n, _)| n < voxels.end)
                    .map(|&(_, b)| b as u64)
                    .sum::<u64>();
            }
            total
        })
        .sum();
    // Every reward is at least 1: only a frustum without a voxel totals 0.
    if total == 0 { -0.0 } else { total as f64 }
}

/// An upper bound on each frustum's score ([`score_frusta`]), at a small part
/// of its cost: what lets a decision skip the candidates that cannot win.
/// `None` unless every constant and bonus is a whole number (then so is every
/// score, and the bounds are exact integers to compare with).
///
/// The grid is cut into the map's cubes of [`STAMP_CUBE`]³ voxels. No voxel of
/// a cube is older than its cube stamp ([`Observations::cube_stamps`]; without
/// them, every voxel may be the oldest), so no exploration reward in it exceeds
/// `x`, that age's (`max(c3·max_age, 1)` for a cube never wholly stamped). A
/// voxel's reward is then at most `x` plus its excess: its bonus, and for a
/// swept voxel not recently observed `c − x` when its `c` (c1 or c2) is
/// larger. A cube can hold a voxel centre inside a frustum only if its own
/// centre lies within the cube's half-diagonal of it: inside the frustum
/// grown by that much ([`Frustum::grown`]), which the grid of cube centres
/// walks in row spans as the voxel grid walks the frustum, with a sixteenth
/// of the rows. A frustum's bound is the sum over those cubes of `x` per voxel
/// and their excess. Excess lives only in the sweep's box and the bonus
/// voxels, so only they are read beside the cube stamps.
///
/// # Panics
/// If the sweep does not hold one time index per voxel.
pub fn score_bounds(
    observations: &Observations,
    sweep: Sweep,
    params: &RewardParams,
    bonus: &[(usize, f64)],
    frusta: &[Frustum],
    scratch: &mut BoundScratch,
) -> Option<Vec<u64>> {
    let grid = observations.grid;
    assert_eq!(sweep.times.len(), grid.len(), "one swept time index per voxel");
    let whole_bonus = bonus.iter().all(|&(_, b)| b >= 0.0 && b.fract() == 0.0);
    if !params.is_whole() || params.validate().is_err() || !whole_bonus {
        return None;
    }
    // Every bound below is at most the grid's voxels times the largest
    // reward plus the bonuses: when that fits 64 bits, no sum overflows.
    let most = (params.c3 as u64).checked_mul(u64::from(params.max_age))?.max(1);
    let largest = most.checked_add((params.c1.max(params.c2)) as u64)?;
    let bonuses = bonus.iter().try_fold(0u64, |sum, &(_, b)| sum.checked_add(b as u64))?;
    (grid.len() as u64).checked_mul(largest)?.checked_add(bonuses)?;
    let (cubes, b) = (grid.cubes(STAMP_CUBE), STAMP_CUBE);
    let grown: Vec<Option<Frustum>> = frusta
        .par_iter()
        .map(|frustum| {
            // The cube's half-diagonal, with room for the rounding of the
            // centres and of the point tests (ulps of metres, far inside a
            // billionth of the scale).
            let scale = 1.0 + frustum.range() + grid.origin.abs().max() + cubes.voxel_size;
            let half_diagonal = f64::from(b - 1) / 2.0 * grid.voxel_size * 3f64.sqrt();
            frustum.grown(half_diagonal * (1.0 + 1e-9) + 1e-9 * scale)
        })
        .collect();
    let region = grown
        .iter()
        .flatten()
        .fold(VoxelBox { min: [0; 3], end: [0; 3] }, |r, g| r.union(&g.bounding_box(&cubes)));
    let cube_bounds = CubeBounds::new(observations, sweep, params, bonus, region, scratch);
    Some(
        grown
            .par_iter()
            .map(|g| g.map_or(u64::MAX, |g| g.rows(&cubes).map(|span| cube_bounds.span_sum(&span)).sum()))
            .collect(),
    )
}

/// The buffers of [`score_bounds`], reused across decisions.
#[derive(Debug, Default)]
pub struct BoundScratch {
    most: Vec<u64>,
    prefix: Vec<u64>,
}

/// Per cube of a box of the grid's [`STAMP_CUBE`]³ cubes, a bound on the sum
/// of its voxels' rewards ([`score_bounds`]), as per-row prefix sums.
#[derive(Debug)]
struct CubeBounds<'a> {
    region: VoxelBox,
    stride: usize,
    prefix: &'a [u64],
}

impl<'a> CubeBounds<'a> {
    /// # Panics
    /// Where a sum overflows 64 bits ([`score_bounds`] checks first that none can).
    fn new(
        observations: &Observations,
        sweep: Sweep,
        params: &RewardParams,
        bonus: &[(usize, f64)],
        region: VoxelBox,
        scratch: &'a mut BoundScratch,
    ) -> Self {
        let (grid, b) = (observations.grid, STAMP_CUBE);
        let cubes = grid.cubes(b);
        let width = region.end[0].saturating_sub(region.min[0]) as usize;
        let (stride, rows_per_layer) = (width + 1, region.end[1].saturating_sub(region.min[1]) as usize);
        let layers = region.end[2].saturating_sub(region.min[2]) as usize;
        let layer_len = stride * rows_per_layer;
        let BoundScratch { most, prefix } = scratch;
        for buffer in [&mut *most, &mut *prefix] {
            buffer.clear();
            buffer.resize(layer_len * layers, 0);
        }
        if region.is_empty() {
            // No view reaches a cube: no span to sum.
            return Self { region, stride, prefix: prefix.as_slice() };
        }
        let (c3, max_age, update_count) = (params.c3 as u64, params.max_age, observations.update_count);
        let [c1, c2] = [params.c1, params.c2].map(|c| c as u64);
        let dims = grid.dims();
        let side = |a: usize, n: u32| u64::from(grid.cube_voxels(b, a, n).len() as u32);
        // The sweep's voxels in the region's cubes: the only ones with excess.
        let (swept, sweep) = (
            sweep.times,
            sweep.bounds.intersection(&VoxelBox {
                min: region.min.map(|m| m * b),
                end: [0, 1, 2].map(|a| (region.end[a] * b).min(dims[a])),
            }),
        );
        // Cube layer by cube layer, each its own part of the buffers.
        let layer_cubes = prefix.par_chunks_mut(layer_len).zip(most.par_chunks_mut(layer_len));
        layer_cubes.enumerate().for_each(|(dk, (prefix, most))| {
            let kc = region.min[2] + dk as u32;
            // Where cube (i, j) of the layer is, after its row's leading 0.
            let at =
                |i: u32, j: u32| (j - region.min[1]) as usize * stride + 1 + (i - region.min[0]) as usize;
            // Per cube its largest exploration reward `x`, and in `prefix`
            // (before the sums) `x` times its voxels.
            for jc in region.min[1]..region.end[1] {
                let start = at(region.min[0], jc);
                let (xs, row) = (&mut most[start..start + width], &mut prefix[start..start + width]);
                let first = cubes.row_start(jc, kc) + region.min[0] as usize;
                let stamps = observations.cube_stamps.map(|stamps| &stamps[first..first + width]);
                let voxels = u64::from(b) * side(1, jc) * side(2, kc);
                for n in 0..width {
                    let stamp = stamps.map_or(0, |stamps| stamps[n]);
                    let oldest =
                        if stamp == 0 { max_age } else { update_count.saturating_sub(stamp).min(max_age) };
                    xs[n] = (c3 * u64::from(oldest)).max(1);
                    row[n] = xs[n] * voxels;
                }
                if region.end[0] == cubes.nx {
                    // The row's last cube may be cut short by the grid.
                    let last = width - 1;
                    row[last] = xs[last] * side(0, cubes.nx - 1) * side(1, jc) * side(2, kc);
                }
            }
            let layers = grid.cube_voxels(b, 2, kc);
            for k in layers.start.max(sweep.min[2])..layers.end.min(sweep.end[2]) {
                for j in sweep.min[1]..sweep.end[1] {
                    let first = grid.row_start(j, k) + sweep.min[0] as usize;
                    let voxels = first..first + (sweep.end[0] - sweep.min[0]) as usize;
                    let times = &swept[voxels.clone()];
                    // Most rows of the sweep's box miss the body: one pass to tell.
                    if times.iter().fold(0, |any, &v| any | v) == 0 {
                        continue;
                    }
                    let stamps = &observations.stamps[voxels];
                    for (i, (&v, &stamp)) in (sweep.min[0]..).zip(times.iter().zip(stamps)) {
                        if v > 0 && params.age(stamp, update_count) >= params.tau_c {
                            let c = if u32::from(v) <= params.near_steps { c1 } else { c2 };
                            let at = at(i / b, j / b);
                            prefix[at] += c.saturating_sub(most[at]);
                        }
                    }
                }
            }
            for &(n, bonus) in bonus {
                let [i, j, k] = grid.coords(n).map(|c| c / b);
                if k == kc && region.contains([i, j, k]) {
                    prefix[at(i, j)] += bonus as u64;
                }
            }
            for row in prefix.chunks_exact_mut(stride) {
                let mut sum = 0;
                for at in row {
                    sum += *at;
                    *at = sum;
                }
            }
        });
        Self { region, stride, prefix: prefix.as_slice() }
    }

    /// The bound of the cubes of a row span inside the region.
    fn span_sum(&self, span: &RowSpan) -> u64 {
        let r = &self.region;
        debug_assert!(r.contains([span.first, span.j, span.k]) && span.end <= r.end[0]);
        let row = ((span.k - r.min[2]) as usize * (r.end[1] - r.min[1]) as usize
            + (span.j - r.min[1]) as usize)
            * self.stride;
        self.prefix[row + (span.end - r.min[0]) as usize]
            - self.prefix[row + (span.first - r.min[0]) as usize]
    }
}

/// Reference for [`score_frustum`]: every voxel centre of the map tested
/// against the frustum, rewards added one by one.
pub fn score_frustum_reference(
    observations: &Observations,
    swept: &[u16],
    params: &RewardParams,
    frustum: &Frustum,
) -> f64 {
    let grid = observations.grid;
    (0..grid.len())
        .filter(|&n| frustum.contains(&grid.centre_of_index(n)))
        .map(|n| params.reward(params.age(observations.stamps[n], observations.update_count), swept[n]))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn params() -> RewardParams {
        RewardParams { c1: 1e6, c2: 1e3, c3: 2.0, near_steps: 15, tau_c: 150, max_age: 1000 }
    }

    #[test]
    fn reward_follows_equation_2() {
        let p = params();
        // Swept near / far, not recently observed.
        assert_eq!(p.reward(150, 1), 1e6);
        assert_eq!(p.reward(150, 15), 1e6);
        assert_eq!(p.reward(150, 16), 1e3);
        // Recently observed swept voxels and unswept ones: exploration, at least 1.
        assert_eq!(p.reward(149, 1), 298.0);
        assert_eq!(p.reward(0, 3), 1.0);
        assert_eq!(p.reward(0, 0), 1.0);
        assert_eq!(p.reward(400, 0), 800.0);
    }

    #[test]
    fn ages_clip_and_never_observed_is_oldest() {
        let p = params();
        assert_eq!(p.age(0, 5), 1000, "never observed");
        assert_eq!(p.age(5, 5), 0);
        assert_eq!(p.age(1, 5000), 1000);
        assert_eq!(p.age(7, 5), 0, "a stamp from the future is fresh");
    }

    #[test]
    fn sums_are_kept_in_32_bits_only_when_whole_and_a_row_fits() {
        let p = params();
        // The largest reward is c1 = 10⁶: 4294 voxels fit, 4295 do not.
        assert!(p.whole_rows_fit_u32(4294));
        assert!(!p.whole_rows_fit_u32(4295));
        assert!(!RewardParams { c3: 0.5, ..p }.whole_rows_fit_u32(10));
        assert!(!RewardParams { c2: 1e3 + 0.25, ..p }.whole_rows_fit_u32(10));
        // The exploration reward can be the largest: c3 · max_age.
        let explore = RewardParams { c1: 1.0, c2: 1.0, c3: 1e6, max_age: 1000, ..p };
        assert!(explore.whole_rows_fit_u32(4) && !explore.whole_rows_fit_u32(5));
    }

    #[test]
    fn validation_rejects_non_positive_constants_and_tau_c_beyond_max_age() {
        assert!(params().validate().is_ok());
        assert!(RewardParams { c3: 0.0, ..params() }.validate().is_err());
        assert!(RewardParams { c1: f64::NAN, ..params() }.validate().is_err());
        assert!(RewardParams { tau_c: 1001, ..params() }.validate().is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// The just-observed map kept as ones (τc > 0) sums every span, and
        /// takes a bonus, exactly as the map built voxel by voxel does.
        #[test]
        fn a_just_observed_map_of_ones_sums_as_the_built_one(
            (tau_c, c3, seed) in (1u32..300, prop_oneof![Just(2.0), Just(0.5)], any::<u64>()),
        ) {
            let grid = GridGeometry::new(&sightline_core::world::Workspace {
                nx: 9,
                ny: 7,
                nz: 4,
                voxel_size: 0.1,
                origin: Some([0.0, 0.0, 0.0]),
            });
            let mix = |n: u64| (n ^ seed).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
            let stamps: Vec<u32> = (0..grid.len() as u64).map(|n| (mix(n) % 400) as u32).collect();
            let swept: Vec<u16> = (0..grid.len() as u64).map(|n| (mix(n + 7) % 40) as u16).collect();
            let observations = Observations::new(grid, &stamps, 420);
            let params = RewardParams { tau_c, c3, ..params() };
            let region = VoxelBox { min: [1, 2, 0], end: [8, 7, 3] };
            let mut ones = RewardMap::new();
            ones.build_just_observed(&observations, &swept, &params, region);
            prop_assert!(ones.ones);
            let mut built = RewardMap::new();
            built.build_with(&observations, &swept, region, None, &params, |_| 0);
            prop_assert!(!built.ones);
            let spans: Vec<RowSpan> = (0..3)
                .flat_map(|k| (2..7).flat_map(move |j| (1..8).flat_map(move |first| (first..=8).map(move |end| RowSpan { j, k, first, end }))))
                .collect();
            for span in &spans {
                prop_assert_eq!(ones.span_sum(span).to_bits(), built.span_sum(span).to_bits());
            }
            let rows = spans.iter().copied().filter(|s| s.end > s.first);
            prop_assert_eq!(ones.total(rows.clone()).to_bits(), built.total(rows).to_bits());
            prop_assert_eq!(ones.total(std::iter::empty()).to_bits(), built.total(std::iter::empty()).to_bits());
            let bonus = [(grid.index(3, 4, 1), 5.0), (grid.index(6, 4, 1), 2.0), (grid.index(2, 6, 2), 1.0)];
            ones.add_bonus(&bonus);
            built.add_bonus(&bonus);
            for span in &spans {
                prop_assert_eq!(ones.span_sum(span).to_bits(), built.span_sum(span).to_bits());
            }
        }
    }
}
