//! The camera's field-of-view frustum: the one definition of "inside the view"
//! shared by the map's observation stamps, depth integration and the gaze
//! controller's scoring.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::grid::{GridGeometry, VoxelBox, WIDEN, index_range};

/// A pinhole field of view: the pyramid bounded by four planes through the
/// optical centre (half-angles `hfov/2` about the camera's y axis and `vfov/2`
/// about its x axis, in the optical frame z forward, x right, y down), cut off
/// at a Euclidean distance `range` from the optical centre (a spherical cap,
/// not a far plane).
///
/// A point `p` is inside when, with `d = p − apex` in the world,
/// `n·d ≤ 0` for the outward normal `n` of each side plane and `|d|² ≤ range²`.
/// [`Frustum::contains`] is the reference; every fast path ([`Frustum::row_interval`],
/// [`Frustum::rows`]) is exact with respect to it on voxel centres.
///
/// In a flat map (`nz = 1`) a camera at the height of the layer's voxel centres
/// with its optical axis horizontal sees the planar wedge of half-angle `hfov/2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frustum {
    world_from_camera: Isometry3<f64>,
    /// The bounds of the view in the optical frame: `x/z` in `[tangents[0], tangents[1]]`
    /// and `y/z` in `[tangents[2], tangents[3]]` (`∓tan(hfov/2)`, `∓tan(vfov/2)` for [`Frustum::new`]).
    tangents: [f64; 4],
    range: f64,
    apex: Point3<f64>,
    /// Outward unit normals of the right, left, lower and upper side planes, in the world.
    normals: [Vector3<f64>; 4],
    /// The side planes by how they bound a grid row (`row_interval`): first
    /// the `bounding_hi` planes with `n.x > 0` (an upper bound on x), then the
    /// ones with `n.x < 0` up to `bounding` (a lower bound), then those parallel to x.
    plane_order: [usize; 4],
    bounding_hi: usize,
    bounding: usize,
    range_sq: f64,
    /// √(rounding slack on `range_sq`) (`row_interval`).
    root_slack: f64,
}

/// A layer's share of [`Frustum::row_interval`]: what does not change along `j`.
#[derive(Debug, Clone, Copy)]
struct Layer {
    k: u32,
    dz_sq: f64,
    inv_voxel: f64,
    /// The apex's x in index units (centres at whole numbers).
    apex_t: f64,
    /// How far the row's bounds are widened (index units) against their rounding.
    widen: f64,
    /// Per plane of `plane_order`, the row's bound as `dy · slope + offset`:
    /// in index units of x for the bounding planes (`x = −(n.y·dy + n.z·dz)/n.x`),
    /// and `n.y·dy + n.z·dz` itself for the parallel ones.
    slope: [f64; 4],
    offset: [f64; 4],
}

/// One grid row's voxels inside a frustum: `first ≤ i < end` at `(j, k)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowSpan {
    pub j: u32,
    pub k: u32,
    pub first: u32,
    pub end: u32,
}

/// [`Frustum::row_candidate_in`]: the voxels `first ≤ i < end` of a row hold
/// every inside centre, and those with `sure_lo ≤ i ≤ sure_hi` are inside.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    first: u32,
    end: u32,
    sure_lo: f64,
    sure_hi: f64,
}

/// A frustum with what walking its row spans one layer at a time needs,
/// computed once: for loops that go over the layers of the grid and visit
/// several frusta in each (one layer's data then stays in cache).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerRows {
    frustum: Frustum,
    grid: GridGeometry,
    bounds: VoxelBox,
    corners: [Point3<f64>; 4],
}

impl LayerRows {
    pub fn new(frustum: Frustum, grid: &GridGeometry) -> Self {
        Self { frustum, grid: *grid, bounds: frustum.bounding_box(grid), corners: frustum.far_corners() }
    }

    /// [`Frustum::bounding_box`].
    pub fn bounds(&self) -> VoxelBox {
        self.bounds
    }

