//! The normal equations of the trajectory problem and their solve.
//!
//! Every cost touches one support state or two consecutive ones, so `JᵀJ` is
//! block tridiagonal with 6 × 6 blocks: a banded matrix of half-bandwidth 11.
//! It is factorised by the block form of the banded Cholesky, O(N · 6³).

use nalgebra::{Matrix6, Vector6};

/// A symmetric block-tridiagonal matrix (lower half stored) and a right-hand side.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct NormalEquations {
    /// `diagonal[i]` is block (i, i).
    pub(crate) diagonal: Vec<Matrix6<f64>>,
    /// `below[i]` is block (i + 1, i).
    pub(crate) below: Vec<Matrix6<f64>>,
    /// `Jᵀ r`, the gradient of the cost.
    pub(crate) gradient: Vec<Vector6<f64>>,
}

/// Raised when the damped system is not positive definite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct NotPositiveDefinite;

impl NormalEquations {
    pub(crate) fn zeros(states: usize) -> Self {
        Self {
            diagonal: vec![Matrix6::zeros(); states],
            below: vec![Matrix6::zeros(); states.saturating_sub(1)],
            gradient: vec![Vector6::zeros(); states],
        }
    }

    pub(crate) fn clear(&mut self) {
        self.diagonal.iter_mut().for_each(|m| m.fill(0.0));
        self.below.iter_mut().for_each(|m| m.fill(0.0));
        self.gradient.iter_mut().for_each(|v| v.fill(0.0));
    }

    /// Adds one residual row `r` whose Jacobian is `first` on state `i` and
    /// `second` on state `i + 1`.
    pub(crate) fn add_row(&mut self, r: f64, i: usize, first: &Vector6<f64>, second: Option<&Vector6<f64>>) {
        self.diagonal[i].ger(1.0, first, first, 1.0);
        self.gradient[i].axpy(r, first, 1.0);
        if let Some(second) = second {
            self.diagonal[i + 1].ger(1.0, second, second, 1.0);
            self.below[i].ger(1.0, second, first, 1.0);
            self.gradient[i + 1].axpy(r, second, 1.0);
        }
    }

    /// Solves `(JᵀJ + λ I) δ = −Jᵀ r` for the Levenberg–Marquardt step.
    pub(crate) fn solve_damped(&self, lambda: f64) -> Result<Vec<Vector6<f64>>, NotPositiveDefinite> {
        let n = self.diagonal.len();
        let damping = Matrix6::identity() * lambda;
        // Block Cholesky: L_i L_iᵀ = D_i − C_{i−1} C_{i−1}ᵀ, C_i = B_i L_i^{−T}.
        let mut lower: Vec<Matrix6<f64>> = Vec::with_capacity(n);
        let mut coupling: Vec<Matrix6<f64>> = Vec::with_capacity(n.saturating_sub(1));
        for i in 0..n {
            let mut d = self.diagonal[i] + damping;
            if i > 0 {
                let c: &Matrix6<f64> = &coupling[i - 1];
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
        let mut y: Vec<Vector6<f64>> = Vec::with_capacity(n);
        for i in 0..n {
            let mut b = -self.gradient[i];
            if i > 0 {
                b -= coupling[i - 1] * y[i - 1];
            }
            y.push(lower[i].solve_lower_triangular(&b).ok_or(NotPositiveDefinite)?);
        }
        // Backward: Lᵀ x = y.
        let mut x = vec![Vector6::zeros(); n];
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
        let mut m = nalgebra::DMatrix::zeros(6 * n, 6 * n);
        for i in 0..n {
            m.fixed_view_mut::<6, 6>(6 * i, 6 * i).copy_from(&self.diagonal[i]);
            if i + 1 < n {
                m.fixed_view_mut::<6, 6>(6 * (i + 1), 6 * i).copy_from(&self.below[i]);
                m.fixed_view_mut::<6, 6>(6 * i, 6 * (i + 1)).copy_from(&self.below[i].transpose());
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

    proptest! {
        #[test]
        fn banded_solve_matches_a_dense_cholesky(
            seeds in proptest::collection::vec(-1.0..1.0f64, 12 * 30),
            rows in 3usize..30,
            lambda in 1e-3..1e2f64,
        ) {
            let states = rows.max(2);
            let mut eq = NormalEquations::zeros(states);
            // Random rows coupling neighbours, like the planner's factors.
            for (k, chunk) in seeds.chunks(12).take(3 * states).enumerate() {
                let i = k % (states - 1);
                let a = Vector6::from_column_slice(&chunk[..6]);
                let b = Vector6::from_column_slice(&chunk[6..]);
                eq.add_row(chunk[0] - chunk[7], i, &a, if k % 3 == 0 { None } else { Some(&b) });
            }
            let step = eq.solve_damped(lambda).unwrap();
            let dense = eq.to_dense() + DMatrix::identity(6 * states, 6 * states) * lambda;
            let g = DVector::from_iterator(6 * states, eq.gradient.iter().flat_map(|v| v.iter().copied()));
            let reference = dense.cholesky().unwrap().solve(&(-g));
            let ours = DVector::from_iterator(6 * states, step.iter().flat_map(|v| v.iter().copied()));
            prop_assert!((ours - &reference).norm() <= 1e-8 * (1.0 + reference.norm()));
        }
    }

    #[test]
    fn indefinite_system_is_reported() {
        let mut eq = NormalEquations::zeros(3);
        eq.diagonal[1] = -Matrix6::identity();
        assert_eq!(eq.solve_damped(0.5), Err(NotPositiveDefinite));
    }
}
