//! The GPMP2 factor graph over the support states, written as residual rows.
//!
//! Variables are the support states `x_i = (q, q̇)` in the world frame, `q`
//! the configuration the [`Body`] is placed by: the base pose `(x, y, θ)`, or
//! the base pose and the five arm joints for the whole body. Costs, each
//! ½‖whitened residual‖²:
//! - start and goal priors (tight, GPMP2's "fix" σ) on `x_0` and `x_N`;
//! - the constant-velocity GP prior between consecutive states;
//! - an obstacle hinge `max(0, ε + r − d)/σ_obs` per body sphere, at every
//!   support state and at the GP-interpolated states between them;
//! - a velocity-limit hinge per axis of the base frame (and per arm joint) at
//!   every support state and (unlike the reference, by default) at the
//!   interpolated states, which keeps the optimiser from trading GP
//!   smoothness for jumps past obstacles;
//! - for the whole body, a joint-limit hinge per arm joint at every support state.
//!
//! Every factor touches one state or two consecutive ones; one enumeration of
//! the rows feeds the cost, the normal equations and (in tests) a dense
//! Jacobian, so they cannot disagree.

use nalgebra::{Matrix2, Point3, SVector, Vector3};
use rayon::prelude::*;
use sightline_core::{ArmJoints, JointState};

use crate::banded::NormalEquations;
use crate::body::Body;
use crate::field::DistanceQuery;
use crate::gp::{self, Interpolation};
use crate::solver::LeastSquares;

/// Receives residual rows: residual `r`, Jacobian `first` on state `i` and,
/// for two-state factors, `second` on state `i + 1`.
pub(crate) trait RowSink<const S: usize> {
    /// Whether the sink reads Jacobians; the cost alone does not, and then
    /// the field is asked for distances only and no Jacobian is formed.
    const JACOBIANS: bool = true;

    fn row(&mut self, r: f64, i: usize, first: &SVector<f64, S>, second: Option<&SVector<f64, S>>);

    /// Whether the sink needs no more rows (checked between intervals).
    fn done(&self) -> bool {
        false
    }

    /// The obstacle rows of one check: residuals and Jacobians with respect
    /// to the checked state (nonzero in its configuration only), which is
    /// support state `i` (`at` is `None`) or the GP mean at `at` between
    /// states `i` and `i + 1`.
    fn check_rows(&mut self, i: usize, at: Option<&Interpolation>, rows: &[(f64, SVector<f64, S>)]) {
        rows_one_by_one(self, i, at, rows);
    }
}

/// [`RowSink::check_rows`] as separate rows, an interpolated check's chained
/// onto the two states it lies between.
fn rows_one_by_one<const S: usize, K: RowSink<S> + ?Sized>(
    sink: &mut K,
    i: usize,
    at: Option<&Interpolation>,
    rows: &[(f64, SVector<f64, S>)],
) {
    for (r, j) in rows {
        match at {
            None => sink.row(*r, i, j, None),
            Some(at) => interpolated_row(sink, i, at, *r, j),
        }
    }
}

/// A row on the GP mean at `at` between states `i` and `i + 1`, chained onto both.
fn interpolated_row<const S: usize, K: RowSink<S> + ?Sized>(
    sink: &mut K,
    i: usize,
    at: &Interpolation,
    r: f64,
    j: &SVector<f64, S>,
) {
    // An inactive hinge has a zero Jacobian: skip chaining it.
    if K::JACOBIANS && r != 0.0 {
        sink.row(r, i, &chain(j, &at.lambda), Some(&chain(j, &at.psi)));
    } else {
        sink.row(r, i, &SVector::zeros(), Some(&SVector::zeros()));
    }
}

impl<const S: usize> RowSink<S> for NormalEquations<S> {
    fn row(&mut self, r: f64, i: usize, first: &SVector<f64, S>, second: Option<&SVector<f64, S>>) {
        // Inactive hinges contribute nothing; they are most of the obstacle rows.
        let zero = |v: &SVector<f64, S>| v.iter().all(|&e| e == 0.0);
        if r == 0.0 && zero(first) && second.is_none_or(zero) {
            return;
        }
        self.add_row(r, i, first, second);
    }

    /// The base's rows one by one (the bits its published results were
    /// measured with); the whole body's as one group per check, which gives
    /// the same sums up to rounding at an eighth of the cost of its 16-wide rows.
    fn check_rows(&mut self, i: usize, at: Option<&Interpolation>, rows: &[(f64, SVector<f64, S>)]) {
        if S == 6 {
            rows_one_by_one(self, i, at, rows);
        } else {
            self.add_check_rows(i, at, rows);
        }
    }
}

/// Sums ½ r², until the sum reaches `bound`.
#[derive(Debug)]
struct CostSink {
    sum: f64,
    bound: f64,
}

impl CostSink {
    fn new(bound: f64) -> Self {
        Self { sum: 0.0, bound }
    }
}

impl<const S: usize> RowSink<S> for CostSink {
    const JACOBIANS: bool = false;

    fn row(&mut self, r: f64, _: usize, _: &SVector<f64, S>, _: Option<&SVector<f64, S>>) {
        self.sum += 0.5 * r * r;
    }

    /// Every term is nonnegative and a rounded sum of them never decreases.
    fn done(&self) -> bool {
        self.sum >= self.bound
    }
}

/// The field's distances at one set of support states, in the order
/// [`Problem::visit`] asks for them. The solver records them while it costs a
/// trial and replays them when it linearizes at that trial once accepted:
/// the same points give the same answers, so a distance is asked for once,
/// and a gradient only where a hinge is active.
#[derive(Debug)]
pub(crate) struct FieldAnswers<const S: usize = 6> {
    x: Vec<SVector<f64, S>>,
    distances: Vec<f64>,
}