    /// The non-empty row spans of layer `k`, `j` ascending: exactly the spans
    /// of [`Frustum::rows`] with this `k`.
    pub fn layer(&self, k: u32) -> impl Iterator<Item = RowSpan> + '_ {
        let inside = (self.bounds.min[2]..self.bounds.end[2]).contains(&k);
        inside
            .then(|| self.frustum.layer_spans(&self.grid, &self.bounds, &self.corners, k))
            .into_iter()
            .flatten()
    }

    /// Runs of layer `k`'s rows, `j` ascending, that hold every voxel whose
    /// centre is inside, and perhaps more (a voxel or so at either end from
    /// the rounding margins, or a whole row that a side plane nearly parallel
    /// to it may cut): the spans of [`Self::layer`] before the point tests
    /// that trim them, for a
    /// caller that tests each voxel anyway (the map's free-space pass, whose
    /// tiles' spans cost a quarter of it when trimmed).
    pub fn layer_candidates(&self, k: u32) -> impl Iterator<Item = RowSpan> + '_ {
        let inside = (self.bounds.min[2]..self.bounds.end[2]).contains(&k);
        inside
            .then(|| {
                let (rows, layer) = self.frustum.layer_walk(&self.grid, &self.bounds, &self.corners, k);
                rows.filter_map(move |j| {
                    let Candidate { first, end, .. } =
                        self.frustum.row_candidate_in(&self.grid, &layer, j)?;
                    (first < end).then_some(RowSpan { j, k, first, end })
                })
            })
            .into_iter()
            .flatten()
    }
}

/// Normals with an x component smaller than this are treated as parallel to
/// grid rows (their plane then bounds a row entirely or not at all).
const PARALLEL: f64 = 1e-6;

impl Frustum {
    /// A frustum with full opening angles `hfov` × `vfov` (radians, each in
    /// (0, π)) and range cut-off `range` (metres, Euclidean distance from the
    /// optical centre).
    ///
    /// # Panics
    /// If an angle is outside (0, π) or the range is negative or not finite.
    pub fn new(world_from_camera: Isometry3<f64>, hfov: f64, vfov: f64, range: f64) -> Self {
        let valid_angle = |a: f64| a > 0.0 && a < std::f64::consts::PI;
        assert!(valid_angle(hfov) && valid_angle(vfov), "frustum angles must be in (0, π): {hfov}, {vfov}");
        assert!(range >= 0.0 && range.is_finite(), "frustum range must be finite and ≥ 0: {range}");
        let th = (hfov / 2.0).tan();
        let tv = (vfov / 2.0).tan();
        Self::window(world_from_camera, [-th, th], [-tv, tv], range)
    }

    /// The frustum of a window of the image plane: the points whose optical-frame
    /// coordinates have `x/z` in `[x[0], x[1]]` and `y/z` in `[y[0], y[1]]`
    /// (so `z ≥ 0`), cut off at `range`. [`Frustum::new`] is the symmetric window.
    ///
    /// # Panics
    /// If a window is empty or not finite, or the range is negative or not finite.
    pub fn window(world_from_camera: Isometry3<f64>, x: [f64; 2], y: [f64; 2], range: f64) -> Self {
        let valid = |[lo, hi]: [f64; 2]| lo.is_finite() && hi.is_finite() && lo < hi;
        assert!(valid(x) && valid(y), "frustum windows must be finite and non-empty: {x:?}, {y:?}");
        assert!(range >= 0.0 && range.is_finite(), "frustum range must be finite and ≥ 0: {range}");
        // In the optical frame: x ≤ z·x₁, −x ≤ −z·x₀, y ≤ z·y₁, −y ≤ −z·y₀.
        let in_camera = [
            Vector3::new(1.0, 0.0, -x[1]),
            Vector3::new(-1.0, 0.0, x[0]),
            Vector3::new(0.0, 1.0, -y[1]),
            Vector3::new(0.0, -1.0, y[0]),
        ];
        let normals = in_camera.map(|n| world_from_camera.rotation * n.normalize());
        let kind = |n: &Vector3<f64>| match n.x {
            x if x > PARALLEL => 0,
            x if x < -PARALLEL => 1,
            _ => 2,
        };
        let mut plane_order = [0, 1, 2, 3];
        plane_order.sort_by_key(|&n| kind(&normals[n]));
        let bounding_hi = normals.iter().filter(|n| kind(n) == 0).count();
        let bounding = normals.iter().filter(|n| kind(n) < 2).count();
        Self {
            world_from_camera,
            tangents: [x[0], x[1], y[0], y[1]],
            range,
            apex: Point3::from(world_from_camera.translation.vector),
            normals,
            plane_order,
            bounding_hi,
            bounding,
            range_sq: range * range,
            root_slack: (1e-9 * (range * range + 1.0)).sqrt(),
        }
    }

