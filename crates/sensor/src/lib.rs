//! `sightline-sensor`: the robot's raycast depth camera.
//!
//! It owns the simulated depth sensor on the head: its section of the scene
//! ([`SensorConfig`], checked by [`SensorConfig::validate`]), a pinhole model
//! built from its field of view and resolution ([`DepthCamera::model`]), the
//! capture of one [`DepthFrame`] from the world's current state (one ray per
//! pixel centre, cast into the simulator's obstacles), the valid range
//! (`min_range ..= max_range`, on depth along the optical axis), the optional
//! seeded noise model, the sensor rate ([`DepthCamera::is_due`]) and the
//! back-projection of a frame into world points ([`points_in_world`]).
//!
//! Conventions: depth is metres along the optical axis (z), row-major from the
//! top-left pixel. A pixel without a depth says why:
//! [`DepthImage::NOTHING_IN_RANGE`] (+∞) when the ray hit nothing up to
//! `max_range` (nothing at all: there is no floor collider, so rays towards the
//! floor return nothing; or its first hit lies beyond `max_range`), and
//! [`DepthImage::NO_RETURN`] (NaN) when its first hit was nearer than
//! `min_range` (which hides what lies behind it, as on a real sensor), the
//! noisy depth fell outside the range, or the pixel dropped out.
//! The robot never sees itself: its colliders are excluded exactly as by
//! [`World::cast_ray`].
//!
//! It does not integrate frames into a map (the mapping crate does) nor record
//! them (the viz crate does).
//!
//! The fast caster ([`DepthCamera::capture`]) runs in parallel over image rows
//! and casts each pixel only against the boxes whose section by its row's plane
//! of rays projects over it, nearest first, with the very ray-cuboid test the
//! world's query pipeline calls; a pixel that may see a cylinder goes through
//! the pipeline itself, and one that may see nothing is not cast (nor are its
//! noise draws computed: the stream jumps past them). So it agrees bit for bit
//! with the plain per-pixel loop of [`World::cast_ray`]
//! ([`DepthCamera::capture_reference`]), which the tests check.

mod cast;
mod config;
mod noise;

use std::ops::RangeInclusive;

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use sightline_core::{DepthFrame, DepthImage, PinholeCamera};
use sightline_sim::World;

pub use config::{DepthNoise, MAX_RESOLUTION, SensorConfig, SensorError};

use crate::noise::{PixelNoise, RowScratch};

/// The simulated depth camera at the robot's `head_rgbd_sensor_link`.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthCamera {
    model: PinholeCamera,
    rate_hz: Option<f64>,
    noise: Option<DepthNoise>,
    seed: u64,
}

impl DepthCamera {
    /// A camera after the scene's sensor settings (checked here, as by
    /// [`SensorConfig::validate`]); `seed` (the scene's) drives the noise.
    pub fn new(config: &SensorConfig, seed: u64) -> Result<Self, SensorError> {
        config.validate().map_err(SensorError::InvalidConfig)?;
        Ok(Self { model: config.camera_model(), rate_hz: config.rate_hz, noise: config.noise, seed })
    }

    pub fn model(&self) -> &PinholeCamera {
        &self.model
    }

    /// Whether a capture falls on `tick` of a loop running at `tick_hz`: every
    /// tick without a rate (or with a rate at or above the tick rate), else on
    /// tick 0 and on each tick that starts a new sensor period.
    pub fn is_due(&self, tick: u64, tick_hz: f64) -> bool {
        match self.rate_hz {
            Some(rate) if rate < tick_hz => {
                // The small bias keeps exact multiples (e.g. 10 Hz in a 30 Hz loop) from rounding down.
                let period = |k: u64| (k as f64 * rate / tick_hz + 1e-9).floor();
                tick == 0 || period(tick) > period(tick - 1)
            }
            _ => true,
        }
    }

    /// One depth frame of the world as it is now: the fast, parallel caster.
    pub fn capture(&self, world: &World) -> DepthFrame {
        let rig = Rig::new(&self.model, world.world_from_camera());
        let pipeline = world.query_pipeline();
        let scene = cast::FrameTargets::new(&pipeline, &rig);
        let noisy = |noise: &mut PixelNoise, hits: &_, range: &_, kept: &mut _, scratch: &mut _| {
            noise.apply_row(hits, range, kept, scratch)
        };
        self.render(world, &rig, noisy, |v| {
            let row = scene.row(v, world.query_pipeline(), &rig);
            move |u| row.depth(&rig, u)
        })
    }

