//! The GPMP2 factor graph over the support states, written as residual rows.
//!
//! Variables are the support states `x_i = (x, y, θ, ẋ, ẏ, θ̇)` in the world
//! frame. Costs, each ½‖whitened residual‖²:
//! - start and goal priors (tight, GPMP2's "fix" σ) on `x_0` and `x_N`;
//! - the constant-velocity GP prior between consecutive states;
//! - an obstacle hinge `max(0, ε + r − d)/σ_obs` per body sphere, at every
//!   support state and at the GP-interpolated states between them;
//! - a velocity-limit hinge per axis of the base frame at every support state
//!   and (unlike the reference, by default) at the interpolated states, which
//!   keeps the optimiser from trading GP smoothness for jumps past obstacles.
//!
//! Every factor touches one state or two consecutive ones; one enumeration of
//! the rows feeds the cost, the normal equations and (in tests) a dense
//! Jacobian, so they cannot disagree.

use crate::SphereInBase;
use nalgebra::{Matrix2, Point3, Vector3, Vector6};

use crate::banded::NormalEquations;
use crate::field::DistanceQuery;
use crate::gp::{self, Interpolation};
use crate::solver::LeastSquares;

/// Receives residual rows: residual `r`, Jacobian `first` on state `i` and,
/// for two-state factors, `second` on state `i + 1`.
pub(crate) trait RowSink {
    /// Whether the sink reads Jacobians; the cost alone does not, and then
    /// the field is asked for distances only and no Jacobian is formed.
    const JACOBIANS: bool = true;

    fn row(&mut self, r: f64, i: usize, first: &Vector6<f64>, second: Option<&Vector6<f64>>);
}

impl RowSink for NormalEquations {
    fn row(&mut self, r: f64, i: usize, first: &Vector6<f64>, second: Option<&Vector6<f64>>) {
        // Inactive hinges contribute nothing; they are most of the obstacle rows.
        let zero = |v: &Vector6<f64>| v.iter().all(|&e| e == 0.0);
        if r == 0.0 && zero(first) && second.is_none_or(zero) {
            return;
        }
        self.add_row(r, i, first, second);
    }
}

/// Sums ½ r².
#[derive(Debug, Default)]
struct CostSink(f64);

impl RowSink for CostSink {
    const JACOBIANS: bool = false;

    fn row(&mut self, r: f64, _: usize, _: &Vector6<f64>, _: Option<&Vector6<f64>>) {
        self.0 += 0.5 * r * r;
    }
}

/// The field's answers at one set of support states, in the order
/// [`Problem::visit`] asks for them. The solver records them while it costs a
/// trial and replays them when it linearizes at that trial once accepted:
/// the same points give the same answers, so each is asked for once.
#[derive(Debug, Default)]
pub(crate) struct FieldAnswers {
    x: Vec<Vector6<f64>>,
    answers: Vec<(f64, Vector3<f64>)>,
}

/// Where [`Problem::sphere_rows`] takes its distances from.
enum Source<'c> {
    /// The field (distances only unless Jacobians are formed).
    Ask,
    /// The field, every answer (with its gradient) kept.
    Record(&'c mut Vec<(f64, Vector3<f64>)>),
    /// Answers recorded at the same states.
    Replay(std::slice::Iter<'c, (f64, Vector3<f64>)>),
}

impl Source<'_> {
    fn query<F: DistanceQuery + ?Sized>(
        &mut self,
        field: &F,
        p: &Point3<f64>,
        jacobians: bool,
    ) -> (f64, Vector3<f64>) {
        match self {
            Source::Ask if jacobians => field.distance_and_gradient(p),
            Source::Ask => (field.distance(p), Vector3::zeros()),
            Source::Record(answers) => {
                let answer = field.distance_and_gradient(p);
                answers.push(answer);
                answer
            }
            // Recorded at the same states in the same order: never exhausted.
            Source::Replay(answers) => {
                answers.next().copied().unwrap_or_else(|| field.distance_and_gradient(p))
            }
        }
    }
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
}

