//! The fast caster: a per-frame candidate list instead of a BVH walk per ray.
//!
//! Each obstacle's local bounding box is projected into the image once per
//! frame, and cut by each image row's plane of rays once per row; a pixel is
//! cast only against the obstacles whose section by its row's plane projects
//! (widened by a pixel) over it, nearest box first, stopping as soon as the
//! next box cannot be nearer than the hit so far. Each test is parry's cuboid
//! ray cast on the ray in the cuboid's frame, written out operation for
//! operation ([`cuboid_toi`]) with the ray taken into that frame as parry's
//! `RayCast::cast_ray` does, so a hit has exactly the distance the world's
//! query pipeline reports. A pixel that may see any other shape (a
//! cylinder: parry casts it with GJK, whose f32 hits can stray millimetres off
//! the surface, and the BVH's leaf boxes decide which of those strays count)
//! is cast through the world's query pipeline itself, as the reference does.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::glamx::Rot3;
use rapier3d::math::{Pose, Vector};
use rapier3d::parry::query::Ray;
use rapier3d::prelude::QueryPipeline;

use crate::Rig;

/// Widening of a cuboid's bounding box (m), far above f32 rounding at room scale.
const BOX_MARGIN: f64 = 1e-3;
/// Widening of any other shape's bounding box (m), above GJK's strays (2.7 mm seen at 3.8 m).
const CURVED_MARGIN: f64 = 2e-2;
/// Widening of each projected box (pixels).
const PIXEL_MARGIN: f64 = 1.0;
/// Boxes are clipped at this depth (m) before projection.
const NEAR_PLANE: f64 = 1e-3;

/// One obstacle, prepared for one frame.
struct Target {
    /// A cuboid's half extents; a curved shape's are not used.
    half_extents: Vector,
    /// Not a cuboid: the pixels that may see it go through the query pipeline.
    curved: bool,
    /// parry's `pose.rotation.inverse()`, taken once.
    inv_rotation: Rot3,
    /// The rotation is the identity: the ray's direction in the cuboid's frame
    /// is its world direction (glam's rotation by the identity returns it
    /// unchanged but for the sign of a zero component, which the slab test
    /// never divides by), so the direction's reciprocals are the pixel's.
    axis_aligned: bool,
    /// parry's `pose.inverse_transform_point(origin)`, taken once.
    origin_local: Vector,
    /// A lower bound of the distance from the camera to the shape (m).
    near: f32,
    /// Inclusive pixel ranges that may see the shape.
    u: [u32; 2],
    v: [u32; 2],
    /// The widened box's corners in the camera frame, or `None` when the box
    /// is near enough to cover the whole image (see [`projected_box`]).
    corners: Option<[Point3<f64>; 8]>,
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Target").field("near", &self.near).field("u", &self.u).field("v", &self.v).finish()
    }
}

/// The obstacles of one frame, nearest first.
#[derive(Debug)]
pub(crate) struct FrameTargets {
    targets: Vec<Target>,
    /// The camera ray's x of each pixel column, computed once per frame.
    columns: Vec<f64>,
}

/// The obstacles one image row may see, nearest first, and the world's query
/// pipeline (not `Sync`: one per row).
pub(crate) struct RowTargets<'s, 'a> {
    /// Each with the inclusive pixel columns of this row that may see it.
    targets: Vec<(&'s Target, [u32; 2])>,
    pipeline: QueryPipeline<'a>,
    v: u32,
    /// Each pixel's ray, taken for the whole row before any is cast: its square
    /// roots and divisions then overlap, where a cast's branches between them
    /// would stall on each. `None` for a pixel no obstacle's columns cover: it
    /// sees nothing, and its ray is not taken.
    rays: Vec<Option<RowRay>>,
}

/// One pixel's ray as `World::cast_ray` casts it.
#[derive(Debug, Clone, Copy)]
struct RowRay {
    /// The unit direction, normalised in f64, then cast to f32.
    dir: Vector,
    /// `1.0 / dir` per axis, as parry's slab test takes it.
    inv_dir: Vector,
    /// The distance along the ray at which the depth reaches `max_range`, in f32.
    max: f32,
    /// The distance along the ray per metre of depth.
    length: f64,
}

impl std::fmt::Debug for RowTargets<'_, '_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RowTargets")
            .field("targets", &self.targets)
            .field("v", &self.v)
            .finish_non_exhaustive()
    }
}