impl<const S: usize> Default for FieldAnswers<S> {
    fn default() -> Self {
        Self { x: Vec::new(), distances: Vec::new() }
    }
}

/// Where [`Problem::sphere_rows`] takes its distances from.
enum Source<'c> {
    /// The field (distances only unless Jacobians are formed).
    Ask,
    /// The field's distances, every one kept.
    Record(&'c mut Vec<f64>),
    /// Distances recorded at the same states, those of the checks not yet
    /// visited: the next check's are the first [`Body::len`]. Where a hinge
    /// is active, its gradient (and distance, the same bits) is asked anew.
    Replay(&'c [f64]),
}

/// The weights and limits a problem is built from (all in SI units).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Weights {
    pub(crate) qc: f64,
    pub(crate) fix_sigma: f64,
    pub(crate) epsilon: f64,
    pub(crate) sigma_obstacle: f64,
    pub(crate) velocity_sigma: f64,
    /// Velocity limits in the base frame: forward, left, turn.
    pub(crate) velocity_limits: [f64; 3],
    /// Also limit the GP mean's velocity at the interpolated checks.
    pub(crate) interpolated_velocity_limits: bool,
    pub(crate) interpolation: usize,
    /// σ of the arm's speed hinges and joint-limit hinges (the whole body's only).
    pub(crate) arm_velocity_sigma: f64,
    pub(crate) joint_limit_sigma: f64,
}

#[derive(Debug)]
pub(crate) struct Problem<'a, F: ?Sized, const S: usize = 6> {
    field: &'a F,
    body: Body<'a>,
    weights: Weights,
    start: SVector<f64, S>,
    goal: SVector<f64, S>,
    states: usize,
    dt: f64,
    whiten: Matrix2<f64>,
    interpolations: Vec<Interpolation>,
}

/// The joint state that places the whole body's links at configuration `q`
/// (the head, which no sphere rides on, at zero).
fn joints_at<const S: usize>(q: &SVector<f64, S>) -> JointState {
    JointState { arm: ArmJoints::from_array(std::array::from_fn(|k| q[3 + k])), ..JointState::head(0.0, 0.0) }
}

impl<'a, F: DistanceQuery + ?Sized, const S: usize> Problem<'a, F, S> {
    /// A problem over `states ≥ 2` support states `dt` apart.
    ///
    /// # Panics
    /// If a support state of `S` values does not hold the body's
    /// configuration and its velocity (6 for the base, 16 for the whole body).
    pub(crate) fn new(
        field: &'a F,
        body: Body<'a>,
        weights: Weights,
        dt: f64,
        states: usize,
        start: SVector<f64, S>,
        goal: SVector<f64, S>,
    ) -> Self {
        assert_eq!(S, 2 * body.dof(), "a support state is the body's configuration and its velocity");
        debug_assert!(states >= 2);
        let checks = weights.interpolation;
        let interpolations =
            (1..=checks).map(|j| Interpolation::new(dt, dt * j as f64 / (checks + 1) as f64)).collect();
        let whiten = gp::whitening(dt, weights.qc);
        Self { field, body, weights, start, goal, states, dt, whiten, interpolations }
    }

    pub(crate) fn cost(&self, x: &[SVector<f64, S>]) -> f64 {
        let mut sink = CostSink::new(f64::INFINITY);
        self.visit(x, &mut sink, &mut Source::Ask);
        sink.sum
    }

    /// The obstacle cost attributed to each interval: interval `i` holds the
    /// checks strictly inside it and support state `i + 1` (interval 0 also
    /// support state 0). The intervals in parallel, each summed in
    /// `obstacle_cost_by_interval_reference`'s order (the tests'), so the same.
    pub(crate) fn obstacle_cost_by_interval(&self, x: &[SVector<f64, S>]) -> Vec<f64> {
        (0..self.states - 1)
            .into_par_iter()
            .map(|i| {
                let mut cost = 0.0;
                if i == 0 {
                    cost += self.obstacle_cost_at(&x[0]);
                }
                cost += self.obstacle_cost_at(&x[i + 1]);
                for at in &self.interpolations {
                    cost += self.obstacle_cost_at(&interpolated_state(&x[i], &x[i + 1], at));
                }
                cost
            })
            .collect()
    }

    /// Reference for [`Self::obstacle_cost_by_interval`]: the states, then the
    /// checks, one after the other (only the tests ask for it).
    #[cfg(test)]
    pub(crate) fn obstacle_cost_by_interval_reference(&self, x: &[SVector<f64, S>]) -> Vec<f64> {
        let mut costs = vec![0.0; self.states - 1];
        for (i, state) in x.iter().enumerate() {
            costs[i.saturating_sub(1)] += self.obstacle_cost_at(state);
        }
        for i in 0..self.states - 1 {
            for at in &self.interpolations {
                costs[i] += self.obstacle_cost_at(&interpolated_state(&x[i], &x[i + 1], at));
            }
        }
        costs
    }

    fn obstacle_cost_at(&self, state: &SVector<f64, S>) -> f64 {
        let mut cost = 0.0;
        self.sphere_rows(state, false, &mut Source::Ask, |r, _| cost += 0.5 * r * r);
        cost
    }

