//! The voxel grid's geometry: dimensions, voxel size, placement in the world,
//! linear indexing and voxel centres. Every grid in this crate (the voxel map,
//! the swept volume, the distance field's cells) shares this one definition.

use nalgebra::{Point3, Vector3};
use sightline_core::world::Workspace;

/// The geometry of an `nx × ny × nz` grid of cubic voxels.
///
/// Voxel `(i, j, k)` spans `origin + [i, i+1) × [j, j+1) × [k, k+1)` voxel sizes;
/// its linear index is `i + nx·(j + ny·k)` (x fastest, then y, then z), so a
/// *row* (fixed `j`, `k`) is contiguous in memory and a *layer* (fixed `k`) is
/// `nx·ny` contiguous voxels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    pub nx: u32,
    pub ny: u32,
    pub nz: u32,
    pub voxel_size: f64,
    /// The grid's minimum corner in the world.
    pub origin: Vector3<f64>,
}

/// A box of voxel indices: `min[a] ≤ index[a] < end[a]` on each axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VoxelBox {
    pub min: [u32; 3],
    pub end: [u32; 3],
}

impl VoxelBox {
    /// The box of the one voxel `[i, j, k]`.
    pub fn of_voxel(c: [u32; 3]) -> VoxelBox {
        VoxelBox { min: c, end: c.map(|x| x + 1) }
    }

    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.min[a] >= self.end[a])
    }

    /// The smallest box containing both.
    pub fn union(&self, other: &VoxelBox) -> VoxelBox {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        VoxelBox {
            min: [0, 1, 2].map(|a| self.min[a].min(other.min[a])),
            end: [0, 1, 2].map(|a| self.end[a].max(other.end[a])),
        }
    }

    /// The voxels in both (empty when they do not meet). Never inverted: an
    /// axis on which they do not meet ends where it starts, so a caller may
    /// take `end - min` on any axis (boxes that met in rows and layers but
    /// not in columns once gave the gaze's bounds a row of negative length).
    pub fn intersection(&self, other: &VoxelBox) -> VoxelBox {
        let min = [0, 1, 2].map(|a| self.min[a].max(other.min[a]));
        VoxelBox { min, end: [0, 1, 2].map(|a| self.end[a].min(other.end[a]).max(min[a])) }
    }

    pub fn contains(&self, [i, j, k]: [u32; 3]) -> bool {
        (self.min[0]..self.end[0]).contains(&i)
            && (self.min[1]..self.end[1]).contains(&j)
            && (self.min[2]..self.end[2]).contains(&k)
    }
}

impl GridGeometry {
    /// The grid of a (validated) scene workspace.
    ///
    /// # Panics
    /// If a dimension is zero, the voxel size is not positive and finite, or the
    /// grid has 2³² voxels or more (scene validation rejects all of these).
    pub fn new(workspace: &Workspace) -> Self {
        assert!(workspace.nx > 0 && workspace.ny > 0 && workspace.nz > 0, "empty workspace {workspace:?}");
        assert!(
            workspace.voxel_size > 0.0 && workspace.voxel_size.is_finite(),
            "invalid voxel size {}",
            workspace.voxel_size
        );
        assert!(workspace.voxel_count() < u32::MAX as u64, "workspace too large for u32 voxel indices");
        Self {
            nx: workspace.nx,
            ny: workspace.ny,
            nz: workspace.nz,
            voxel_size: workspace.voxel_size,
            origin: workspace.min_corner(),
        }
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.nx as usize * self.ny as usize * self.nz as usize
    }

    /// Always false: a grid has at least one voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Voxels per layer (`nx · ny`).
    pub fn layer_len(&self) -> usize {
        self.nx as usize * self.ny as usize
    }

    pub fn dims(&self) -> [u32; 3] {
        [self.nx, self.ny, self.nz]
    }

    /// The grid of cubes of `side`³ voxels over this one: the same origin,
    /// as many as cover it (the last of a short axis reaching past it).
    ///
    /// # Panics
    /// If `side` is zero.
    pub fn cubes(&self, side: u32) -> GridGeometry {
        assert!(side > 0, "cubes of at least one voxel");
        GridGeometry {
            nx: self.nx.div_ceil(side),
            ny: self.ny.div_ceil(side),
            nz: self.nz.div_ceil(side),
            voxel_size: self.voxel_size * f64::from(side),
            origin: self.origin,
        }
    }

    /// The voxels along `axis` of cube `n` of [`Self::cubes`]`(side)`: `side`
    /// of them, fewer in the last cube of an axis the cubes overhang.
    pub fn cube_voxels(&self, side: u32, axis: usize, n: u32) -> std::ops::Range<u32> {
        let first = n * side;
        first..(first + side).min(self.dims()[axis])
    }

    /// The box of all voxels.
    pub fn full_box(&self) -> VoxelBox {
        VoxelBox { min: [0; 3], end: self.dims() }
    }

    pub fn min_corner(&self) -> Point3<f64> {
        Point3::from(self.origin)
    }

