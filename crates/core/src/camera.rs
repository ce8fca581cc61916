//! The pinhole depth camera model and the depth image: plain data shared by
//! the sensor (which fills images) and the mapping (which integrates them).

use nalgebra::{Isometry3, Vector3};

/// A pinhole camera in the optical convention: z forward, x right, y down;
/// pixel (u, v) has its centre at (u + 0.5, v + 0.5), u to the right, v down.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    pub width: u32,
    pub height: u32,
    /// Focal lengths in pixels.
    pub fx: f64,
    pub fy: f64,
    /// Principal point in pixels.
    pub cx: f64,
    pub cy: f64,
    pub min_range: f64,
    pub max_range: f64,
}

impl PinholeCamera {
    /// A camera whose image spans exactly `hfov` × `vfov` (radians).
    pub fn from_fov(width: u32, height: u32, hfov: f64, vfov: f64, min_range: f64, max_range: f64) -> Self {
        Self {
            width,
            height,
            fx: width as f64 / 2.0 / (hfov / 2.0).tan(),
            fy: height as f64 / 2.0 / (vfov / 2.0).tan(),
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            min_range,
            max_range,
        }
    }

    pub fn hfov(&self) -> f64 {
        2.0 * (self.cx / self.fx).atan()
    }

    pub fn vfov(&self) -> f64 {
        2.0 * (self.cy / self.fy).atan()
    }

    /// The direction through a pixel's centre, in the camera frame, scaled so that z = 1.
    pub fn ray_in_camera(&self, u: u32, v: u32) -> Vector3<f64> {
        Vector3::new((u as f64 + 0.5 - self.cx) / self.fx, (v as f64 + 0.5 - self.cy) / self.fy, 1.0)
    }
}

/// One depth frame: metres along the optical axis (z), row-major from the top-left pixel.
/// A pixel without a depth is one of two kinds, which a map must not confuse:
/// [`DepthImage::NOTHING_IN_RANGE`] (+∞: the ray met nothing up to the camera's
/// `max_range`, so its whole ray is known free) and [`DepthImage::NO_RETURN`]
/// (NaN: the first thing it met was too near to measure, or the pixel dropped
/// out, so nothing is known along it, least of all behind what was too near).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub depth: Vec<f32>,
}

impl DepthImage {
    /// The ray met nothing within the camera's range.
    pub const NOTHING_IN_RANGE: f32 = f32::INFINITY;
    /// No measurement: too near (below `min_range`) or dropped out.
    pub const NO_RETURN: f32 = f32::NAN;

    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.depth[(v * self.width + u) as usize]
    }

    /// Number of pixels with a return.
    pub fn valid_count(&self) -> usize {
        self.depth.iter().filter(|d| d.is_finite()).count()
    }
}

/// A depth image with the pose it was taken from.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    pub tick: u64,
    pub world_from_camera: Isometry3<f64>,
    pub camera: PinholeCamera,
    pub image: DepthImage,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fov_round_trips_and_edge_rays_span_it() {
        let cam = PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0);
        assert!((cam.hfov() - 58f64.to_radians()).abs() < 1e-12);
        assert!((cam.vfov() - 45f64.to_radians()).abs() < 1e-12);
        let right = cam.ray_in_camera(159, 60);
        assert!(right.x > 0.0 && right.x < (29f64).to_radians().tan());
        let top = cam.ray_in_camera(80, 0);
        assert!(top.y < 0.0, "v = 0 is the top row, y down");
    }
}
