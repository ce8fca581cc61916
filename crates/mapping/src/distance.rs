//! The planner's distance field: a 2D ground field over the occupied voxels in
//! the robot's height band (the paper's Fig. 9 shows such a field).

use nalgebra::{Point3, Vector3};

use crate::grid::{GridGeometry, VoxelBox};
use crate::map::VoxelMap;

/// The heights (world z, metres) whose occupied voxels count as obstacles: a
/// voxel belongs to the band when its centre's z lies in `[min_z, max_z]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightBand {
    pub min_z: f64,
    pub max_z: f64,
}

impl HeightBand {
    /// The HSR's body from just above the floor layer (5 cm voxels: the floor's
    /// returns land in the layer with centre 2.5 cm, left out) to above its
    /// head at full torso lift.
    pub const HSR: HeightBand = HeightBand { min_z: 0.05, max_z: 1.5 };
    /// Everything above the floor layer (the 3D field's: a raised arm or a
    /// shelf counts at any height).
    pub const ABOVE_FLOOR: HeightBand = HeightBand { min_z: 0.05, max_z: f64::INFINITY };
    /// Every layer (flat 2D maps).
    pub const ALL: HeightBand = HeightBand { min_z: f64::NEG_INFINITY, max_z: f64::INFINITY };

    /// The layers `k` of `grid` whose voxel centres lie in the band.
    pub fn layers(&self, grid: &GridGeometry) -> std::ops::Range<u32> {
        let first = (0..grid.nz).find(|&k| grid.centre_z(k) >= self.min_z).unwrap_or(grid.nz);
        let end = (0..grid.nz).rev().find(|&k| grid.centre_z(k) <= self.max_z).map_or(0, |k| k + 1);
        first..end.max(first)
    }
}

impl Default for HeightBand {
    fn default() -> Self {
        Self::HSR
    }
}

/// A stored value from the squared distance (cells²) to the nearest cell of
/// the other kind, if there is one: negative inside obstacles, capped at ±`max_distance`.
fn signed_distance(obstacle: bool, squared: Option<i64>, voxel_size: f64, max_distance: f64) -> f64 {
    let magnitude = squared.map_or(max_distance, |d| ((d as f64).sqrt() * voxel_size).min(max_distance));
    if obstacle { -magnitude } else { magnitude }
}

/// The 1D squared Euclidean distance transform of a sampled function: `out[x]
/// = min_i (x − i)² + f[i]`, the lower envelope of the parabolas rooted at
/// every sample (Felzenszwalb & Huttenlocher 2012), with Meijster et al.'s
/// exact integer separator. Linear in the line's length; the 2D and 3D fields
/// run it along each axis in turn.
pub(crate) struct Envelope {
    /// The samples whose parabolas form the envelope, their values, and where each starts.
    roots: Vec<i64>,
    root_values: Vec<i64>,
    starts: Vec<i64>,
}

/// A squared distance in cells², as a line of the transform holds it.
pub(crate) trait Squared: Copy {
    fn to_i64(self) -> i64;
    /// `value`, which is at most the transform's cap (itself a `Self`).
    fn from_capped(value: i64) -> Self;
}

impl Squared for i32 {
    fn to_i64(self) -> i64 {
        self as i64
    }
    fn from_capped(value: i64) -> Self {
        value as i32
    }
}

impl Squared for i64 {
    fn to_i64(self) -> i64 {
        self
    }
    fn from_capped(value: i64) -> Self {
        value
    }
}

impl Envelope {
    pub(crate) fn new(len: usize) -> Self {
        Self { roots: vec![0; len], root_values: vec![0; len], starts: vec![0; len] }
    }