    pub fn max_corner(&self) -> Point3<f64> {
        Point3::from(
            self.origin + Vector3::new(self.nx as f64, self.ny as f64, self.nz as f64) * self.voxel_size,
        )
    }

    /// Linear index of voxel `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: u32, j: u32, k: u32) -> usize {
        debug_assert!(i < self.nx && j < self.ny && k < self.nz);
        i as usize + self.nx as usize * (j as usize + self.ny as usize * k as usize)
    }

    /// Linear index of the first voxel of row `(j, k)`.
    #[inline]
    pub fn row_start(&self, j: u32, k: u32) -> usize {
        self.index(0, j, k)
    }

    /// `(i, j, k)` of a linear index.
    pub fn coords(&self, index: usize) -> [u32; 3] {
        let nx = self.nx as usize;
        let ny = self.ny as usize;
        [(index % nx) as u32, ((index / nx) % ny) as u32, (index / (nx * ny)) as u32]
    }

    // The three centre coordinates below are THE formula for voxel centres: the
    // frustum's row intervals are exact with respect to point tests on exactly
    // these values, so nothing may compute a centre another way.

    #[inline]
    pub fn centre_x(&self, i: u32) -> f64 {
        self.origin.x + (i as f64 + 0.5) * self.voxel_size
    }

    #[inline]
    pub fn centre_y(&self, j: u32) -> f64 {
        self.origin.y + (j as f64 + 0.5) * self.voxel_size
    }

    #[inline]
    pub fn centre_z(&self, k: u32) -> f64 {
        self.origin.z + (k as f64 + 0.5) * self.voxel_size
    }

    /// The centre of voxel `(i, j, k)` in the world.
    #[inline]
    pub fn centre(&self, i: u32, j: u32, k: u32) -> Point3<f64> {
        Point3::new(self.centre_x(i), self.centre_y(j), self.centre_z(k))
    }

    /// The centre of the voxel with a linear index.
    pub fn centre_of_index(&self, index: usize) -> Point3<f64> {
        let [i, j, k] = self.coords(index);
        self.centre(i, j, k)
    }

    /// The voxel containing a world point (half-open cells), `None` outside the grid.
    #[inline]
    pub fn voxel_of(&self, p: &Point3<f64>) -> Option<[u32; 3]> {
        self.voxel_of_scaled(p, 1.0 / self.voxel_size)
    }

    /// [`Self::voxel_of`] with `inv = 1 / voxel_size` computed once by the caller
    /// (the same value, so the same result).
    #[inline]
    pub(crate) fn voxel_of_scaled(&self, p: &Point3<f64>, inv: f64) -> Option<[u32; 3]> {
        let fx = (p.x - self.origin.x) * inv;
        let fy = (p.y - self.origin.y) * inv;
        let fz = (p.z - self.origin.z) * inv;
        // NaN fails every comparison, so it is rejected here too; on the
        // accepted, non-negative values truncation is the floor.
        let inside = fx >= 0.0
            && fy >= 0.0
            && fz >= 0.0
            && fx < self.nx as f64
            && fy < self.ny as f64
            && fz < self.nz as f64;
        inside.then_some([fx as u32, fy as u32, fz as u32])
    }

    /// Linear index of the voxel containing a world point, `None` outside the grid.
    #[inline]
    pub fn index_of(&self, p: &Point3<f64>) -> Option<usize> {
        self.voxel_of(p).map(|[i, j, k]| self.index(i, j, k))
    }

    /// The range of indices along `axis` whose voxel centres may lie in the
    /// world interval `[lo, hi]` (a slightly widened, conservative range,
    /// clamped to the grid; empty when the interval misses the grid).
    pub fn centre_range(&self, axis: usize, lo: f64, hi: f64) -> std::ops::Range<u32> {
        let n = self.dims()[axis];
        let o = self.origin[axis];
        // Centre c = o + (t + 0.5)·s  ⇔  t = (c − o)/s − 0.5; widen by a small
        // fraction of a voxel so rounding never drops a boundary centre.
        let t_lo = (lo - o) / self.voxel_size - 0.5 - WIDEN;
        let t_hi = (hi - o) / self.voxel_size - 0.5 + WIDEN;
        index_range(t_lo, t_hi, n)
    }

    /// The voxels whose centres lie in the world box `[min, max]` (to a
    /// thousandth of a voxel, see [`Self::centre_range`]).
    pub fn centres_within(&self, min: &Point3<f64>, max: &Point3<f64>) -> VoxelBox {
        let range = |a: usize| self.centre_range(a, min[a], max[a]);
        let (x, y, z) = (range(0), range(1), range(2));
        VoxelBox { min: [x.start, y.start, z.start], end: [x.end, y.end, z.end] }
    }
}

/// How far (in voxel units) conservative candidate ranges are widened beyond
/// their analytic bounds; exact point tests then trim them.
pub(crate) const WIDEN: f64 = 1e-3;