impl FrameTargets {
    pub(crate) fn new(pipeline: &QueryPipeline<'_>, rig: &Rig) -> Self {
        let origin = to_glam(&rig.origin_in_world.coords);
        let camera_from_world = rig.world_from_camera.inverse();
        let model = &rig.model;
        // The longest pixel ray per metre of depth is at a corner of the image.
        let (w, h) = (model.width.saturating_sub(1), model.height.saturating_sub(1));
        let longest = [(0, 0), (w, 0), (0, h), (w, h)]
            .map(|(u, v)| model.ray_in_camera(u, v).norm())
            .into_iter()
            .fold(0.0, f64::max);
        let reach = model.max_range * longest;
        // In-image rays meet the clipped-off slab `z < NEAR_PLANE` within this distance.
        let slab_reach = 2.0 * NEAR_PLANE * longest;
        let colliders = pipeline.colliders;
        let mut targets: Vec<Target> = colliders
            .iter()
            .filter(|(handle, co)| pipeline.filter.test(pipeline.bodies, *handle, co))
            .filter_map(|(_, co)| {
                let pose = co.position();
                let shape = co.shape();
                let aabb = shape.compute_local_aabb();
                let inv_rotation = pose.rotation.inverse();
                let origin_local = pose.inverse_transform_point(origin);

                let (lo, hi) = (to_na(aabb.mins), to_na(aabb.maxs));
                let o = to_na(origin_local);
                let gap = (lo - o).sup(&(o - hi)).sup(&Vector3::zeros());
                let margin = if shape.as_cuboid().is_some() { BOX_MARGIN } else { CURVED_MARGIN };
                let near = gap.norm() - margin;
                if near > reach {
                    return None;
                }
                let lo = lo - Vector3::repeat(margin);
                let hi = hi + Vector3::repeat(margin);
                let camera_from_shape = camera_from_world * to_isometry(pose);
                let whole_image = near < slab_reach;
                let corners = box_corners(&camera_from_shape, &lo, &hi);
                let (u, v) = projected_box(model, &corners, whole_image)?;
                Some(Target {
                    half_extents: shape.as_cuboid().map_or(Vector::ZERO, |c| c.half_extents),
                    curved: shape.as_cuboid().is_none(),
                    inv_rotation,
                    axis_aligned: inv_rotation == Rot3::IDENTITY,
                    origin_local,
                    near: near.max(0.0) as f32,
                    u,
                    v,
                    corners: (!whole_image).then_some(corners),
                })
            })
            .collect();
        targets.sort_by(|a, b| a.near.total_cmp(&b.near));
        let columns = (0..model.width).map(|u| model.ray_in_camera(u, 0).x).collect();
        Self { targets, columns }
    }

    pub(crate) fn row<'a>(&self, v: u32, pipeline: QueryPipeline<'a>, rig: &Rig) -> RowTargets<'_, 'a> {
        let y = rig.model.ray_in_camera(0, v).y;
        let targets: Vec<(&Target, [u32; 2])> = self
            .targets
            .iter()
            .filter(|t| (t.v[0]..=t.v[1]).contains(&v))
            .filter_map(|t| {
                let Some(corners) = &t.corners else { return Some((t, t.u)) };
                let [first, last] = row_columns(&rig.model, corners, y)?;
                let (first, last) = (first.max(t.u[0]), last.min(t.u[1]));
                (first <= last).then_some((t, [first, last]))
            })
            .collect();
        let mut covered = vec![false; self.columns.len()];
        for &(_, [first, last]) in &targets {
            covered[first as usize..=last as usize].fill(true);
        }
        let mut rays = Vec::with_capacity(covered.len());
        for (columns, covered) in self.columns.chunks(Lanes::WIDTH).zip(covered.chunks(Lanes::WIDTH)) {
            if !covered.contains(&true) {
                rays.extend(covered.iter().map(|_| None));
                continue;
            }
            let lanes = Lanes::new(rig, columns, y);
            rays.extend(covered.iter().enumerate().map(|(l, &covered)| covered.then(|| lanes.ray(l))));
        }
        RowTargets { targets, pipeline, v, rays }
    }
}

