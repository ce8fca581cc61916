//! What the planner asks of a distance field, and two fields that answer it
//! without a map: exact box footprints (tests, benches, scripted scenes) and a
//! grid sampling of any field with bilinear interpolation (the cost profile of
//! a voxel map's ESDF).

use nalgebra::{Point3, Vector3};

/// A signed distance field over the world, in metres: positive in free space,
/// negative inside obstacles. Space the map has not observed counts as free.
/// (`Sync`: a trajectory's clearance is read at its times in parallel.)
pub trait DistanceQuery: Sync {
    /// The distance at `p` and its gradient (unit length where the field is
    /// exact, zero where it is flat).
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>);

    /// The distance of [`Self::distance_and_gradient`], bit for bit (the
    /// planner costs a trial with one and linearizes it with the other).
    fn distance(&self, p: &Point3<f64>) -> f64 {
        self.distance_and_gradient(p).0
    }

    /// The xy rectangle `(min, max)` the field covers, where it has one: the
    /// guide searches it. `None` for a field defined everywhere.
    fn xy_bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        None
    }

    /// The clearance the guide's 2D search reads at a base position: the
    /// distance from the point on the floor, which a ground field (or any
    /// field of columns standing on the floor) gives for the whole column.
    fn footprint_distance(&self, xy: [f64; 2]) -> f64 {
        self.distance(&Point3::new(xy[0], xy[1], 0.0))
    }
}

impl<T: DistanceQuery + ?Sized> DistanceQuery for &T {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        (**self).distance_and_gradient(p)
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        (**self).distance(p)
    }

    fn xy_bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        (**self).xy_bounds()
    }

    fn footprint_distance(&self, xy: [f64; 2]) -> f64 {
        (**self).footprint_distance(xy)
    }
}

/// The map's two fields as one: the body's spheres read the 3D field (an
/// overhang above the body, or the space under a table top, is as far as it
/// truly is), the guide's footprint search the ground band (a 2D route needs
/// a column's worst case, which the 3D field read on the floor would miss).
#[derive(Debug, Clone, Copy)]
pub struct VolumeField<'a> {
    pub volume: &'a sightline_mapping::DistanceField3d,
    pub ground: &'a sightline_mapping::DistanceField,
}

impl DistanceQuery for VolumeField<'_> {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        self.volume.distance_and_gradient(p)
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        self.volume.distance(p)
    }

    fn xy_bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        self.ground.xy_bounds()
    }

    fn footprint_distance(&self, xy: [f64; 2]) -> f64 {
        self.ground.footprint_distance(xy)
    }
}

/// The voxel map's ground distance field (outside the map it reads 0: blocked).
impl DistanceQuery for sightline_mapping::DistanceField {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        sightline_mapping::DistanceField::distance_and_gradient(self, p)
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        sightline_mapping::DistanceField::distance(self, p)
    }

    fn xy_bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        let grid = self.grid();
        let (min, max) = (grid.min_corner(), grid.max_corner());
        Some(([min.x, min.y], [max.x, max.y]))
    }
}

/// The footprint of a box standing on the floor: a rectangle in the xy plane,
/// rotated by `yaw` about its centre. The box extends from the floor upwards
/// without limit, as the ground distance field sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxFootprint {
    pub centre: [f64; 2],
    pub half_extents: [f64; 2],
    pub yaw: f64,
}

impl BoxFootprint {
    pub fn axis_aligned(centre: [f64; 2], half_extents: [f64; 2]) -> Self {
        Self { centre, half_extents, yaw: 0.0 }
    }

    /// Exact signed distance from `(x, y)` to the rectangle and its gradient.
    pub fn signed_distance(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        self.signed_distance_rotated(x, y, self.yaw.sin_cos())
    }

    /// As [`Self::signed_distance`] with the yaw's sine and cosine given.
    fn signed_distance_rotated(&self, x: f64, y: f64, (s, c): (f64, f64)) -> (f64, [f64; 2]) {
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
        let qx = lx.abs() - self.half_extents[0];
        let qy = ly.abs() - self.half_extents[1];
        let (d, gx, gy) = if qx > 0.0 || qy > 0.0 {
            let (ox, oy) = (qx.max(0.0), qy.max(0.0));
            let d = (ox * ox + oy * oy).sqrt();
            (d, ox / d * lx.signum(), oy / d * ly.signum())
        } else if qx > qy {
            (qx, lx.signum(), 0.0)
        } else {
            (qy, 0.0, ly.signum())
        };
        (d, [c * gx - s * gy, s * gx + c * gy])
    }
}