    /// Replaces `line` (at most the length given to [`Envelope::new`]) by
    /// its transform capped at `cap`: samples at or above it are left out of
    /// the envelope (their parabolas never go below it), which is exact for
    /// every output below `cap` and leaves the others at `cap`. Outputs
    /// farther than √cap from every sample below it are the cap, and are
    /// written as such without evaluating a parabola.
    pub(crate) fn transform<T: Squared>(&mut self, line: &mut [T], cap: T) {
        let n = line.len();
        debug_assert!(n <= self.roots.len());
        let cap64 = cap.to_i64();
        let below_cap = |value: &T| value.to_i64() < cap64;
        let Some(first) = line.iter().position(below_cap) else {
            line.fill(cap);
            return;
        };
        let last = line.iter().rposition(below_cap).unwrap_or(first);
        let (s, fs, t) = (&mut self.roots, &mut self.root_values, &mut self.starts);
        let parabola = |x: i64, root: i64, value: i64| (x - root).pow(2) + value;
        // The first x at which u's parabola lies below i's (i < u).
        let separator = |i: i64, fi: i64, u: i64, fu: i64| (u * u - i * i + fu - fi).div_euclid(2 * (u - i));
        let mut q: isize = 0;
        s[0] = first as i64;
        fs[0] = line[first].to_i64();
        t[0] = 0;
        for (u, value) in line.iter().enumerate().take(last + 1).skip(first + 1) {
            let fu = value.to_i64();
            if fu >= cap64 {
                continue;
            }
            let u = u as i64;
            while q >= 0 && {
                let k = q as usize;
                parabola(t[k], s[k], fs[k]) > parabola(t[k], u, fu)
            } {
                q -= 1;
            }
            if q < 0 {
                q = 0;
                s[0] = u;
                fs[0] = fu;
            } else {
                let k = q as usize;
                let w = 1 + separator(s[k], fs[k], u, fu);
                if w < n as i64 {
                    q += 1;
                    s[k + 1] = u;
                    fs[k + 1] = fu;
                    t[k + 1] = w;
                }
            }
        }
        // The outputs within √cap (rounded up) of a sample below the cap.
        let mut reach = (cap64 as f64).sqrt() as i64;
        while reach * reach < cap64 {
            reach += 1;
        }
        let reach = usize::try_from(reach).unwrap_or(usize::MAX);
        let (lo, hi) = (first.saturating_sub(reach), last.saturating_add(reach).saturating_add(1).min(n));
        line[hi..].fill(cap);
        while t[q as usize] > hi as i64 - 1 {
            q -= 1;
        }
        for u in (lo..hi).rev() {
            let k = q as usize;
            line[u] = T::from_capped(parabola(u as i64, s[k], fs[k]).min(cap64));
            if u as i64 == t[k] {
                q -= 1;
            }
        }
        line[..lo].fill(cap);
    }
}

/// Where a query falls between cell centres along one axis of `n` cells,
/// from its continuous cell coordinate `t` (centres at whole numbers): the
/// cells below and above, the fraction of the way between them (clamped to
/// the outer centres), and whether the interpolation varies with `t` there
/// (not beyond the outer centres, nor on a one-cell axis).
#[inline]
pub(crate) fn between_centres(t: f64, n: u32) -> (u32, u32, f64, bool) {
    if n == 1 {
        return (0, 0, 0.0, false);
    }
    let top = (n - 1) as f64;
    let c = t.clamp(0.0, top);
    // `c` is not negative (NaN casts to 0, as its floor would): the cast is
    // the floor, without a call into libm.
    let base = (c as u32).min(n - 2);
    (base, base + 1, c - base as f64, t > 0.0 && t < top)
}

/// A rectangle of xy cells: columns `i`, rows `j`.
#[derive(Debug, Clone, PartialEq)]
struct Window {
    i: std::ops::Range<usize>,
    j: std::ops::Range<usize>,
}

impl Window {
    fn union(&self, other: &Window) -> Window {
        Window {
            i: self.i.start.min(other.i.start)..self.i.end.max(other.i.end),
            j: self.j.start.min(other.j.start)..self.j.end.max(other.j.end),
        }
    }

    /// Grown by `cells` on every side, clipped to the grid.
    fn grown(&self, cells: usize, grid: &GridGeometry) -> Window {
        Window {
            i: self.i.start.saturating_sub(cells)..(self.i.end + cells).min(grid.nx as usize),
            j: self.j.start.saturating_sub(cells)..(self.j.end + cells).min(grid.ny as usize),
        }
    }
}