/// The rays of up to [`Lanes::WIDTH`] neighbouring pixels of a row, one array
/// per quantity, computed lane by lane: the compiler runs two pixels at a time
/// through their square roots and divisions, which were about a fifth of the
/// camera's samples at 640 × 480 when taken one pixel at a time.
struct Lanes {
    dir: [[f32; Lanes::WIDTH]; 3],
    inv_dir: [[f32; Lanes::WIDTH]; 3],
    max: [f32; Lanes::WIDTH],
    length: [f64; Lanes::WIDTH],
}

impl Lanes {
    const WIDTH: usize = 16;

    /// The rays along the camera rays `(x, y, 1)` for each `x` of `columns`
    /// (at most [`Lanes::WIDTH`]): each exactly [`Lanes::ray_reference`]'s
    /// ([`unit_ray`], then cast to f32).
    #[inline]
    fn new(rig: &Rig, columns: &[f64], y: f64) -> Self {
        let rotation = rig.world_from_camera.rotation;
        let max_range = rig.model.max_range;
        let mut lanes = Self {
            dir: [[0.0; Self::WIDTH]; 3],
            inv_dir: [[0.0; Self::WIDTH]; 3],
            max: [0.0; Self::WIDTH],
            length: [0.0; Self::WIDTH],
        };
        for (l, &x) in columns.iter().enumerate().take(Self::WIDTH) {
            let (length, unit) = unit_ray(&rotation, x, y);
            for ((dir, inv_dir), unit) in lanes.dir.iter_mut().zip(&mut lanes.inv_dir).zip(unit) {
                dir[l] = unit as f32;
                inv_dir[l] = 1.0 / dir[l];
            }
            lanes.max[l] = (max_range * length) as f32;
            lanes.length[l] = length;
        }
        lanes
    }

    /// Lane `l`'s ray.
    #[inline]
    fn ray(&self, l: usize) -> RowRay {
        let at = |lane: &[[f32; Self::WIDTH]; 3]| Vector::new(lane[0][l], lane[1][l], lane[2][l]);
        RowRay { dir: at(&self.dir), inv_dir: at(&self.inv_dir), max: self.max[l], length: self.length[l] }
    }

    /// The ray along the camera ray `(x, y, 1)` as `World::cast_ray` takes
    /// it: [`Rig::ray_through`], normalised in f64, then cast to f32.
    #[cfg(test)]
    fn ray_reference(rig: &Rig, x: f64, y: f64) -> RowRay {
        let ray = rig.ray_through(Vector3::new(x, y, 1.0));
        let dir = to_glam(&ray.dir_in_world.normalize());
        RowRay { dir, inv_dir: Vector::ONE / dir, max: ray.max_distance as f32, length: ray.length }
    }
}

impl RowTargets<'_, '_> {
    /// The depth of the first hit through pixel `(u, self.v)` within the
    /// camera's maximum range, before the range limits and noise.
    pub(crate) fn depth(&self, rig: &Rig, u: u32) -> Option<f64> {
        let RowRay { dir, inv_dir, max, length: ray_length } = self.rays[u as usize]?;
        let mut best = max;
        for &(target, columns) in &self.targets {
            if target.near >= best {
                break;
            }
            if !(columns[0]..=columns[1]).contains(&u) {
                continue;
            }
            if target.curved {
                // Exactly `World::cast_ray`'s query.
                let ray = Ray::new(to_glam(&rig.origin_in_world.coords), dir);
                return self.pipeline.cast_ray(&ray, max, true).map(|(_, toi)| toi as f64 / ray_length);
            }
            let toi = if target.axis_aligned {
                cuboid_toi(target.half_extents, target.origin_local, dir, inv_dir, best)
            } else {
                let local = target.inv_rotation * dir;
                cuboid_toi(target.half_extents, target.origin_local, local, Vector::ONE / local, best)
            };
            if let Some(toi) = toi
                && toi < best
            {
                best = toi;
            }
        }
        (best < max).then(|| best as f64 / ray_length)
    }
}

