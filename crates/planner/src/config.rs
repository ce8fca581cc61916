//! The planner's section of a scene and its validation.

use serde::{Deserialize, Serialize};
use sightline_core::field::{self, FieldError};
use sightline_core::world::BaseLimits;

use nalgebra::Point3;
use sightline_core::{BasePose, JointState, RobotModel, wrap_angle};

use crate::PlannerOptions;

/// Shortest and longest time between support states (s).
pub const SUPPORT_DT_RANGE: [f64; 2] = [0.01, 10.0];

/// Most collision checks between two support states.
pub const MAX_INTERPOLATION: u32 = 100;

/// Most Levenberg–Marquardt iterations per solve.
pub const MAX_ITERATIONS: u32 = 10_000;

/// Most spheres in the body model.
pub const MAX_BODY_SPHERES: usize = 64;

/// Largest body sphere radius, centre offset from the base and obstacle margin ε (m).
pub const MAX_BODY_EXTENT: f64 = 10.0;

/// Most support intervals in one plan: the horizon is allocated and solved as one banded system.
pub const MAX_HORIZON_INTERVALS: usize = 2000;

/// A sphere of the planner's body model, fixed on one of the robot's links.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySphere {
    /// The URDF link it rides on (the base unless said): a sphere on the arm
    /// or the torso moves with their joints.
    #[serde(default = "base_link")]
    pub link: String,
    /// In the link's frame.
    pub centre: [f64; 3],
    pub radius: f64,
}

fn base_link() -> String {
    BodySphere::BASE_LINK.to_owned()
}

impl BodySphere {
    pub const BASE_LINK: &str = "base_link";

    /// A sphere on the base.
    pub fn on_base(centre: [f64; 3], radius: f64) -> Self {
        Self { link: base_link(), centre, radius }
    }
}

/// A body sphere placed in the base frame at the robot's joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereInBase {
    pub centre: [f64; 3],
    pub radius: f64,
}

/// A body sphere fixed on one of the robot's links (by index), in the link's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LinkSphere {
    pub(crate) link: usize,
    pub(crate) centre: Point3<f64>,
    pub(crate) radius: f64,
}

/// Finds every sphere's link on the robot. A sphere on a link the robot does
/// not have, or on one that moves with the head (which the planner neither
/// plans nor follows), is an error at `{list}[i].link`.
pub(crate) fn link_spheres(
    list: &str,
    spheres: &[BodySphere],
    robot: &RobotModel,
) -> Result<Vec<LinkSphere>, FieldError> {
    spheres
        .iter()
        .enumerate()
        .map(|(i, sphere)| {
            let field = || format!("{list}[{i}].link");
            let link = robot.link_index(&sphere.link).ok_or_else(|| {
                FieldError::new(
                    field(),
                    format!("`{}` is not a link of the robot `{}`", sphere.link, robot.name()),
                )
            })?;
            if robot.moves_with_head(link) {
                return Err(FieldError::new(
                    field(),
                    format!(
                        "`{}` moves with the head, which the planner does not follow: put the sphere on the \
                         link under the head (e.g. torso_lift_link) large enough for every pan and tilt",
                        sphere.link
                    ),
                ));
            }
            Ok(LinkSphere { link, centre: Point3::from(sphere.centre), radius: sphere.radius })
        })
        .collect()
}

/// Places every sphere in the base frame by the robot's forward kinematics at
/// `joints`; an unknown link, or one that moves with the head, is an error at
/// `body_spheres[i].link`.
pub fn place_spheres(
    spheres: &[BodySphere],
    robot: &RobotModel,
    joints: &JointState,
) -> Result<Vec<SphereInBase>, FieldError> {
    let base_from_links = robot.base_from_links(joints);
    Ok(link_spheres("body_spheres", spheres, robot)?
        .into_iter()
        .map(|s| SphereInBase {
            centre: (base_from_links[s.link] * s.centre).coords.into(),
            radius: s.radius,
        })
        .collect())
}