/// The exact ground distance field of a set of boxes: the minimum of their
/// signed distances (exact outside, a lower bound on penetration inside where
/// boxes overlap). Ignores z. Infinite, with zero gradient, when empty.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoxField {
    boxes: Vec<BoxFootprint>,
    /// Each box's (sin, cos) of yaw, computed once.
    rotations: Vec<(f64, f64)>,
}

impl BoxField {
    pub fn new(boxes: Vec<BoxFootprint>) -> Self {
        let rotations = boxes.iter().map(|b| b.yaw.sin_cos()).collect();
        Self { boxes, rotations }
    }

    pub fn boxes(&self) -> &[BoxFootprint] {
        &self.boxes
    }
}

impl DistanceQuery for BoxField {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let mut best = (f64::INFINITY, Vector3::zeros());
        for (b, &rotation) in self.boxes.iter().zip(&self.rotations) {
            let (d, g) = b.signed_distance_rotated(p.x, p.y, rotation);
            if d < best.0 {
                best = (d, Vector3::new(g[0], g[1], 0.0));
            }
        }
        best
    }
}

/// A box between two heights: its footprint from `bottom` to `top` (m above
/// the floor), such as a table top or a shelf.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cuboid {
    pub footprint: BoxFootprint,
    pub bottom: f64,
    pub top: f64,
}

impl Cuboid {
    /// Exact signed distance from `p` to the box and its gradient.
    pub fn signed_distance(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        self.signed_distance_rotated(p, self.footprint.yaw.sin_cos())
    }

    /// As [`Self::signed_distance`] with the yaw's sine and cosine given.
    fn signed_distance_rotated(&self, p: &Point3<f64>, rotation: (f64, f64)) -> (f64, Vector3<f64>) {
        let (across, g) = self.footprint.signed_distance_rotated(p.x, p.y, rotation);
        let middle = 0.5 * (self.bottom + self.top);
        let up = (p.z - middle).abs() - 0.5 * (self.top - self.bottom);
        let gz = (p.z - middle).signum();
        if across > 0.0 || up > 0.0 {
            let (a, u) = (across.max(0.0), up.max(0.0));
            let d = a.hypot(u);
            (d, Vector3::new(g[0] * a / d, g[1] * a / d, gz * u / d))
        } else if across > up {
            (across, Vector3::new(g[0], g[1], 0.0))
        } else {
            (up, Vector3::new(0.0, 0.0, gz))
        }
    }
}

/// The exact 3D distance field of a set of cuboids (the minimum of their
/// signed distances), for whole-body tests and benches: a sphere is as far
/// from a table top as it truly is. Infinite, with zero gradient, when empty.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CuboidField {
    cuboids: Vec<Cuboid>,
    /// Each cuboid's (sin, cos) of yaw, computed once.
    rotations: Vec<(f64, f64)>,
}

impl CuboidField {
    pub fn new(cuboids: Vec<Cuboid>) -> Self {
        let rotations = cuboids.iter().map(|c| c.footprint.yaw.sin_cos()).collect();
        Self { cuboids, rotations }
    }

    pub fn cuboids(&self) -> &[Cuboid] {
        &self.cuboids
    }
}

impl DistanceQuery for CuboidField {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let mut best = (f64::INFINITY, Vector3::zeros());
        for (cuboid, &rotation) in self.cuboids.iter().zip(&self.rotations) {
            let answer = cuboid.signed_distance_rotated(p, rotation);
            if answer.0 < best.0 {
                best = answer;
            }
        }
        best
    }
}

/// A field sampled on a regular xy grid and read back by bilinear
/// interpolation, as a voxel map's ESDF is. Values are capped at
/// `max_distance`; outside the grid the nearest edge value is used.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledField {
    origin: [f64; 2],
    resolution: f64,
    nx: usize,
    ny: usize,
    values: Vec<f64>,
}