    pub fn world_from_camera(&self) -> &Isometry3<f64> {
        &self.world_from_camera
    }

    /// The optical centre in the world.
    pub fn apex(&self) -> Point3<f64> {
        self.apex
    }

    /// The optical axis (camera z) in the world, unit length.
    pub fn axis(&self) -> Vector3<f64> {
        self.world_from_camera.rotation * Vector3::z()
    }

    pub fn range(&self) -> f64 {
        self.range
    }

    /// A frustum holding every point within `margin` of this one: the apex
    /// moved back along the optical axis until every side plane lies at least
    /// `margin` further out, the range grown by that distance and `margin`
    /// (for bounds over blocks of voxels: a block whose centre is outside
    /// cannot hold a voxel centre inside this one). `None` when the window
    /// does not hold the optical axis, where moving the apex back does not
    /// move every side plane out, or for a margin that is negative or not
    /// finite.
    pub fn grown(&self, margin: f64) -> Option<Frustum> {
        let [x0, x1, y0, y1] = self.tangents;
        if !(x0 < 0.0 && 0.0 < x1 && y0 < 0.0 && 0.0 < y1 && margin >= 0.0 && margin.is_finite()) {
            return None;
        }
        // Moving the apex back by `back` moves the plane x = z·t out by
        // back·|t|/√(1 + t²), the sine of its angle to the axis.
        let sine = |t: f64| t.abs() / (1.0 + t * t).sqrt();
        let least = sine(x0).min(sine(x1)).min(sine(y0)).min(sine(y1));
        let back = margin / least;
        let mut world_from_camera = self.world_from_camera;
        world_from_camera.translation.vector -= back * self.axis();
        let range = self.range + back + margin;
        range.is_finite().then(|| Self::window(world_from_camera, [x0, x1], [y0, y1], range))
    }

