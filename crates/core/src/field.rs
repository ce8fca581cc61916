//! One bad configuration value: which field, and what is wrong with it. Every
//! crate that owns a section of the scene validates it into a [`FieldError`]
//! named relative to that section; whoever holds the section prefixes the path
//! ([`FieldError::within`]), so a user reads `planner.body_spheres[2].radius`.

use std::fmt::Display;

/// A configuration value out of its valid range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} {problem}")]
pub struct FieldError {
    /// The field's path, e.g. `view_range_m`, `body_spheres[2].radius`, `start.x`.
    pub field: String,
    /// What is wrong, with the bad value: `must be positive and finite, got -1`.
    pub problem: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self { field: field.into(), problem: problem.into() }
    }

    /// The same error seen from the enclosing section or list: `radius` within
    /// `body_spheres[2]` is `body_spheres[2].radius`, `[1]` within `origin` is `origin[1]`.
    pub fn within(mut self, prefix: impl Display) -> Self {
        self.field = if self.field.is_empty() {
            prefix.to_string()
        } else if self.field.starts_with('[') {
            format!("{prefix}{}", self.field)
        } else {
            format!("{prefix}.{}", self.field)
        };
        self
    }
}

/// `value` is finite and greater than zero.
pub fn positive(field: &str, value: f64) -> Result<(), FieldError> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be positive and finite, got {value}")))
    }
}

/// `value` is finite and at least zero.
pub fn non_negative(field: &str, value: f64) -> Result<(), FieldError> {
    if value >= 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be finite and ≥ 0, got {value}")))
    }
}

/// `value` is finite.
pub fn finite(field: &str, value: f64) -> Result<(), FieldError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be finite, got {value}")))
    }
}

/// `value` lies in `lo ..= hi` (so it is not NaN).
pub fn within(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), FieldError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be between {lo} and {hi}, got {value}")))
    }
}

/// `value` is positive, finite and at most `max`: for sizes and rates whose
/// absurd values would make an episode allocate or loop without bound.
pub fn positive_at_most(field: &str, value: f64, max: f64) -> Result<(), FieldError> {
    positive(field, value)?;
    if value <= max {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be at most {max}, got {value}")))
    }
}

/// Every element of `values` is finite, named `field[i]`.
pub fn all_finite(field: &str, values: &[f64]) -> Result<(), FieldError> {
    values.iter().enumerate().try_for_each(|(i, &v)| finite(&format!("{field}[{i}]"), v))
}

/// A closed interval `[lo, hi]` of finite values with `lo ≤ hi` (or `lo < hi` when `strict`).
pub fn interval(field: &str, range: [f64; 2], strict: bool) -> Result<(), FieldError> {
    all_finite(field, &range)?;
    let ordered = if strict { range[0] < range[1] } else { range[0] <= range[1] };
    if ordered {
        Ok(())
    } else {
        let relation = if strict { "below" } else { "at most" };
        Err(FieldError::new(
            field,
            format!("must have its lower end {relation} its upper end, got ({}, {})", range[0], range[1]),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_compose_from_the_inside_out() {
        let err = FieldError::new("radius", "must be positive and finite, got -1").within("[2]");
        let err = err.within("body_spheres").within("planner");
        assert_eq!(err.field, "planner.body_spheres[2].radius");
        assert_eq!(err.to_string(), "planner.body_spheres[2].radius must be positive and finite, got -1");
    }

    #[test]
    fn checks_reject_nan_infinities_and_out_of_range_values() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0, 0.0] {
            assert!(positive("x", bad).is_err(), "{bad}");
        }
        assert!(non_negative("x", 0.0).is_ok() && non_negative("x", -0.0).is_ok());
        assert!(non_negative("x", f64::NAN).is_err());
        assert!(positive_at_most("x", 1e12, 1e3).unwrap_err().problem.contains("at most 1000"));
        assert!(within("x", f64::NAN, 0.0, 1.0).is_err());
        assert_eq!(all_finite("origin", &[0.0, f64::NAN, 1.0]).unwrap_err().field, "origin[1]");
        assert!(interval("r", [1.0, 1.0], false).is_ok() && interval("r", [1.0, 1.0], true).is_err());
    }
}