    /// Every residual row of the problem, in a fixed order (the field is
    /// asked in the same order whatever the sink).
    fn visit<K: RowSink<S>>(&self, x: &[SVector<f64, S>], sink: &mut K, source: &mut Source) {
        debug_assert_eq!(x.len(), self.states);
        let last = self.states - 1;
        let w = &self.weights;
        let fix = 1.0 / w.fix_sigma;
        let mut rows = Vec::with_capacity(self.body.len());
        for (state, target, i) in [(&x[0], &self.start, 0), (&x[last], &self.goal, last)] {
            for k in 0..S {
                sink.row((state[k] - target[k]) * fix, i, &(unit(k, fix)), None);
            }
        }
        for i in 0..last {
            self.gp_rows(&x[i], &x[i + 1], i, sink);
            for at in &self.interpolations {
                let state = interpolated_state(&x[i], &x[i + 1], at);
                rows.clear();
                self.sphere_rows(&state, K::JACOBIANS, source, |r, j| rows.push((r, j)));
                sink.check_rows(i, Some(at), &rows);
                if w.interpolated_velocity_limits {
                    self.velocity_hinges(&state, |r, j| interpolated_row(sink, i, at, r, &j));
                }
            }
            if sink.done() {
                return;
            }
        }
        for (i, state) in x.iter().enumerate() {
            rows.clear();
            self.sphere_rows(state, K::JACOBIANS, source, |r, j| rows.push((r, j)));
            sink.check_rows(i, None, &rows);
            self.velocity_hinges(state, |r, j| sink.row(r, i, &j, None));
            self.joint_limit_hinges(state, |r, j| sink.row(r, i, &j, None));
            if sink.done() {
                return;
            }
        }
    }

    /// The GP prior's error `Φ x_i − x_{i+1}`, whitened per axis.
    fn gp_rows(&self, a: &SVector<f64, S>, b: &SVector<f64, S>, i: usize, sink: &mut impl RowSink<S>) {
        let r = &self.whiten;
        let dt = self.dt;
        let dof = S / 2;
        for axis in 0..dof {
            let (p, v) = (axis, axis + dof);
            let e_p = a[p] + dt * a[v] - b[p];
            let e_v = a[v] - b[v];
            // Row 0 of R e: r00 e_p + r01 e_v; row 1: r11 e_v.
            let mut first = SVector::zeros();
            let mut second = SVector::zeros();
            first[p] = r[(0, 0)];
            first[v] = r[(0, 0)] * dt + r[(0, 1)];
            second[p] = -r[(0, 0)];
            second[v] = -r[(0, 1)];
            sink.row(r[(0, 0)] * e_p + r[(0, 1)] * e_v, i, &first, Some(&second));
            let mut first = SVector::zeros();
            let mut second = SVector::zeros();
            first[v] = r[(1, 1)];
            second[v] = -r[(1, 1)];
            sink.row(r[(1, 1)] * e_v, i, &first, Some(&second));
        }
    }

    /// Calls `visit(k, centre_in_base, centre_in_world, arm)` for each body
    /// sphere `k` with the body at `state`'s configuration, whose heading has
    /// sine and cosine `(s, c)`; `arm()` is the centre's base-frame motion per
    /// arm joint (zero for the base).
    fn for_each_sphere(
        &self,
        state: &SVector<f64, S>,
        (s, c): (f64, f64),
        mut visit: impl FnMut(usize, &Point3<f64>, &Point3<f64>, &dyn Fn() -> [Vector3<f64>; 5]),
    ) {
        let in_world =
            |p: &Point3<f64>| Point3::new(state[0] + c * p.x - s * p.y, state[1] + s * p.x + c * p.y, p.z);
        match self.body {
            Body::Base(spheres) => {
                for (k, sphere) in spheres.iter().enumerate() {
                    let centre = Point3::from(sphere.centre);
                    visit(k, &centre, &in_world(&centre), &|| [Vector3::zeros(); 5]);
                }
            }
            Body::WholeBody(body) => {
                // The links are where the robot would put them: a joint past
                // its URDF range stops there (the joint-limit hinge pulls the
                // plan back), so that the cost is flat, not extrapolated, beyond.
                let joints = body.robot.clamp_joints(&joints_at(state));
                let stopped: [bool; 5] = std::array::from_fn(|k| joints.arm.to_array()[k] != state[3 + k]);
                let base_from_links = body.robot.base_from_links_among(&joints, &body.links);
                for (k, sphere) in body.spheres.iter().enumerate() {
                    let centre = base_from_links[sphere.link] * sphere.centre;
                    visit(k, &centre, &in_world(&centre), &|| {
                        let mut motion = body.robot.arm_jacobian(sphere.link, &centre, &base_from_links);
                        for (m, _) in motion.iter_mut().zip(stopped).filter(|(_, stopped)| *stopped) {
                            *m = Vector3::zeros();
                        }
                        motion
                    });
                }
            }
        }
    }

    /// The radius of body sphere `k`.
    fn radius(&self, k: usize) -> f64 {
        match self.body {
            Body::Base(spheres) => spheres[k].radius,
            Body::WholeBody(body) => body.spheres[k].radius,
        }
    }

