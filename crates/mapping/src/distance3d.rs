//! The whole-body planner's distance field: a 3D signed Euclidean distance
//! field over the map's occupied voxels.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::distance::{Envelope, HeightBand, between_centres};
use crate::grid::{GridGeometry, VoxelBox};
use crate::map::VoxelMap;

/// The largest truncation, in cells, whose squared distances the field's
/// 32-bit scratch holds (2.3 km at 5 cm voxels).
const MAX_REACH_CELLS: i64 = 46_000;

/// The largest squared distance (cells²) whose stored value is tabled (1 MiB
/// of table; the paper's map untruncated needs 136 000 entries).
const MAX_TABLED_SQUARED: i64 = 1 << 18;

/// A signed Euclidean distance field on the map's voxels, in metres.
///
/// A voxel is an obstacle when its centre lies in the height band and it
/// reads [`crate::Occupancy::Occupied`]; unknown counts as free, as in the 2D
/// [`crate::DistanceField`]. (The band leaves the floor's layer out: it is
/// occupied wherever the floor was seen, and the body stands on it.) Each free
/// voxel holds the distance between its centre and the nearest obstacle
/// voxel's centre, each obstacle voxel minus the distance to the nearest free
/// voxel's centre (GPMP2's convention), capped at ±`max_distance` (by default
/// the grid's diagonal).
///
/// Queries interpolate trilinearly between voxel centres (clamped to the
/// outer centres inside the grid's border half-voxel). A query outside the
/// grid reads as an obstacle at distance 0 with zero gradient, as the 2D
/// field and the reference implementation do.
///
/// Both [`DistanceField3d::rebuild`] and [`DistanceField3d::update`] run
/// exact integer transforms whose squared distances are capped just beyond
/// `max_distance`, which changes no stored value: towards the obstacles, one
/// 1D lower envelope per line along x, then y, then z, in parallel; towards
/// free space, the same separable minimum visiting the obstacle voxels alone
/// (the map's obstacles are seen surfaces a few voxels thick). An update re-reads the
/// voxels of a changed region and, where obstacle voxels changed, recomputes
/// the values within `max_distance` of each group of them (their boxes, one
/// per xy tile, merged where one window reads fewer voxels than two) from
/// the voxels within twice that: its result is identical to a full rebuild.
#[derive(Debug, Clone)]
pub struct DistanceField3d {
    grid: GridGeometry,
    band: HeightBand,
    layers: std::ops::Range<u32>,
    obstacle: Vec<bool>,
    values: Vec<f32>,
    max_distance: f64,
    /// Truncation in cells: a squared distance of `reach²` cells² or more
    /// reads as `max_distance`.
    reach: i64,
    /// `magnitudes[s]`: the stored distance of a voxel whose squared distance
    /// to the other kind is `s` cells², for `s` up to the cap `reach²` (the
    /// transforms' values never exceed it) or [`MAX_TABLED_SQUARED`]: `signed`
    /// tabled, the same bits without a square root per voxel.
    magnitudes: Vec<f32>,
    scratch: Scratch,
}

/// Squared distances (cells², capped) of the window being transformed.
#[derive(Debug, Clone, Default)]
struct Scratch {
    /// To the nearest obstacle after the x pass: `v + ny·(u + mu·w)`, for
    /// the window's rows `v`, layers `w` and its `mu` written columns `u`
    /// (y's lines contiguous).
    layers: Vec<i32>,
    /// To the nearest obstacle after the y and z passes: `v + ny·(w + nz·u)`,
    /// one slab per written column.
    slabs: Vec<i32>,
    /// To the nearest free voxel, at obstacle voxels: after the x pass (then
    /// the z pass) and after the y pass, at `u + mu·(v + rows·w)` over
    /// [`DistanceField3d::inside_box`].
    inside: [Vec<i32>; 2],
}

impl DistanceField3d {
    /// A field over the grid's voxels with no obstacle yet, its values capped
    /// at the grid's diagonal (or 46 000 cells, if fewer).
    pub fn new(grid: &GridGeometry, band: HeightBand) -> Self {
        Self::truncated(grid, band, f64::INFINITY)
    }

    /// A field over the grid's voxels with no obstacle yet, its values capped
    /// at ±`max_distance` (metres; at most the grid's diagonal). Queries are
    /// exact wherever the interpolated distance is within
    /// `max_distance − √3·voxel_size`, so a planner that reads distances up to
    /// `r` wants `r + 2·voxel_size`.
    ///
    /// # Panics
    /// If `max_distance` is not positive (NaN included).
    pub fn truncated(grid: &GridGeometry, band: HeightBand, max_distance: f64) -> Self {
        assert!(max_distance > 0.0, "a distance field's max_distance must be positive, got {max_distance}");
        let [nx, ny, nz] = grid.dims().map(|n| n as f64);
        let diagonal = (nx * nx + ny * ny + nz * nz).sqrt() * grid.voxel_size;
        let max_distance = max_distance.min(diagonal).min(MAX_REACH_CELLS as f64 * grid.voxel_size);
        let mut field = Self {
            grid: *grid,
            band,
            layers: band.layers(grid),
            obstacle: vec![false; grid.len()],
            values: Vec::new(),
            max_distance,
            reach: 0,
            magnitudes: Vec::new(),
            scratch: Scratch::default(),
        };
        field.set_max_distance(max_distance);
        field
    }