/// The length of the camera ray `(x, y, 1)` and its world direction
/// normalised, as `rotation * ray` then `normalize` compute them in nalgebra:
/// the same operations in the same order (the norm as its `dot`, the rotation
/// as its unit quaternion's product with a vector, `t = 2 q×r` then
/// `t w + q×t + r`; Rust never fuses a multiply and an add), written on plain
/// numbers so that a loop over pixels runs two at a time.
#[inline]
fn unit_ray(rotation: &UnitQuaternion<f64>, x: f64, y: f64) -> (f64, [f64; 3]) {
    let q = rotation.quaternion().coords;
    let (qi, qj, qk, w) = (q.x, q.y, q.z, q.w);
    let z = 1.0;
    let length = (x * x + y * y + z * z).sqrt();
    let (tx, ty, tz) = ((qj * z - qk * y) * 2.0, (qk * x - qi * z) * 2.0, (qi * y - qj * x) * 2.0);
    let (cx, cy, cz) = (qj * tz - qk * ty, qk * tx - qi * tz, qi * ty - qj * tx);
    let (ox, oy, oz) = (tx * w + cx + x, ty * w + cy + y, tz * w + cz + z);
    let norm = (ox * ox + oy * oy + oz * oz).sqrt();
    (length, [ox / norm, oy / norm, oz / norm])
}

/// parry's `Cuboid::cast_local_ray` (solid) on the cuboid `-half ..= half`:
/// `Aabb::cast_local_ray`'s slab test, operation for operation, with the
/// direction's reciprocals `inv_dir` (`1.0 / dir`) taken by the caller, once
/// per pixel for every axis-aligned box.
#[inline]
fn cuboid_toi(half: Vector, origin: Vector, dir: Vector, inv_dir: Vector, max: f32) -> Option<f32> {
    let (mut tmin, mut tmax) = (0.0f32, max);
    for i in 0..3 {
        let (lo, hi, o) = (-half[i], half[i], origin[i]);
        if dir[i] == 0.0 {
            if o < lo || o > hi {
                return None;
            }
        } else {
            let (mut near, mut far) = ((lo - o) * inv_dir[i], (hi - o) * inv_dir[i]);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            tmin = tmin.max(near);
            tmax = tmax.min(far);
            if tmin > tmax {
                return None;
            }
        }
    }
    Some(tmin)
}

/// The inclusive pixel ranges that may see a box given in its own frame, or
/// `None` when no pixel ray can meet it.
///
/// The part of the box in front of the plane `z = NEAR_PLANE` is the convex hull
/// of its corners there and of its edges' crossings of that plane; its
/// projection bounds every pixel whose ray meets the box at a depth beyond the
/// plane. A box `near` the camera (within reach of the pixel rays' stretch before
/// the plane) covers the whole image, so that a ray that meets it nearer than
/// the plane is never missed.
fn projected_box(
    model: &sightline_core::PinholeCamera,
    corners: &[Point3<f64>; 8],
    near: bool,
) -> Option<([u32; 2], [u32; 2])> {
    let (w, h) = (model.width, model.height);
    if near {
        return Some(([0, w.saturating_sub(1)], [0, h.saturating_sub(1)]));
    }
    let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut add = |c: &Point3<f64>| {
        let (u, v) = (model.fx * c.x / c.z + model.cx, model.fy * c.y / c.z + model.cy);
        (u_lo, u_hi, v_lo, v_hi) = (u_lo.min(u), u_hi.max(u), v_lo.min(v), v_hi.max(v));
    };
    for c in corners.iter().filter(|c| c.z >= NEAR_PLANE) {
        add(c);
    }
    // The 12 edges join corners differing in one bit.
    for i in 0..8 {
        for bit in [1, 2, 4] {
            let (a, b) = (&corners[i], &corners[i | bit]);
            if i & bit == 0 && (a.z < NEAR_PLANE) != (b.z < NEAR_PLANE) {
                let s = (NEAR_PLANE - a.z) / (b.z - a.z);
                add(&Point3::new(a.x + s * (b.x - a.x), a.y + s * (b.y - a.y), NEAR_PLANE));
            }
        }
    }
    if u_lo > u_hi {
        // Every pixel ray has positive depth: a box wholly behind the plane is never met.
        return None;
    }
    Some((pixel_range(u_lo, u_hi, w)?, pixel_range(v_lo, v_hi, h)?))
}