/// A signed Euclidean distance field on the map's xy cells, in metres.
///
/// A cell (column `i, j`) is an obstacle when any voxel of its column within
/// the height band reads [`crate::Occupancy::Occupied`]; unknown counts as free.
/// Each free cell holds the distance between its centre and the nearest
/// obstacle cell's centre, each obstacle cell minus the distance to the nearest
/// free cell's centre (GPMP2's convention), capped at ±`max_distance` (the
/// map's xy diagonal, reached only when there is no obstacle, or no free
/// cell, at all).
///
/// Queries interpolate bilinearly between cell centres (clamped to the outer
/// centres inside the map's border half-cell) and ignore z. A query outside
/// the map's xy extent reads as an obstacle at distance 0 with zero gradient,
/// as in the reference implementation.
///
/// [`DistanceField::update`] re-reads only the columns of a changed region
/// and, if an obstacle cell changed, recomputes the (exact, linear-time) 2D
/// transform over the window that can see the change: the changed cells'
/// bounding box grown by `max_distance` for the values written, and by twice
/// that for the cells read (a truncated value only depends on cells within
/// `max_distance`). Its result is identical to a full [`DistanceField::rebuild`].
#[derive(Debug, Clone)]
pub struct DistanceField {
    grid: GridGeometry,
    band: HeightBand,
    layers: std::ops::Range<u32>,
    obstacle: Vec<bool>,
    values: Vec<f64>,
    max_distance: f64,
    /// Scratch: the per-column 1D distances and the 2D squared distances.
    column: Vec<i64>,
    squared: Vec<i64>,
}

impl DistanceField {
    /// A field over the grid's xy cells with no obstacle yet, its values
    /// capped at the map's xy diagonal (no cap inside the map).
    pub fn new(grid: &GridGeometry, band: HeightBand) -> Self {
        Self::truncated(grid, band, f64::INFINITY)
    }

    /// A field over the grid's xy cells with no obstacle yet, its values
    /// capped at ±`max_distance` (metres; at most the map's xy diagonal).
    /// Queries are exact wherever the interpolated distance is within
    /// `max_distance − √2·voxel_size`, so a planner that reads distances up to
    /// `r` wants `r + 2·voxel_size`.
    ///
    /// # Panics
    /// If `max_distance` is not positive (NaN included).
    pub fn truncated(grid: &GridGeometry, band: HeightBand, max_distance: f64) -> Self {
        assert!(max_distance > 0.0, "a distance field's max_distance must be positive, got {max_distance}");
        let cells = grid.layer_len();
        let diagonal = (grid.nx as f64).hypot(grid.ny as f64) * grid.voxel_size;
        let max_distance = max_distance.min(diagonal);
        // No obstacle anywhere: every cell is max_distance from one.
        Self {
            grid: *grid,
            band,
            layers: band.layers(grid),
            obstacle: vec![false; cells],
            values: vec![max_distance; cells],
            max_distance,
            column: vec![0; cells],
            squared: vec![0; cells],
        }
    }

    pub fn band(&self) -> HeightBand {
        self.band
    }

    /// The map grid the field covers (its xy cells).
    pub fn grid(&self) -> &GridGeometry {
        &self.grid
    }

    /// The map layers `k` whose occupied voxels count.
    pub fn layers(&self) -> std::ops::Range<u32> {
        self.layers.clone()
    }

    pub fn max_distance(&self) -> f64 {
        self.max_distance
    }

    /// Per-cell signed distances (metres), `i + nx·j`.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Per-cell obstacle flags, `i + nx·j`.
    pub fn obstacles(&self) -> &[bool] {
        &self.obstacle
    }

    pub fn cell_distance(&self, i: u32, j: u32) -> f64 {
        self.values[self.cell(i, j)]
    }

    fn cell(&self, i: u32, j: u32) -> usize {
        i as usize + self.grid.nx as usize * j as usize
    }

    fn check_grid(&self, map: &VoxelMap) {
        assert_eq!(map.grid(), &self.grid, "the distance field was made for another grid");
    }

    /// Re-reads every column of the map and recomputes the field.
    ///
    /// # Panics
    /// If the map's grid is not the one the field was made for.
    pub fn rebuild(&mut self, map: &VoxelMap) {
        self.read_columns(map, &map.grid().full_box());
        self.transform_all();
    }