    fn set_max_distance(&mut self, max_distance: f64) {
        self.max_distance = max_distance;
        // The first whole number of cells strictly beyond max_distance, with a
        // cell to spare against rounding.
        self.reach = ((max_distance / self.grid.voxel_size).ceil() as i64 + 1).min(MAX_REACH_CELLS);
        self.values = vec![max_distance as f32; self.grid.len()];
        let tabled = (self.reach * self.reach).min(MAX_TABLED_SQUARED);
        self.magnitudes = (0..=tabled).map(|squared| self.signed(false, squared)).collect();
    }

    /// The map grid the field covers.
    pub fn grid(&self) -> &GridGeometry {
        &self.grid
    }

    pub fn band(&self) -> HeightBand {
        self.band
    }

    /// The map layers `k` whose occupied voxels count.
    pub fn layers(&self) -> std::ops::Range<u32> {
        self.layers.clone()
    }

    pub fn max_distance(&self) -> f64 {
        self.max_distance
    }

    /// Per-voxel signed distances (metres), in the map's voxel order.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// Per-voxel obstacle flags, in the map's voxel order.
    pub fn obstacles(&self) -> &[bool] {
        &self.obstacle
    }

    pub fn voxel_distance(&self, i: u32, j: u32, k: u32) -> f64 {
        self.values[self.grid.index(i, j, k)] as f64
    }

    fn check_grid(&self, map: &VoxelMap) {
        assert_eq!(map.grid(), &self.grid, "the distance field was made for another grid");
    }

    /// Re-reads every voxel of the map and recomputes the field.
    ///
    /// # Panics
    /// If the map's grid is not the one the field was made for.
    pub fn rebuild(&mut self, map: &VoxelMap) {
        let all = self.grid.full_box();
        self.read_voxels(map, &all);
        self.transform(all, all);
    }

    /// Recomputes the field with `is_obstacle(centre)` deciding each voxel
    /// in place of a map's occupancy: a map known beforehand, or shapes
    /// voxelised for a benchmark. Voxels outside the band are never obstacles,
    /// as in [`Self::rebuild`].
    pub fn rebuild_from_obstacles(&mut self, is_obstacle: impl Fn(&Point3<f64>) -> bool) {
        let grid = self.grid;
        for (index, flag) in self.obstacle.iter_mut().enumerate() {
            let in_band = self.layers.contains(&grid.coords(index)[2]);
            *flag = in_band && is_obstacle(&grid.centre_of_index(index));
        }
        let all = grid.full_box();
        self.transform(all, all);
    }

    /// Re-reads the voxels of `region` (e.g. [`crate::IntegrationReport::occupied_changed`])
    /// and recomputes the field where an obstacle voxel changed. Returns
    /// whether one did.
    ///
    /// # Panics
    /// If the map's grid is not the one the field was made for.
    pub fn update(&mut self, map: &VoxelMap, region: &VoxelBox) -> bool {
        let changed = self.read_voxels(map, region);
        if changed.is_empty() {
            return false;
        }
        // Voxels max_distance or more from every changed voxel keep their
        // value. Each box of changes is transformed over its own window, so
        // that changes on walls far apart do not pay for the room between.
        for changed in self.windows(changed) {
            let written = self.grown(&changed);
            let read = self.grown(&written);
            self.transform(read, written);
        }
        true
    }

    /// The voxels a transform of the changed box `b` reads.
    fn read_volume(&self, b: &VoxelBox) -> u64 {
        let read = self.grown(&self.grown(b));
        (0..3).map(|a| (read.end[a] - read.min[a]) as u64).product()
    }

    /// Groups the changed boxes into the boxes to transform: two go together
    /// when one window over both reads fewer voxels than two would.
    fn windows(&self, changed: Vec<VoxelBox>) -> Vec<VoxelBox> {
        let mut groups: Vec<VoxelBox> = Vec::new();
        let mut pending = changed;
        loop {
            let before = pending.len();
            for b in pending.drain(..) {
                let saving = |g: &VoxelBox| {
                    (self.read_volume(g) + self.read_volume(&b)) as i64
                        - self.read_volume(&g.union(&b)) as i64
                };
                let best = groups.iter().enumerate().map(|(n, g)| (saving(g), n)).max();
                match best {
                    Some((saved, n)) if saved > 0 => groups[n] = groups[n].union(&b),
                    _ => groups.push(b),
                }
            }
            // A grown group may now be worth merging with another: go again
            // until a pass merges nothing.
            if groups.len() == before {
                return groups;
            }
            pending = std::mem::take(&mut groups);
        }
    }

    /// `b` grown on every side by the cells a value below `max_distance` can
    /// span: ⌈max_distance / voxel_size⌉ (one more than an axis offset of a
    /// voxel nearer than max_distance can be, to spare against rounding).
    fn grown(&self, b: &VoxelBox) -> VoxelBox {
        let reach = (self.reach - 1) as u32;
        let dims = self.grid.dims();
        VoxelBox {
            min: b.min.map(|m| m.saturating_sub(reach)),
            end: [0, 1, 2].map(|a| b.end[a].saturating_add(reach).min(dims[a])),
        }
    }