#[derive(Debug)]
pub(crate) struct Problem<'a, F: ?Sized> {
    field: &'a F,
    spheres: &'a [SphereInBase],
    weights: Weights,
    start: Vector6<f64>,
    goal: Vector6<f64>,
    states: usize,
    dt: f64,
    whiten: Matrix2<f64>,
    interpolations: Vec<Interpolation>,
}

impl<'a, F: DistanceQuery + ?Sized> Problem<'a, F> {
    /// A problem over `states ≥ 2` support states `dt` apart.
    pub(crate) fn new(
        field: &'a F,
        spheres: &'a [SphereInBase],
        weights: Weights,
        dt: f64,
        states: usize,
        start: Vector6<f64>,
        goal: Vector6<f64>,
    ) -> Self {
        debug_assert!(states >= 2);
        let checks = weights.interpolation;
        let interpolations =
            (1..=checks).map(|j| Interpolation::new(dt, dt * j as f64 / (checks + 1) as f64)).collect();
        let whiten = gp::whitening(dt, weights.qc);
        Self { field, spheres, weights, start, goal, states, dt, whiten, interpolations }
    }

    pub(crate) fn cost(&self, x: &[Vector6<f64>]) -> f64 {
        let mut sink = CostSink::default();
        self.visit(x, &mut sink, &mut Source::Ask);
        sink.0
    }

    /// The obstacle cost attributed to each interval: interval `i` holds the
    /// checks strictly inside it and support state `i + 1` (interval 0 also
    /// support state 0).
    pub(crate) fn obstacle_cost_by_interval(&self, x: &[Vector6<f64>]) -> Vec<f64> {
        let mut costs = vec![0.0; self.states - 1];
        for (i, state) in x.iter().enumerate() {
            let pose = Vector3::new(state[0], state[1], state[2]);
            let c = self.pose_obstacle_cost(&pose);
            costs[i.saturating_sub(1)] += c;
        }
        for i in 0..self.states - 1 {
            for at in &self.interpolations {
                costs[i] += self.pose_obstacle_cost(&interpolated_pose(&x[i], &x[i + 1], at));
            }
        }
        costs
    }

    fn pose_obstacle_cost(&self, pose: &Vector3<f64>) -> f64 {
        let mut cost = 0.0;
        self.sphere_rows(pose, false, &mut Source::Ask, |r, _| cost += 0.5 * r * r);
        cost
    }

    /// Every residual row of the problem, in a fixed order (the field is
    /// asked in the same order whatever the sink).
    fn visit<S: RowSink>(&self, x: &[Vector6<f64>], sink: &mut S, source: &mut Source) {
        debug_assert_eq!(x.len(), self.states);
        let last = self.states - 1;
        let w = &self.weights;
        let fix = 1.0 / w.fix_sigma;
        for (state, target, i) in [(&x[0], &self.start, 0), (&x[last], &self.goal, last)] {
            for k in 0..6 {
                sink.row((state[k] - target[k]) * fix, i, &(Vector6::ith(k, fix)), None);
            }
        }
        for i in 0..last {
            self.gp_rows(&x[i], &x[i + 1], i, sink);
            for at in &self.interpolations {
                let state = interpolated_state(&x[i], &x[i + 1], at);
                let pose = state.fixed_rows::<3>(0).into_owned();
                let mut interpolated_row = |r: f64, j: &Vector6<f64>| {
                    // An inactive hinge has a zero Jacobian: skip chaining it.
                    if S::JACOBIANS && r != 0.0 {
                        sink.row(r, i, &chain(j, &at.lambda), Some(&chain(j, &at.psi)));
                    } else {
                        sink.row(r, i, &Vector6::zeros(), Some(&Vector6::zeros()));
                    }
                };
                self.sphere_rows(&pose, S::JACOBIANS, source, |r, g| {
                    interpolated_row(r, &Vector6::new(g.x, g.y, g.z, 0.0, 0.0, 0.0))
                });
                if w.interpolated_velocity_limits {
                    for (r, j) in self.velocity_hinges(&state) {
                        interpolated_row(r, &j);
                    }
                }
            }
        }
        for (i, state) in x.iter().enumerate() {
            let pose = Vector3::new(state[0], state[1], state[2]);
            self.sphere_rows(&pose, S::JACOBIANS, source, |r, g| {
                sink.row(r, i, &Vector6::new(g.x, g.y, g.z, 0.0, 0.0, 0.0), None)
            });
            for (r, j) in self.velocity_hinges(state) {
                sink.row(r, i, &j, None);
            }
        }
    }