    /// Re-reads the columns of `region` (e.g. [`crate::IntegrationReport::occupied_changed`])
    /// and recomputes the field if an obstacle cell changed. Returns whether one did.
    ///
    /// # Panics
    /// If the map's grid is not the one the field was made for.
    pub fn update(&mut self, map: &VoxelMap, region: &VoxelBox) -> bool {
        let Some(changed) = self.read_columns(map, region) else {
            return false;
        };
        // Cells farther than `reach` from every changed cell keep their value.
        let reach = (self.max_distance / self.grid.voxel_size).ceil() as usize + 1;
        let written = changed.grown(reach, &self.grid);
        let read = written.grown(reach, &self.grid);
        self.transform(read, written);
        true
    }

    /// Re-reads the obstacle flags of the columns of `region`; the bounding
    /// box of the cells whose flag changed, if one did.
    fn read_columns(&mut self, map: &VoxelMap, region: &VoxelBox) -> Option<Window> {
        self.check_grid(map);
        let grid = self.grid;
        let (i0, i1) = (region.min[0].min(grid.nx) as usize, region.end[0].min(grid.nx) as usize);
        let (j0, j1) = (region.min[1].min(grid.ny), region.end[1].min(grid.ny));
        if i0 >= i1 || j0 >= j1 {
            return None;
        }
        let threshold = map.occupied_log_odds();
        let log_odds = map.log_odds();
        let mut row = vec![false; i1 - i0];
        let mut changed: Option<Window> = None;
        for j in j0..j1 {
            row.fill(false);
            for k in self.layers.clone() {
                let start = grid.row_start(j, k);
                // NaN (unknown) compares false: unknown is free.
                for (cell, &l) in row.iter_mut().zip(&log_odds[start + i0..start + i1]) {
                    *cell |= l > threshold;
                }
            }
            let cells = &mut self.obstacle[j as usize * grid.nx as usize..][i0..i1];
            if cells != row.as_slice() {
                let first = cells.iter().zip(&row).position(|(a, b)| a != b).unwrap_or(0);
                let last = cells.iter().zip(&row).rposition(|(a, b)| a != b).unwrap_or(0);
                let here = Window { i: i0 + first..i0 + last + 1, j: j as usize..j as usize + 1 };
                changed = Some(changed.map_or(here.clone(), |w| w.union(&here)));
                cells.copy_from_slice(&row);
            }
        }
        changed
    }