    /// Re-reads the obstacle flags of the voxels of `region`; the bounding
    /// boxes of the voxels whose flag changed, one per xy tile of `reach`
    /// cells that has any (a tile's window reaches 2·reach beyond it, so
    /// finer tiles would not read less).
    fn read_voxels(&mut self, map: &VoxelMap, region: &VoxelBox) -> Vec<VoxelBox> {
        self.check_grid(map);
        let grid = self.grid;
        let mut region =
            VoxelBox { min: region.min, end: [0, 1, 2].map(|a| region.end[a].min(grid.dims()[a])) };
        // Voxels outside the band are never obstacles.
        region.min[2] = region.min[2].max(self.layers.start);
        region.end[2] = region.end[2].min(self.layers.end);
        if region.is_empty() {
            return Vec::new();
        }
        let threshold = map.occupied_log_odds();
        let log_odds = map.log_odds();
        let tile = self.reach.clamp(1, u32::MAX as i64) as u32;
        let tiles_x = grid.nx.div_ceil(tile) as usize;
        let mut tiles: Vec<Option<VoxelBox>> = vec![None; tiles_x * grid.ny.div_ceil(tile) as usize];
        let (i0, i1) = (region.min[0] as usize, region.end[0] as usize);
        let layer_len = grid.layer_len();
        let layers = region.min[2] as usize..region.end[2] as usize;
        // Per layer in parallel, each with its own tiles; then their unions.
        let per_layer: Vec<Vec<(usize, VoxelBox)>> = self.obstacle
            [layers.start * layer_len..layers.end * layer_len]
            .par_chunks_mut(layer_len)
            .enumerate()
            .map(|(n, layer)| {
                let k = (layers.start + n) as u32;
                let mut changed: Vec<(usize, VoxelBox)> = Vec::new();
                for j in region.min[1]..region.end[1] {
                    let start = grid.row_start(j, k);
                    let in_layer = start - k as usize * layer_len;
                    let flags = &mut layer[in_layer + i0..in_layer + i1];
                    // NaN (unknown) compares false: unknown is free.
                    for (u, (flag, &l)) in flags.iter_mut().zip(&log_odds[start + i0..start + i1]).enumerate()
                    {
                        let occupied = l > threshold;
                        if *flag != occupied {
                            *flag = occupied;
                            let i = (i0 + u) as u32;
                            let here = VoxelBox::of_voxel([i, j, k]);
                            let key = (i / tile) as usize + tiles_x * (j / tile) as usize;
                            match changed.iter_mut().find(|(other, _)| *other == key) {
                                Some((_, b)) => *b = b.union(&here),
                                None => changed.push((key, here)),
                            }
                        }
                    }
                }
                changed
            })
            .collect();
        for (key, b) in per_layer.into_iter().flatten() {
            let tile = &mut tiles[key];
            *tile = Some(tile.map_or(b, |t| t.union(&b)));
        }
        tiles.into_iter().flatten().collect()
    }

    /// Reference for [`Self::rebuild`]: obstacle voxels from
    /// [`VoxelMap::occupancy`], distances by a brute-force minimum over all
    /// voxels (quadratic: small maps only).
    pub fn rebuild_reference(&mut self, map: &VoxelMap) {
        self.check_grid(map);
        let grid = self.grid;
        for (index, flag) in self.obstacle.iter_mut().enumerate() {
            let in_band = self.layers.contains(&grid.coords(index)[2]);
            *flag = in_band && map.occupancy(index) == crate::Occupancy::Occupied;
        }
        for index in 0..grid.len() {
            let mine = self.obstacle[index];
            let [i, j, k] = grid.coords(index).map(|c| c as i64);
            let nearest = (0..grid.len())
                .filter(|&other| self.obstacle[other] != mine)
                .map(|other| {
                    let [a, b, c] = grid.coords(other).map(|c| c as i64);
                    (a - i).pow(2) + (b - j).pow(2) + (c - k).pow(2)
                })
                .min();
            self.values[index] = self.signed(mine, nearest.unwrap_or(i64::MAX));
        }
    }

    fn signed(&self, obstacle: bool, squared: i64) -> f32 {
        signed(obstacle, squared, self.reach, self.grid.voxel_size, self.max_distance)
    }