/// Which of the map's distance fields the body's spheres read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ObstacleField {
    /// The 2D ground field: every occupied voxel of the robot's height band
    /// (0.05–1.5 m) blocks its whole column.
    #[default]
    Ground,
    /// The 3D field of every occupied voxel above the floor: a sphere is as
    /// far from an obstacle as it truly is, so the body may pass under an
    /// overhang it clears (the guide's 2D search still reads the ground field).
    Volume,
}

/// GPMP2 planner parameters; defaults are the reference code's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Time between support states (s).
    pub support_dt: f64,
    /// Horizon = distance to goal / this speed (m/s), rounded to whole support steps.
    pub horizon_speed: f64,
    /// Constant-velocity GP prior's power spectral density (Qc = qc·I).
    pub qc: f64,
    /// Obstacle hinge loss safety margin ε (m) and its σ.
    pub epsilon: f64,
    pub sigma_obstacle: f64,
    /// Collision checks interpolated between support states.
    pub interpolation: u32,
    /// Velocity limits (m/s, rad/s) enforced by a cost.
    pub max_velocity: BaseLimits,
    /// Levenberg–Marquardt initial damping and relative-decrease stopping threshold.
    pub initial_lambda: f64,
    pub relative_threshold: f64,
    pub max_iterations: u32,
    /// How often the current plan is checked (Hz)…
    pub replan_hz: f64,
    /// …or towards a whole-body goal (the reference: every 0.2 s).
    pub whole_body_replan_hz: f64,
    /// Goal tolerance: |x|, |y| (m) and |θ| (rad).
    pub goal_tolerance: BaseLimits,
    /// The body model for obstacle costs: spheres on the base, the torso or
    /// any link below the head, placed at the robot's held joints for a
    /// base-only plan.
    pub body_spheres: Vec<BodySphere>,
    /// The arm's spheres, which a whole-body plan adds to the body's and
    /// moves with the arm joints (a base-only plan has the arm held inside
    /// the body's spheres).
    pub arm_spheres: Vec<BodySphere>,
    /// A whole-body plan's speed limits on the arm joints (lift m/s, the rest
    /// rad/s), enforced by a cost.
    pub max_arm_velocity: [f64; 5],
    /// A whole-body goal is reached once every arm joint is within this of
    /// its goal (m, rad), and the base within `goal_tolerance`.
    pub arm_goal_tolerance: f64,
    /// The distance field the spheres read.
    pub obstacle_field: ObstacleField,
    /// The global guide that GPMP2 starts from, and when the robot counts as stuck.
    pub guide: GuideConfig,
}

/// The global guide ([`crate::find_guide`]) and the receding horizon's rules
/// for being stuck and for a goal that cannot be reached.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuideConfig {
    /// Cell edge of the grid search (m).
    pub cell_m: f64,
    /// For a field without bounds: the searched area is the start–goal box grown by this (m).
    pub search_margin_m: f64,
    /// Checks in a row without `progress_m` of progress (along the guide, or
    /// in straight distance to the goal) before the robot counts as stuck: a
    /// fresh guide from where it is, asking for more clearance, and a replan
    /// from it rather than from the old plan.
    pub stuck_checks: u32,
    pub progress_m: f64,
    /// The episode ends `unreachable` once no route to the goal has existed in
    /// the known map for this long (s).
    pub unreachable_patience_s: f64,
}

impl Default for GuideConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.1,
            search_margin_m: 3.0,
            // 5 s at the reference's 10 Hz: time to move 0.6 m at the horizon speed.
            stuck_checks: 50,
            progress_m: 0.1,
            unreachable_patience_s: 10.0,
        }
    }
}

/// Most checks of the stuck rule, and longest patience (s, a day).
pub const MAX_STUCK_CHECKS: u32 = 100_000;
pub const MAX_PATIENCE_S: f64 = 86_400.0;