    /// The hinge residual of each body sphere with the body at `state`'s
    /// configuration and, if `jacobians`, its gradient with respect to the
    /// state (zero otherwise; only the configuration's entries are nonzero).
    fn sphere_rows(
        &self,
        state: &SVector<f64, S>,
        jacobians: bool,
        source: &mut Source,
        mut emit: impl FnMut(f64, SVector<f64, S>),
    ) {
        let w = &self.weights;
        let inv = 1.0 / w.sigma_obstacle;
        // A NaN distance passes through, so that the solver reports a non-finite cost.
        let violation = |k: usize, d: f64| w.epsilon + self.radius(k) - d;
        let replayed = match source {
            Source::Replay(distances) => {
                let (these, rest) = distances.split_at(self.body.len());
                *distances = rest;
                Some(these)
            }
            _ => None,
        };
        // With the distances known, the residuals need no kinematics, nor do
        // the Jacobians where every hinge is inactive.
        if let Some(these) = replayed
            && (!jacobians || these.iter().enumerate().all(|(k, &d)| violation(k, d) <= 0.0))
        {
            for (k, &d) in these.iter().enumerate() {
                let violation = violation(k, d);
                emit(if violation <= 0.0 { 0.0 } else { violation * inv }, SVector::zeros());
            }
            return;
        }
        let (s, c) = state[2].sin_cos();
        self.for_each_sphere(state, (s, c), |k, centre_in_base, centre_in_world, arm| {
            let (d, grad) = match (&mut *source, replayed) {
                (_, Some(these)) if violation(k, these[k]) <= 0.0 => (these[k], Vector3::zeros()),
                (Source::Record(distances), _) => {
                    let d = self.field.distance(centre_in_world);
                    distances.push(d);
                    (d, Vector3::zeros())
                }
                _ if jacobians => self.field.distance_and_gradient(centre_in_world),
                _ => (self.field.distance(centre_in_world), Vector3::zeros()),
            };
            let violation = violation(k, d);
            if violation <= 0.0 {
                emit(0.0, SVector::zeros());
                return;
            }
            let (cx, cy) = (centre_in_base.x, centre_in_base.y);
            let mut jacobian = SVector::zeros();
            jacobian[0] = -inv * grad.x;
            jacobian[1] = -inv * grad.y;
            jacobian[2] = -inv * (grad.x * (-s * cx - c * cy) + grad.y * (c * cx - s * cy));
            if jacobians && S > 6 {
                // Each arm joint moves the centre by R(θ) times its base-frame motion.
                for (k, motion) in arm().iter().enumerate() {
                    let in_world =
                        Vector3::new(c * motion.x - s * motion.y, s * motion.x + c * motion.y, motion.z);
                    jacobian[3 + k] = -inv * grad.dot(&in_world);
                }
            }
            emit(violation * inv, jacobian);
        });
    }

    /// Hinges on the base-frame velocity `(c ẋ + s ẏ, −s ẋ + c ẏ, θ̇)` of
    /// `state`, and for the whole body on each arm joint's speed: whitened
    /// residuals and their Jacobians with respect to the state.
    fn velocity_hinges(&self, state: &SVector<f64, S>, mut emit: impl FnMut(f64, SVector<f64, S>)) {
        let w = &self.weights;
        let inv = 1.0 / w.velocity_sigma;
        let dof = S / 2;
        let (s, c) = state[2].sin_cos();
        let (vx, vy) = (state[dof], state[dof + 1]);
        let forward = c * vx + s * vy;
        let left = -s * vx + c * vy;
        let jacobian = |entries: [(usize, f64); 4]| {
            let mut j = SVector::zeros();
            for (k, value) in entries {
                j[k] = value;
            }
            j
        };
        let base = [
            (forward, jacobian([(2, left), (dof, c), (dof + 1, s), (dof + 2, 0.0)])),
            (left, jacobian([(2, -forward), (dof, -s), (dof + 1, c), (dof + 2, 0.0)])),
            (state[dof + 2], jacobian([(2, 0.0), (dof, 0.0), (dof + 1, 0.0), (dof + 2, 1.0)])),
        ];
        for (k, (v, j)) in base.into_iter().enumerate() {
            let limit = w.velocity_limits[k];
            let (excess, sign) = outside(v, -limit, limit);
            emit(excess * inv, j * (sign * inv));
        }
        if let Body::WholeBody(body) = self.body {
            let inv = 1.0 / w.arm_velocity_sigma;
            for (k, &limit) in body.velocity_limits.iter().enumerate() {
                let (excess, sign) = outside(state[dof + 3 + k], -limit, limit);
                emit(excess * inv, unit(dof + 3 + k, sign * inv));
            }
        }
    }

    /// Hinges on each arm joint's position outside its range (the whole body's only).
    fn joint_limit_hinges(&self, state: &SVector<f64, S>, mut emit: impl FnMut(f64, SVector<f64, S>)) {
        let Body::WholeBody(body) = self.body else { return };
        let inv = 1.0 / self.weights.joint_limit_sigma;
        for (k, &[lower, upper]) in body.ranges.iter().enumerate() {
            let (excess, sign) = outside(state[3 + k], lower, upper);
            emit(excess * inv, unit(3 + k, sign * inv));
        }
    }
}

/// `value` at entry `k`, zero elsewhere.
fn unit<const S: usize>(k: usize, value: f64) -> SVector<f64, S> {
    let mut v = SVector::zeros();
    v[k] = value;
    v
}

/// How far `v` is outside `[lower, upper]`, and the sign of its derivative
/// (0 inside).
fn outside(v: f64, lower: f64, upper: f64) -> (f64, f64) {
    if v > upper {
        (v - upper, 1.0)
    } else if v < lower {
        (lower - v, -1.0)
    } else {
        (0.0, 0.0)
    }
}

/// The GP mean `Λ x_a + Ψ x_b`, configuration and velocity.
pub(crate) fn interpolated_state<const S: usize>(
    a: &SVector<f64, S>,
    b: &SVector<f64, S>,
    at: &Interpolation,
) -> SVector<f64, S> {
    let dof = S / 2;
    SVector::from_fn(|row, _| {
        let (k, m) = (row % dof, row / dof);
        at.lambda[(m, 0)] * a[k]
            + at.lambda[(m, 1)] * a[k + dof]
            + at.psi[(m, 0)] * b[k]
            + at.psi[(m, 1)] * b[k + dof]
    })
}