    /// Recomputes the values of the voxels in `written` from the obstacle
    /// flags of the voxels in `read` (which contains `written`). Exact for
    /// `written` when `read` reaches [`Self::grown`]'s cells beyond it on
    /// every side (or the grid's border): the capped squared distances of a
    /// window equal the whole grid's wherever either is below the cap.
    fn transform(&mut self, read: VoxelBox, written: VoxelBox) {
        self.transform_to_obstacles(&read, &written);
        self.free_distances_inside(&read, &written);
        // Each voxel's value from its distance to the other kind.
        let grid = self.grid;
        let [y0, z0] = [read.min[1] as usize, read.min[2] as usize];
        let [ny, nz] = [1, 2].map(|a| (read.end[a] - read.min[a]) as usize);
        let mu = (written.end[0] - written.min[0]) as usize;
        let inside = self.inside_box(&read, &written);
        let inside_rows = (inside.end[1] - inside.min[1]) as usize;
        let layer_len = grid.layer_len();
        let (k0, k1) = (written.min[2] as usize, written.end[2] as usize);
        let (reach, max_distance) = (self.reach, self.max_distance);
        let magnitudes = &self.magnitudes;
        let magnitude = |squared: i32| match magnitudes.get(squared as usize) {
            Some(&magnitude) => magnitude,
            None => signed(false, squared as i64, reach, grid.voxel_size, max_distance),
        };
        let Scratch { slabs: near_obstacle, inside: [near_free, _], .. } = &self.scratch;
        let obstacle = &self.obstacle;
        self.values[k0 * layer_len..k1 * layer_len].par_chunks_mut(layer_len).enumerate().for_each(
            |(n, layer)| {
                let k = k0 + n;
                let flags = &obstacle[k * layer_len..(k + 1) * layer_len];
                let inside_layer = mu * inside_rows * (k - inside.min[2] as usize);
                // Row by row: the writes contiguous, the slabs' reads a cache
                // line per column, reused by the next 15 rows.
                for j in written.min[1] as usize..written.end[1] as usize {
                    let row = grid.nx as usize * j;
                    let inside_row = inside_layer + mu * (j - inside.min[1] as usize);
                    let slab_row = (k - z0) * ny + j - y0;
                    for (u, i) in (written.min[0] as usize..written.end[0] as usize).enumerate() {
                        let cell = row + i;
                        layer[cell] = if flags[cell] {
                            -magnitude(near_free[inside_row + u])
                        } else {
                            magnitude(near_obstacle[slab_row + u * nz * ny])
                        };
                    }
                }
            },
        );
    }

    /// The box whose obstacle voxels' distances to free space
    /// [`Self::free_distances_inside`] computes on the way: `written`'s columns,
    /// `read`'s rows and layers.
    fn inside_box(&self, read: &VoxelBox, written: &VoxelBox) -> VoxelBox {
        VoxelBox {
            min: [written.min[0], read.min[1], read.min[2]],
            end: [written.end[0], read.end[1], read.end[2]],
        }
    }

    /// The squared distances (cells², capped) to the nearest obstacle of the
    /// voxels in `written`, by exact separable transforms over `read` (one 1D
    /// lower envelope per line along x, then y, then z), left in the scratch's
    /// slabs.
    fn transform_to_obstacles(&mut self, read: &VoxelBox, written: &VoxelBox) {
        let grid = self.grid;
        let [nx, ny, nz] = [0, 1, 2].map(|a| (read.end[a] - read.min[a]) as usize);
        let [x0, y0, z0] = read.min.map(|m| m as usize);
        // Only the written columns and rows need their y and z lines: a
        // value's x line is the only one that reaches outside them.
        let kept_u = written.min[0] as usize - x0..written.end[0] as usize - x0;
        let kept_v = written.min[1] as usize - y0..written.end[1] as usize - y0;
        let mu = kept_u.len();
        let cap = (self.reach * self.reach) as i32;
        let reach = self.reach as i32;
        let len = mu * ny * nz;
        let obstacle = &self.obstacle;
        let Scratch { layers, slabs, .. } = &mut self.scratch;
        layers.resize(len, 0);
        slabs.resize(len, 0);
        // x: per row, the 1D distance to the nearest obstacle, written
        // transposed (layer w at u·ny + v, kept columns only) so that y's lines
        // are contiguous. A layer without an obstacle is all at the cap, and y
        // skips it.
        let row_flags = |v: usize, w: usize| {
            let start = grid.row_start((y0 + v) as u32, (z0 + w) as u32) + x0;
            &obstacle[start..start + nx]
        };
        let occupied_layers: Vec<bool> = layers[..len]
            .par_chunks_mut(mu * ny)
            .enumerate()
            .map_init(
                || vec![0i32; nx],
                |row, (w, layer)| {
                    // All at the cap but the rows with an obstacle.
                    layer.fill(cap);
                    let mut occupied = false;
                    for v in 0..ny {
                        let flags = row_flags(v, w);
                        if !flags.contains(&true) {
                            continue;
                        }
                        occupied = true;
                        // Forwards to the kept columns' end, backwards to their start.
                        let mut d = reach;
                        for (slot, &flag) in row[..kept_u.end].iter_mut().zip(flags) {
                            d = if flag { 0 } else { (d + 1).min(reach) };
                            *slot = d;
                        }
                        let mut d = reach;
                        for &flag in flags[kept_u.end..].iter().rev() {
                            d = if flag { 0 } else { (d + 1).min(reach) };
                        }
                        for u in kept_u.clone().rev() {
                            d = if flags[u] { 0 } else { (d + 1).min(reach) };
                            layer[(u - kept_u.start) * ny + v] = row[u].min(d).pow(2);
                        }
                    }
                    occupied
                },
            )
            .collect();

        // y then z, per written column u: each layer's line of v (contiguous
        // in `layers`) into row w of the column's slab (`w·ny + v`), its
        // envelope along y where the layer has an obstacle (the others are
        // all at the cap); then along each line of w of the kept rows.
        slabs[..len].par_chunks_mut(nz * ny).enumerate().for_each_init(
            || (Envelope::new(ny), Envelope::new(nz), vec![0i32; nz]),
            |(along_y, along_z, line), (u, slab)| {
                for (w, &occupied) in occupied_layers.iter().enumerate() {
                    let row = (w * mu + u) * ny;
                    let out = &mut slab[w * ny..(w + 1) * ny];
                    out.copy_from_slice(&layers[row..row + ny]);
                    if occupied && !is_constant(out) {
                        along_y.transform(out, cap);
                    }
                }
                for v in kept_v.clone() {
                    let column = (0..nz).map(|w| w * ny + v);
                    for (f, c) in line.iter_mut().zip(column.clone()) {
                        *f = slab[c];
                    }
                    if is_constant(line) {
                        continue;
                    }
                    along_z.transform(line, cap);
                    for (c, &value) in column.zip(line.iter()) {
                        slab[c] = value;
                    }
                }
            },
        );
    }