impl GuideConfig {
    /// `cell_m` in [0.01, 1] m, a positive margin and progress within
    /// [`MAX_BODY_EXTENT`], `1 ≤ stuck_checks ≤` [`MAX_STUCK_CHECKS`], and
    /// `0 ≤ unreachable_patience_s ≤` [`MAX_PATIENCE_S`].
    pub fn validate(&self) -> Result<(), FieldError> {
        field::within("cell_m", self.cell_m, 0.01, 1.0)?;
        field::positive_at_most("search_margin_m", self.search_margin_m, MAX_BODY_EXTENT)?;
        field::positive_at_most("progress_m", self.progress_m, MAX_BODY_EXTENT)?;
        if !(1..=MAX_STUCK_CHECKS).contains(&self.stuck_checks) {
            return Err(FieldError::new(
                "stuck_checks",
                format!("must be between 1 and {MAX_STUCK_CHECKS}, got {}", self.stuck_checks),
            ));
        }
        field::within("unreachable_patience_s", self.unreachable_patience_s, 0.0, MAX_PATIENCE_S)
    }
}

impl Default for PlannerConfig {
    fn default() -> Self {
        let s = |x: f64, y: f64, z: f64, radius: f64| BodySphere::on_base([x, y, z], radius);
        Self {
            support_dt: 0.5,
            horizon_speed: 0.12,
            qc: 0.1,
            epsilon: 0.5,
            sigma_obstacle: 0.05,
            interpolation: 4,
            max_velocity: BaseLimits { x: 0.15, y: 0.15, theta: 0.5 },
            initial_lambda: 100.0,
            relative_threshold: 1e-2,
            max_iterations: 100,
            replan_hz: 10.0,
            whole_body_replan_hz: 5.0,
            goal_tolerance: BaseLimits { x: 0.05, y: 0.05, theta: 0.1 },
            // The reference code's HSR sphere model (FACTS.md).
            body_spheres: vec![
                s(0.14, 0.0, 0.13, 0.22),
                s(-0.14, 0.0, 0.13, 0.22),
                s(0.0, 0.14, 0.13, 0.22),
                s(0.0, -0.14, 0.13, 0.22),
                s(-0.07, 0.07, 0.35, 0.27),
                s(-0.07, -0.07, 0.35, 0.27),
                s(-0.07, 0.07, 0.62, 0.27),
                s(-0.07, -0.07, 0.62, 0.27),
                // The head rides on the torso, which rises with the arm's lift: at
                // z 0.752 + 0.118 = 0.87 m with the lift down.
                BodySphere { link: "torso_lift_link".into(), centre: [0.0, 0.0, 0.118], radius: 0.27 },
            ],
            // The reference's arm and torso radii (FACTS.md), placed along this
            // URDF's links so that they cover its collision shapes: the
            // torso column on the lift carriage, the shoulder box (which the
            // reference lacks), the upper arm, the elbow, the wrist and the
            // fingers (tested to hold every point of the arm's shapes).
            arm_spheres: [
                ("arm_lift_link", [0.0, 0.0, 0.10], 0.11),
                ("arm_lift_link", [0.0, 0.0, 0.20], 0.11),
                ("arm_lift_link", [0.0, 0.0, 0.30], 0.11),
                ("arm_lift_link", [0.12, 0.075, -0.04], 0.14),
                ("arm_flex_link", [0.005, 0.0, 0.0], 0.11),
                ("arm_flex_link", [0.005, 0.0, 0.12], 0.11),
                ("arm_flex_link", [0.005, 0.0, 0.22], 0.11),
                ("arm_roll_link", [0.0, 0.0, 0.0], 0.10),
                ("hand_palm_link", [0.0, 0.0, -0.04], 0.09),
                ("hand_palm_link", [0.0, 0.04, 0.01], 0.04),
                ("hand_palm_link", [0.0, -0.04, 0.01], 0.04),
                ("hand_palm_link", [0.0, 0.04, 0.05], 0.04),
                ("hand_palm_link", [0.0, -0.04, 0.05], 0.04),
                // Between the fingers: this URDF's hand is a solid block.
                ("hand_palm_link", [0.0, 0.0, 0.03], 0.06),
            ]
            .into_iter()
            .map(|(link, centre, radius)| BodySphere { link: link.into(), centre, radius })
            .collect(),
            max_arm_velocity: [0.1, 0.3, 1.0, 1.0, 1.0],
            arm_goal_tolerance: 0.02,
            obstacle_field: ObstacleField::Ground,
            guide: GuideConfig::default(),
        }
    }
}

