//! Levenberg–Marquardt over the support states, as GTSAM runs it for GPMP2:
//! damping `JᵀJ + λI`, λ divided by the factor after an accepted step and
//! multiplied after a rejected one, stopping on a small relative or absolute
//! decrease, on λ passing its upper bound (no step decreases the cost), or
//! after the iteration budget.

use nalgebra::SVector;

use crate::banded::NormalEquations;

/// A sum of squared residuals over support states of `S` values, each
/// residual touching one state or two consecutive ones.
pub(crate) trait LeastSquares<const S: usize> {
    /// What evaluating the cost at some states keeps for the linearization at
    /// the same states.
    type Memo: Default;

    fn states(&self) -> usize;

    /// The cost at `x`, keeping in `memo` what the linearization there
    /// reuses; or, once a partial sum of it reaches `bound`, that partial sum
    /// (all the solver needs of a trial it will reject).
    fn cost_recording(&self, x: &[SVector<f64, S>], memo: &mut Self::Memo, bound: f64) -> f64;

    /// The normal equations at `x` (`memo` from the last cost evaluation, at `x` or not).
    fn linearize_with(&self, x: &[SVector<f64, S>], eq: &mut NormalEquations<S>, memo: &Self::Memo);
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LmSettings {
    pub(crate) initial_lambda: f64,
    pub(crate) lambda_factor: f64,
    pub(crate) lambda_upper_bound: f64,
    pub(crate) lambda_lower_bound: f64,
    pub(crate) relative_threshold: f64,
    pub(crate) absolute_threshold: f64,
    pub(crate) max_iterations: u32,
}

/// Why the optimiser stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stop {
    /// The last step decreased the cost by less than the thresholds.
    Converged,
    /// No damping up to the bound found a decrease: a local minimum.
    Stalled,
    MaxIterations,
    /// The cost at the initial guess is not finite.
    NonFinite,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LmOutcome<const S: usize = 6> {
    pub(crate) x: Vec<SVector<f64, S>>,
    pub(crate) iterations: u32,
    pub(crate) initial_cost: f64,
    pub(crate) cost: f64,
    pub(crate) stop: Stop,
}

/// `acceptable` vets a solution that meets the stopping thresholds; while it
/// refuses, the optimiser keeps going (up to the iteration budget). The
/// planner uses it to not stop on a slow step through an obstacle.
pub(crate) fn levenberg_marquardt<const S: usize, P: LeastSquares<S>>(
    problem: &P,
    mut x: Vec<SVector<f64, S>>,
    settings: &LmSettings,
    acceptable: impl Fn(&[SVector<f64, S>]) -> bool,
) -> LmOutcome<S> {
    // Every cost evaluation keeps what it learnt (the planner's problem: the
    // field's answers); the linearization at the states it was evaluated at
    // (the start, then each accepted trial) reuses it.
    let mut answers = P::Memo::default();
    let mut cost = problem.cost_recording(&x, &mut answers, f64::INFINITY);
    let initial_cost = cost;
    let outcome = |x, iterations, cost, stop| LmOutcome { x, iterations, initial_cost, cost, stop };
    if !cost.is_finite() {
        return outcome(x, 0, cost, Stop::NonFinite);
    }
    let mut eq = NormalEquations::zeros(problem.states());
    let mut trial = x.clone();
    let mut lambda = settings.initial_lambda;
    let mut iterations = 0;
    while iterations < settings.max_iterations {
        if cost <= settings.absolute_threshold && acceptable(&x) {
            return outcome(x, iterations, cost, Stop::Converged);
        }
        problem.linearize_with(&x, &mut eq, &answers);
        iterations += 1;
        let accepted = loop {
            if let Ok(step) = eq.solve_damped(lambda) {
                for ((t, x), dx) in trial.iter_mut().zip(&x).zip(&step) {
                    *t = x + dx;
                }
                // A trial no cheaper than `cost` is rejected whatever the rest of it costs.
                let trial_cost = problem.cost_recording(&trial, &mut answers, cost);
                if trial_cost < cost {
                    lambda = (lambda / settings.lambda_factor).max(settings.lambda_lower_bound);
                    break Some(trial_cost);
                }
            }
            lambda *= settings.lambda_factor;
            if lambda > settings.lambda_upper_bound {
                break None;
            }
        };
        let Some(new_cost) = accepted else {
            return outcome(x, iterations, cost, Stop::Stalled);
        };
        std::mem::swap(&mut x, &mut trial);
        let decrease = cost - new_cost;
        let relative = decrease / cost;
        cost = new_cost;
        if (decrease <= settings.absolute_threshold || relative <= settings.relative_threshold)
            && acceptable(&x)
        {
            return outcome(x, iterations, cost, Stop::Converged);
        }
    }
    outcome(x, iterations, cost, Stop::MaxIterations)
}