    /// The squared distances (cells², capped) to the nearest free voxel of
    /// the obstacle voxels in `written`, left in the scratch's `inside[0]`
    /// (laid out over [`Self::inside_box`]; other voxels' entries are
    /// meaningless).
    ///
    /// The same separable minimum as the transform, visiting obstacle voxels
    /// only: the map's obstacles are its seen surfaces (unknown is free), a
    /// few voxels thick, so along each axis an obstacle voxel's minimum runs
    /// over its own run of obstacle voxels and stops at the free voxel that
    /// ends it (a voxel beyond is farther than that free one and no nearer to
    /// free space), and over at most the cells whose square is below the best
    /// found so far.
    fn free_distances_inside(&mut self, read: &VoxelBox, written: &VoxelBox) {
        let grid = self.grid;
        let [gx, gy, gz] = grid.dims().map(|n| n as usize);
        let layer_len = grid.layer_len();
        let inside = self.inside_box(read, written);
        let [mu, rows, layers_n] = [0, 1, 2].map(|a| (inside.end[a] - inside.min[a]) as usize);
        let [ix, iy, iz] = inside.min.map(|m| m as usize);
        let reach = self.reach as usize;
        let cap = (self.reach * self.reach) as i32;
        let obstacle = &self.obstacle;
        let Scratch { inside: [along, across], .. } = &mut self.scratch;
        along.resize(mu * rows * layers_n, 0);
        across.resize(mu * rows * layers_n, 0);
        let layer_chunk = mu * rows;
        let band = self.layers.clone();
        let in_band = |k: usize| band.contains(&(k as u32));
        // x: the run of obstacle voxels through each one along its row, and the
        // distance to the nearer free voxel that ends it (a run reaching the
        // grid's border has none on that side).
        along.par_chunks_mut(layer_chunk).enumerate().filter(|(w, _)| in_band(iz + w)).for_each(
            |(w, layer)| {
                let k = iz + w;
                for v in 0..rows {
                    let j = iy + v;
                    let row = &obstacle[k * layer_len + j * gx..k * layer_len + (j + 1) * gx];
                    if !row[ix..ix + mu].contains(&true) {
                        continue;
                    }
                    let mut i = ix;
                    while i < ix + mu {
                        if !row[i] {
                            i += 1;
                            continue;
                        }
                        let mut start = i;
                        while start > 0 && row[start - 1] {
                            start -= 1;
                        }
                        let mut end = i;
                        while end < gx && row[end] {
                            end += 1;
                        }
                        for p in i..end.min(ix + mu) {
                            let before = if start > 0 { p - start + 1 } else { usize::MAX };
                            let after = if end < gx { end - p } else { usize::MAX };
                            layer[(p - ix) + mu * v] = (before.min(after).min(reach) as i32).pow(2);
                        }
                        i = end;
                    }
                }
            },
        );
        // One axis's pass: `to[p] = min over the run through p along the
        // axis (stride `step` in the grid, `local_step` in the scratch) of
        // from + d²`, a free voxel ending the run at d giving d².
        let pass = |from: &[i32], k: usize, j: usize, i: usize, axis: usize| -> i32 {
            let index = k * layer_len + j * gx + i;
            let local = (i - ix) + mu * ((j - iy) + rows * (k - iz));
            let (step, local_step, coordinate, size) = match axis {
                1 => (gx, mu, j, gy),
                _ => (layer_len, layer_chunk, k, gz),
            };
            // In i64: a value and a square each up to the cap (2³¹ − 1 at the
            // largest truncation) would overflow i32 summed.
            let mut best = from[local] as i64;
            for forwards in [true, false] {
                let mut d = 1;
                while ((d * d) as i64) < best {
                    let beyond = if forwards { coordinate + d >= size } else { d > coordinate };
                    if beyond {
                        break;
                    }
                    let (at, local_at) = if forwards {
                        (index + d * step, local + d * local_step)
                    } else {
                        (index - d * step, local - d * local_step)
                    };
                    if !obstacle[at] {
                        best = best.min((d * d) as i64);
                        break;
                    }
                    best = best.min(from[local_at] as i64 + (d * d) as i64);
                    d += 1;
                }
            }
            best.min(cap as i64) as i32
        };
        // y, on the written rows (of every layer z reads), then z on the
        // written voxels: `to` at each obstacle voxel of the written rows and
        // columns of the layers `wanted` takes, from `from`, its minimum along `axis`.
        let (i0, i1) = (written.min[0] as usize, written.end[0] as usize);
        let written_rows = written.min[1] as usize..written.end[1] as usize;
        let along_axis =
            |to: &mut [i32], from: &[i32], axis: usize, wanted: &(dyn Fn(usize) -> bool + Sync)| {
                to.par_chunks_mut(layer_chunk).enumerate().filter(|(w, _)| wanted(iz + w)).for_each(
                    |(w, layer)| {
                        let k = iz + w;
                        for j in written_rows.clone() {
                            let row = &obstacle[k * layer_len + j * gx..];
                            if !row[i0..i1].contains(&true) {
                                continue;
                            }
                            for i in (i0..i1).filter(|&i| row[i]) {
                                layer[(i - ix) + mu * (j - iy)] = pass(from, k, j, i, axis);
                            }
                        }
                    },
                );
            };
        let written_layers = written.min[2] as usize..written.end[2] as usize;
        along_axis(across, along, 1, &in_band);
        along_axis(along, across, 2, &|k| written_layers.contains(&k) && in_band(k));
    }