impl SampledField {
    /// Samples `field` at `origin + (i, j)·resolution` for `i < nx`, `j < ny`.
    ///
    /// # Panics
    /// If the grid is smaller than 2 × 2 or the resolution is not positive.
    pub fn sample(
        field: &impl DistanceQuery,
        origin: [f64; 2],
        resolution: f64,
        nx: usize,
        ny: usize,
        max_distance: f64,
    ) -> Self {
        assert!(nx >= 2 && ny >= 2 && resolution > 0.0, "a sampled field needs a 2 × 2 grid or larger");
        let mut values = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let p =
                    Point3::new(origin[0] + i as f64 * resolution, origin[1] + j as f64 * resolution, 0.0);
                values.push(field.distance(&p).min(max_distance));
            }
        }
        Self { origin, resolution, nx, ny, values }
    }
}

impl SampledField {
    /// The cell holding `p` (its lower node) and the position within it, in [0, 1]².
    fn locate(&self, p: &Point3<f64>) -> (usize, usize, f64, f64) {
        let u = ((p.x - self.origin[0]) / self.resolution).clamp(0.0, (self.nx - 1) as f64);
        let v = ((p.y - self.origin[1]) / self.resolution).clamp(0.0, (self.ny - 1) as f64);
        // Truncation is the floor here (u, v ≥ 0); one short of the last node so (i + 1, j + 1) exists.
        let i = (u as usize).min(self.nx - 2);
        let j = (v as usize).min(self.ny - 2);
        (i, j, u - i as f64, v - j as f64)
    }

    fn corners(&self, i: usize, j: usize) -> [f64; 4] {
        let k = j * self.nx + i;
        [self.values[k], self.values[k + 1], self.values[k + self.nx], self.values[k + self.nx + 1]]
    }
}