    /// The same frame from a plain per-pixel loop of [`World::cast_ray`], its
    /// noise from libm's logarithm and cosine: the reference the fast caster
    /// is tested against.
    pub fn capture_reference(&self, world: &World) -> DepthFrame {
        let rig = Rig::new(&self.model, world.world_from_camera());
        let noisy = |noise: &mut PixelNoise, hits: &_, range: &_, kept: &mut _, _: &mut _| {
            noise.apply_row_reference(hits, range, kept)
        };
        self.render(world, &rig, noisy, |v| {
            let rig = &rig;
            move |u| {
                let ray = rig.ray(u, v);
                world
                    .cast_ray(&rig.origin_in_world, &ray.dir_in_world, ray.max_distance)
                    .map(|hit| hit.distance / ray.length)
            }
        })
    }

    /// Fills the image row by row in parallel; `row(v)` gives the raw depth
    /// (before range limits and noise) of each pixel `u` of row `v`, and
    /// `noisy` what each pixel of a row stores under the noise.
    fn render<N, R, P>(&self, world: &World, rig: &Rig, noisy: N, row: R) -> DepthFrame
    where
        N: Fn(&mut PixelNoise, &[Option<f64>], &RangeInclusive<f64>, &mut [Option<f32>], &mut RowScratch)
            + Sync,
        R: Fn(u32) -> P + Sync,
        P: FnMut(u32) -> Option<f64>,
    {
        let (width, height) = (self.model.width, self.model.height);
        let range = self.model.min_range..=self.model.max_range;
        let tick = world.tick();
        let mut depth = vec![DepthImage::NO_RETURN; width as usize * height as usize];
        depth.par_chunks_mut(width.max(1) as usize).enumerate().for_each_init(
            || (Vec::new(), Vec::new(), RowScratch::default()),
            |(hits, kept, scratch), (v, pixels)| {
                let v = v as u32;
                let mut raw = row(v);
                hits.clear();
                hits.extend((0..width).map(&mut raw));
                // The depth each pixel stores if its return is kept and in range.
                kept.resize(hits.len(), None);
                match self.noise {
                    Some(params) => {
                        noisy(&mut PixelNoise::new(params, self.seed, tick, v), hits, &range, kept, scratch)
                    }
                    None => {
                        for (kept, hit) in kept.iter_mut().zip(hits.iter()) {
                            *kept = hit.and_then(|d| noise::stored(d, &range));
                        }
                    }
                }
                for ((pixel, &kept), &hit) in pixels.iter_mut().zip(kept.iter()).zip(hits.iter()) {
                    *pixel = match (kept, hit) {
                        (Some(d), _) => d,
                        (_, None) => DepthImage::NOTHING_IN_RANGE,
                        (_, Some(hit)) if hit > self.model.max_range => DepthImage::NOTHING_IN_RANGE,
                        _ => DepthImage::NO_RETURN,
                    };
                }
            },
        );
        DepthFrame {
            tick,
            world_from_camera: rig.world_from_camera,
            camera: self.model,
            image: DepthImage { width, height, depth },
        }
    }
}

/// The camera's pose for one frame, and the ray through each pixel.
#[derive(Debug, Clone, Copy)]
struct Rig {
    model: PinholeCamera,
    world_from_camera: Isometry3<f64>,
    origin_in_world: Point3<f64>,
}

/// The ray through one pixel centre.
#[derive(Debug, Clone, Copy)]
struct PixelRay {
    /// Not normalised: the camera ray scaled to z = 1, in the world frame.
    dir_in_world: Vector3<f64>,
    /// Its length: the distance along the ray per metre of depth.
    length: f64,
    /// The distance along the ray at which the depth reaches `max_range`.
    max_distance: f64,
}

impl Rig {
    fn new(model: &PinholeCamera, world_from_camera: Isometry3<f64>) -> Self {
        let origin_in_world = Point3::from(world_from_camera.translation.vector);
        Self { model: *model, world_from_camera, origin_in_world }
    }

    fn ray(&self, u: u32, v: u32) -> PixelRay {
        self.ray_through(self.model.ray_in_camera(u, v))
    }

    /// The ray along `ray_in_camera`, a camera ray scaled to z = 1.
    #[inline]
    fn ray_through(&self, ray_in_camera: Vector3<f64>) -> PixelRay {
        let length = ray_in_camera.norm();
        PixelRay {
            dir_in_world: self.world_from_camera.rotation * ray_in_camera,
            length,
            max_distance: self.model.max_range * length,
        }
    }
}

/// The back-projection of pixel `(u, v)` at `depth` into the camera frame.
pub fn point_in_camera(camera: &PinholeCamera, u: u32, v: u32, depth: f64) -> Point3<f64> {
    Point3::from(camera.ray_in_camera(u, v) * depth)
}

/// The world points of every pixel with a return, row-major.
pub fn points_in_world(frame: &DepthFrame) -> Vec<Point3<f64>> {
    let image = &frame.image;
    (0..image.height)
        .flat_map(|v| (0..image.width).map(move |u| (u, v)))
        .filter_map(|(u, v)| {
            let d = image.get(u, v);
            d.is_finite().then(|| frame.world_from_camera * point_in_camera(&frame.camera, u, v, d as f64))
        })
        .collect()
}