    /// The interpolated signed distance at `p` (metres).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.trilinear::<false>(p).0
    }

    /// The interpolated signed distance at `p` and its gradient (per metre).
    /// Outside the grid: `(0, 0)`.
    pub fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        self.trilinear::<true>(p)
    }

    /// The one interpolation behind both queries, the gradient left out of
    /// [`Self::distance`] (which then gives the same distance, bit for bit,
    /// at a fraction of the work).
    #[inline(always)]
    fn trilinear<const GRADIENT: bool>(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let g = &self.grid;
        let s = g.voxel_size;
        let (lo, hi) = (g.min_corner(), g.max_corner());
        // NaN coordinates fail these comparisons and read as outside.
        let inside = (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
        if !inside {
            return (0.0, Vector3::zeros());
        }
        let (i0, i1, fx, vary_x) = between_centres((p.x - lo.x) / s - 0.5, g.nx);
        let (j0, j1, fy, vary_y) = between_centres((p.y - lo.y) / s - 0.5, g.ny);
        let (k0, k1, fz, vary_z) = between_centres((p.z - lo.z) / s - 0.5, g.nz);
        // The eight corners, from the first one's index and the steps to the others.
        let (nx, layer_len) = (g.nx as usize, g.layer_len());
        let (step_x, step_y) = ((i1 - i0) as usize, (j1 - j0) as usize * nx);
        let step_z = (k1 - k0) as usize * layer_len;
        let first = g.index(i0, j0, k0);
        let corners = &self.values[first..=first + step_x + step_y + step_z];
        let v = |at: usize| corners[at] as f64;
        // Bilinear in x and y on the two layers, then linear in z.
        let layer = |k: usize| {
            let (v00, v10, v01, v11) = (v(k), v(k + step_x), v(k + step_y), v(k + step_x + step_y));
            let value = (v00 * (1.0 - fx) + v10 * fx) * (1.0 - fy) + (v01 * (1.0 - fx) + v11 * fx) * fy;
            if !GRADIENT {
                return (value, 0.0, 0.0);
            }
            let dx = (v10 - v00) * (1.0 - fy) + (v11 - v01) * fy;
            let dy = (v01 - v00) * (1.0 - fx) + (v11 - v10) * fx;
            (value, dx, dy)
        };
        let (below, dx0, dy0) = layer(0);
        let (above, dx1, dy1) = layer(step_z);
        let value = below * (1.0 - fz) + above * fz;
        if !GRADIENT {
            return (value, Vector3::zeros());
        }
        let gx = if vary_x { (dx0 * (1.0 - fz) + dx1 * fz) / s } else { 0.0 };
        let gy = if vary_y { (dy0 * (1.0 - fz) + dy1 * fz) / s } else { 0.0 };
        let gz = if vary_z { (above - below) / s } else { 0.0 };
        (value, Vector3::new(gx, gy, gz))
    }
}

/// Whether every sample of the line is the same (the transform of a constant
/// line is the line: each sample's own parabola is the lowest at its root).
fn is_constant(line: &[i32]) -> bool {
    line.iter().all(|&value| value == line[0])
}