    /// The GP prior's error `Φ x_i − x_{i+1}`, whitened per axis.
    fn gp_rows(&self, a: &Vector6<f64>, b: &Vector6<f64>, i: usize, sink: &mut impl RowSink) {
        let r = &self.whiten;
        let dt = self.dt;
        for axis in 0..3 {
            let (p, v) = (axis, axis + 3);
            let e_p = a[p] + dt * a[v] - b[p];
            let e_v = a[v] - b[v];
            // Row 0 of R e: r00 e_p + r01 e_v; row 1: r11 e_v.
            let mut first = Vector6::zeros();
            let mut second = Vector6::zeros();
            first[p] = r[(0, 0)];
            first[v] = r[(0, 0)] * dt + r[(0, 1)];
            second[p] = -r[(0, 0)];
            second[v] = -r[(0, 1)];
            sink.row(r[(0, 0)] * e_p + r[(0, 1)] * e_v, i, &first, Some(&second));
            let mut first = Vector6::zeros();
            let mut second = Vector6::zeros();
            first[v] = r[(1, 1)];
            second[v] = -r[(1, 1)];
            sink.row(r[(1, 1)] * e_v, i, &first, Some(&second));
        }
    }

    /// The hinge residual of each body sphere at `pose` and, if `jacobians`,
    /// its gradient with respect to the pose (zero otherwise).
    fn sphere_rows(
        &self,
        pose: &Vector3<f64>,
        jacobians: bool,
        source: &mut Source,
        mut emit: impl FnMut(f64, Vector3<f64>),
    ) {
        let w = &self.weights;
        let inv = 1.0 / w.sigma_obstacle;
        let (s, c) = pose[2].sin_cos();
        for sphere in self.spheres {
            let [cx, cy, cz] = sphere.centre;
            let centre_in_world = Point3::new(pose[0] + c * cx - s * cy, pose[1] + s * cx + c * cy, cz);
            let (d, grad) = source.query(self.field, &centre_in_world, jacobians);
            let violation = w.epsilon + sphere.radius - d;
            // A NaN distance passes through, so that the solver reports a non-finite cost.
            if violation <= 0.0 {
                emit(0.0, Vector3::zeros());
                continue;
            }
            let d_theta = grad.x * (-s * cx - c * cy) + grad.y * (c * cx - s * cy);
            emit(violation * inv, -inv * Vector3::new(grad.x, grad.y, d_theta));
        }
    }

    /// Hinges on the base-frame velocity `(c ẋ + s ẏ, −s ẋ + c ẏ, θ̇)` of
    /// `state`: whitened residuals and their Jacobians with respect to it.
    fn velocity_hinges(&self, state: &Vector6<f64>) -> [(f64, Vector6<f64>); 3] {
        let w = &self.weights;
        let inv = 1.0 / w.velocity_sigma;
        let (s, c) = state[2].sin_cos();
        let (vx, vy) = (state[3], state[4]);
        let forward = c * vx + s * vy;
        let left = -s * vx + c * vy;
        let rows = [
            (forward, Vector6::new(0.0, 0.0, left, c, s, 0.0)),
            (left, Vector6::new(0.0, 0.0, -forward, -s, c, 0.0)),
            (state[5], Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)),
        ];
        let limits = w.velocity_limits;
        std::array::from_fn(|k| {
            let (v, jacobian) = rows[k];
            let (excess, sign) = if v > limits[k] {
                (v - limits[k], 1.0)
            } else if v < -limits[k] {
                (-limits[k] - v, -1.0)
            } else {
                (0.0, 0.0)
            };
            (excess * inv, jacobian * (sign * inv))
        })
    }
}