/// Integer `t` with `t_lo ≤ t ≤ t_hi`, clamped to `[0, n)`.
#[inline]
pub(crate) fn index_range(t_lo: f64, t_hi: f64, n: u32) -> std::ops::Range<u32> {
    if t_lo.is_nan() || t_hi.is_nan() || t_lo > t_hi || t_hi < 0.0 || t_lo >= n as f64 {
        return 0..0;
    }
    // ceil and floor by truncation (0 ≤ t < n here): libm's calls were a
    // tenth of a gaze decision on the x86-64 baseline, which has no round
    // instruction.
    let first = if t_lo <= 0.0 {
        0
    } else {
        let t = t_lo as u32;
        t + ((t as f64) < t_lo) as u32
    };
    let end = if t_hi >= n as f64 { n } else { t_hi as u32 + 1 };
    first..end.max(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// `index_range` written with `ceil` and `floor`.
    fn index_range_reference(t_lo: f64, t_hi: f64, n: u32) -> std::ops::Range<u32> {
        if t_lo.is_nan() || t_hi.is_nan() || t_lo > t_hi || t_hi < 0.0 || t_lo >= n as f64 {
            return 0..0;
        }
        let first = t_lo.ceil().max(0.0) as u32;
        let end = (t_hi.floor() + 1.0).min(n as f64) as u32;
        first..end.max(first)
    }

    proptest! {
        #[test]
        fn index_range_equals_its_ceil_floor_reference(
            t_lo in prop_oneof![-300.0f64..300.0, (-300i32..300).prop_map(f64::from), Just(f64::NEG_INFINITY), Just(f64::NAN), Just(-0.0)],
            t_hi in prop_oneof![-300.0f64..300.0, (-300i32..300).prop_map(f64::from), Just(f64::INFINITY), Just(f64::NAN), Just(-0.0)],
            n in 0u32..260,
        ) {
            prop_assert_eq!(index_range(t_lo, t_hi, n), index_range_reference(t_lo, t_hi, n));
        }
    }

    fn small() -> GridGeometry {
        GridGeometry::new(&Workspace { nx: 5, ny: 4, nz: 3, voxel_size: 0.1, origin: Some([1.0, -2.0, 0.5]) })
    }

    #[test]
    fn an_intersection_is_never_inverted() {
        let a = VoxelBox { min: [0, 2, 2], end: [4, 6, 6] };
        let beside_in_x = VoxelBox { min: [8, 0, 0], end: [12, 8, 8] };
        let cut = a.intersection(&beside_in_x);
        assert!(cut.is_empty());
        assert!((0..3).all(|axis| cut.min[axis] <= cut.end[axis]), "{cut:?}");
        assert_eq!(cut.end[0] - cut.min[0], 0);
        assert_eq!(
            a.intersection(&VoxelBox { min: [1, 3, 0], end: [3, 9, 4] }),
            VoxelBox { min: [1, 3, 2], end: [3, 6, 4] }
        );
    }

    #[test]
    fn index_is_x_fastest_and_round_trips() {
        let g = small();
        assert_eq!(g.len(), 60);
        assert_eq!(g.index(1, 0, 0), 1);
        assert_eq!(g.index(0, 1, 0), 5);
        assert_eq!(g.index(0, 0, 1), 20);
        for index in 0..g.len() {
            let [i, j, k] = g.coords(index);
            assert_eq!(g.index(i, j, k), index);
            assert_eq!(g.index_of(&g.centre(i, j, k)), Some(index));
        }
    }

    #[test]
    fn voxel_lookup_uses_half_open_cells_and_rejects_outside() {
        let g = small();
        assert_eq!(g.voxel_of(&Point3::new(1.0, -2.0, 0.5)), Some([0, 0, 0]));
        assert_eq!(g.voxel_of(&Point3::new(1.1 + 1e-12, -2.0, 0.5)), Some([1, 0, 0]));
        assert_eq!(g.voxel_of(&Point3::new(0.999, -2.0, 0.5)), None);
        assert_eq!(g.voxel_of(&Point3::new(1.5, -2.0, 0.5)), None, "x = max corner is outside");
        assert_eq!(g.voxel_of(&Point3::new(f64::NAN, -2.0, 0.5)), None);
        assert!((g.max_corner() - Point3::new(1.5, -1.6, 0.8)).norm() < 1e-12);
    }

    #[test]
    fn default_workspace_is_centred_in_xy_and_starts_at_the_floor() {
        let g = GridGeometry::new(&Workspace::default());
        assert_eq!(g.len(), 4_194_304);
        assert!((g.centre(128, 128, 0) - Point3::new(0.025, 0.025, 0.025)).norm() < 1e-12);
    }

    #[test]
    fn centre_range_covers_exactly_the_centres_in_an_interval() {
        let g = small();
        assert_eq!(g.centre_range(0, 1.15, 1.35), 1..4);
        assert_eq!(g.centre_range(0, 1.16, 1.34), 2..3);
        assert_eq!(g.centre_range(0, -5.0, 0.0), 0..0);
        assert_eq!(g.centre_range(0, -5.0, 50.0), 0..5);
        assert_eq!(g.centre_range(2, 0.0, f64::NAN), 0..0);
    }
}