impl PlannerConfig {
    /// Every parameter: `support_dt` in [`SUPPORT_DT_RANGE`], positive finite
    /// speeds, σs, λ and rates, a margin `0 ≤ ε ≤` [`MAX_BODY_EXTENT`],
    /// `interpolation ≤` [`MAX_INTERPOLATION`], velocity limits above the
    /// default options' margin, `1 ≤ max_iterations ≤` [`MAX_ITERATIONS`], a
    /// positive goal tolerance, and 1 to [`MAX_BODY_SPHERES`] spheres of positive
    /// radius within [`MAX_BODY_EXTENT`] of the base.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.validate_with(&PlannerOptions::default())
    }

    /// The reference's horizon: distance to goal at the horizon speed, in
    /// whole support steps; at least one step, and enough to turn to the goal
    /// heading within the turn-rate limit.
    pub fn horizon_intervals(&self, start: &BasePose, goal: &BasePose) -> usize {
        let by_distance = start.distance_to(goal) / self.horizon_speed / self.support_dt;
        let by_turn = wrap_angle(goal.theta - start.theta).abs() / self.max_velocity.theta / self.support_dt;
        (by_distance.max(by_turn).ceil() as usize).max(1)
    }

    /// As [`PlannerConfig::validate`], with the velocity-limit margin of `options`.
    pub fn validate_with(&self, options: &PlannerOptions) -> Result<(), FieldError> {
        let [lo, hi] = SUPPORT_DT_RANGE;
        field::within("support_dt", self.support_dt, lo, hi)?;
        field::positive("horizon_speed", self.horizon_speed)?;
        field::positive("qc", self.qc)?;
        field::within("epsilon", self.epsilon, 0.0, MAX_BODY_EXTENT)?;
        field::positive("sigma_obstacle", self.sigma_obstacle)?;
        if self.interpolation > MAX_INTERPOLATION {
            return Err(FieldError::new(
                "interpolation",
                format!("must be at most {MAX_INTERPOLATION}, got {}", self.interpolation),
            ));
        }
        self.max_velocity.validate_positive().map_err(|e| e.within("max_velocity"))?;
        for (limit, axis) in
            [(self.max_velocity.x, "x"), (self.max_velocity.y, "y"), (self.max_velocity.theta, "theta")]
        {
            above_margin(format!("max_velocity.{axis}"), limit, options.velocity_limit_margin)?;
        }
        field::positive("initial_lambda", self.initial_lambda)?;
        field::non_negative("relative_threshold", self.relative_threshold)?;
        if !(1..=MAX_ITERATIONS).contains(&self.max_iterations) {
            return Err(FieldError::new(
                "max_iterations",
                format!("must be between 1 and {MAX_ITERATIONS}, got {}", self.max_iterations),
            ));
        }
        field::positive("replan_hz", self.replan_hz)?;
        field::positive("whole_body_replan_hz", self.whole_body_replan_hz)?;
        self.goal_tolerance.validate_positive().map_err(|e| e.within("goal_tolerance"))?;
        if !(1..=MAX_BODY_SPHERES).contains(&self.body_spheres.len()) {
            return Err(FieldError::new(
                "body_spheres",
                format!("must hold 1 to {MAX_BODY_SPHERES} spheres, got {}", self.body_spheres.len()),
            ));
        }
        if self.body_spheres.len() + self.arm_spheres.len() > MAX_BODY_SPHERES {
            return Err(FieldError::new(
                "arm_spheres",
                format!(
                    "the body and the arm hold at most {MAX_BODY_SPHERES} spheres together, got {} + {}",
                    self.body_spheres.len(),
                    self.arm_spheres.len()
                ),
            ));
        }
        for (name, spheres) in [("body_spheres", &self.body_spheres), ("arm_spheres", &self.arm_spheres)] {
            for (i, sphere) in spheres.iter().enumerate() {
                let within = |e: FieldError| e.within(format!("{name}[{i}]"));
                for (k, &c) in sphere.centre.iter().enumerate() {
                    field::within(&format!("centre[{k}]"), c, -MAX_BODY_EXTENT, MAX_BODY_EXTENT)
                        .map_err(within)?;
                }
                field::positive_at_most("radius", sphere.radius, MAX_BODY_EXTENT).map_err(within)?;
            }
        }
        for (k, &limit) in self.max_arm_velocity.iter().enumerate() {
            above_margin(format!("max_arm_velocity[{k}]"), limit, options.velocity_limit_margin)?;
        }
        field::positive("arm_goal_tolerance", self.arm_goal_tolerance)?;
        self.guide.validate().map_err(|e| e.within("guide"))
    }
}