impl<F: DistanceQuery + ?Sized, const S: usize> LeastSquares<S> for Problem<'_, F, S> {
    type Memo = FieldAnswers<S>;

    fn states(&self) -> usize {
        self.states
    }

    /// [`Problem::cost`], keeping the field's answers at `x` in `answers`.
    fn cost_recording(&self, x: &[SVector<f64, S>], answers: &mut FieldAnswers<S>, bound: f64) -> f64 {
        answers.distances.clear();
        let mut sink = CostSink::new(bound);
        self.visit(x, &mut sink, &mut Source::Record(&mut answers.distances));
        answers.x.clear();
        // A partial record is never replayed.
        if sink.sum < bound {
            answers.x.extend_from_slice(x);
        }
        sink.sum
    }

    /// The normal equations at `x`. With `answers` recorded at these very
    /// states they are replayed (half the field queries); otherwise, the
    /// reference, every distance is asked of the field. Both give the same
    /// bits (tested).
    fn linearize_with(&self, x: &[SVector<f64, S>], eq: &mut NormalEquations<S>, answers: &FieldAnswers<S>) {
        eq.clear();
        if answers.x == x {
            self.visit(x, eq, &mut Source::Replay(&answers.distances));
        } else {
            self.visit(x, eq, &mut Source::Ask);
        }
    }
}

