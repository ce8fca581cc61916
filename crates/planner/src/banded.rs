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
    ///
    /// The whole body's rows visit their nonzero entries only (most rows,
    /// the GP prior's and the hinges', have one to four of 16): a zero entry
    /// would add `+0` to each sum, which leaves it as it is, so the sums are
    /// the same bits as by dense rank-one updates (tested). The base's rows
    /// of 6 are faster dense.
    pub(crate) fn add_row(
        &mut self,
        r: f64,
        i: usize,
        first: &SVector<f64, S>,
        second: Option<&SVector<f64, S>>,
    ) {
        if S <= 6 {
            self.add_row_dense(r, i, first, second);
            return;
        }
        let nonzero = |v: &SVector<f64, S>| {
            let mut at = [0usize; S];
            let mut n = 0;
            for (k, &e) in v.iter().enumerate() {
                if e != 0.0 {
                    at[n] = k;
                    n += 1;
                }
            }
            (at, n)
        };
        let outer = |block: &mut SMatrix<f64, S, S>,
                     rows: &[usize],
                     x: &SVector<f64, S>,
                     columns: &[usize],
                     y: &SVector<f64, S>| {
            for &b in columns {
                for &a in rows {
                    block[(a, b)] += y[b] * x[a];
                }
            }
        };
        let (at, n) = nonzero(first);
        let first_at = &at[..n];
        outer(&mut self.diagonal[i], first_at, first, first_at, first);
        for &a in first_at {
            self.gradient[i][a] += r * first[a];
        }
        if let Some(second) = second {
            let (at, n) = nonzero(second);
            let second_at = &at[..n];
            outer(&mut self.diagonal[i + 1], second_at, second, second_at, second);
            outer(&mut self.below[i], second_at, second, first_at, first);
            for &a in second_at {
                self.gradient[i + 1][a] += r * second[a];
            }
        }
    }

    /// [`Self::add_row`] over every entry, by dense rank-one updates.
    pub(crate) fn add_row_dense(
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

    /// Adds the rows of one check at once: residuals `r` and Jacobians `j`
    /// with respect to the checked state, nonzero in its configuration (the
    /// first S/2 entries) only. The check is support state `i` (`at` is
    /// `None`) or the GP mean `Λ x_i + Ψ x_{i+1}` at `at`, on which a row's
    /// Jacobian on state `i` is `(Λ₀₀ j, Λ₀₁ j)` and on `i + 1` `(Ψ₀₀ j, Ψ₀₁ j)`.
    /// Every block of the rows' `JᵀJ` is then a multiple of `G = Σ j jᵀ` and
    /// every gradient a multiple of `Σ r j`: they are summed once over the
    /// rows (`(S/2)²` products a row) and spread over the blocks. Equal to
    /// [`Self::add_row`] per chained row up to rounding (tested).
    pub(crate) fn add_check_rows(
        &mut self,
        i: usize,
        at: Option<&crate::gp::Interpolation>,
        rows: &[(f64, SVector<f64, S>)],
    ) {
        let dof = S / 2;
        let mut g = SMatrix::<f64, S, S>::zeros();
        let mut gradient = SVector::<f64, S>::zeros();
        let mut any = false;
        for (r, j) in rows {
            debug_assert!(
                j.iter().skip(dof).all(|&e| e == 0.0),
                "a check's rows move its configuration only"
            );
            if *r == 0.0 && j.iter().all(|&e| e == 0.0) {
                continue;
            }
            any = true;
            for b in 0..dof {
                for a in b..dof {
                    g[(a, b)] += j[a] * j[b];
                }
            }
            for a in 0..dof {
                gradient[a] += r * j[a];
            }
        }
        if !any {
            return;
        }
        for b in 0..dof {
            for a in 0..b {
                g[(a, b)] = g[(b, a)];
            }
        }
        // The rows' coefficients on the position and velocity halves of each state.
        let (on_first, on_second) = match at {
            None => ([1.0, 0.0], None),
            Some(at) => ([at.lambda[(0, 0)], at.lambda[(0, 1)]], Some([at.psi[(0, 0)], at.psi[(0, 1)]])),
        };
        let spread = |block: &mut SMatrix<f64, S, S>, left: [f64; 2], right: [f64; 2]| {
            for (p, &l) in left.iter().enumerate() {
                for (q, &r) in right.iter().enumerate() {
                    let c = l * r;
                    if c != 0.0 {
                        for b in 0..dof {
                            for a in 0..dof {
                                block[(p * dof + a, q * dof + b)] += c * g[(a, b)];
                            }
                        }
                    }
                }
            }
        };
        let spread_gradient = |v: &mut SVector<f64, S>, coefficients: [f64; 2]| {
            for (p, &c) in coefficients.iter().enumerate() {
                for a in 0..dof {
                    v[p * dof + a] += c * gradient[a];
                }
            }
        };
        spread(&mut self.diagonal[i], on_first, on_first);
        spread_gradient(&mut self.gradient[i], on_first);
        if let Some(on_second) = on_second {
            spread(&mut self.diagonal[i + 1], on_second, on_second);
            spread(&mut self.below[i], on_second, on_first);
            spread_gradient(&mut self.gradient[i + 1], on_second);
        }
    }

    /// Solves `(JᵀJ + λ I) δ = −Jᵀ r` for the Levenberg–Marquardt step.
    pub(crate) fn solve_damped(&self, lambda: f64) -> Result<Vec<SVector<f64, S>>, NotPositiveDefinite> {
        let n = self.diagonal.len();
        let damping = SMatrix::<f64, S, S>::identity() * lambda;
        // Block Cholesky: L_i L_iᵀ = D_i − C_{i−1} C_{i−1}ᵀ, C_i = B_i L_i^{−T}.
        let mut lower: Vec<SMatrix<f64, S, S>> = Vec::with_capacity(n);
        let mut coupling: Vec<SMatrix<f64, S, S>> = Vec::with_capacity(n.saturating_sub(1));
        let mut coupling_transposed = SMatrix::<f64, S, S>::zeros();
        for i in 0..n {
            let mut d = self.diagonal[i] + damping;
            if i > 0 {
                subtract_lower_gram(&mut d, &coupling_transposed);
            }
            let l = d.cholesky().ok_or(NotPositiveDefinite)?.l();
            if i + 1 < n {
                // C_iᵀ = L_i⁻¹ B_iᵀ.
                coupling_transposed =
                    l.solve_lower_triangular(&self.below[i].transpose()).ok_or(NotPositiveDefinite)?;
                coupling.push(coupling_transposed.transpose());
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

/// `d −= C Cᵀ` on the lower triangle only (all the Cholesky reads), from
/// `ct = Cᵀ`: each entry `Σ_k C_ik C_jk` summed in the order of k, as
/// nalgebra's product sums it, so the lower triangle is the same bits as
/// `d -= c * c.transpose()` at half the products (tested).
fn subtract_lower_gram<const S: usize>(d: &mut SMatrix<f64, S, S>, ct: &SMatrix<f64, S, S>) {
    for j in 0..S {
        let cj = ct.column(j);
        for i in j..S {
            let ci = ct.column(i);
            let mut sum = ci[0] * cj[0];
            for k in 1..S {
                sum += ci[k] * cj[k];
            }
            d[(i, j)] -= sum;
        }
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

    /// Rows of `S` entries with most of them zero, some rows one-state.
    fn sparse_rows<const S: usize>(seeds: &[f64], states: usize) -> Result<(), TestCaseError> {
        let mut sparse = NormalEquations::<S>::zeros(states);
        let mut dense = NormalEquations::<S>::zeros(states);
        for (k, chunk) in seeds.chunks_exact(2 * S + 1).enumerate() {
            let i = k % (states - 1);
            let entries = |values: &[f64]| {
                SVector::<f64, S>::from_fn(|e, _| if values[e].abs() < 0.6 { 0.0 } else { values[e] })
            };
            let (a, b) = (entries(&chunk[1..=S]), entries(&chunk[S + 1..]));
            let second = (k % 3 != 0).then_some(&b);
            sparse.add_row(chunk[0], i, &a, second);
            dense.add_row_dense(chunk[0], i, &a, second);
        }
        let bits = |eq: &NormalEquations<S>| -> Vec<u64> {
            let blocks = eq.diagonal.iter().chain(&eq.below).flat_map(|m| m.iter().copied());
            blocks.chain(eq.gradient.iter().flat_map(|v| v.iter().copied())).map(f64::to_bits).collect()
        };
        prop_assert_eq!(bits(&sparse), bits(&dense));
        Ok(())
    }

    proptest! {
        #[test]
        fn sparse_rows_give_the_dense_sums_bit_for_bit(
            seeds in proptest::collection::vec(-1.0..1.0f64, 33 * 40),
            states in 2usize..8,
        ) {
            sparse_rows::<6>(&seeds, states)?;
            sparse_rows::<16>(&seeds, states)?;
        }
    }

    fn lower_gram_against_nalgebra<const S: usize>(seeds: &[f64]) -> Result<(), TestCaseError> {
        let c = SMatrix::<f64, S, S>::from_iterator(seeds.iter().copied());
        let d = SMatrix::<f64, S, S>::from_iterator(seeds.iter().rev().copied());
        let mut ours = d;
        subtract_lower_gram(&mut ours, &c.transpose());
        let theirs = d - c * c.transpose();
        for j in 0..S {
            for i in 0..S {
                let expected = if i >= j { theirs[(i, j)] } else { d[(i, j)] };
                prop_assert_eq!(ours[(i, j)].to_bits(), expected.to_bits(), "entry ({}, {})", i, j);
            }
        }
        Ok(())
    }

    proptest! {
        #[test]
        fn the_lower_gram_is_nalgebras_product_bit_for_bit(
            seeds in proptest::collection::vec(-1e3..1e3f64, 256),
        ) {
            lower_gram_against_nalgebra::<6>(&seeds[..36])?;
            lower_gram_against_nalgebra::<16>(&seeds)?;
        }
    }

    #[test]
    fn indefinite_system_is_reported() {
        let mut eq = NormalEquations::<6>::zeros(3);
        eq.diagonal[1] = -SMatrix::identity();
        assert_eq!(eq.solve_damped(0.5), Err(NotPositiveDefinite));
    }
}
