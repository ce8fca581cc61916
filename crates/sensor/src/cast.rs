//! The fast caster: a per-frame candidate list instead of a BVH walk per ray.
//!
//! Each obstacle's local bounding box is projected into the image once per
//! frame; a pixel is cast only against the obstacles whose projected box
//! (widened by a pixel) contains it, nearest box first, stopping as soon as the
//! next box cannot be nearer than the hit so far. Each test is the cuboid's own
//! parry ray cast on the ray in the cuboid's frame, computed with the same
//! operations as parry's `RayCast::cast_ray`, so a hit has exactly the distance
//! the world's query pipeline reports. A pixel that may see any other shape (a
//! cylinder: parry casts it with GJK, whose f32 hits can stray millimetres off
//! the surface, and the BVH's leaf boxes decide which of those strays count)
//! is cast through the world's query pipeline itself, as the reference does.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::glamx::Rot3;
use rapier3d::math::{Pose, Vector};
use rapier3d::parry::query::Ray;
use rapier3d::parry::shape::Shape;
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
struct Target<'a> {
    shape: &'a dyn Shape,
    /// Not a cuboid: the pixels that may see it go through the query pipeline.
    curved: bool,
    /// parry's `pose.rotation.inverse()`, taken once.
    inv_rotation: Rot3,
    /// parry's `pose.inverse_transform_point(origin)`, taken once.
    origin_local: Vector,
    /// A lower bound of the distance from the camera to the shape (m).
    near: f32,
    /// Inclusive pixel ranges that may see the shape.
    u: [u32; 2],
    v: [u32; 2],
}

impl std::fmt::Debug for Target<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Target").field("near", &self.near).field("u", &self.u).field("v", &self.v).finish()
    }
}

/// The obstacles of one frame, nearest first.
#[derive(Debug)]
pub(crate) struct FrameTargets<'a> {
    targets: Vec<Target<'a>>,
    /// The camera ray's x of each pixel column, computed once per frame.
    columns: Vec<f64>,
}

/// The obstacles one image row may see, nearest first, and the world's query
/// pipeline (not `Sync`: one per row).
pub(crate) struct RowTargets<'s, 'a> {
    targets: Vec<&'s Target<'a>>,
    pipeline: QueryPipeline<'a>,
    v: u32,
    /// The camera ray's x of each pixel column and y of this row (`PinholeCamera::ray_in_camera`).
    columns: &'s [f64],
    y: f64,
}

impl std::fmt::Debug for RowTargets<'_, '_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RowTargets")
            .field("targets", &self.targets)
            .field("v", &self.v)
            .finish_non_exhaustive()
    }
}

impl<'a> FrameTargets<'a> {
    pub(crate) fn new(pipeline: &QueryPipeline<'a>, rig: &Rig) -> Self {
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
        let mut targets: Vec<Target<'a>> = colliders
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
                let (u, v) = projected_box(model, &camera_from_shape, &lo, &hi, near < slab_reach)?;
                Some(Target {
                    shape,
                    curved: shape.as_cuboid().is_none(),
                    inv_rotation,
                    origin_local,
                    near: near.max(0.0) as f32,
                    u,
                    v,
                })
            })
            .collect();
        targets.sort_by(|a, b| a.near.total_cmp(&b.near));
        let columns = (0..model.width).map(|u| model.ray_in_camera(u, 0).x).collect();
        Self { targets, columns }
    }

    pub(crate) fn row(&self, v: u32, pipeline: QueryPipeline<'a>, rig: &Rig) -> RowTargets<'_, 'a> {
        let targets = self.targets.iter().filter(|t| (t.v[0]..=t.v[1]).contains(&v)).collect();
        RowTargets { targets, pipeline, v, columns: &self.columns, y: rig.model.ray_in_camera(0, v).y }
    }
}

impl RowTargets<'_, '_> {
    /// The depth of the first hit through pixel `(u, self.v)` within the
    /// camera's maximum range, before the range limits and noise.
    pub(crate) fn depth(&self, rig: &Rig, u: u32) -> Option<f64> {
        // `rig.ray(u, v)`, with the divisions of the pixel's ray taken once per column and row.
        let ray = rig.ray_through(Vector3::new(self.columns[u as usize], self.y, 1.0));
        // As `World::cast_ray` does: normalise in f64, then cast in f32.
        let dir = to_glam(&ray.dir_in_world.normalize());
        let max = ray.max_distance as f32;
        let ray_length = ray.length;
        let mut best = max;
        for target in &self.targets {
            if target.near >= best {
                break;
            }
            if !(target.u[0]..=target.u[1]).contains(&u) {
                continue;
            }
            if target.curved {
                // Exactly `World::cast_ray`'s query.
                let ray = Ray::new(to_glam(&rig.origin_in_world.coords), dir);
                return self.pipeline.cast_ray(&ray, max, true).map(|(_, toi)| toi as f64 / ray_length);
            }
            let local = Ray::new(target.origin_local, target.inv_rotation * dir);
            if let Some(toi) = target.shape.cast_local_ray(&local, best, true)
                && toi < best
            {
                best = toi;
            }
        }
        (best < max).then(|| best as f64 / ray_length)
    }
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
    camera_from_box: &Isometry3<f64>,
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
    near: bool,
) -> Option<([u32; 2], [u32; 2])> {
    let (w, h) = (model.width, model.height);
    if near {
        return Some(([0, w.saturating_sub(1)], [0, h.saturating_sub(1)]));
    }
    let corners: [Point3<f64>; 8] = std::array::from_fn(|i| {
        let pick = |bit: usize, axis: usize| if i & bit == 0 { lo[axis] } else { hi[axis] };
        camera_from_box * Point3::new(pick(1, 0), pick(2, 1), pick(4, 2))
    });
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
    // Pixel i's centre is at i + 0.5.
    let range = |lo: f64, hi: f64, n: u32| -> Option<[u32; 2]> {
        let first = (lo - 0.5 - PIXEL_MARGIN).floor().max(0.0);
        let last = (hi - 0.5 + PIXEL_MARGIN).ceil().min(n as f64 - 1.0);
        (first <= last).then_some([first as u32, last as u32])
    };
    Some((range(u_lo, u_hi, w)?, range(v_lo, v_hi, h)?))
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
