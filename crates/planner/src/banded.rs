//! The normal equations of the trajectory problem and their solve.
//!
//! Every cost touches one support state or two consecutive ones, so `JᵀJ` is
//! block tridiagonal with S × S blocks, S the size of a support state (6 for
//! the base's pose and velocity, 16 for the whole body's 8 joints): a banded
//! matrix of half-bandwidth 2S − 1. It is factorised by the block form of the
//! banded Cholesky, O(N · S³).

use nalgebra::{SMatrix, SVector};

/// A symmetric block-tridiagonal matrix (lower half stored) and a right-hand
/// side, over support states of `S` values.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct NormalEquations<const S: usize = 6> {
    /// `diagonal[i]` is block (i, i).
    pub(crate) diagonal: Vec<SMatrix<f64, S, S>>,
    /// `below[i]` is block (i + 1, i).
    pub(crate) below: Vec<SMatrix<f64, S, S>>,
    /// `Jᵀ r`, the gradient of the cost.
    pub(crate) gradient: Vec<SVector<f64, S>>,
}

/// Raised when the damped system is not positive definite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct NotPositiveDefinite;

impl<const S: usize> NormalEquations<S> {
    pub(crate) fn zeros(states: usize) -> Self {
        Self {
            diagonal: vec![SMatrix::zeros(); states],
            below: vec![SMatrix::zeros(); states.saturating_sub(1)],
            gradient: vec![SVector::zeros(); states],
        }
    }

    pub(crate) fn clear(&mut self) {
        self.diagonal.iter_mut().for_each(|m| m.fill(0.0));
        self.below.iter_mut().for_each(|m| m.fill(0.0));
        self.gradient.iter_mut().for_each(|v| v.fill(0.0));
    }

    /// Adds one residual row `r` whose Jacobian is `first` on state `i` and
    /// `second` on state `i + 1`.
    pub(crate) fn add_row(
        &mut self,
        r: f64,
        i: usize,
        first: &SVector<f64, S>,
        second: Option<&SVector<f64, S>>,
    ) {
        self.diagonal[i].ger(1.0, first, first, 1.0);
        self.gradient[i].axpy(r, first, 1.0);
        if let Some(second) = second {
            self.diagonal[i + 1].ger(1.0, second, second, 1.0);
            self.below[i].ger(1.0, second, first, 1.0);
            self.gradient[i + 1].axpy(r, second, 1.0);
        }
    }

    /// Solves `(JᵀJ + λ I) δ = −Jᵀ r` for the Levenberg–Marquardt step.
    pub(crate) fn solve_damped(&self, lambda: f64) -> Result<Vec<SVector<f64, S>>, NotPositiveDefinite> {
        let n = self.diagonal.len();
        let damping = SMatrix::<f64, S, S>::identity() * lambda;
        // Block Cholesky: L_i L_iᵀ = D_i − C_{i−1} C_{i−1}ᵀ, C_i = B_i L_i^{−T}.
        let mut lower: Vec<SMatrix<f64, S, S>> = Vec::with_capacity(n);
        let mut coupling: Vec<SMatrix<f64, S, S>> = Vec::with_capacity(n.saturating_sub(1));
        for i in 0..n {
            let mut d = self.diagonal[i] + damping;
            if i > 0 {
                let c: &SMatrix<f64, S, S> = &coupling[i - 1];
                d -= c * c.transpose();
            }
            let l = d.cholesky().ok_or(NotPositiveDefinite)?.l();
            if i + 1 < n {
                // C_iᵀ = L_i⁻¹ B_iᵀ.
                let ct = l.solve_lower_triangular(&self.below[i].transpose()).ok_or(NotPositiveDefinite)?;
                coupling.push(ct.transpose());
            }
            lower.push(l);
        }
        // Forward: L y = −g.
        let mut y: Vec<SVector<f64, S>> = Vec::with_capacity(n);
        for i in 0..n {
            let mut b = -self.gradient[i];
            if i > 0 {
                b -= coupling[i - 1] * y[i - 1];
            }
            y.push(lower[i].solve_lower_triangular(&b).ok_or(NotPositiveDefinite)?);
        }
        // Backward: Lᵀ x = y.
        let mut x = vec![SVector::zeros(); n];
        for i in (0..n).rev() {
            let mut b = y[i];
            if i + 1 < n {
                b -= coupling[i].transpose() * x[i + 1];
            }
            x[i] = lower[i].tr_solve_lower_triangular(&b).ok_or(NotPositiveDefinite)?;
        }
        Ok(x)
    }

    /// The full matrix, for tests against a dense solve.
    #[cfg(test)]
    pub(crate) fn to_dense(&self) -> nalgebra::DMatrix<f64> {
        let n = self.diagonal.len();
        let mut m = nalgebra::DMatrix::zeros(S * n, S * n);
        for i in 0..n {
            m.fixed_view_mut::<S, S>(S * i, S * i).copy_from(&self.diagonal[i]);
            if i + 1 < n {
                m.fixed_view_mut::<S, S>(S * (i + 1), S * i).copy_from(&self.below[i]);
                m.fixed_view_mut::<S, S>(S * i, S * (i + 1)).copy_from(&self.below[i].transpose());
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// Random rows coupling neighbours, like the planner's factors, on
    /// `states` support states of `S` values; the banded step against a dense Cholesky.
    fn banded_against_dense<const S: usize>(
        seeds: &[f64],
        states: usize,
        lambda: f64,
    ) -> Result<(), TestCaseError> {
        let mut eq = NormalEquations::<S>::zeros(states);
        for (k, chunk) in seeds.chunks(2 * S).take(3 * states).enumerate() {
            let i = k % (states - 1);
            let a = SVector::<f64, S>::from_column_slice(&chunk[..S]);
            let b = SVector::<f64, S>::from_column_slice(&chunk[S..]);
            eq.add_row(chunk[0] - chunk[S + 1], i, &a, if k % 3 == 0 { None } else { Some(&b) });
        }
        let step = eq.solve_damped(lambda).unwrap();
        let dense = eq.to_dense() + DMatrix::identity(S * states, S * states) * lambda;
        let g = DVector::from_iterator(S * states, eq.gradient.iter().flat_map(|v| v.iter().copied()));
        let reference = dense.cholesky().unwrap().solve(&(-g));
        let ours = DVector::from_iterator(S * states, step.iter().flat_map(|v| v.iter().copied()));
        prop_assert!((ours - &reference).norm() <= 1e-8 * (1.0 + reference.norm()));
        Ok(())
    }

    proptest! {
        #[test]
        fn banded_solve_matches_a_dense_cholesky(
            seeds in proptest::collection::vec(-1.0..1.0f64, 32 * 90),
            states in 2usize..30,
            lambda in 1e-3..1e2f64,
        ) {
            // The base's states (pose and velocity of x, y, θ) and the whole body's (8 joints).
            banded_against_dense::<6>(&seeds, states, lambda)?;
            banded_against_dense::<16>(&seeds, states, lambda)?;
        }
    }

    #[test]
    fn indefinite_system_is_reported() {
        let mut eq = NormalEquations::<6>::zeros(3);
        eq.diagonal[1] = -SMatrix::identity();
        assert_eq!(eq.solve_damped(0.5), Err(NotPositiveDefinite));
    }
}