impl DistanceQuery for SampledField {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        let (i, j, fu, fv) = self.locate(p);
        let [d00, d10, d01, d11] = self.corners(i, j);
        let d = d00 * (1.0 - fu) * (1.0 - fv) + d10 * fu * (1.0 - fv) + d01 * (1.0 - fu) * fv + d11 * fu * fv;
        let gx = ((d10 - d00) * (1.0 - fv) + (d11 - d01) * fv) / self.resolution;
        let gy = ((d01 - d00) * (1.0 - fu) + (d11 - d10) * fu) / self.resolution;
        (d, Vector3::new(gx, gy, 0.0))
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        let (i, j, fu, fv) = self.locate(p);
        let [d00, d10, d01, d11] = self.corners(i, j);
        d00 * (1.0 - fu) * (1.0 - fv) + d10 * fu * (1.0 - fv) + d01 * (1.0 - fu) * fv + d11 * fu * fv
    }

    /// The sampled nodes' rectangle.
    fn xy_bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        let span = |n: usize| (n - 1) as f64 * self.resolution;
        Some((self.origin, [self.origin[0] + span(self.nx), self.origin[1] + span(self.ny)]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rotated_box() -> BoxFootprint {
        BoxFootprint { centre: [0.3, -0.2], half_extents: [0.4, 0.15], yaw: 0.6 }
    }

    #[test]
    fn box_distance_matches_hand_computed_points() {
        let b = BoxFootprint::axis_aligned([1.0, 1.0], [0.5, 0.25]);
        let (d, g) = b.signed_distance(2.0, 1.0);
        assert!((d - 0.5).abs() < 1e-12 && (g[0] - 1.0).abs() < 1e-12 && g[1].abs() < 1e-12);
        let (d, _) = b.signed_distance(1.5 + 0.3, 1.25 + 0.4);
        assert!((d - 0.5).abs() < 1e-12);
        let (d, g) = b.signed_distance(1.0, 1.2);
        assert!((d + 0.05).abs() < 1e-12 && (g[1] - 1.0).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn box_gradient_matches_finite_differences(x in -1.5..2.0f64, y in -1.5..1.5f64) {
            let b = rotated_box();
            let (d, g) = b.signed_distance(x, y);
            let h = 1e-6;
            let gx = (b.signed_distance(x + h, y).0 - b.signed_distance(x - h, y).0) / (2.0 * h);
            let gy = (b.signed_distance(x, y + h).0 - b.signed_distance(x, y - h).0) / (2.0 * h);
            // Away from the medial axis inside, where the gradient jumps.
            let (s, c) = b.yaw.sin_cos();
            let (lx, ly) = (c * (x - 0.3) + s * (y + 0.2), -s * (x - 0.3) + c * (y + 0.2));
            let medial = d < 0.0 && ((lx.abs() - 0.4) - (ly.abs() - 0.15)).abs() < 1e-4;
            prop_assume!(!medial && lx.abs() > 1e-4 && ly.abs() > 1e-4);
            prop_assert!((gx - g[0]).abs() < 1e-5 && (gy - g[1]).abs() < 1e-5);
            prop_assert!((g[0].hypot(g[1]) - 1.0).abs() < 1e-9);
        }

        #[test]
        fn sampled_field_agrees_with_the_exact_field(x in -1.0..1.8f64, y in -1.4..1.2f64) {
            let exact = BoxField::new(vec![rotated_box()]);
            let h = 0.02;
            let sampled = SampledField::sample(&exact, [-2.0, -2.0], h, 200, 200, 5.0);
            let p = Point3::new(x, y, 0.4);
            // Bilinear interpolation of a 1-Lipschitz field is within h·√2 of it.
            prop_assert!((sampled.distance(&p) - exact.distance(&p)).abs() <= h * 2f64.sqrt());
            // Inside a cell the bilinear patch is smooth: its gradient is the patch's derivative.
            let (fu, fv) = (((x + 2.0) / h).fract(), ((y + 2.0) / h).fract());
            prop_assume!(fu > 1e-3 && fu < 1.0 - 1e-3 && fv > 1e-3 && fv < 1.0 - 1e-3);
            let (_, g) = sampled.distance_and_gradient(&p);
            let e = 1e-7;
            let fd = |q: Point3<f64>| sampled.distance(&q);
            let gx = (fd(Point3::new(x + e, y, 0.0)) - fd(Point3::new(x - e, y, 0.0))) / (2.0 * e);
            let gy = (fd(Point3::new(x, y + e, 0.0)) - fd(Point3::new(x, y - e, 0.0))) / (2.0 * e);
            prop_assert!((gy - g.y).abs() < 1e-4);
            prop_assert!((gx - g.x).abs() < 1e-4);
        }
    }

    proptest! {
        #[test]
        fn a_cuboids_distance_is_the_clamped_nearest_points(
            x in -1.5..1.5f64, y in -1.5..1.5f64, z in -0.5..1.5f64,
        ) {
            let cuboid = Cuboid { footprint: rotated_box(), bottom: 0.6, top: 0.75 };
            let p = Point3::new(x, y, z);
            let (d, g) = cuboid.signed_distance(&p);
            // The reference: in the box's frame, the nearest point outside is
            // the clamped point; inside, the nearest face.
            let (s, c) = cuboid.footprint.yaw.sin_cos();
            let (dx, dy) = (x - cuboid.footprint.centre[0], y - cuboid.footprint.centre[1]);
            let local = [c * dx + s * dy, -s * dx + c * dy, z - 0.675];
            let half = [cuboid.footprint.half_extents[0], cuboid.footprint.half_extents[1], 0.075];
            let outside: f64 = (0..3).map(|k| (local[k].abs() - half[k]).max(0.0).powi(2)).sum::<f64>().sqrt();
            let reference = if outside > 0.0 {
                outside
            } else {
                (0..3).map(|k| local[k].abs() - half[k]).fold(f64::NEG_INFINITY, f64::max)
            };
            prop_assert!((d - reference).abs() < 1e-12, "{d} vs {reference}");
            prop_assert!((g.norm() - 1.0).abs() < 1e-9);
            let e = 1e-7;
            let fd = |q: Vector3<f64>| (cuboid.signed_distance(&(p + q)).0 - cuboid.signed_distance(&(p - q)).0) / (2.0 * e);
            let numeric = Vector3::new(fd(Vector3::x() * e), fd(Vector3::y() * e), fd(Vector3::z() * e));
            // Away from the medial surfaces, where the nearest face switches.
            prop_assume!((numeric.norm() - 1.0).abs() < 1e-3);
            prop_assert!((numeric - g).norm() < 1e-4, "{numeric} vs {g}");
            let field = CuboidField::new(vec![cuboid, Cuboid { bottom: 5.0, top: 5.5, ..cuboid }]);
            prop_assert_eq!(field.distance_and_gradient(&p), (d, g));
        }
    }
}