/// A velocity limit the hinge's margin leaves room under: finite and above `margin`.
fn above_margin(field: String, limit: f64, margin: f64) -> Result<(), FieldError> {
    if limit.is_finite() && limit > margin {
        return Ok(());
    }
    Err(FieldError::new(
        field,
        format!("must be finite and exceed the velocity-limit margin {margin}, got {limit}"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(config: PlannerConfig) -> String {
        config.validate().expect_err("a bad value").field
    }

    #[test]
    fn spheres_ride_on_their_links_at_the_held_joints() {
        use sightline_core::ArmJoints;
        let robot = RobotModel::builtin_hsr();
        let hand = BodySphere { link: "hand_palm_link".into(), centre: [0.0, 0.0, 0.0], radius: 0.05 };
        let spheres = [BodySphere::on_base([0.1, 0.0, 0.2], 0.2), hand];
        let at = |arm: ArmJoints| {
            place_spheres(&spheres, &robot, &JointState { arm, ..JointState::default() }).unwrap()
        };
        let (stowed, forward) = (at(ArmJoints::GO), at(ArmJoints::NEUTRAL));
        assert_eq!(
            stowed[0],
            SphereInBase { centre: [0.1, 0.0, 0.2], radius: 0.2 },
            "on the base it stays put"
        );
        assert_eq!(forward[0], stowed[0]);
        // The palm: 0.1405 m out from the wrist, beside the body stowed, ahead of the shoulder in neutral.
        let [x, y, z] = forward[1].centre;
        // (Neutral bends the wrist by 1.57 rad, a hair short of π/2.)
        assert!(
            (x - 0.2865).abs() < 1e-3 && (y - 0.078).abs() < 1e-9 && (z - 0.673).abs() < 1e-3,
            "{forward:?}"
        );
        assert!(stowed[1].centre[0] < 0.15 && stowed[1].centre[1] < 0.0, "{stowed:?}");
        let raised = at(ArmJoints { lift: 0.3, ..ArmJoints::NEUTRAL });
        assert!((raised[1].centre[2] - z - 0.3).abs() < 1e-12);

        // The default head sphere rises with the torso, by half the lift.
        let default = PlannerConfig::default().body_spheres;
        let head = |lift: f64| {
            let arm = ArmJoints { lift, ..ArmJoints::GO };
            place_spheres(&default, &robot, &JointState { arm, ..JointState::default() }).unwrap()[8]
        };
        assert_eq!(head(0.0), SphereInBase { centre: [0.0, 0.0, 0.87], radius: 0.27 });
        assert!((head(0.4).centre[2] - 1.07).abs() < 1e-12);

        let unknown = BodySphere { link: "gripper".into(), ..spheres[1].clone() };
        let err = place_spheres(&[spheres[0].clone(), unknown], &robot, &JointState::default()).unwrap_err();
        assert_eq!(err.field, "body_spheres[1].link");
        assert!(err.problem.contains("`gripper`") && err.problem.contains("hsr"), "{err}");
        let on_head = BodySphere { link: "head_tilt_link".into(), ..spheres[1].clone() };
        let err = place_spheres(&[on_head], &robot, &JointState::default()).unwrap_err();
        assert_eq!(err.field, "body_spheres[0].link");
        assert!(err.problem.contains("moves with the head"), "{err}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(16))]

        /// The default arm spheres (with the body's) hold every point of the
        /// arm's collision shapes, wherever the arm is in its ranges.
        #[test]
        fn the_default_spheres_cover_the_arms_shapes(s in proptest::collection::vec(0.0..1.0f64, 5)) {
            use sightline_core::ArmJoints;
            let robot = RobotModel::builtin_hsr();
            let limits = robot.arm_limits();
            let arm = ArmJoints::from_array(std::array::from_fn(|k| limits[k].lower + s[k] * (limits[k].upper - limits[k].lower)));
            let joints = JointState { arm, ..JointState::default() };
            let config = PlannerConfig::default();
            let mut spheres = config.body_spheres.clone();
            spheres.extend(config.arm_spheres.iter().cloned());
            let placed = place_spheres(&spheres, &robot, &joints).unwrap();
            let arm_links = ["arm_lift_link", "arm_flex_link", "arm_roll_link", "wrist_roll_link", "hand_palm_link"];
            let step = 0.01;
            let mut checked = 0;
            for (collision, pose) in robot.collisions().iter().zip(robot.base_from_collisions(&joints)) {
                if !arm_links.contains(&robot.link_names()[collision.link].as_str()) {
                    continue;
                }
                let reach = (collision.shape.bounding_radius() / step).ceil() as i32;
                for (i, j, k) in (-reach..=reach).flat_map(|i| (-reach..=reach).flat_map(move |j| (-reach..=reach).map(move |k| (i, j, k)))) {
                    let local = Point3::new(f64::from(i), f64::from(j), f64::from(k)) * step;
                    if !collision.shape.contains_local_point(&local) {
                        continue;
                    }
                    let p = pose * local;
                    checked += 1;
                    let covered = placed.iter().any(|s| (p - Point3::from(s.centre)).norm() <= s.radius);
                    proptest::prop_assert!(covered, "{} point {p} at {arm:?} is outside every sphere", collision.name);
                }
            }
            proptest::prop_assert!(checked > 1000, "{checked} points");
        }
    }

    #[test]
    fn the_default_is_valid_and_every_bad_value_is_named() {
        let d = PlannerConfig::default();
        assert_eq!(d.validate(), Ok(()));
        let with = |f: &dyn Fn(&mut PlannerConfig)| {
            let mut c = d.clone();
            f(&mut c);
            field_of(c)
        };
        assert_eq!(with(&|c| c.support_dt = 1e-6), "support_dt");
        assert_eq!(with(&|c| c.support_dt = 1e12), "support_dt");
        assert_eq!(with(&|c| c.horizon_speed = 0.0), "horizon_speed");
        assert_eq!(with(&|c| c.epsilon = f64::NAN), "epsilon");
        assert_eq!(with(&|c| c.interpolation = 4_000_000), "interpolation");
        assert_eq!(with(&|c| c.max_velocity.theta = 0.005), "max_velocity.theta");
        assert_eq!(with(&|c| c.relative_threshold = f64::NAN), "relative_threshold");
        assert_eq!(with(&|c| c.max_iterations = 0), "max_iterations");
        assert_eq!(with(&|c| c.goal_tolerance.y = -1.0), "goal_tolerance.y");
        assert_eq!(with(&|c| c.body_spheres.clear()), "body_spheres");
        assert_eq!(with(&|c| c.body_spheres[2].radius = -1.0), "body_spheres[2].radius");
        assert_eq!(with(&|c| c.body_spheres[8].centre[1] = f64::INFINITY), "body_spheres[8].centre[1]");
        assert_eq!(with(&|c| c.arm_spheres[3].radius = 0.0), "arm_spheres[3].radius");
        assert_eq!(with(&|c| c.arm_spheres = vec![c.arm_spheres[0].clone(); 60]), "arm_spheres");
        assert_eq!(with(&|c| c.max_arm_velocity[1] = f64::NAN), "max_arm_velocity[1]");
        assert_eq!(with(&|c| c.max_arm_velocity[4] = 0.0), "max_arm_velocity[4]");
        assert_eq!(with(&|c| c.arm_goal_tolerance = -0.1), "arm_goal_tolerance");
        assert_eq!(with(&|c| c.whole_body_replan_hz = 0.0), "whole_body_replan_hz");
        assert_eq!(with(&|c| c.guide.cell_m = 0.0), "guide.cell_m");
        assert_eq!(with(&|c| c.guide.stuck_checks = 0), "guide.stuck_checks");
        assert_eq!(with(&|c| c.guide.unreachable_patience_s = -1.0), "guide.unreachable_patience_s");
        assert_eq!(with(&|c| c.guide.search_margin_m = f64::NAN), "guide.search_margin_m");
    }
}