/// Chains a Jacobian `j` with respect to an interpolated state through the
/// per-axis 2 × 2 coefficient matrix `m` (Λ or Ψ) onto a support state.
fn chain<const S: usize>(j: &SVector<f64, S>, m: &Matrix2<f64>) -> SVector<f64, S> {
    let (m00, m01, m10, m11) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let dof = S / 2;
    SVector::from_fn(|row, _| {
        let k = row % dof;
        if row < dof { j[k] * m00 + j[k + dof] * m10 } else { j[k] * m01 + j[k + dof] * m11 }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::{BoxField, BoxFootprint};
    use crate::{PlannerConfig, SphereInBase};
    use nalgebra::{DMatrix, DVector, Vector6};
    use proptest::prelude::*;

    /// Stacks the rows into a dense residual vector and Jacobian.
    struct DenseRows {
        states: usize,
        residuals: Vec<f64>,
        jacobian: Vec<DVector<f64>>,
    }

    impl<const S: usize> RowSink<S> for DenseRows {
        fn row(&mut self, r: f64, i: usize, first: &SVector<f64, S>, second: Option<&SVector<f64, S>>) {
            let mut row = DVector::zeros(S * self.states);
            row.fixed_rows_mut::<S>(S * i).copy_from(first);
            if let Some(second) = second {
                row.fixed_rows_mut::<S>(S * (i + 1)).copy_from(second);
            }
            self.residuals.push(r);
            self.jacobian.push(row);
        }
    }

    fn dense<F: DistanceQuery, const S: usize>(
        problem: &Problem<'_, F, S>,
        x: &[SVector<f64, S>],
    ) -> (DVector<f64>, DMatrix<f64>) {
        let mut rows = DenseRows { states: x.len(), residuals: Vec::new(), jacobian: Vec::new() };
        problem.visit(x, &mut rows, &mut Source::Ask);
        let j = DMatrix::from_rows(&rows.jacobian.iter().map(|r| r.transpose()).collect::<Vec<_>>());
        (DVector::from_vec(rows.residuals), j)
    }

    fn weights(config: &PlannerConfig) -> Weights {
        Weights {
            qc: config.qc,
            fix_sigma: 1e-2,
            epsilon: config.epsilon,
            sigma_obstacle: config.sigma_obstacle,
            velocity_sigma: 1e-2,
            velocity_limits: [0.15, 0.15, 0.5],
            interpolated_velocity_limits: true,
            interpolation: config.interpolation as usize,
            arm_velocity_sigma: 1e-2,
            joint_limit_sigma: 1e-2,
        }
    }

    /// The default body on the built-in robot.
    fn body(config: &PlannerConfig) -> Vec<SphereInBase> {
        let robot = sightline_core::RobotModel::builtin_hsr();
        crate::place_spheres(&config.body_spheres, &robot, &Default::default()).unwrap()
    }

    /// The base's problem on `field` over the states `x`, from `start` to a
    /// goal past the box, with the default weights.
    fn base_problem<'a>(
        field: &'a BoxField,
        body: &'a [SphereInBase],
        x: &[Vector6<f64>],
        start: Vector6<f64>,
    ) -> Problem<'a, BoxField> {
        let goal = Vector6::new(2.0, 0.0, 1.5, 0.0, 0.0, 0.0);
        Problem::new(field, Body::Base(body), weights(&PlannerConfig::default()), 0.5, x.len(), start, goal)
    }

    fn field() -> BoxField {
        BoxField::new(vec![BoxFootprint { centre: [1.0, 0.45], half_extents: [0.2, 0.15], yaw: 0.4 }])
    }

    /// A wobbly trajectory past the box, close enough for most hinges to be active.
    fn states(noise: &[f64]) -> Vec<Vector6<f64>> {
        (0..8)
            .map(|k| {
                let t = k as f64 / 7.0;
                let n = &noise[6 * k..6 * k + 6];
                Vector6::new(
                    2.0 * t + 0.05 * n[0],
                    0.1 * n[1],
                    0.3 * n[2] + 1.5 * t,
                    0.2 + 0.1 * n[3],
                    0.1 * n[4],
                    0.6 * n[5],
                )
            })
            .collect()
    }

    /// The largest relative error of the analytic Jacobian at `x` against
    /// central differences, and the share of its nonzero entries left out at kinks.
    fn jacobian_error<F: DistanceQuery, const S: usize>(
        problem: &Problem<'_, F, S>,
        x: &[SVector<f64, S>],
    ) -> (f64, f64) {
        let (r, j) = dense(problem, x);
        let h = 1e-6;
        let mut max_error: f64 = 0.0;
        let (mut skipped, mut nonzero) = (0usize, 0usize);
        for col in 0..S * x.len() {
            let mut plus = x.to_vec();
            let mut minus = x.to_vec();
            plus[col / S][col % S] += h;
            minus[col / S][col % S] -= h;
            let (rp, rm) = (dense(problem, &plus).0, dense(problem, &minus).0);
            let fd = (&rp - &rm) / (2.0 * h);
            for row in 0..r.len() {
                // A kink inside ±h (a hinge switching on, a joint reaching its
                // range where the kinematics stop it) has no derivative to
                // compare: there the one-sided differences disagree.
                let (forward, backward) = ((rp[row] - r[row]) / h, (r[row] - rm[row]) / h);
                nonzero += usize::from(j[(row, col)] != 0.0 || fd[row] != 0.0);
                if (forward - backward).abs() > 1e-3 * (1.0 + forward.abs().max(backward.abs())) {
                    skipped += 1;
                    continue;
                }
                let scale = 1.0 + j[(row, col)].abs();
                max_error = max_error.max((fd[row] - j[(row, col)]).abs() / scale);
            }
        }
        (max_error, skipped as f64 / nonzero.max(1) as f64)
    }

    /// The banded normal equations, the cost and the damped step at `x` against a dense reference.
    fn check_normal_equations<F: DistanceQuery, const S: usize>(
        problem: &Problem<'_, F, S>,
        x: &[SVector<f64, S>],
        lambda: f64,
    ) -> Result<(), TestCaseError> {
        let (r, j) = dense(problem, x);
        prop_assert!((problem.cost(x) - 0.5 * r.norm_squared()).abs() <= 1e-9 * (1.0 + problem.cost(x)));
        let mut eq = NormalEquations::zeros(x.len());
        problem.linearize_with(x, &mut eq, &FieldAnswers::default());
        let h = j.transpose() * &j;
        let g = j.transpose() * &r;
        prop_assert!((eq.to_dense() - &h).norm() <= 1e-9 * h.norm());
        let ours = DVector::from_iterator(g.len(), eq.gradient.iter().flat_map(|v| v.iter().copied()));
        prop_assert!((&ours - &g).norm() <= 1e-9 * (1.0 + g.norm()));
        let n = h.nrows();
        let reference = (h + DMatrix::identity(n, n) * lambda).cholesky().unwrap().solve(&(-g));
        let step = eq.solve_damped(lambda).unwrap();
        let step = DVector::from_iterator(n, step.iter().flat_map(|v| v.iter().copied()));
        prop_assert!((&step - &reference).norm() <= 1e-7 * (1.0 + reference.norm()));
        Ok(())
    }

    /// A ball hanging in the air and a wall: a smooth 3D field, so that the
    /// arm's vertical motion changes distances (a field of columns would not).
    struct BallAndWall;

    impl DistanceQuery for BallAndWall {
        fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
            let to_ball = p - Point3::new(0.9, 0.2, 0.7);
            let ball = (to_ball.norm() - 0.15, to_ball.normalize());
            let wall = (p.y + 0.6, Vector3::y());
            if ball.0 < wall.0 { ball } else { wall }
        }
    }

    /// The whole body on the built-in robot: the default spheres and one on
    /// each of the arm's links, the URDF's ranges and the reference's speeds.
    fn whole_body() -> crate::body::WholeBody {
        let robot = sightline_core::RobotModel::builtin_hsr();
        let mut spheres = PlannerConfig::default().body_spheres;
        for (link, z) in [
            ("arm_flex_link", 0.12),
            ("arm_roll_link", 0.0),
            ("wrist_roll_link", 0.1),
            ("hand_palm_link", 0.05),
        ] {
            spheres.push(crate::BodySphere { link: link.into(), centre: [0.0, 0.0, z], radius: 0.08 });
        }
        let spheres = crate::config::link_spheres("body_spheres", &spheres, &robot).unwrap();
        let ranges = robot.arm_limits().map(|l| [l.lower, l.upper]);
        crate::body::WholeBody::new(robot, spheres, ranges, [0.1, 0.3, 1.0, 1.0, 1.0])
    }

    /// A wobbly whole-body trajectory past the ball, the arm swinging through
    /// its ranges and at times beyond them and its speed limits.
    fn whole_body_states(noise: &[f64]) -> Vec<SVector<f64, 16>> {
        (0..6)
            .map(|k| {
                let t = k as f64 / 5.0;
                let n = &noise[16 * k..16 * k + 16];
                let mut x = SVector::<f64, 16>::zeros();
                x[0] = 1.2 * t + 0.05 * n[0];
                x[1] = 0.1 * n[1];
                x[2] = 0.3 * n[2] + 0.5 * t;
                x[3] = 0.35 + 0.4 * n[3];
                x[4] = -0.8 + 1.0 * n[4];
                x[5] = 0.8 + 1.6 * n[5];
                x[6] = -0.3 + 1.0 * n[6];
                x[7] = 0.5 + 1.5 * n[7];
                for v in 8..16 {
                    x[v] = 0.4 * n[v];
                }
                x
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn analytic_jacobian_matches_finite_differences(noise in proptest::collection::vec(-1.0..1.0f64, 48)) {
            let (field, body, x) = (field(), body(&PlannerConfig::default()), states(&noise));
            let problem = base_problem(&field, &body, &x, x[0] * 0.9);
            let (r, _) = dense(&problem, &x);
            prop_assert!(r.iter().filter(|&&v| v != 0.0).count() > 50, "too few active rows");
            let (error, skipped) = jacobian_error(&problem, &x);
            prop_assert!(error < 1e-4, "max relative error {error}");
            prop_assert!(skipped < 0.02, "{skipped} of the entries at kinks");
        }

        #[test]
        fn banded_normal_equations_match_the_dense_reference(
            noise in proptest::collection::vec(-1.0..1.0f64, 48),
            lambda in 1e-2..1e3f64,
        ) {
            let (field, body, x) = (field(), body(&PlannerConfig::default()), states(&noise));
            let problem = base_problem(&field, &body, &x, x[0]);
            check_normal_equations(&problem, &x, lambda)?;
        }

        #[test]
        fn the_whole_bodys_jacobian_matches_finite_differences(noise in proptest::collection::vec(-1.0..1.0f64, 96)) {
            let config = PlannerConfig::default();
            let body = whole_body();
            let x = whole_body_states(&noise);
            let problem = Problem::new(&BallAndWall, Body::WholeBody(&body), weights(&config), 0.5, x.len(), x[0] * 0.9, x[5] * 1.1);
            let (r, _) = dense(&problem, &x);
            prop_assert!(r.iter().filter(|&&v| v != 0.0).count() > 50, "too few active rows");
            // The arm's columns are in play: some obstacle rows move with the arm joints.
            let mut moved_by_the_arm = 0;
            for state in &x {
                problem.sphere_rows(state, true, &mut Source::Ask, |_, j| {
                    moved_by_the_arm += usize::from((3..8).any(|k| j[k] != 0.0));
                });
            }
            prop_assert!(moved_by_the_arm >= 3, "{moved_by_the_arm} obstacle rows move with the arm");
            let (error, skipped) = jacobian_error(&problem, &x);
            prop_assert!(error < 1e-4, "max relative error {error}");
            prop_assert!(skipped < 0.02, "{skipped} of the entries at kinks");
        }

        #[test]
        fn the_whole_bodys_banded_normal_equations_match_the_dense_reference(
            noise in proptest::collection::vec(-1.0..1.0f64, 96),
            lambda in 1e-2..1e3f64,
        ) {
            let config = PlannerConfig::default();
            let body = whole_body();
            let x = whole_body_states(&noise);
            let problem = Problem::new(&BallAndWall, Body::WholeBody(&body), weights(&config), 0.5, x.len(), x[0], x[5]);
            check_normal_equations(&problem, &x, lambda)?;
        }
    }

    /// Random rows of checks spread over `states` states, grouped per check
    /// against one by one.
    fn grouped_against_one_by_one<const S: usize>(seeds: &[f64], states: usize) -> Result<(), TestCaseError> {
        let dof = S / 2;
        let mut grouped = NormalEquations::<S>::zeros(states);
        let mut one_by_one = NormalEquations::<S>::zeros(states);
        for (n, check) in seeds.chunks_exact(4 * (dof + 1)).enumerate() {
            let i = n % (states - 1);
            let at = (n % 3 != 0).then(|| Interpolation::new(0.5, 0.1 + 0.3 * check[0].abs()));
            let rows: Vec<(f64, SVector<f64, S>)> = check
                .chunks_exact(dof + 1)
                .map(|row| {
                    // Inactive hinges (zero residual and Jacobian) among them.
                    let active = row[0] > -0.5;
                    let j = SVector::from_fn(|k, _| if active && k < dof { row[k + 1] } else { 0.0 });
                    (if active { row[0] } else { 0.0 }, j)
                })
                .collect();
            grouped.add_check_rows(i, at.as_ref(), &rows);
            rows_one_by_one(&mut one_by_one, i, at.as_ref(), &rows);
        }
        let (a, b) = (grouped.to_dense(), one_by_one.to_dense());
        prop_assert!((&a - &b).norm() <= 1e-12 * (1.0 + b.norm()), "{}", (&a - &b).norm());
        for (a, b) in grouped.gradient.iter().zip(&one_by_one.gradient) {
            prop_assert!((a - b).norm() <= 1e-12 * (1.0 + b.norm()));
        }
        Ok(())
    }

    proptest! {
        #[test]
        fn a_checks_rows_grouped_equal_its_rows_one_by_one(
            seeds in proptest::collection::vec(-1.0..1.0f64, 36 * 12),
            states in 2usize..6,
        ) {
            grouped_against_one_by_one::<6>(&seeds, states)?;
            grouped_against_one_by_one::<16>(&seeds, states)?;
        }

        #[test]
        fn replayed_field_answers_give_the_same_bits_as_asking_the_field(
            noise in proptest::collection::vec(-1.0..1.0f64, 48),
            other in proptest::collection::vec(-1.0..1.0f64, 48),
        ) {
            let (field, body, x) = (field(), body(&PlannerConfig::default()), states(&noise));
            let problem = base_problem(&field, &body, &x, x[0]);
            let mut answers = FieldAnswers::default();
            let cost = problem.cost_recording(&x, &mut answers, f64::INFINITY);
            prop_assert_eq!(cost.to_bits(), problem.cost(&x).to_bits());
            let mut asked = NormalEquations::zeros(x.len());
            problem.linearize_with(&x, &mut asked, &FieldAnswers::default());
            let mut replayed = NormalEquations::zeros(x.len());
            problem.linearize_with(&x, &mut replayed, &answers);
            prop_assert_eq!(&replayed, &asked);
            // Answers recorded elsewhere are not replayed.
            let y = states(&other);
            let mut at_y = NormalEquations::zeros(y.len());
            problem.linearize_with(&y, &mut at_y, &answers);
            let mut reference = NormalEquations::zeros(y.len());
            problem.linearize_with(&y, &mut reference, &FieldAnswers::default());
            prop_assert_eq!(&at_y, &reference);
        }

        #[test]
        fn a_cost_cut_short_at_its_bound_decides_as_the_full_cost_does(
            noise in proptest::collection::vec(-1.0..1.0f64, 48),
            fraction in 0.0..2.0f64,
        ) {
            let (field, body, x) = (field(), body(&PlannerConfig::default()), states(&noise));
            let problem = base_problem(&field, &body, &x, x[0]);
            let full = problem.cost(&x);
            let bound = fraction * full;
            let mut answers = FieldAnswers::default();
            let cost = problem.cost_recording(&x, &mut answers, bound);
            // Below the bound the cost is the full one, bit for bit, and its
            // record is replayed; at or above it, it is at least the bound
            // (the solver rejects it either way) and its record is not.
            prop_assert_eq!(cost < bound, full < bound);
            if full < bound {
                prop_assert_eq!(cost.to_bits(), full.to_bits());
                prop_assert_eq!(&answers.x, &x);
            } else {
                prop_assert!(cost >= bound && cost <= full);
                prop_assert!(answers.x.is_empty());
            }
        }
    }

    #[test]
    fn the_whole_body_with_its_arm_held_costs_what_the_base_with_placed_spheres_does() {
        let config = PlannerConfig::default();
        let whole = whole_body();
        let arm = sightline_core::ArmJoints { lift: 0.3, ..sightline_core::ArmJoints::NEUTRAL };
        let joints = JointState { arm, ..JointState::default() };
        let mut spheres = config.body_spheres.clone();
        for s in &whole.spheres[spheres.len()..] {
            let link = whole.robot.link_names()[s.link].clone();
            spheres.push(crate::BodySphere { link, centre: s.centre.coords.into(), radius: s.radius });
        }
        let placed = crate::place_spheres(&spheres, &whole.robot, &joints).unwrap();
        let base_states = states(&[0.3; 48]);
        let whole_states: Vec<SVector<f64, 16>> = base_states
            .iter()
            .map(|b| {
                let mut x = SVector::<f64, 16>::zeros();
                x.fixed_rows_mut::<3>(0).copy_from(&b.fixed_rows::<3>(0));
                x.fixed_rows_mut::<3>(8).copy_from(&b.fixed_rows::<3>(3));
                x.fixed_rows_mut::<5>(3).copy_from(&SVector::from(arm.to_array()));
                x
            })
            .collect();
        let w = weights(&config);
        let base = Problem::new(
            &BallAndWall,
            Body::Base(&placed),
            w.clone(),
            0.5,
            8,
            base_states[0],
            base_states[7],
        );
        let whole =
            Problem::new(&BallAndWall, Body::WholeBody(&whole), w, 0.5, 8, whole_states[0], whole_states[7]);
        let (by_base, by_whole) =
            (base.obstacle_cost_by_interval(&base_states), whole.obstacle_cost_by_interval(&whole_states));
        assert!(by_base.iter().sum::<f64>() > 1.0, "the spheres reach the ball or the wall");
        for (b, w) in by_base.iter().zip(&by_whole) {
            assert!((b - w).abs() <= 1e-9 * (1.0 + b), "{by_base:?} vs {by_whole:?}");
        }
    }

    #[test]
    fn the_arm_joints_cost_outside_their_ranges_only() {
        let config = PlannerConfig::default();
        let body = whole_body();
        let x = whole_body_states(&[0.0; 96]);
        let with_sigma = |sigma: f64| {
            let w = Weights { joint_limit_sigma: sigma, ..weights(&config) };
            Problem::new(&BallAndWall, Body::WholeBody(&body), w, 0.5, 6, x[0], x[5])
        };
        let (limited, free) = (with_sigma(1e-2), with_sigma(1e12));
        // The limits' share of the cost with joint k of state 2 at `value`.
        let share = |k: usize, value: f64| {
            let mut y = x.clone();
            y[2][3 + k] = value;
            limited.cost(&y) - free.cost(&y)
        };
        for (k, [lower, upper]) in body.ranges.iter().copied().enumerate() {
            assert!(share(k, upper).abs() < 1e-9 && share(k, lower).abs() < 1e-9, "joint {k} at its bounds");
            // 5 cm or rad past a bound at σ 1 cm: ½ (0.05 / 0.01)² = 12.5.
            for value in [upper + 0.05, lower - 0.05] {
                assert!((share(k, value) - 12.5).abs() < 1e-6, "joint {k} at {value}: {}", share(k, value));
            }
        }
    }

    #[test]
    fn obstacle_cost_by_interval_sums_to_the_obstacle_rows() {
        let config = PlannerConfig::default();
        let field = field();
        let x = states(&[0.3; 48]);
        let mut w = weights(&config);
        // With the other costs switched off (huge σ), what remains is the obstacle cost.
        w.fix_sigma = 1e12;
        w.velocity_sigma = 1e12;
        w.qc = 1e30;
        let body = body(&config);
        let problem = Problem::new(&field, Body::Base(&body), w, 0.5, x.len(), x[0], x[7]);
        let by_interval = problem.obstacle_cost_by_interval(&x);
        let bits = |costs: &[f64]| costs.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&by_interval), bits(&problem.obstacle_cost_by_interval_reference(&x)));
        assert_eq!(by_interval.len(), 7);
        assert!(by_interval.iter().any(|&c| c > 1.0));
        let total: f64 = by_interval.iter().sum();
        assert!((total - problem.cost(&x)).abs() < 1e-6 * total, "{total} vs {}", problem.cost(&x));
    }
}