/// The pose part of the GP mean `Λ x_a + Ψ x_b`.
pub(crate) fn interpolated_pose(a: &Vector6<f64>, b: &Vector6<f64>, at: &Interpolation) -> Vector3<f64> {
    let (l0, l1) = (at.lambda[(0, 0)], at.lambda[(0, 1)]);
    let (p0, p1) = (at.psi[(0, 0)], at.psi[(0, 1)]);
    Vector3::from_fn(|k, _| l0 * a[k] + l1 * a[k + 3] + p0 * b[k] + p1 * b[k + 3])
}

/// The GP mean `Λ x_a + Ψ x_b`, pose and velocity.
pub(crate) fn interpolated_state(a: &Vector6<f64>, b: &Vector6<f64>, at: &Interpolation) -> Vector6<f64> {
    Vector6::from_fn(|row, _| {
        let (k, m) = (row % 3, row / 3);
        at.lambda[(m, 0)] * a[k]
            + at.lambda[(m, 1)] * a[k + 3]
            + at.psi[(m, 0)] * b[k]
            + at.psi[(m, 1)] * b[k + 3]
    })
}

impl<F: DistanceQuery + ?Sized> LeastSquares<6> for Problem<'_, F> {
    type Memo = FieldAnswers;

    fn states(&self) -> usize {
        self.states
    }

    /// [`Problem::cost`], keeping the field's answers at `x` in `answers`.
    fn cost_recording(&self, x: &[Vector6<f64>], answers: &mut FieldAnswers) -> f64 {
        answers.x.clear();
        answers.x.extend_from_slice(x);
        answers.answers.clear();
        let mut sink = CostSink::default();
        self.visit(x, &mut sink, &mut Source::Record(&mut answers.answers));
        sink.0
    }

    /// The normal equations at `x`. With `answers` recorded at these very
    /// states they are replayed (half the field queries); otherwise, the
    /// reference, every distance is asked of the field. Both give the same
    /// bits (tested).
    fn linearize_with(&self, x: &[Vector6<f64>], eq: &mut NormalEquations, answers: &FieldAnswers) {
        eq.clear();
        if answers.x == x {
            self.visit(x, eq, &mut Source::Replay(answers.answers.iter()));
        } else {
            self.visit(x, eq, &mut Source::Ask);
        }
    }
}