    /// Reference for [`Self::rebuild`]: obstacle cells from
    /// [`VoxelMap::occupancy`], distances by a brute-force minimum over all
    /// cells (quadratic: small maps only).
    pub fn rebuild_reference(&mut self, map: &VoxelMap) {
        self.check_grid(map);
        let grid = self.grid;
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let occupied = self
                    .layers
                    .clone()
                    .any(|k| map.occupancy(grid.index(i, j, k)) == crate::Occupancy::Occupied);
                let cell = self.cell(i, j);
                self.obstacle[cell] = occupied;
            }
        }
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let mine = self.obstacle[self.cell(i, j)];
                let nearest = (0..grid.ny)
                    .flat_map(|b| (0..grid.nx).map(move |a| (a, b)))
                    .filter(|&(a, b)| self.obstacle[self.cell(a, b)] != mine)
                    .map(|(a, b)| {
                        let (di, dj) = (a as i64 - i as i64, b as i64 - j as i64);
                        di * di + dj * dj
                    })
                    .min();
                let value = self.signed(mine, nearest);
                let cell = self.cell(i, j);
                self.values[cell] = value;
            }
        }
    }

    /// The stored value of a cell from its squared distance (cells²) to the
    /// nearest cell of the other kind, if there is one.
    fn signed(&self, obstacle: bool, squared: Option<i64>) -> f64 {
        signed_distance(obstacle, squared, self.grid.voxel_size, self.max_distance)
    }

    /// Recomputes every value from the obstacle flags.
    fn transform_all(&mut self) {
        let all = Window { i: 0..self.grid.nx as usize, j: 0..self.grid.ny as usize };
        self.transform(all.clone(), all);
    }

    /// Recomputes the values of the cells in `written` from the obstacle flags
    /// of the cells in `read` (which contains `written`): two exact integer
    /// Euclidean distance transforms over `read` (to the nearest obstacle, and
    /// to the nearest free cell). Exact for `written` when `read` reaches
    /// `max_distance` beyond it, or is the whole grid.
    fn transform(&mut self, read: Window, written: Window) {
        let stride = self.grid.nx as usize;
        let (nx, ny) = (read.i.len(), read.j.len());
        let (x0, y0) = (read.i.start, read.j.start);
        // Beyond every distance in the window, or the first whole number of
        // cells past max_distance (a cell to spare against rounding): a
        // squared distance of infinity² or more reads as max_distance, and
        // capping the distances there changes no smaller one.
        let reach = (self.max_distance / self.grid.voxel_size).ceil() as i64 + 1;
        let infinity = ((nx + ny) as i64).min(reach);
        // Window-local scratch: cell (u, v) of the window at `u + nx·v`.
        let column = &mut self.column[..nx * ny];
        let squared = &mut self.squared[..nx * ny];
        let obstacle = &self.obstacle;
        let flag = |u: usize, v: usize| obstacle[x0 + u + stride * (y0 + v)];
        for obstacles_are_targets in [true, false] {
            // Phase 1: distance along y to the nearest target in the same column,
            // swept a whole row of columns at a time (sequential memory).
            let is_target = |u: usize, v: usize| flag(u, v) == obstacles_are_targets;
            for (u, slot) in column[..nx].iter_mut().enumerate() {
                *slot = if is_target(u, 0) { 0 } else { infinity };
            }
            for v in 1..ny {
                let (done, rest) = column.split_at_mut(nx * v);
                let previous = &done[nx * (v - 1)..];
                for (u, (slot, &above)) in rest[..nx].iter_mut().zip(previous).enumerate() {
                    *slot = if is_target(u, v) { 0 } else { (above + 1).min(infinity) };
                }
            }
            for v in (0..ny.saturating_sub(1)).rev() {
                let (head, tail) = column.split_at_mut(nx * (v + 1));
                let below = &tail[..nx];
                for (slot, &b) in head[nx * v..].iter_mut().zip(below) {
                    *slot = (*slot).min(b + 1);
                }
            }
            // Phase 2: along each row, the nearest column's squared distance.
            let mut envelope = Envelope::new(nx);
            let mut line = vec![0i64; nx];
            for v in written.j.clone() {
                let v = v - y0;
                let g = &column[nx * v..nx * (v + 1)];
                for (f, &g) in line.iter_mut().zip(g) {
                    *f = g * g;
                }
                envelope.transform(&mut line, infinity * infinity);
                for (u, &value) in line.iter().enumerate() {
                    if flag(u, v) != obstacles_are_targets {
                        squared[u + nx * v] = value;
                    }
                }
            }
        }
        for y in written.j.clone() {
            for x in written.i.clone() {
                let (u, v) = (x - x0, y - y0);
                // Below infinity² the squared distance is exact; at or above it, max_distance.
                let sq = squared[u + nx * v];
                let squared = (sq < infinity * infinity).then_some(sq);
                self.values[x + stride * y] =
                    signed_distance(flag(u, v), squared, self.grid.voxel_size, self.max_distance);
            }
        }
    }

    /// The interpolated signed distance at `p` (metres; z ignored).
    #[inline]
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.distance_and_gradient(p).0
    }

    /// The interpolated signed distance at `p` and its gradient (per metre; z
    /// component 0). Outside the map: `(0, 0)`.
    // Inlined so that `distance` drops the gradient's arithmetic: the same
    // code gives the same distance, bit for bit.
    #[inline]
    pub fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let g = &self.grid;
        let s = g.voxel_size;
        let (lo, hi) = (g.min_corner(), g.max_corner());
        // NaN coordinates fail these comparisons and read as outside.
        let inside = p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y;
        if !inside {
            return (0.0, Vector3::zeros());
        }
        let (i0, i1, fx, vary_x) = between_centres((p.x - lo.x) / s - 0.5, g.nx);
        let (j0, j1, fy, vary_y) = between_centres((p.y - lo.y) / s - 0.5, g.ny);
        let (v00, v10) = (self.cell_distance(i0, j0), self.cell_distance(i1, j0));
        let (v01, v11) = (self.cell_distance(i0, j1), self.cell_distance(i1, j1));
        let value = (v00 * (1.0 - fx) + v10 * fx) * (1.0 - fy) + (v01 * (1.0 - fx) + v11 * fx) * fy;
        let gx = if vary_x { ((v10 - v00) * (1.0 - fy) + (v11 - v01) * fy) / s } else { 0.0 };
        let gy = if vary_y { ((v01 - v00) * (1.0 - fx) + (v11 - v10) * fx) / s } else { 0.0 };
        (value, Vector3::new(gx, gy, 0.0))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frustum::tests::camera_pose;
    use crate::map::tests::{Aabb, render};
    use proptest::prelude::*;
    use sightline_core::PinholeCamera;
    use sightline_core::world::Workspace;

    /// A map whose voxels are set directly: `occupied` voxels get hits, `free` misses.
    pub(crate) fn map_with(ws: &Workspace, occupied: &[[u32; 3]], seen_free: &[[u32; 3]]) -> VoxelMap {
        let mut map = VoxelMap::new(ws);
        map.set_log_odds_for_tests(occupied, seen_free);
        map
    }

    /// Sets voxels (coordinates wrapped into the grid) occupied and free, and
    /// returns the box of those it set: the region an update re-reads.
    pub(crate) fn change_voxels(
        map: &mut VoxelMap,
        ws: &Workspace,
        occupied: &[(u32, u32, u32)],
        free: &[(u32, u32, u32)],
    ) -> VoxelBox {
        let clip = |v: &[(u32, u32, u32)]| -> Vec<[u32; 3]> {
            v.iter().map(|&(i, j, k)| [i % ws.nx, j % ws.ny, k % ws.nz]).collect()
        };
        let (occupied, free) = (clip(occupied), clip(free));
        map.set_log_odds_for_tests(&occupied, &free);
        occupied
            .iter()
            .chain(&free)
            .fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, c| b.union(&VoxelBox::of_voxel(*c)))
    }

    #[test]
    fn distances_around_a_single_obstacle_cell() {
        let ws = Workspace { nx: 10, ny: 8, nz: 4, voxel_size: 0.1, origin: Some([0.0, 0.0, 0.0]) };
        let grid = GridGeometry::new(&ws);
        let map = map_with(&ws, &[[3, 4, 2]], &[[6, 4, 2]]);
        let mut field = DistanceField::new(&grid, HeightBand::ALL);
        field.rebuild(&map);
        assert!((field.cell_distance(3, 4) + 0.1).abs() < 1e-12, "inside: minus one cell");
        assert!((field.cell_distance(6, 4) - 0.3).abs() < 1e-12);
        assert!((field.cell_distance(6, 0) - 0.5).abs() < 1e-12, "a 3-4-5 triangle");
        // Bilinear between centres (3.5 and 4.5 cells → x = 0.55 is halfway between cells 5 and 6).
        let p = Point3::new(0.6, 0.45, 7.0);
        let (d, g) = field.distance_and_gradient(&p);
        assert!((d - 0.25).abs() < 1e-12, "{d}");
        assert!((g.x - 1.0).abs() < 1e-9 && g.z == 0.0, "{g:?}");
        assert_eq!(field.distance_and_gradient(&Point3::new(-0.01, 0.4, 0.0)), (0.0, Vector3::zeros()));
        assert_eq!(field.distance(&Point3::new(0.5, f64::NAN, 0.0)), 0.0);
        // A band that leaves out layer 2 sees no obstacle at all.
        let mut above = DistanceField::new(&grid, HeightBand { min_z: 0.3, max_z: 1.0 });
        above.rebuild(&map);
        assert_eq!(above.layers(), 3..4);
        assert!(above.values().iter().all(|&v| v == above.max_distance()));
    }

    #[test]
    fn the_field_of_an_integrated_box_matches_its_footprint() {
        let ws = Workspace { nx: 80, ny: 80, nz: 30, voxel_size: 0.05, origin: Some([-1.0, -2.0, 0.0]) };
        let mut map = VoxelMap::new(&ws);
        let obstacle = Aabb { min: Point3::new(1.5, -0.2, 0.0), max: Point3::new(1.7, 0.2, 0.6) };
        let floor = Aabb { min: Point3::new(-5.0, -5.0, -1.0), max: Point3::new(5.0, 5.0, 0.0) };
        let camera = PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.3, 7.0);
        let pose = camera_pose(Point3::new(0.0, 0.0, 1.0), 0.0, -0.4, 0.0);
        let frame = render(pose, camera, &[obstacle, floor]);
        map.integrate(&frame).unwrap();
        let mut field = DistanceField::new(map.grid(), HeightBand::HSR);
        field.rebuild(&map);
        // The floor's returns stay out of the band; the box's front face at x = 1.5 is the obstacle.
        let d = field.distance(&Point3::new(1.0, 0.0, 0.5));
        assert!((d - 0.5).abs() <= 0.05, "{d}");
        assert!(field.distance(&Point3::new(1.52, 0.0, 0.5)) < 0.0);
        assert!(field.distance(&Point3::new(0.0, 1.0, 0.5)) > 1.0);
    }

    fn small_maps() -> impl Strategy<Value = (Workspace, Vec<[u32; 3]>, Vec<[u32; 3]>)> {
        (1u32..24, 1u32..24, 1u32..4).prop_flat_map(|(nx, ny, nz)| {
            let ws = Workspace { nx, ny, nz, voxel_size: 0.1, origin: Some([-0.3, -0.2, 0.0]) };
            let voxel = (0..nx, 0..ny, 0..nz).prop_map(|(i, j, k)| [i, j, k]);
            (Just(ws), prop::collection::vec(voxel.clone(), 0..40), prop::collection::vec(voxel, 0..40))
        })
    }

    proptest! {
        #[test]
        fn the_envelope_is_the_capped_brute_force_minimum(
            samples in prop::collection::vec(prop_oneof![0i64..60, Just(i64::MAX / 4)], 1..40),
            cap in 1i64..80,
        ) {
            let reference: Vec<i64> = (0..samples.len() as i64)
                .map(|x| {
                    let nearest = samples.iter().enumerate().filter(|&(_, &f)| f < cap)
                        .map(|(i, &f)| (x - i as i64).pow(2) + f).min();
                    nearest.unwrap_or(cap).min(cap)
                })
                .collect();
            let mut wide = samples.clone();
            Envelope::new(samples.len()).transform(&mut wide, cap);
            prop_assert_eq!(&wide, &reference);
            let mut narrow: Vec<i32> = samples.iter().map(|&f| f.min(1000) as i32).collect();
            Envelope::new(samples.len()).transform(&mut narrow, cap as i32);
            prop_assert_eq!(narrow.iter().map(|&v| v as i64).collect::<Vec<_>>(), reference);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn transform_and_update_equal_the_brute_force_reference(
            (ws, occupied, free) in small_maps(),
            (more, cleared) in (prop::collection::vec((0u32..24, 0u32..24, 0u32..4), 0..8), prop::collection::vec((0u32..24, 0u32..24, 0u32..4), 0..8)),
            band in prop_oneof![Just(HeightBand::ALL), Just(HeightBand { min_z: 0.1, max_z: 0.2 })],
            max_distance in prop_oneof![Just(None), (0.01f64..0.6).prop_map(Some)],
        ) {
            let grid = GridGeometry::new(&ws);
            let mut map = map_with(&ws, &occupied, &free);
            let field = || DistanceField::truncated(&grid, band, max_distance.unwrap_or(f64::INFINITY));
            let (mut fast, mut reference) = (field(), field());
            fast.rebuild(&map);
            reference.rebuild_reference(&map);
            prop_assert_eq!(fast.obstacles(), reference.obstacles());
            prop_assert_eq!(fast.values(), reference.values());

            // Change a few voxels, update only their box, compare with a full rebuild.
            let region = change_voxels(&mut map, &ws, &more, &cleared);
            fast.update(&map, &region);
            reference.rebuild_reference(&map);
            prop_assert_eq!(fast.obstacles(), reference.obstacles());
            prop_assert_eq!(fast.values(), reference.values());
        }
    }
}