/// The corners of the box `lo ..= hi` given in its own frame, in the camera
/// frame; corner `i` takes `hi` on axis `k` where bit `k` of `i` is set.
fn box_corners(camera_from_box: &Isometry3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> [Point3<f64>; 8] {
    std::array::from_fn(|i| {
        let pick = |bit: usize, axis: usize| if i & bit == 0 { lo[axis] } else { hi[axis] };
        camera_from_box * Point3::new(pick(1, 0), pick(2, 1), pick(4, 2))
    })
}

/// The inclusive pixel columns whose rays in the row with camera-ray slope `y`
/// may meet the box with these camera-frame `corners` (from [`box_corners`]),
/// or `None` when none can.
///
/// The row's rays `(x, y, 1)` span the plane `Y = y Z`. The rays meet the box
/// in front of the plane `z = NEAR_PLANE` only at points of its section by the
/// row's plane there: a convex polygon, over which the column's `x = X / Z` is
/// extreme at vertices. Those are where the row's plane crosses the box's edges
/// (kept when in front of the near plane), and the ends of the box's chord
/// along the line where the row's plane meets the near plane.
fn row_columns(
    model: &sightline_core::PinholeCamera,
    corners: &[Point3<f64>; 8],
    y: f64,
) -> Option<[u32; 2]> {
    let side = corners.map(|c| c.y - y * c.z);
    let (mut x_lo, mut x_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut add = |x: f64| (x_lo, x_hi) = (x_lo.min(x), x_hi.max(x));
    for i in 0..8 {
        if side[i] == 0.0 && corners[i].z >= NEAR_PLANE {
            add(corners[i].x / corners[i].z);
        }
        for bit in [1, 2, 4] {
            let j = i | bit;
            if i & bit == 0 && (side[i] < 0.0) != (side[j] < 0.0) {
                let s = side[i] / (side[i] - side[j]);
                let (a, b) = (&corners[i], &corners[j]);
                let z = a.z + s * (b.z - a.z);
                if z >= NEAR_PLANE {
                    add((a.x + s * (b.x - a.x)) / z);
                }
            }
        }
    }
    // The chord along the line (t, y·NEAR_PLANE, NEAR_PLANE): in the box's own
    // axes (edges 1, 2 and 4 from corner 0) it is a slab test.
    let origin = Point3::new(0.0, y * NEAR_PLANE, NEAR_PLANE);
    let (mut t_lo, mut t_hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for bit in [1, 2, 4] {
        let edge = corners[bit] - corners[0];
        let length2 = edge.norm_squared();
        // Along the edge's axis, the box spans 0 ..= 1 of the edge.
        let (at, rate) = ((origin - corners[0]).dot(&edge) / length2, edge.x / length2);
        if rate == 0.0 {
            if !(0.0..=1.0).contains(&at) {
                (t_lo, t_hi) = (f64::INFINITY, f64::NEG_INFINITY);
            }
        } else {
            let (t0, t1) = (-at / rate, (1.0 - at) / rate);
            (t_lo, t_hi) = (t_lo.max(t0.min(t1)), t_hi.min(t0.max(t1)));
        }
    }
    if t_lo <= t_hi {
        add(t_lo / NEAR_PLANE);
        add(t_hi / NEAR_PLANE);
    }
    if x_lo > x_hi {
        return None;
    }
    pixel_range(model.fx * x_lo + model.cx, model.fx * x_hi + model.cx, model.width)
}

/// The inclusive pixels `0 .. n` whose centres (pixel i's is at i + 0.5) lie
/// within `PIXEL_MARGIN` of the projected interval `lo ..= hi`, or `None`.
fn pixel_range(lo: f64, hi: f64, n: u32) -> Option<[u32; 2]> {
    let first = (lo - 0.5 - PIXEL_MARGIN).floor().max(0.0);
    let last = (hi - 0.5 + PIXEL_MARGIN).ceil().min(n as f64 - 1.0);
    (first <= last).then_some([first as u32, last as u32])
}

fn to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

fn to_isometry(pose: &Pose) -> Isometry3<f64> {
    let q = pose.rotation;
    let rotation =
        UnitQuaternion::new_normalize(Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64));
    Isometry3::from_parts(Translation3::from(to_na(pose.translation)), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use sightline_core::PinholeCamera;

    fn bits(ray: &RowRay) -> [u64; 8] {
        let [dx, dy, dz] = ray.dir.to_array().map(|c| c.to_bits() as u64);
        let [ix, iy, iz] = ray.inv_dir.to_array().map(|c| c.to_bits() as u64);
        [dx, dy, dz, ix, iy, iz, ray.max.to_bits() as u64, ray.length.to_bits()]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// Every lane, a full chunk or a row's last, partial one, from any
        /// pose and camera: the same bits as the per-pixel nalgebra path, and
        /// the same f64 direction before the cast to f32, including a ray
        /// along an axis (zero components, infinite reciprocals).
        #[test]
        fn lanes_equal_the_per_pixel_rays(
            axis in prop::array::uniform3(-1.0f64..1.0), angle in -4.0f64..4.0, level in any::<bool>(),
            eye in prop::array::uniform3(-5.0f64..5.0),
            width in 1u32..70, height in 1u32..50, hfov in 0.2f64..2.5, vfov in 0.2f64..2.0,
            max_range in 0.5f64..12.0, v in 0u32..50,
        ) {
            let axis = nalgebra::Unit::try_new(Vector3::from(axis), 1e-6).unwrap_or(Vector3::z_axis());
            // The identity's middle pixel (odd sizes) has a ray with zero components.
            let rotation = if level { UnitQuaternion::identity() } else { UnitQuaternion::from_axis_angle(&axis, angle) };
            let pose = Isometry3::from_parts(Translation3::from(Vector3::from(eye)), rotation);
            let model = PinholeCamera::from_fov(width, height, hfov, vfov, 0.3, max_range);
            let rig = Rig::new(&model, pose);
            let v = v.min(height - 1);
            let y = model.ray_in_camera(0, v).y;
            let columns: Vec<f64> = (0..width).map(|u| model.ray_in_camera(u, 0).x).collect();
            for (c, chunk) in columns.chunks(Lanes::WIDTH).enumerate() {
                let lanes = Lanes::new(&rig, chunk, y);
                for (l, &x) in chunk.iter().enumerate() {
                    let u = c * Lanes::WIDTH + l;
                    prop_assert_eq!(bits(&lanes.ray(l)), bits(&Lanes::ray_reference(&rig, x, y)), "pixel {}", u);
                    // Before the cast to f32 (which hides most differences of an f64 rounding).
                    let ray = Vector3::new(x, y, 1.0);
                    let reference = (ray.norm(), (rotation * ray).normalize());
                    let (length, unit) = unit_ray(&rotation, x, y);
                    prop_assert_eq!(length.to_bits(), reference.0.to_bits());
                    prop_assert_eq!(unit.map(f64::to_bits), reference.1.data.0[0].map(f64::to_bits), "pixel {}", u);
                }
            }
        }
    }
}