/// The stored value of a voxel from its squared distance (cells²) to the
/// nearest voxel of the other kind (`i64::MAX` if there is none): at or beyond
/// `reach` cells it reads as `max_distance`.
fn signed(obstacle: bool, squared: i64, reach: i64, voxel_size: f64, max_distance: f64) -> f32 {
    let magnitude = if squared >= reach * reach {
        max_distance
    } else {
        ((squared as f64).sqrt() * voxel_size).min(max_distance)
    };
    (if obstacle { -magnitude } else { magnitude }) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distance::tests::{change_voxels, map_with};
    use proptest::prelude::*;
    use sightline_core::world::Workspace;

    #[test]
    fn distances_around_a_single_obstacle_voxel() {
        let ws = Workspace { nx: 10, ny: 8, nz: 6, voxel_size: 0.1, origin: Some([0.0, 0.0, 0.0]) };
        let grid = GridGeometry::new(&ws);
        let map = map_with(&ws, &[[3, 4, 2]], &[[6, 4, 2]]);
        let mut field = DistanceField3d::new(&grid, HeightBand::ALL);
        field.rebuild(&map);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(field.voxel_distance(3, 4, 2), -0.1), "inside: minus one voxel");
        assert!(close(field.voxel_distance(6, 4, 2), 0.3), "seen free or unknown alike");
        assert!(close(field.voxel_distance(3, 4, 5), 0.3), "straight above");
        assert!(close(field.voxel_distance(6, 0, 2), 0.5), "a 3-4-5 triangle");
        assert!(close(field.voxel_distance(5, 6, 3), 0.3), "a 2-2-1 diagonal");
        // Trilinear between centres: x = 0.6 is halfway between the centres of
        // voxels 5 and 6; y and z on row 4 and layer 2's centres.
        let (d, g) = field.distance_and_gradient(&Point3::new(0.6, 0.45, 0.25));
        assert!(close(d, 0.25), "{d}");
        assert!(close(g.x, 1.0), "{g:?}");
        // Above the voxel the field grows with z.
        let (d, g) = field.distance_and_gradient(&Point3::new(0.35, 0.45, 0.45));
        assert!(close(d, 0.2) && close(g.z, 1.0), "{d} {g:?}");
        assert_eq!(field.distance_and_gradient(&Point3::new(0.5, 0.4, -0.01)), (0.0, Vector3::zeros()));
        assert_eq!(field.distance_and_gradient(&Point3::new(0.5, 0.4, 0.61)), (0.0, Vector3::zeros()));
        assert_eq!(field.distance(&Point3::new(0.5, 0.4, f64::NAN)), 0.0);
    }

    #[test]
    fn an_empty_map_and_a_full_one_read_the_cap() {
        let ws = Workspace { nx: 5, ny: 4, nz: 3, voxel_size: 0.1, origin: Some([0.0, 0.0, 0.0]) };
        let grid = GridGeometry::new(&ws);
        let mut field = DistanceField3d::truncated(&grid, HeightBand::ALL, 0.25);
        field.rebuild(&VoxelMap::new(&ws));
        assert!(field.values().iter().all(|&v| v == 0.25f32));
        let everything: Vec<[u32; 3]> = (0..grid.len()).map(|n| grid.coords(n)).collect();
        field.rebuild(&map_with(&ws, &everything, &[]));
        assert!(field.values().iter().all(|&v| v == -0.25f32));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Solid boxes, some touching the grid's border: long runs of
        /// obstacle voxels along every axis, deep insides, runs with no free
        /// voxel on one side.
        #[test]
        fn thick_obstacles_equal_the_brute_force_reference(
            dims in (1u32..16, 1u32..16, 1u32..12),
            boxes in prop::collection::vec(((0u32..16, 0u32..16, 0u32..12), (1u32..9, 1u32..9, 1u32..9)), 1..4),
            max_distance in prop_oneof![Just(None), (0.05f64..0.6).prop_map(Some)],
        ) {
            let (nx, ny, nz) = dims;
            let ws = Workspace { nx, ny, nz, voxel_size: 0.1, origin: Some([0.0, 0.0, 0.0]) };
            let grid = GridGeometry::new(&ws);
            let occupied: Vec<[u32; 3]> = (0..grid.len())
                .map(|n| grid.coords(n))
                .filter(|c| boxes.iter().any(|((x, y, z), (w, d, h))| {
                    (*x..x + w).contains(&c[0]) && (*y..y + d).contains(&c[1]) && (*z..z + h).contains(&c[2])
                }))
                .collect();
            let map = map_with(&ws, &occupied, &[]);
            let field = || DistanceField3d::truncated(&grid, HeightBand::ALL, max_distance.unwrap_or(f64::INFINITY));
            let (mut fast, mut reference) = (field(), field());
            fast.rebuild(&map);
            reference.rebuild_reference(&map);
            prop_assert_eq!(fast.values(), reference.values());
            // The last box appearing: an update over its voxels alone.
            let ((x, y, z), (w, d, h)) = *boxes.last().unwrap();
            let last = VoxelBox { min: [x, y, z], end: [(x + w).min(nx), (y + d).min(ny), (z + h).min(nz)] };
            let without: Vec<[u32; 3]> = occupied
                .iter()
                .copied()
                .filter(|c| boxes[..boxes.len() - 1].iter().any(|((x, y, z), (w, d, h))| {
                    (*x..x + w).contains(&c[0]) && (*y..y + d).contains(&c[1]) && (*z..z + h).contains(&c[2])
                }))
                .collect();
            let mut updated = field();
            updated.rebuild(&map_with(&ws, &without, &[]));
            updated.update(&map, &last);
            prop_assert_eq!(updated.values(), reference.values());
        }
    }

    fn small_maps() -> impl Strategy<Value = (Workspace, Vec<[u32; 3]>, Vec<[u32; 3]>)> {
        (1u32..14, 1u32..14, 1u32..10).prop_flat_map(|(nx, ny, nz)| {
            let ws = Workspace { nx, ny, nz, voxel_size: 0.1, origin: Some([-0.3, -0.2, 0.0]) };
            let voxel = (0..nx, 0..ny, 0..nz).prop_map(|(i, j, k)| [i, j, k]);
            (Just(ws), prop::collection::vec(voxel.clone(), 0..60), prop::collection::vec(voxel, 0..60))
        })
    }

    /// The interpolation written plainly: each corner by its coordinates.
    fn trilinear_reference(field: &DistanceField3d, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let g = field.grid();
        let (lo, hi, s) = (g.min_corner(), g.max_corner(), g.voxel_size);
        if !(0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]) {
            return (0.0, Vector3::zeros());
        }
        let (i0, i1, fx, vary_x) = between_centres((p.x - lo.x) / s - 0.5, g.nx);
        let (j0, j1, fy, vary_y) = between_centres((p.y - lo.y) / s - 0.5, g.ny);
        let (k0, k1, fz, vary_z) = between_centres((p.z - lo.z) / s - 0.5, g.nz);
        let v = |i, j, k| field.voxel_distance(i, j, k);
        let layer = |k| {
            let (v00, v10, v01, v11) = (v(i0, j0, k), v(i1, j0, k), v(i0, j1, k), v(i1, j1, k));
            let value = (v00 * (1.0 - fx) + v10 * fx) * (1.0 - fy) + (v01 * (1.0 - fx) + v11 * fx) * fy;
            let dx = (v10 - v00) * (1.0 - fy) + (v11 - v01) * fy;
            let dy = (v01 - v00) * (1.0 - fx) + (v11 - v10) * fx;
            (value, dx, dy)
        };
        let ((below, dx0, dy0), (above, dx1, dy1)) = (layer(k0), layer(k1));
        let gx = if vary_x { (dx0 * (1.0 - fz) + dx1 * fz) / s } else { 0.0 };
        let gy = if vary_y { (dy0 * (1.0 - fz) + dy1 * fz) / s } else { 0.0 };
        let gz = if vary_z { (above - below) / s } else { 0.0 };
        (below * (1.0 - fz) + above * fz, Vector3::new(gx, gy, gz))
    }

    proptest! {
        #[test]
        fn the_interpolation_is_the_plain_one_bit_for_bit(
            (ws, occupied, free) in small_maps(),
            points in prop::collection::vec((-0.5f64..1.6, -0.4..1.6, -0.1..1.1), 1..40),
        ) {
            let mut field = DistanceField3d::new(&GridGeometry::new(&ws), HeightBand::ALL);
            field.rebuild(&map_with(&ws, &occupied, &free));
            let bits = |(d, g): (f64, Vector3<f64>)| [d, g.x, g.y, g.z].map(f64::to_bits);
            for (x, y, z) in points {
                let p = Point3::new(x, y, z);
                prop_assert_eq!(bits(field.distance_and_gradient(&p)), bits(trilinear_reference(&field, &p)));
            }
        }

        #[test]
        fn the_distance_alone_is_the_same_bits_as_with_its_gradient(
            (ws, occupied, free) in small_maps(),
            points in prop::collection::vec((-0.5f64..1.6, -0.4..1.6, -0.1..1.1), 1..40),
        ) {
            let mut field = DistanceField3d::new(&GridGeometry::new(&ws), HeightBand::ALL);
            field.rebuild(&map_with(&ws, &occupied, &free));
            for (x, y, z) in points {
                let p = Point3::new(x, y, z);
                prop_assert_eq!(field.distance(&p).to_bits(), field.distance_and_gradient(&p).0.to_bits());
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        #[test]
        fn transform_and_update_equal_the_brute_force_reference(
            (ws, occupied, free) in small_maps(),
            (more, cleared) in (prop::collection::vec((0u32..14, 0u32..14, 0u32..10), 0..10), prop::collection::vec((0u32..14, 0u32..14, 0u32..10), 0..10)),
            max_distance in prop_oneof![Just(None), (0.01f64..0.6).prop_map(Some)],
            band in prop_oneof![Just(HeightBand::ALL), Just(HeightBand::ABOVE_FLOOR), Just(HeightBand { min_z: 0.1, max_z: 0.5 })],
            threads in 1usize..4,
        ) {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let grid = GridGeometry::new(&ws);
            let mut map = map_with(&ws, &occupied, &free);
            let field = || DistanceField3d::truncated(&grid, band, max_distance.unwrap_or(f64::INFINITY));
            let (mut fast, mut reference) = (field(), field());
            pool.install(|| fast.rebuild(&map));
            reference.rebuild_reference(&map);
            prop_assert_eq!(fast.obstacles(), reference.obstacles());
            prop_assert_eq!(fast.values(), reference.values());
            // Squared distances beyond the table (as on a map too large to
            // table them all) take the square root.
            let mut untabled = fast.clone();
            untabled.magnitudes.truncate(2);
            pool.install(|| untabled.rebuild(&map));
            prop_assert_eq!(untabled.values(), reference.values());

            // Change a few voxels, update only their box, compare with the
            // reference; then again from the updated field, the changes swapped.
            for (occupied, free) in [(&more, &cleared), (&cleared, &more)] {
                let region = change_voxels(&mut map, &ws, occupied, free);
                pool.install(|| fast.update(&map, &region));
                reference.rebuild_reference(&map);
                prop_assert_eq!(fast.obstacles(), reference.obstacles());
                prop_assert_eq!(fast.values(), reference.values());
            }

            // A field never rebuilt (as the episode keeps one): updates alone.
            let mut updated = field();
            pool.install(|| updated.update(&map, &grid.full_box()));
            prop_assert_eq!(updated.values(), reference.values());

            // The same obstacles given directly, not through a map.
            let mut direct = field();
            direct.rebuild_from_obstacles(|p| map.occupancy_at(p) == Some(crate::Occupancy::Occupied));
            prop_assert_eq!(direct.obstacles(), reference.obstacles());
            prop_assert_eq!(direct.values(), reference.values());
        }
    }
}
