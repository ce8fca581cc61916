//! The depth camera's section of a scene and its validation.

use serde::{Deserialize, Serialize};
use sightline_core::PinholeCamera;
use sightline_core::field::{self, FieldError};

/// Largest image width or height (pixels): beyond any depth sensor, and a
/// frame stays a few tens of megabytes.
pub const MAX_RESOLUTION: u32 = 4096;

/// Why a sensor cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    #[error("invalid sensor configuration")]
    InvalidConfig(#[from] FieldError),
}

/// Optional depth noise of a structured-light sensor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthNoise {
    /// Standard deviation of the depth error per squared metre of depth: σ(d) = k·d².
    pub sigma_per_m2: f64,
    /// Probability that a pixel returns nothing.
    #[serde(default)]
    pub dropout: f64,
}

/// The head's depth camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f64,
    /// Vertical field of view (degrees).
    pub vfov_deg: f64,
    /// Returns nearer than this are dropped (m).
    pub min_range: f64,
    /// Returns farther than this are dropped (m).
    pub max_range: f64,
    /// Captures per second; every tick when absent.
    pub rate_hz: Option<f64>,
    pub noise: Option<DepthNoise>,
    /// Record every n-th capture's depth image.
    pub record_every: u32,
}

impl Default for SensorConfig {
    fn default() -> Self {
        // ASUS Xtion field of view (paper); 0.8–7.0 m as the reference code's map insertion.
        Self {
            width: 160,
            height: 120,
            hfov_deg: 58.0,
            vfov_deg: 45.0,
            min_range: 0.8,
            max_range: 7.0,
            rate_hz: None,
            noise: None,
            record_every: 3,
        }
    }
}

impl SensorConfig {
    /// A resolution of 1 to [`MAX_RESOLUTION`] pixels a side, fields of view in
    /// (0°, 180°), `0 ≤ min_range < max_range` finite, a positive rate, noise
    /// with a finite σ ≥ 0 and a dropout probability, `record_every ≥ 1`.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (n, name) in [(self.width, "width"), (self.height, "height")] {
            if !(1..=MAX_RESOLUTION).contains(&n) {
                return Err(FieldError::new(
                    name,
                    format!("must be between 1 and {MAX_RESOLUTION} pixels, got {n}"),
                ));
            }
        }
        for (fov, name) in [(self.hfov_deg, "hfov_deg"), (self.vfov_deg, "vfov_deg")] {
            if !(fov > 0.0 && fov < 180.0) {
                return Err(FieldError::new(name, format!("must be between 0 and 180 degrees, got {fov}")));
            }
        }
        // The frustum needs the model's own angles strictly inside (0, π), which rounding can spoil at the ends.
        let model = self.camera_model();
        let open = |a: f64| a > 0.0 && a < std::f64::consts::PI;
        for (angle, fov, name) in
            [(model.hfov(), self.hfov_deg, "hfov_deg"), (model.vfov(), self.vfov_deg, "vfov_deg")]
        {
            if !open(angle) {
                return Err(FieldError::new(name, format!("{fov} is too close to 0 or 180 degrees")));
            }
        }
        field::non_negative("min_range", self.min_range)?;
        field::positive("max_range", self.max_range)?;
        if self.max_range <= self.min_range {
            return Err(FieldError::new(
                "max_range",
                format!("must exceed min_range = {}, got {}", self.min_range, self.max_range),
            ));
        }
        if let Some(rate) = self.rate_hz {
            field::positive("rate_hz", rate)?;
        }
        if let Some(noise) = &self.noise {
            field::non_negative("noise.sigma_per_m2", noise.sigma_per_m2)?;
            field::within("noise.dropout", noise.dropout, 0.0, 1.0)?;
        }
        if self.record_every == 0 {
            return Err(FieldError::new("record_every", "must be at least 1, got 0"));
        }
        Ok(())
    }

    /// The pinhole model of this resolution and field of view.
    pub fn camera_model(&self) -> PinholeCamera {
        PinholeCamera::from_fov(
            self.width,
            self.height,
            self.hfov_deg.to_radians(),
            self.vfov_deg.to_radians(),
            self.min_range,
            self.max_range,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(config: SensorConfig) -> String {
        config.validate().expect_err("a bad value").field
    }

    #[test]
    fn the_default_is_valid_and_bad_values_are_named() {
        let d = SensorConfig::default();
        assert_eq!(d.validate(), Ok(()));
        assert_eq!(field_of(SensorConfig { width: 0, ..d }), "width");
        assert_eq!(field_of(SensorConfig { height: 4_000_000, ..d }), "height");
        assert_eq!(field_of(SensorConfig { hfov_deg: 180.0, ..d }), "hfov_deg");
        assert_eq!(field_of(SensorConfig { vfov_deg: 1e-320, ..d }), "vfov_deg");
        assert_eq!(field_of(SensorConfig { min_range: f64::NAN, ..d }), "min_range");
        assert_eq!(field_of(SensorConfig { max_range: 0.5, ..d }), "max_range");
        assert_eq!(field_of(SensorConfig { max_range: f64::INFINITY, ..d }), "max_range");
        assert_eq!(field_of(SensorConfig { rate_hz: Some(0.0), ..d }), "rate_hz");
        let noise = |sigma_per_m2, dropout| Some(DepthNoise { sigma_per_m2, dropout });
        assert_eq!(field_of(SensorConfig { noise: noise(f64::INFINITY, 0.0), ..d }), "noise.sigma_per_m2");
        assert_eq!(field_of(SensorConfig { noise: noise(0.0, 1.5), ..d }), "noise.dropout");
        assert_eq!(field_of(SensorConfig { record_every: 0, ..d }), "record_every");
    }
}
