//! The constant-velocity (white-noise-on-acceleration) Gaussian-process prior
//! of GPMP2. With Qc = qc·I every axis is independent and identical, so every
//! 6 × 6 matrix of the prior is a 2 × 2 matrix over (position, velocity)
//! applied to each of x, y and θ; these are the 2 × 2 matrices.

use nalgebra::Matrix2;

/// State transition over `tau` seconds: position += tau · velocity.
pub(crate) fn transition(tau: f64) -> Matrix2<f64> {
    Matrix2::new(1.0, tau, 0.0, 1.0)
}

/// Process noise accumulated over `tau` seconds for Qc = `qc`.
pub(crate) fn covariance(tau: f64, qc: f64) -> Matrix2<f64> {
    qc * Matrix2::new(tau.powi(3) / 3.0, tau.powi(2) / 2.0, tau.powi(2) / 2.0, tau)
}

/// The inverse of [`covariance`], in closed form.
pub(crate) fn information(tau: f64, qc: f64) -> Matrix2<f64> {
    Matrix2::new(12.0 / tau.powi(3), -6.0 / tau.powi(2), -6.0 / tau.powi(2), 4.0 / tau) / qc
}

/// The upper-triangular `R` with `Rᵀ R = information(tau, qc)`: it whitens the
/// prior's error so that the factor's cost is ½‖R e‖².
pub(crate) fn whitening(tau: f64, qc: f64) -> Matrix2<f64> {
    let info = information(tau, qc);
    let r00 = info[(0, 0)].sqrt();
    let r01 = info[(0, 1)] / r00;
    let r11 = (info[(1, 1)] - r01 * r01).sqrt();
    Matrix2::new(r00, r01, 0.0, r11)
}

/// The GP posterior mean at `tau` into an interval of length `dt` is
/// `x(tau) = Λ x_i + Ψ x_{i+1}` (per axis); Qc cancels out of both.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Interpolation {
    pub(crate) lambda: Matrix2<f64>,
    pub(crate) psi: Matrix2<f64>,
}

impl Interpolation {
    pub(crate) fn new(dt: f64, tau: f64) -> Self {
        let psi = covariance(tau, 1.0) * transition(dt - tau).transpose() * information(dt, 1.0);
        let lambda = transition(tau) - psi * transition(dt);
        Self { lambda, psi }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn information_and_whitening_invert_the_covariance() {
        for (tau, qc) in [(0.5, 0.1), (0.13, 2.0), (1.7, 0.01)] {
            let id = covariance(tau, qc) * information(tau, qc);
            assert!((id - Matrix2::identity()).norm() < 1e-9, "{id}");
            let r = whitening(tau, qc);
            assert!((r.transpose() * r - information(tau, qc)).norm() < 1e-9 * information(tau, qc).norm());
        }
    }

    #[test]
    fn interpolation_hits_the_ends_and_is_exact_for_constant_velocity() {
        let dt = 0.5;
        let start = Interpolation::new(dt, 0.0);
        assert!((start.lambda - Matrix2::identity()).norm() < 1e-12 && start.psi.norm() < 1e-12);
        let end = Interpolation::new(dt, dt);
        assert!(end.lambda.norm() < 1e-12 && (end.psi - Matrix2::identity()).norm() < 1e-12);
        // A constant-velocity motion is its own posterior mean.
        let (p0, v) = (0.3, -0.7);
        for tau in [0.1, 0.25, 0.4] {
            let at = Interpolation::new(dt, tau);
            let x =
                at.lambda * nalgebra::Vector2::new(p0, v) + at.psi * nalgebra::Vector2::new(p0 + v * dt, v);
            assert!((x[0] - (p0 + v * tau)).abs() < 1e-12 && (x[1] - v).abs() < 1e-12);
        }
    }
}