/// Chains a Jacobian `j` with respect to an interpolated state through the
/// per-axis 2 × 2 coefficient matrix `m` (Λ or Ψ) onto a support state.
fn chain(j: &Vector6<f64>, m: &Matrix2<f64>) -> Vector6<f64> {
    let (m00, m01, m10, m11) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    Vector6::new(
        j[0] * m00 + j[3] * m10,
        j[1] * m00 + j[4] * m10,
        j[2] * m00 + j[5] * m10,
        j[0] * m01 + j[3] * m11,
        j[1] * m01 + j[4] * m11,
        j[2] * m01 + j[5] * m11,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PlannerConfig;
    use crate::field::{BoxField, BoxFootprint};
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// Stacks the rows into a dense residual vector and Jacobian.
    struct DenseRows {
        states: usize,
        residuals: Vec<f64>,
        jacobian: Vec<DVector<f64>>,
    }

    impl RowSink for DenseRows {
        fn row(&mut self, r: f64, i: usize, first: &Vector6<f64>, second: Option<&Vector6<f64>>) {
            let mut row = DVector::zeros(6 * self.states);
            row.fixed_rows_mut::<6>(6 * i).copy_from(first);
            if let Some(second) = second {
                row.fixed_rows_mut::<6>(6 * (i + 1)).copy_from(second);
            }
            self.residuals.push(r);
            self.jacobian.push(row);
        }
    }

    fn dense<F: DistanceQuery>(problem: &Problem<'_, F>, x: &[Vector6<f64>]) -> (DVector<f64>, DMatrix<f64>) {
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
        }
    }

    /// The default body on the built-in robot.
    fn body(config: &PlannerConfig) -> Vec<SphereInBase> {
        let robot = sightline_core::RobotModel::builtin_hsr();
        crate::place_spheres(&config.body_spheres, &robot, &Default::default()).unwrap()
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

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn analytic_jacobian_matches_finite_differences(noise in proptest::collection::vec(-1.0..1.0f64, 48)) {
            let config = PlannerConfig::default();
            let field = field();
            let x = states(&noise);
            let goal = Vector6::new(2.0, 0.0, 1.5, 0.0, 0.0, 0.0);
            let body = body(&config);
            let problem = Problem::new(&field, &body, weights(&config), 0.5, x.len(), x[0] * 0.9, goal);
            let (r, j) = dense(&problem, &x);
            prop_assert!(r.iter().filter(|&&v| v != 0.0).count() > 50, "too few active rows");
            let h = 1e-6;
            let mut max_error: f64 = 0.0;
            for col in 0..6 * x.len() {
                let mut plus = x.clone();
                let mut minus = x.clone();
                plus[col / 6][col % 6] += h;
                minus[col / 6][col % 6] -= h;
                let (rp, rm) = (dense(&problem, &plus).0, dense(&problem, &minus).0);
                let fd = (&rp - &rm) / (2.0 * h);
                for row in 0..r.len() {
                    // A hinge switching inside ±h has no derivative to compare.
                    if (rp[row] == 0.0) != (rm[row] == 0.0) {
                        continue;
                    }
                    let scale = 1.0 + j[(row, col)].abs();
                    max_error = max_error.max((fd[row] - j[(row, col)]).abs() / scale);
                }
            }
            prop_assert!(max_error < 1e-4, "max relative error {max_error}");
        }

        #[test]
        fn banded_normal_equations_match_the_dense_reference(
            noise in proptest::collection::vec(-1.0..1.0f64, 48),
            lambda in 1e-2..1e3f64,
        ) {
            let config = PlannerConfig::default();
            let field = field();
            let x = states(&noise);
            let goal = Vector6::new(2.0, 0.0, 1.5, 0.0, 0.0, 0.0);
            let body = body(&config);
            let problem = Problem::new(&field, &body, weights(&config), 0.5, x.len(), x[0], goal);
            let (r, j) = dense(&problem, &x);
            prop_assert!((problem.cost(&x) - 0.5 * r.norm_squared()).abs() <= 1e-9 * (1.0 + problem.cost(&x)));
            let mut eq = NormalEquations::zeros(x.len());
            problem.linearize_with(&x, &mut eq, &FieldAnswers::default());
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
        }
    }

    proptest! {
        #[test]
        fn replayed_field_answers_give_the_same_bits_as_asking_the_field(
            noise in proptest::collection::vec(-1.0..1.0f64, 48),
            other in proptest::collection::vec(-1.0..1.0f64, 48),
        ) {
            let config = PlannerConfig::default();
            let field = field();
            let x = states(&noise);
            let goal = Vector6::new(2.0, 0.0, 1.5, 0.0, 0.0, 0.0);
            let body = body(&config);
            let problem = Problem::new(&field, &body, weights(&config), 0.5, x.len(), x[0], goal);
            let mut answers = FieldAnswers::default();
            let cost = problem.cost_recording(&x, &mut answers);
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
        let problem = Problem::new(&field, &body, w, 0.5, x.len(), x[0], x[7]);
        let by_interval = problem.obstacle_cost_by_interval(&x);
        assert_eq!(by_interval.len(), 7);
        assert!(by_interval.iter().any(|&c| c > 1.0));
        let total: f64 = by_interval.iter().sum();
        assert!((total - problem.cost(&x)).abs() < 1e-6 * total, "{total} vs {}", problem.cost(&x));
    }
}