    /// Whether a world point lies inside (or on the boundary of) the frustum.
    #[inline]
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        // Written out term by term (no fused or reordered sums): along a grid row
        // only dx varies, and each expression below is then monotonic in dx in
        // floating point, which makes the inside set of a row one contiguous run.
        let dx = p.x - self.apex.x;
        let dy = p.y - self.apex.y;
        let dz = p.z - self.apex.z;
        for n in &self.normals {
            if n.x * dx + n.y * dy + n.z * dz > 0.0 {
                return false;
            }
        }
        dx * dx + dy * dy + dz * dz <= self.range_sq
    }

    /// The voxels of row `(j, k)` whose centres are inside: `Some((first, end))`
    /// with `first ≤ i < end`, exactly the `i` for which
    /// `contains(&grid.centre(i, j, k))` holds (the frustum is convex, so they
    /// form one run), or `None` if there are none.
    pub fn row_interval(&self, grid: &GridGeometry, j: u32, k: u32) -> Option<(u32, u32)> {
        self.row_interval_in(grid, &self.layer(grid, k), j)
    }

    /// What `row_interval` computes once per layer.
    fn layer(&self, grid: &GridGeometry, k: u32) -> Layer {
        let dz = grid.centre_z(k) - self.apex.z;
        let inv_voxel = 1.0 / grid.voxel_size;
        let apex_t = (self.apex.x - grid.origin.x) * inv_voxel - 0.5;
        let (mut slope, mut offset) = ([0.0; 4], [0.0; 4]);
        for (m, &n) in self.plane_order.iter().enumerate() {
            let normal = self.normals[n];
            if m < self.bounding {
                let scale = -inv_voxel / normal.x;
                (slope[m], offset[m]) = (normal.y * scale, apex_t + normal.z * dz * scale);
            } else {
                (slope[m], offset[m]) = (normal.y, normal.z * dz);
            }
        }
        // One margin for every bound of the layer, where each bound had its
        // own (a thousandth of a voxel plus a billionth of the bound): a
        // thousandth plus a billionth of the largest a bound that decides
        // anything can be, the apex's x, the range and the grid's width in
        // index units. It is no smaller wherever a bound matters; a bound
        // beyond it leaves its row empty, or whole, whatever the margin. What
        // it covers is a few ulps of rounding.
        let widen = WIDEN + 1e-9 * (apex_t.abs() + self.range * inv_voxel + grid.nx as f64 + 1.0);
        Layer { k, dz_sq: dz * dz, inv_voxel, apex_t, widen, slope, offset }
    }

    /// [`Self::row_interval`] of row `j` in `layer`.
    #[inline]
    fn row_interval_in(&self, grid: &GridGeometry, layer: &Layer, j: u32) -> Option<(u32, u32)> {
        let Candidate { first, end, sure_lo, sure_hi } = self.row_candidate_in(grid, layer, j)?;
        let (mut first, mut end) = (first, end);
        let sure = |i: u32| {
            let t = i as f64;
            t >= sure_lo && t <= sure_hi
        };
        while first < end && !sure(first) && !self.contains(&grid.centre(first, j, layer.k)) {
            first += 1;
        }
        while end > first && !sure(end - 1) && !self.contains(&grid.centre(end - 1, j, layer.k)) {
            end -= 1;
        }
        (first < end).then_some((first, end))
    }

    /// A run of row `j` in `layer` that holds every voxel whose centre is
    /// inside, and within it the index interval of centres surely inside, or
    /// `None` when the row surely holds none.
    #[inline]
    fn row_candidate_in(&self, grid: &GridGeometry, layer: &Layer, j: u32) -> Option<Candidate> {
        let dy = grid.centre_y(j) - self.apex.y;

        // A conservative interval of x (in index units), widened for rounding;
        // the exact point test trims it afterwards. Beside it, an interval every
        // point of which is surely inside (the ball without the slack, the
        // planes only where they are not parallel to the row): centres a
        // margin within it need no point test, so most rows need none. The
        // bounds' own rounding (a few ulps) is far inside the margin.
        let (root_slack, slack) = (self.root_slack, self.root_slack * self.root_slack);
        let q = self.range_sq - dy * dy - layer.dz_sq;
        if q < -slack {
            return None;
        }
        // One square root per row: √(q ± slack) lies within √q ± √slack.
        let root = q.max(0.0).sqrt();
        let half_width = (root + root_slack) * layer.inv_voxel;
        let (mut lo, mut hi) = (layer.apex_t - half_width, layer.apex_t + half_width);
        let (sure_lo, mut sure_hi) = if q > slack {
            let sure_half_width = (root - root_slack) * layer.inv_voxel;
            (layer.apex_t - sure_half_width, layer.apex_t + sure_half_width)
        } else {
            (f64::INFINITY, f64::NEG_INFINITY)
        };
        // (No NaN below: every term is finite.)
        for m in 0..self.bounding_hi {
            let bound = dy * layer.slope[m] + layer.offset[m];
            hi = if bound < hi { bound } else { hi };
        }
        for m in self.bounding_hi..self.bounding {
            let bound = dy * layer.slope[m] + layer.offset[m];
            lo = if bound > lo { bound } else { lo };
        }
        for m in self.bounding..4 {
            if dy * layer.slope[m] + layer.offset[m] > 2.0 * PARALLEL * (self.range + 1.0) {
                // Parallel plane: |n.x·dx| ≤ PARALLEL·range for any inside point,
                // so a row this far outside has no voxel inside.
                return None;
            }
            // Nearly parallel: whether it cuts the row depends on rounding.
            sure_hi = f64::NEG_INFINITY;
        }
        let widen = layer.widen;
        let candidate = index_range(lo - widen, hi + widen, grid.nx);
        let sure_lo = if lo > sure_lo { lo } else { sure_lo };
        let sure_hi = if hi < sure_hi { hi } else { sure_hi };
        Some(Candidate {
            first: candidate.start,
            end: candidate.end,
            sure_lo: sure_lo + widen,
            sure_hi: sure_hi - widen,
        })
    }

    /// A box of voxels that contains every voxel whose centre is inside
    /// (conservative: rows of the box may be empty). Empty if the frustum misses the grid.
    pub fn bounding_box(&self, grid: &GridGeometry) -> VoxelBox {
        let r = self.range;
        // The region lies in the pyramid truncated at depth `range`: the hull of
        // the apex and the four far corners; it also lies in the ball of radius `range`.
        let mut lo = self.apex.coords;
        let mut hi = self.apex.coords;
        for corner in self.far_corners() {
            lo = lo.inf(&corner.coords);
            hi = hi.sup(&corner.coords);
        }
        let ball = Vector3::repeat(r);
        lo = lo.sup(&(self.apex.coords - ball));
        hi = hi.inf(&(self.apex.coords + ball));
        let ranges = [0, 1, 2].map(|a| grid.centre_range(a, lo[a], hi[a]));
        VoxelBox { min: ranges.clone().map(|r| r.start), end: ranges.map(|r| r.end) }
    }

    /// Every non-empty row span, `k` outermost then `j`, each exactly the voxels
    /// of its row whose centres are inside.
    pub fn rows<'a>(&'a self, grid: &'a GridGeometry) -> impl Iterator<Item = RowSpan> + 'a {
        let bounds = self.bounding_box(grid);
        let corners = self.far_corners();
        (bounds.min[2]..bounds.end[2]).flat_map(move |k| self.layer_spans(grid, &bounds, &corners, k))
    }

    /// The non-empty row spans of layer `k`, for [`Self::rows`] and per-layer
    /// parallel loops: `bounds` is [`Self::bounding_box`], `corners` [`Self::far_corners`].
    pub(crate) fn layer_spans<'a>(
        &'a self,
        grid: &'a GridGeometry,
        bounds: &VoxelBox,
        corners: &[Point3<f64>; 4],
        k: u32,
    ) -> impl Iterator<Item = RowSpan> + use<'a> {
        let (rows, layer) = self.layer_walk(grid, bounds, corners, k);
        rows.filter_map(move |j| {
            self.row_interval_in(grid, &layer, j).map(|(first, end)| RowSpan { j, k, first, end })
        })
    }

    /// The rows of layer `k` that can hold an inside centre, within `bounds`,
    /// and what their intervals share ([`Self::layer_spans`],
    /// [`LayerRows::layer_candidates`]).
    fn layer_walk(
        &self,
        grid: &GridGeometry,
        bounds: &VoxelBox,
        corners: &[Point3<f64>; 4],
        k: u32,
    ) -> (std::ops::Range<u32>, Layer) {
        let rows = self.layer_rows(grid, corners, k);
        (rows.start.max(bounds.min[1])..rows.end.min(bounds.end[1]), self.layer(grid, k))
    }

    /// The four corners of the pyramid's base at depth `range`, in the world frame.
    pub(crate) fn far_corners(&self) -> [Point3<f64>; 4] {
        let r = self.range;
        let [x_lo, x_hi, y_lo, y_hi] = self.tangents;
        [(x_hi, y_hi), (x_hi, y_lo), (x_lo, y_lo), (x_lo, y_hi)]
            .map(|(x, y)| self.world_from_camera * Point3::new(r * x, r * y, r))
    }

    /// The rows `j` of layer `k` that can hold an inside centre (conservative):
    /// the y-extent of the layer's plane cut through the pyramid truncated at
    /// depth `range` (the hull of the apex and `corners`, which holds the
    /// frustum), and through the range ball. Skips most of the bounding box's
    /// empty rows when the camera is tilted.
    fn layer_rows(&self, grid: &GridGeometry, corners: &[Point3<f64>; 4], k: u32) -> std::ops::Range<u32> {
        let z = grid.centre_z(k);
        let dz = z - self.apex.z;
        let ball = self.range_sq - dz * dz;
        if ball < -1e-9 * (self.range_sq + 1.0) {
            return 0..0;
        }
        // The hull's edges: apex to each corner, and around the far rectangle.
        let edges = (0..4).flat_map(|n| [(self.apex, corners[n]), (corners[n], corners[(n + 1) % 4])]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let tolerance = 1e-9 * (self.range + self.apex.coords.abs().max() + 1.0);
        for (p, q) in edges {
            let (a, b) = (p.z - z, q.z - z);
            if a.abs() <= tolerance && b.abs() <= tolerance {
                lo = lo.min(p.y.min(q.y));
                hi = hi.max(p.y.max(q.y));
            } else if a.abs() <= tolerance || b.abs() <= tolerance || (a < 0.0) != (b < 0.0) {
                // The crossing, or the vertex lying in the plane (clamped: rounding near it).
                let s = (a / (a - b)).clamp(0.0, 1.0);
                let y = p.y + s * (q.y - p.y);
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
        if lo > hi {
            return 0..0;
        }
        let half = ball.max(0.0).sqrt();
        let lo = lo.max(self.apex.y - half) - tolerance;
        let hi = hi.min(self.apex.y + half) + tolerance;
        grid.centre_range(1, lo, hi)
    }

    /// A symmetric frustum that contains the whole image of `camera` (its
    /// principal point may be off-centre), cut off at `range`.
    pub(crate) fn covering_image(
        world_from_camera: Isometry3<f64>,
        camera: &sightline_core::PinholeCamera,
        range: f64,
    ) -> Self {
        let half_h = (camera.cx.max(camera.width as f64 - camera.cx) / camera.fx).atan();
        let half_v = (camera.cy.max(camera.height as f64 - camera.cy) / camera.fy).atan();
        // Widen slightly so pixels on the image border are not lost to rounding.
        let grow = 1e-9;
        Self::new(world_from_camera, 2.0 * half_h + grow, 2.0 * half_v + grow, range)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
    use proptest::prelude::*;
    use sightline_core::world::Workspace;

    /// A camera at `eye` whose optical axis has heading `yaw` and elevation
    /// `pitch` (positive up), rolled by `roll` about the axis.
    pub(crate) fn camera_pose(eye: Point3<f64>, yaw: f64, pitch: f64, roll: f64) -> Isometry3<f64> {
        // Optical (z forward, x right, y down) to a level body frame (x forward, y left, z up).
        let body_from_optical = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
            * UnitQuaternion::from_rotation_matrix(&body_from_optical);
        Isometry3::from_parts(Translation3::from(eye.coords), rotation)
    }

    fn brute_row(f: &Frustum, grid: &GridGeometry, j: u32, k: u32) -> Vec<u32> {
        (0..grid.nx).filter(|&i| f.contains(&grid.centre(i, j, k))).collect()
    }

    #[test]
    fn contains_matches_the_pinhole_pyramid_and_the_range_ball() {
        let f = Frustum::new(camera_pose(Point3::origin(), 0.0, 0.0, 0.0), 1.0, 0.5, 3.0);
        assert!((f.axis() - Vector3::x()).norm() < 1e-12);
        assert!(f.contains(&Point3::new(1.0, 0.0, 0.0)));
        assert!(f.contains(&Point3::origin()), "the apex is on the boundary");
        assert!(!f.contains(&Point3::new(-1.0, 0.0, 0.0)), "behind");
        assert!(!f.contains(&Point3::new(3.01, 0.0, 0.0)), "beyond range");
        let tan_h = 0.5f64.tan();
        assert!(f.contains(&Point3::new(2.0, 2.0 * tan_h * 0.999, 0.0)));
        assert!(!f.contains(&Point3::new(2.0, -2.0 * tan_h * 1.001, 0.0)));
        let tan_v = 0.25f64.tan();
        assert!(f.contains(&Point3::new(2.0, 0.0, -2.0 * tan_v * 0.999)));
        assert!(!f.contains(&Point3::new(2.0, 0.0, 2.0 * tan_v * 1.001)));
        // The far boundary is a sphere: a corner ray is cut at the same distance as the axis.
        let corner = Vector3::new(1.0, tan_h * 0.99, tan_v * 0.99).normalize();
        assert!(f.contains(&Point3::from(corner * 2.99)));
        assert!(!f.contains(&Point3::from(corner * 3.01)));
    }

    #[test]
    fn a_flat_map_sees_the_planar_wedge() {
        let ws = Workspace { nx: 80, ny: 60, nz: 1, voxel_size: 1.0, origin: Some([0.0, 0.0, 0.0]) };
        let grid = GridGeometry::new(&ws);
        let eye = Point3::new(30.3, 20.7, grid.centre_z(0));
        let (yaw, hfov, range) = (0.4, std::f64::consts::FRAC_PI_2, 25.0);
        let f = Frustum::new(camera_pose(eye, yaw, 0.0, 0.0), hfov, 0.3, range);
        let mut inside = 0;
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let d = grid.centre(i, j, 0) - eye;
                let off_axis = sightline_core::wrap_angle(d.y.atan2(d.x) - yaw).abs();
                let dist = d.norm();
                // Skip centres within rounding of the boundary.
                if (off_axis - hfov / 2.0).abs() < 1e-9 || (dist - range).abs() < 1e-9 {
                    continue;
                }
                let wedge = off_axis <= hfov / 2.0 && dist <= range;
                assert_eq!(f.contains(&grid.centre(i, j, 0)), wedge, "cell ({i}, {j})");
                inside += wedge as usize;
            }
        }
        // A quarter disc of radius 25: about 491 cells.
        assert!((440..540).contains(&inside), "{inside}");
    }

    fn grid_strategy() -> impl Strategy<Value = GridGeometry> {
        (1u32..14, 1u32..14, 1u32..10, 0.05f64..0.3, -1.0f64..0.0, -1.0f64..0.0, -0.5f64..0.5).prop_map(
            |(nx, ny, nz, voxel_size, ox, oy, oz)| {
                GridGeometry::new(&Workspace { nx, ny, nz, voxel_size, origin: Some([ox, oy, oz]) })
            },
        )
    }

    /// Poses that include the degenerate cases: axis-aligned headings, zero
    /// tilt and an apex exactly on voxel-centre coordinates.
    pub(crate) fn frustum_strategy(grid: GridGeometry) -> impl Strategy<Value = Frustum> {
        let quarter = std::f64::consts::FRAC_PI_2;
        let angle = prop_oneof![-3.2f64..3.2, (-2i32..=2).prop_map(move |n| n as f64 * quarter)];
        let tilt = prop_oneof![-1.5f64..1.5, Just(0.0)];
        let roll = prop_oneof![Just(0.0), -1.0f64..1.0];
        // A right angle puts the side planes through diagonal rows of centres.
        let fov = prop_oneof![0.05f64..3.0, Just(quarter), Just(2.0 * (0.5f64).atan())];
        let coord = |n: u32, axis: usize| {
            prop_oneof![
                (-0.5f64..1.5).prop_map(move |t| grid.origin[axis] + t * n as f64 * grid.voxel_size),
                (0..n).prop_map(move |i| [grid.centre_x(i), grid.centre_y(i), grid.centre_z(i)][axis]),
            ]
        };
        // Some frusta are off-centre windows of the image plane (tangent bounds
        // lo < lo + width, either side of the axis or straddling it).
        let window = (-2.0f64..2.0, 0.01f64..2.0);
        let windows = prop::option::weighted(0.3, (window.clone(), window));
        (
            coord(grid.nx, 0),
            coord(grid.ny, 1),
            coord(grid.nz, 2),
            angle,
            tilt,
            roll,
            fov.clone(),
            fov,
            windows,
        )
            .prop_flat_map(move |(x, y, z, yaw, pitch, roll, hfov, vfov, windows)| {
                let n_max = grid.nx.max(grid.ny).max(grid.nz);
                let max_range = 1.5 * n_max as f64 * grid.voxel_size;
                // Whole numbers of voxels put centres on the range boundary.
                let range =
                    prop_oneof![0.0..max_range, (0..n_max).prop_map(move |n| n as f64 * grid.voxel_size)];
                range.prop_map(move |range| {
                    let pose = camera_pose(Point3::new(x, y, z), yaw, pitch, roll);
                    match windows {
                        Some(((x0, w), (y0, h))) => Frustum::window(pose, [x0, x0 + w], [y0, y0 + h], range),
                        None => Frustum::new(pose, hfov, vfov, range),
                    }
                })
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn row_intervals_are_exactly_the_inside_centres(
            (grid, f) in grid_strategy().prop_flat_map(|g| (Just(g), frustum_strategy(g)))
        ) {
            let bounds = f.bounding_box(&grid);
            for k in 0..grid.nz {
                for j in 0..grid.ny {
                    let brute = brute_row(&f, &grid, j, k);
                    let expected = (!brute.is_empty()).then(|| (brute[0], brute[brute.len() - 1] + 1));
                    prop_assert_eq!(f.row_interval(&grid, j, k), expected, "row ({}, {})", j, k);
                    if let Some((first, end)) = expected {
                        prop_assert_eq!(brute.len() as u32, end - first, "inside set of a row is contiguous");
                        prop_assert!(bounds.contains([first, j, k]) && bounds.contains([end - 1, j, k]));
                    }
                }
            }
            let from_rows: Vec<RowSpan> = f.rows(&grid).collect();
            let expected: Vec<RowSpan> = (0..grid.nz)
                .flat_map(|k| (0..grid.ny).map(move |j| (j, k)))
                .filter_map(|(j, k)| {
                    let brute = brute_row(&f, &grid, j, k);
                    (!brute.is_empty()).then(|| RowSpan { j, k, first: brute[0], end: brute[brute.len() - 1] + 1 })
                })
                .collect();
            prop_assert_eq!(&from_rows, &expected);
            // Layer by layer, over and beyond the grid's layers: the same spans.
            let walk = LayerRows::new(f, &grid);
            let by_layer: Vec<RowSpan> = (0..grid.nz + 2).flat_map(|k| walk.layer(k).collect::<Vec<_>>()).collect();
            prop_assert_eq!(&by_layer, &expected);
            // The candidates hold every span, each within its row's candidate.
            let candidates: Vec<RowSpan> =
                (0..grid.nz + 2).flat_map(|k| walk.layer_candidates(k).collect::<Vec<_>>()).collect();
            prop_assert!(candidates.windows(2).all(|w| (w[0].k, w[0].j) < (w[1].k, w[1].j)));
            for span in &expected {
                let row = candidates.iter().find(|c| (c.j, c.k) == (span.j, span.k));
                prop_assert!(
                    row.is_some_and(|c| c.first <= span.first && span.end <= c.end),
                    "{:?} within {:?}", span, row
                );
            }
        }

        /// Every point within the margin of an inside point is inside the
        /// grown frustum (the offsets a hair short of the margin, for the
        /// rounding of the points themselves).
        #[test]
        fn a_grown_frustum_holds_every_point_within_its_margin(
            (grid, f) in grid_strategy().prop_flat_map(|g| (Just(g), frustum_strategy(g))),
            margin in prop_oneof![Just(0.0), 0.0f64..0.5],
            directions in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), 1..8),
        ) {
            let [x0, x1, y0, y1] = f.tangents;
            let Some(grown) = f.grown(margin) else {
                prop_assert!(!(x0 < 0.0 && 0.0 < x1 && y0 < 0.0 && 0.0 < y1));
                return Ok(());
            };
            let inside = (0..grid.len()).map(|n| grid.centre_of_index(n)).filter(|c| f.contains(c));
            for centre in inside.chain([f.apex()]) {
                for &(x, y, z) in &directions {
                    let d = Vector3::new(x, y, z);
                    let offset = if d.norm() > 1e-6 { d.normalize() * margin * (1.0 - 1e-9) } else { d };
                    let p = centre + offset;
                    prop_assert!(grown.contains(&p), "{:?} + {:?} outside the grown frustum", centre, offset);
                }
            }
        }
    }

    #[test]
    fn growing_needs_the_axis_inside_the_window() {
        let pose = camera_pose(Point3::origin(), 0.0, 0.0, 0.0);
        assert!(Frustum::window(pose, [0.1, 0.5], [-0.2, 0.2], 2.0).grown(0.1).is_none());
        assert!(Frustum::new(pose, 1.0, 0.5, 2.0).grown(-0.1).is_none());
        let grown = Frustum::new(pose, 1.0, 0.5, 2.0).grown(0.1).expect("a symmetric frustum grows");
        // The narrower half-angle (0.25 rad) sets how far the apex moves back.
        let back = 0.1 / 0.25f64.sin();
        assert!((grown.apex() - Point3::new(-back, 0.0, 0.0)).norm() < 1e-12);
        assert!((grown.range() - (2.0 + back + 0.1)).abs() < 1e-12);
    }
}
