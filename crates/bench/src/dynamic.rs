//! The randomized dynamic benchmark (`bench dynamic`): generated tasks of
//! static and moving obstacles in the reference room, each task one scene run
//! through the runner exactly as a scene file is.
//!
//! Task `k` of a seed draws everything from the ChaCha8 stream `k` of that
//! seed (as the 2D benchmark's environments), so a run with fewer tasks is a
//! prefix of a longer one. One task, in the room of `scenes/dynamic.ron`:
//!
//! - a start and a goal at least [`ParamsDynamic::min_start_goal_m`] apart,
//!   clear of the walls by the robot's clearance radius (its footprint plus
//!   [`ParamsDynamic::clearance_m`]), the robot facing the goal;
//! - moving obstacles (boxes or cylinders standing on the floor) whose
//!   straight or two-segment paths cross the straight start-to-goal line once,
//!   at a random point along it, at a random angle to the route from either
//!   side (under 90°: from behind, moving the robot's way; a two-segment
//!   path's first segment heads for the line within the same angles), at a constant
//!   speed, arriving at the crossing within ± [`ParamsDynamic::timing_s`] of
//!   a robot that drives the line at the planner's horizon speed (the speed
//!   its plans are timed at). A mover waits at its first point until it has
//!   to leave, then either passes and continues to the far wall, where it
//!   stays, or (the first mover of a share of the tasks) stops on the line,
//!   the paper's hardware case;
//! - static boxes and cylinders anywhere in the room, clear of the start and
//!   goal footprints, of each other and of the movers' paths (movers are
//!   kinematic and would pass through them).
//!
//! Every drawn range is a field of [`ParamsDynamic`] (a flag of `bench
//! dynamic`, written to `config.json`). A task is a [`Scene`]; its RON text
//! ([`Task::ron`]) is what the benchmark loads and runs and what
//! [`export`] writes, so an exported task replays the benchmark's episode.

use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Rotation2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sightline_core::world::{Door, Motion, Obstacle, RobotConfig, Room, Shape, Wall, Waypoint};
use sightline_core::{BasePose, JointState, RobotModel};
use sightline_gaze::{GazeConfig, GazeMethod};
use sightline_planner::{Planner, PlannerConfig};
use sightline_scene::{LoadedScene, MAX_TIME_LIMIT_S, Scene};
use sightline_sensor::{DepthNoise, SensorConfig};

use crate::results::BenchError;
use crate::tasks::TaskSpec;

/// The group the report tabulates these rows under (not `dynamic`: that is
/// the paper's one scene, with its own target).
pub const GROUP: &str = "random_dynamic";

/// Movers keep this far from the walls (m).
const WALL_GAP_M: f64 = 0.05;
/// A passing mover continues at least this far past the line (m).
const MIN_EXIT_M: f64 = 0.5;
/// Initial head tilt (rad): the shipped scenes' view of the floor ahead.
const HEAD_TILT: f64 = -0.5;
/// Structured-light depth noise σ = k·d², as the shipped scenes, so seeds differ.
const NOISE_SIGMA_PER_M2: f64 = 0.002;
/// Draws of one element (start/goal pair, mover, static) before the task is
/// drawn again, and draws of a whole task before the ranges count as infeasible.
const ELEMENT_ATTEMPTS: usize = 1000;
const TASK_ATTEMPTS: usize = 100;

/// The reference room (`scenes/dynamic.ron`, the reference code's Gazebo room):
/// 8.24 m × 8.23 m inside, 5.5 cm walls 1.99 m high, a 0.9 m door north.
pub fn reference_room() -> Room {
    Room {
        min: [-3.46, -3.94],
        max: [4.78, 4.29],
        wall_thickness: 0.055,
        wall_height: 1.99,
        doors: vec![Door { wall: Wall::North, centre: 0.0, width: 0.9 }],
    }
}

/// A closed interval of values to draw from, written `MIN..MAX` (or one value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Span<T> {
    pub min: T,
    pub max: T,
}

impl<T> Span<T> {
    pub const fn new(min: T, max: T) -> Self {
        Self { min, max }
    }
}

impl<T: PartialOrd + Copy> Span<T> {
    pub fn contains(&self, value: T) -> bool {
        self.min <= value && value <= self.max
    }
}

impl<T: std::str::FromStr + PartialOrd + std::fmt::Display + Copy> std::str::FromStr for Span<T> {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let value =
            |v: &str| v.trim().parse::<T>().map_err(|_| format!("`{s}`: expected MIN..MAX, e.g. 0.2..0.8"));
        let span = match s.split_once("..") {
            Some((lo, hi)) => Span::new(value(lo)?, value(hi)?),
            None => {
                let v = value(s)?;
                Span::new(v, v)
            }
        };
        // `!(a <= b)` also rejects NaN.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(span.min <= span.max) {
            return Err(format!("`{s}`: the minimum {} is above the maximum {}", span.min, span.max));
        }
        Ok(span)
    }
}

impl<T: std::fmt::Display> std::fmt::Display for Span<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}..{}", self.min, self.max)
    }
}

/// What decides a dynamic run's tasks: their number, the seed and every range
/// they are drawn from (defaults: issue #15).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParamsDynamic {
    pub tasks: usize,
    pub seed: u64,
    /// Shortest start-to-goal distance (m).
    pub min_start_goal_m: f64,
    /// Static obstacles per task, their widths (each side of a box, a
    /// cylinder's diameter) and heights (m).
    pub statics: Span<usize>,
    pub static_width_m: Span<f64>,
    pub static_height_m: Span<f64>,
    /// Moving obstacles per task, their widths and heights (m).
    pub movers: Span<usize>,
    pub mover_width_m: Span<f64>,
    pub mover_height_m: Span<f64>,
    /// Where a mover crosses the line: the distance from the start (m).
    pub crossing_m: Span<f64>,
    /// A mover's speed (m/s).
    pub mover_speed: Span<f64>,
    /// The angle between a mover's crossing direction and the robot's route
    /// (degrees, within (0, 180)); below 90 it comes from behind.
    pub crossing_angle_deg: Span<f64>,
    /// A mover's path length up to the crossing (m), at most what it covers
    /// by its arrival.
    pub approach_m: Span<f64>,
    /// The share of movers whose approach has two segments, and the turn
    /// between them (degrees).
    pub two_segment_share: f64,
    pub bend_deg: Span<f64>,
    /// A mover reaches the crossing within ± this of the robot (s).
    pub timing_s: f64,
    /// The share of tasks whose first mover stops on the line.
    pub stop_share: f64,
    /// Statics and movers keep this much more than the robot's footprint off
    /// the start and the goal, and the start and goal off the walls (m).
    pub clearance_m: f64,
    /// The episode's time limit (s).
    pub time_limit_s: f64,
    /// Seconds between gaze decisions (`gaze.period_s`; the paper's 0.5 s).
    pub gaze_period_s: f64,
}

impl ParamsDynamic {
    /// Issue #15's benchmark: 200 tasks.
    pub const DEFAULT: ParamsDynamic = ParamsDynamic {
        tasks: 200,
        seed: 0,
        min_start_goal_m: 4.0,
        statics: Span::new(0, 6),
        static_width_m: Span::new(0.2, 0.8),
        static_height_m: Span::new(0.2, 1.9),
        movers: Span::new(1, 3),
        mover_width_m: Span::new(0.3, 0.6),
        mover_height_m: Span::new(0.4, 1.8),
        crossing_m: Span::new(1.5, 4.0),
        mover_speed: Span::new(0.05, 0.15),
        crossing_angle_deg: Span::new(30.0, 150.0),
        approach_m: Span::new(1.0, 3.0),
        two_segment_share: 0.5,
        bend_deg: Span::new(20.0, 70.0),
        timing_s: 5.0,
        stop_share: 1.0 / 3.0,
        clearance_m: 0.3,
        // The scene default; the longest tasks (≈ 10 m at 0.12 m/s) take ≈ 90 s.
        time_limit_s: 180.0,
        gaze_period_s: 0.5,
    };

    /// Every value finite and every range ordered; sizes, speeds and
    /// distances positive; angles and shares within their bounds. Whether a
    /// task fits the room is found out by drawing it ([`task`]).
    pub fn validate(&self) -> Result<(), BenchError> {
        let bad = |flag: &str, what: String| Err(BenchError::Invalid(format!("--{flag}: {what}")));
        if self.tasks == 0 {
            return bad("tasks", "must be at least 1".into());
        }
        for (flag, span) in [("statics", self.statics), ("movers", self.movers)] {
            if span.min > span.max {
                return bad(flag, format!("the minimum {} is above the maximum {}", span.min, span.max));
            }
            if span.max > 64 {
                return bad(flag, format!("at most 64 obstacles, got {}", span.max));
            }
        }
        if self.movers.min == 0 {
            return bad("movers", "a dynamic task has at least 1 moving obstacle".into());
        }
        let spans = [
            ("static-width", self.static_width_m, 0.0, 10.0),
            ("static-height", self.static_height_m, 0.0, 10.0),
            ("mover-width", self.mover_width_m, 0.0, 10.0),
            ("mover-height", self.mover_height_m, 0.0, 10.0),
            ("crossing", self.crossing_m, 0.0, 100.0),
            ("mover-speed", self.mover_speed, 0.0, 10.0),
            ("crossing-angle", self.crossing_angle_deg, 0.0, 180.0),
            ("approach", self.approach_m, 0.0, 100.0),
        ];
        for (flag, span, lo, hi) in spans {
            if !(span.min.is_finite() && span.max.is_finite() && lo < span.min && span.max <= hi) {
                return bad(flag, format!("{span} must lie in ({lo}, {hi}]"));
            }
            if span.min > span.max {
                return bad(flag, format!("the minimum {} is above the maximum {}", span.min, span.max));
            }
        }
        if self.crossing_angle_deg.max >= 180.0 {
            return bad("crossing-angle", "a path at 180° never crosses the route".into());
        }
        if !(0.0 <= self.bend_deg.min && self.bend_deg.min <= self.bend_deg.max && self.bend_deg.max < 180.0)
        {
            return bad("bend", format!("{} must be an ordered range in [0, 180)", self.bend_deg));
        }
        for (flag, share) in [("two-segment-share", self.two_segment_share), ("stop-share", self.stop_share)]
        {
            if !(0.0..=1.0).contains(&share) {
                return bad(flag, format!("a share in [0, 1], got {share}"));
            }
        }
        for (flag, value) in [
            ("min-start-goal", self.min_start_goal_m),
            ("timing", self.timing_s),
            ("clearance", self.clearance_m),
        ] {
            if !(value.is_finite() && (0.0..=100.0).contains(&value)) {
                return bad(flag, format!("must be in [0, 100], got {value}"));
            }
        }
        if !(self.time_limit_s > 0.0 && self.time_limit_s <= MAX_TIME_LIMIT_S) {
            return bad(
                "time-limit",
                format!("must be in (0, {MAX_TIME_LIMIT_S}], got {}", self.time_limit_s),
            );
        }
        let max_period = sightline_gaze::MAX_PERIOD_S;
        if !(self.gaze_period_s > 0.0 && self.gaze_period_s <= max_period) {
            return bad("gaze-period", format!("must be in (0, {max_period}] s, got {}", self.gaze_period_s));
        }
        Ok(())
    }

    /// What `config.json` holds for a run: these parameters and what the
    /// generator takes from elsewhere (the room, the horizon speed, the
    /// robot's clearance radius), so a resumed run with any difference is refused.
    pub fn config(&self) -> serde_json::Value {
        let robot = RobotModel::builtin_hsr();
        let mut value = serde_json::to_value(self).expect("the parameters serialise");
        let object = value.as_object_mut().expect("the parameters are a struct");
        object.insert("room".into(), serde_json::to_value(reference_room()).expect("a room serialises"));
        object.insert("horizon_speed".into(), PlannerConfig::default().horizon_speed.into());
        object.insert("robot_clearance_radius_m".into(), robot_clearance(&robot, self).into());
        value
    }
}

impl Default for ParamsDynamic {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The robot's footprint radius: the larger of its collision shapes' and the
/// planner's body spheres' (m).
pub fn robot_footprint(robot: &RobotModel) -> f64 {
    // The default configuration is the one every scene validates against.
    let joints = JointState { head_tilt: HEAD_TILT, ..JointState::default() };
    let planner = Planner::new(PlannerConfig::default(), robot, &joints)
        .expect("the default planner configuration is valid");
    robot.footprint_radius(&joints).max(planner.footprint_radius())
}

fn robot_clearance(robot: &RobotModel, params: &ParamsDynamic) -> f64 {
    robot_footprint(robot) + params.clearance_m
}

/// Which side of the route a mover comes from, looking along the route.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    Left,
    Right,
}

/// What was drawn for one moving obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MoverPlan {
    pub name: String,
    /// The crossing's distance from the start along the line (m).
    pub crossing_m: f64,
    pub angle_deg: f64,
    pub from: Side,
    pub speed: f64,
    /// When a robot at the horizon speed reaches the crossing, and when the mover does (s).
    pub robot_arrival_s: f64,
    pub arrival_s: f64,
    /// The turn between the approach's two segments (degrees), if it has two.
    pub bend_deg: Option<f64>,
    /// It stays on the line once there.
    pub stops: bool,
}

/// One generated task: its scene and what was drawn for its movers.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    pub index: usize,
    pub scene: Scene,
    pub movers: Vec<MoverPlan>,
}

pub fn task_name(index: usize) -> String {
    format!("dynamic_{index:04}")
}

/// The tasks of a dynamic run: tasks × methods, the task outermost.
/// Task `index`'s scene seed (its sensor noise and trial draws): the run's
/// seed plus the index, so tasks do not share their noise and start offsets.
pub fn task_seed(params: &ParamsDynamic, index: usize) -> u64 {
    params.seed.wrapping_add(index as u64)
}

pub fn tasks(params: &ParamsDynamic, methods: &[GazeMethod]) -> Vec<TaskSpec> {
    let mut tasks = Vec::new();
    for index in 0..params.tasks {
        for &method in methods {
            tasks.push(TaskSpec {
                task: task_name(index),
                scene: GROUP.into(),
                method,
                seed: task_seed(params, index),
                env: index,
                pair: 0,
            });
        }
    }
    tasks
}

/// The route: the start, the unit direction to the goal, its left normal and the length.
#[derive(Debug, Clone, Copy)]
struct Route {
    start: Vector2<f64>,
    goal: Vector2<f64>,
    along: Vector2<f64>,
    left: Vector2<f64>,
    length: f64,
}

/// The room's interior shrunk by `margin`.
#[derive(Debug, Clone, Copy)]
struct Interior {
    min: Vector2<f64>,
    max: Vector2<f64>,
}

impl Interior {
    fn of(room: &Room, margin: f64) -> Self {
        Self {
            min: Vector2::new(room.min[0] + margin, room.min[1] + margin),
            max: Vector2::new(room.max[0] - margin, room.max[1] - margin),
        }
    }

    fn contains(&self, p: Vector2<f64>) -> bool {
        (self.min.x..=self.max.x).contains(&p.x) && (self.min.y..=self.max.y).contains(&p.y)
    }

    fn draw(&self, rng: &mut ChaCha8Rng) -> Option<Vector2<f64>> {
        (self.min.x <= self.max.x && self.min.y <= self.max.y).then(|| {
            Vector2::new(rng.random_range(self.min.x..=self.max.x), rng.random_range(self.min.y..=self.max.y))
        })
    }

    /// How far from `p` (inside) along the unit `dir` the boundary is.
    fn exit_distance(&self, p: Vector2<f64>, dir: Vector2<f64>) -> f64 {
        (0..2)
            .map(|a| match dir[a] {
                d if d > 0.0 => (self.max[a] - p[a]) / d,
                d if d < 0.0 => (self.min[a] - p[a]) / d,
                _ => f64::INFINITY,
            })
            .fold(f64::INFINITY, f64::min)
    }
}

fn draw(rng: &mut ChaCha8Rng, span: Span<f64>) -> f64 {
    rng.random_range(span.min..=span.max)
}

/// A box or a cylinder (even odds) standing on the floor, its sides drawn
/// from `widths` and its height from `heights`: whether it is a cylinder, its
/// height, the shape and its planar bounding radius.
fn draw_standing_shape(
    rng: &mut ChaCha8Rng,
    widths: Span<f64>,
    heights: Span<f64>,
) -> (bool, f64, Shape, f64) {
    let cylinder = rng.random_bool(0.5);
    let width = draw(rng, widths);
    let depth = if cylinder { width } else { draw(rng, widths) };
    let height = draw(rng, heights);
    let (shape, radius) = standing_shape(cylinder, width, depth, height);
    (cylinder, height, shape, radius)
}

/// A box or a cylinder standing on the floor, `width` × `depth` × `height`
/// (a cylinder's diameter is `width`); its planar bounding radius.
fn standing_shape(cylinder: bool, width: f64, depth: f64, height: f64) -> (Shape, f64) {
    if cylinder {
        (Shape::Cylinder { radius: width / 2.0, half_height: height / 2.0 }, width / 2.0)
    } else {
        (
            Shape::Box { half_extents: [width / 2.0, depth / 2.0, height / 2.0] },
            (width / 2.0).hypot(depth / 2.0),
        )
    }
}

/// Distance from `p` to the segment `a`–`b`.
fn segment_distance(p: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    let ab = b - a;
    let s =
        if ab.norm_squared() > 0.0 { ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * s - p).norm()
}

/// A mover as drawn: its obstacle, its plan, its path's corners and its radius.
#[derive(Debug)]
struct Mover {
    obstacle: Obstacle,
    plan: MoverPlan,
    path: Vec<Vector2<f64>>,
    radius: f64,
}

/// Generation of one task from its stream.
struct Generator<'a> {
    params: &'a ParamsDynamic,
    room: Room,
    horizon_speed: f64,
    /// The robot's footprint plus the clearance (m).
    clear: f64,
    rng: ChaCha8Rng,
}

impl Generator<'_> {
    fn route(&mut self) -> Option<Route> {
        let inside = Interior::of(&self.room, self.clear);
        for _ in 0..ELEMENT_ATTEMPTS {
            let start = inside.draw(&mut self.rng)?;
            let goal = inside.draw(&mut self.rng)?;
            let length = (goal - start).norm();
            if length >= self.params.min_start_goal_m && length > 0.0 {
                let along = (goal - start) / length;
                return Some(Route { start, goal, along, left: Vector2::new(-along.y, along.x), length });
            }
        }
        None
    }

    fn mover(&mut self, route: &Route, name: String, stops: bool) -> Option<Mover> {
        let p = *self.params;
        let rng = &mut self.rng;
        let (_, height, shape, radius) = draw_standing_shape(rng, p.mover_width_m, p.mover_height_m);
        let keep = radius + self.clear;
        // The crossing (where a stopping mover stays) is clear of the goal.
        let crossing_max = p.crossing_m.max.min(route.length - keep);
        if crossing_max < p.crossing_m.min {
            return None;
        }
        let crossing_m = rng.random_range(p.crossing_m.min..=crossing_max);
        let crossing = route.start + route.along * crossing_m;
        let angle = draw(rng, p.crossing_angle_deg).to_radians();
        let from = if rng.random_bool(0.5) { Side::Right } else { Side::Left };
        // Coming from the right it moves to the left.
        let sign = if from == Side::Right { 1.0 } else { -1.0 };
        let dir = route.along * angle.cos() + route.left * (sign * angle.sin());
        let speed = draw(rng, p.mover_speed);
        let robot_arrival_s = crossing_m / self.horizon_speed;
        let arrival_s = robot_arrival_s + rng.random_range(-p.timing_s..=p.timing_s);
        if arrival_s <= 0.0 {
            return None;
        }
        let approach = draw(rng, p.approach_m).min(speed * arrival_s);
        let two_segments = rng.random_bool(p.two_segment_share);
        let (mut path, bend_deg) = if two_segments {
            let second = approach * rng.random_range(0.3..=0.7);
            let bend = draw(rng, p.bend_deg);
            let turn = if rng.random_bool(0.5) { bend } else { -bend };
            let first_dir = Rotation2::new(turn.to_radians()) * dir;
            // The first segment too heads for the line within the angle range: no
            // mover runs along the route or away from it.
            let first_angle = first_dir.dot(&route.along).clamp(-1.0, 1.0).acos().to_degrees();
            if sign * first_dir.dot(&route.left) <= 0.0 || !p.crossing_angle_deg.contains(first_angle) {
                return None;
            }
            let bend_point = crossing - dir * second;
            (vec![bend_point - first_dir * (approach - second), bend_point, crossing], Some(turn))
        } else {
            (vec![crossing - dir * approach, crossing], None)
        };
        let inside = Interior::of(&self.room, radius + WALL_GAP_M);
        let approach_side = |q: Vector2<f64>| sign * (q - route.start).dot(&route.left) < 0.0;
        // Inside the room, on its own side of the line until the crossing, clear of the robot's start.
        let first = path[0];
        if !path.iter().all(|&q| inside.contains(q))
            || !path[..path.len() - 1].iter().all(|&q| approach_side(q))
            || (first - route.start).norm() < keep
        {
            return None;
        }
        if !stops {
            let exit = inside.exit_distance(crossing, dir);
            let last = crossing + dir * exit;
            if exit < MIN_EXIT_M || (last - route.goal).norm() < keep || (last - route.start).norm() < keep {
                return None;
            }
            path.push(last);
        }
        let z = height / 2.0;
        let yaw = dir.y.atan2(dir.x);
        let at = |q: Vector2<f64>, t: f64| Waypoint { t, centre: [q.x, q.y, z], yaw };
        // Timed back from the arrival at the crossing and on from it, at `speed`.
        let crossing_index = path.len() - 1 - usize::from(!stops);
        let mut times = vec![arrival_s; path.len()];
        for i in (0..crossing_index).rev() {
            times[i] = times[i + 1] - (path[i + 1] - path[i]).norm() / speed;
        }
        for i in crossing_index + 1..path.len() {
            times[i] = times[i - 1] + (path[i] - path[i - 1]).norm() / speed;
        }
        // It waits at its first corner until it has to leave.
        let waypoints: Vec<Waypoint> = path
            .iter()
            .zip(&times)
            .enumerate()
            .filter(|&(i, (_, &t))| i > 0 || t > 0.0)
            .map(|(_, (&q, &t))| at(q, t))
            .collect();
        let obstacle = Obstacle {
            shape,
            centre: [first.x, first.y, z],
            yaw,
            motion: Some(Motion { waypoints, looping: false, delay_s: 0.0 }),
            name: name.clone(),
        };
        let plan = MoverPlan {
            name,
            crossing_m,
            angle_deg: angle.to_degrees(),
            from,
            speed,
            robot_arrival_s,
            arrival_s,
            bend_deg,
            stops,
        };
        Some(Mover { obstacle, plan, path, radius })
    }

    fn static_obstacle(
        &mut self,
        route: &Route,
        name: String,
        movers: &[Mover],
        placed: &[(Vector2<f64>, f64)],
    ) -> Option<(Obstacle, f64)> {
        let p = *self.params;
        let rng = &mut self.rng;
        let (cylinder, height, shape, radius) = draw_standing_shape(rng, p.static_width_m, p.static_height_m);
        let yaw = if cylinder { 0.0 } else { rng.random_range(0.0..PI) };
        let centre = Interior::of(&self.room, radius).draw(rng)?;
        let obstacle =
            Obstacle { name, shape, centre: [centre.x, centre.y, height / 2.0], yaw, motion: None };
        let clear_of_robot =
            [route.start, route.goal].iter().all(|&q| obstacle.footprint_distance(q, 0.0) >= self.clear);
        let clear_of_movers = movers.iter().all(|m| {
            m.path.windows(2).all(|s| segment_distance(centre, s[0], s[1]) >= radius + m.radius + WALL_GAP_M)
        });
        let clear_of_statics = placed.iter().all(|&(c, r)| (centre - c).norm() >= radius + r);
        (clear_of_robot && clear_of_movers && clear_of_statics).then_some((obstacle, radius))
    }

    /// One draw of a whole task; `None` when some element found no place.
    fn attempt(&mut self) -> Option<(Route, Vec<Mover>, Vec<Obstacle>)> {
        let p = *self.params;
        let route = self.route()?;
        let stop_task = self.rng.random_bool(p.stop_share);
        let count = self.rng.random_range(p.movers.min..=p.movers.max);
        let mut movers: Vec<Mover> = Vec::with_capacity(count);
        for k in 0..count {
            let mover = (0..ELEMENT_ATTEMPTS)
                .find_map(|_| self.mover(&route, format!("mover_{k}"), stop_task && k == 0))?;
            movers.push(mover);
        }
        let count = self.rng.random_range(p.statics.min..=p.statics.max);
        let mut placed = Vec::with_capacity(count);
        let mut statics = Vec::with_capacity(count);
        for k in 0..count {
            let (obstacle, radius) = (0..ELEMENT_ATTEMPTS)
                .find_map(|_| self.static_obstacle(&route, format!("static_{k}"), &movers, &placed))?;
            placed.push((Vector2::new(obstacle.centre[0], obstacle.centre[1]), radius));
            statics.push(obstacle);
        }
        Some((route, movers, statics))
    }
}

/// Task `index` of the run seeded by `params.seed` (prefix-stable: it does
/// not depend on `params.tasks`). An error when the ranges leave no room for
/// a task (after many draws).
pub fn task(params: &ParamsDynamic, index: usize) -> Result<Task, BenchError> {
    let robot = RobotModel::builtin_hsr();
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    rng.set_stream(index as u64);
    let planner = PlannerConfig::default();
    let mut generator = Generator {
        params,
        room: reference_room(),
        horizon_speed: planner.horizon_speed,
        clear: robot_clearance(&robot, params),
        rng,
    };
    let (route, movers, statics) = (0..TASK_ATTEMPTS).find_map(|_| generator.attempt()).ok_or_else(|| {
        BenchError::Invalid(format!(
            "task {index}: no geometry in the room satisfies the ranges after {TASK_ATTEMPTS} draws \
             (is --min-start-goal, --crossing or an obstacle count too large for an 8 m room?)"
        ))
    })?;
    let heading = route.along.y.atan2(route.along.x);
    let pose = |q: Vector2<f64>| BasePose::new(q.x, q.y, heading);
    let mut obstacles = statics;
    let mut plans = Vec::with_capacity(movers.len());
    for mover in movers {
        obstacles.push(mover.obstacle);
        plans.push(mover.plan);
    }
    let scene = Scene {
        name: task_name(index),
        seed: task_seed(params, index),
        tick_hz: 30.0,
        time_limit_s: params.time_limit_s,
        workspace: Default::default(),
        robot: RobotConfig {
            urdf: None,
            start: pose(route.start),
            goal: pose(route.goal),
            head_pan: 0.0,
            head_tilt: HEAD_TILT,
            arm: Default::default(),
            goal_arm: None,
            max_velocity: RobotConfig::DEFAULT_MAX_VELOCITY,
            max_acceleration: RobotConfig::DEFAULT_MAX_ACCELERATION,
        },
        room: Some(generator.room),
        obstacles,
        sensor: SensorConfig {
            noise: Some(DepthNoise { sigma_per_m2: NOISE_SIGMA_PER_M2, dropout: 0.0 }),
            ..SensorConfig::default()
        },
        mapping: Default::default(),
        gaze: GazeConfig { period_s: params.gaze_period_s, ..GazeConfig::default() },
        planner,
        driver: Default::default(),
        trial: Default::default(),
    };
    Ok(Task { index, scene, movers: plans })
}

impl Task {
    /// The scene as RON: what the benchmark loads and [`export`] writes.
    pub fn ron(&self) -> String {
        let config = ron::ser::PrettyConfig::new()
            .depth_limit(3)
            .extensions(ron::extensions::Extensions::IMPLICIT_SOME);
        ron::ser::to_string_pretty(&self.scene, config).expect("a scene serialises")
    }

    /// The scene loaded as a scene file `<name>.ron` with this text: validated
    /// by the scene's own checks, the robot model built.
    pub fn load(&self) -> Result<LoadedScene, BenchError> {
        Ok(Scene::load_str(&self.ron(), Path::new(&format!("{}.ron", self.scene.name)))?)
    }

    /// The export's header: where the task comes from and what was drawn.
    pub fn header(&self, params: &ParamsDynamic) -> String {
        let robot = &self.scene.robot;
        let mut text = String::new();
        let _ = writeln!(
            text,
            "// `bench dynamic` task {} of seed {} (bench dynamic --seed {} --export {} DIR, with the ranges below); its own seed {}.",
            self.index, params.seed, params.seed, self.index, self.scene.seed
        );
        let _ = writeln!(
            text,
            "// Replay: sim {}.ron; the benchmark's row: bench scenes DIR --reps 1 --seed {} --methods M.",
            self.scene.name, self.scene.seed
        );
        let _ = writeln!(
            text,
            "// Start ({:.3}, {:.3}), goal ({:.3}, {:.3}): {:.2} m; the robot is timed at the planner's horizon speed {} m/s.",
            robot.start.x,
            robot.start.y,
            robot.goal.x,
            robot.goal.y,
            robot.start.distance_to(&robot.goal),
            self.scene.planner.horizon_speed
        );
        for m in &self.movers {
            let path = match m.bend_deg {
                Some(bend) => format!("two segments (turn {bend:.0}°)"),
                None => "straight".into(),
            };
            let end = if m.stops { "stops on the line" } else { "passes to the far wall" };
            let _ = writeln!(
                text,
                "// {}: from the {:?} at {:.0}° to the route, {:.3} m/s, {path}; crosses {:.2} m from the start at \
                 {:.1} s (the robot at {:.1} s, {:+.1} s); {end}.",
                m.name,
                m.from,
                m.angle_deg,
                m.speed,
                m.crossing_m,
                m.arrival_s,
                m.robot_arrival_s,
                m.arrival_s - m.robot_arrival_s
            );
        }
        let statics = self.scene.obstacles.iter().filter(|o| o.is_static()).count();
        let _ = writeln!(text, "// Static obstacles: {statics}.");
        let _ =
            writeln!(text, "// Ranges: {}", serde_json::to_string(params).expect("the parameters serialise"));
        text
    }
}

/// Writes task `index` as `dir/<task name>.ron`: the header, then the scene
/// exactly as the benchmark runs it. Returns the file's path.
pub fn export(params: &ParamsDynamic, index: usize, dir: &Path) -> Result<PathBuf, BenchError> {
    params.validate()?;
    let task = task(params, index)?;
    // The same checks as the benchmark's run.
    task.load()?;
    std::fs::create_dir_all(dir).map_err(|err| BenchError::io(dir, err))?;
    let path = dir.join(format!("{}.ron", task.scene.name));
    let text = task.header(params) + &task.ron() + "\n";
    std::fs::write(&path, text).map_err(|err| BenchError::io(&path, err))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    const METHODS: [GazeMethod; 2] = [GazeMethod::Constant, GazeMethod::Optimised];

    fn params(tasks: usize) -> ParamsDynamic {
        ParamsDynamic { tasks, seed: 11, ..ParamsDynamic::DEFAULT }
    }

    #[test]
    fn fewer_tasks_are_a_prefix_of_more() {
        let (few, many) = (params(5), params(50));
        let specs = tasks(&many, &METHODS);
        assert_eq!(tasks(&few, &METHODS), specs[..5 * METHODS.len()]);
        assert_eq!(specs.len(), 100);
        for index in 0..5 {
            let (a, b) = (task(&few, index).unwrap(), task(&many, index).unwrap());
            assert_eq!(a, b);
            assert_eq!(a.ron(), b.ron(), "the same bytes");
        }
        assert_ne!(task(&many, 5).unwrap().scene.robot, task(&many, 6).unwrap().scene.robot);
        let other_seed = ParamsDynamic { seed: 12, ..few };
        assert_ne!(task(&other_seed, 0).unwrap().scene.robot, task(&few, 0).unwrap().scene.robot);
    }

    #[test]
    fn the_room_is_the_reference_scenes() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/dynamic.ron");
        assert_eq!(Scene::load(&path).unwrap().scene.room, Some(reference_room()));
    }

    /// The first and last point where the polyline meets the line through
    /// `a` with unit direction `along` (normal `left`), as (point, time).
    fn line_meetings(
        path: &[(f64, Vector2<f64>)],
        a: Vector2<f64>,
        left: Vector2<f64>,
    ) -> Vec<(f64, Vector2<f64>)> {
        let offset = |q: Vector2<f64>| (q - a).dot(&left);
        let mut meetings = Vec::new();
        for pair in path.windows(2) {
            let ((t0, p0), (t1, p1)) = (pair[0], pair[1]);
            let (o0, o1) = (offset(p0), offset(p1));
            if o1.abs() < 1e-9 {
                meetings.push((t1, p1));
            } else if o0.signum() != o1.signum() && o0.abs() >= 1e-9 {
                let s = o0 / (o0 - o1);
                meetings.push((t0 + (t1 - t0) * s, p0 + (p1 - p0) * s));
            }
        }
        meetings.dedup_by(|x, y| (x.1 - y.1).norm() < 1e-9);
        meetings
    }

    /// The obstacle's planar corners (a box) or its centre and radius (a cylinder) lie in `room`.
    fn inside(room: &Room, o: &Obstacle, centre: Vector2<f64>, yaw: f64) -> bool {
        let within = |q: Vector2<f64>, margin: f64| {
            q.x - margin >= room.min[0] - 1e-9
                && q.x + margin <= room.max[0] + 1e-9
                && q.y - margin >= room.min[1] - 1e-9
                && q.y + margin <= room.max[1] + 1e-9
        };
        match o.shape {
            Shape::Cylinder { radius, .. } => within(centre, radius),
            Shape::Box { half_extents: [hx, hy, _] } => [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
                .iter()
                .all(|&(sx, sy)| within(centre + Rotation2::new(yaw) * Vector2::new(sx * hx, sy * hy), 0.0)),
        }
    }

    /// Width, depth and height of a standing shape.
    fn size(shape: &Shape) -> [f64; 3] {
        match *shape {
            Shape::Box { half_extents: [x, y, z] } => [2.0 * x, 2.0 * y, 2.0 * z],
            Shape::Cylinder { radius, half_height } => [2.0 * radius, 2.0 * radius, 2.0 * half_height],
        }
    }

    #[test]
    fn the_gaze_period_changes_only_the_gaze_period() {
        let d = params(4);
        for period in [0.1, 0.2] {
            let faster = ParamsDynamic { gaze_period_s: period, ..d };
            assert_ne!(faster.config(), d.config(), "a resumed run with another period is refused");
            for index in 0..d.tasks {
                let (a, b) = (task(&d, index).unwrap(), task(&faster, index).unwrap());
                let loaded = b.load().unwrap();
                assert_eq!(loaded.scene.gaze.period_s, period);
                let mut same = b.scene.clone();
                same.gaze.period_s = a.scene.gaze.period_s;
                assert_eq!(same, a.scene, "task {index}: the geometry does not depend on the period");
            }
        }
    }

    /// The constraints of issue #15, checked on the scenes' geometry (not on
    /// what the generator says it drew) over 500 tasks.
    #[test]
    fn generated_tasks_keep_every_range() {
        let p = ParamsDynamic { tasks: 500, ..params(0) };
        let robot = RobotModel::builtin_hsr();
        let clear = robot_footprint(&robot) + p.clearance_m;
        // The planner's spheres reach 0.36 m from the base centre.
        assert!(robot_footprint(&robot) >= 0.36 - 1e-12, "{}", robot_footprint(&robot));
        let horizon_speed = PlannerConfig::default().horizon_speed;
        let room = reference_room();
        let (mut stop_tasks, mut low_statics, mut waits, mut immediate) = (0, 0, 0, 0);
        let (mut behind, mut ahead, mut lefts, mut rights, mut early, mut late) = (0, 0, 0, 0, 0, 0);
        let mut corners = std::collections::BTreeSet::new();
        let mut starts = Vec::new();
        for index in 0..p.tasks {
            let t = task(&p, index).unwrap();
            let loaded = t.load().unwrap_or_else(|err| panic!("task {index}: {err:?}"));
            assert_eq!(loaded.scene, t.scene, "task {index}: the RON text is the scene");
            let s = &t.scene;
            assert_eq!(s.room.as_ref(), Some(&room));
            let (start, goal) = (&s.robot.start, &s.robot.goal);
            let (a, b) = (Vector2::new(start.x, start.y), Vector2::new(goal.x, goal.y));
            let length = (b - a).norm();
            assert!(length >= p.min_start_goal_m, "task {index}: start–goal {length}");
            let along = (b - a) / length;
            let left = Vector2::new(-along.y, along.x);
            assert!((start.theta - along.y.atan2(along.x)).abs() < 1e-12 && goal.theta == start.theta);
            for q in [a, b] {
                assert!(Interior::of(&room, clear).contains(q), "task {index}: {q:?} near a wall");
            }
            starts.push(a);
            let statics: Vec<&Obstacle> = s.obstacles.iter().filter(|o| o.is_static()).collect();
            let movers: Vec<&Obstacle> = s.obstacles.iter().filter(|o| !o.is_static()).collect();
            assert!(p.statics.contains(statics.len()) && p.movers.contains(movers.len()), "task {index}");
            for o in &statics {
                let [w, d, h] = size(&o.shape);
                assert!(
                    p.static_width_m.contains(w) && p.static_width_m.contains(d),
                    "{}: {w} × {d}",
                    o.name
                );
                assert!(p.static_height_m.contains(h) && (o.centre[2] - h / 2.0).abs() < 1e-12);
                low_statics += usize::from(h < 0.5);
                assert!(
                    inside(&room, o, Vector2::new(o.centre[0], o.centre[1]), o.yaw),
                    "task {index} {}",
                    o.name
                );
                for q in [a, b] {
                    assert!(
                        o.footprint_distance(q, 0.0) >= clear - 1e-12,
                        "task {index}: {} on the robot",
                        o.name
                    );
                }
            }
            let mut stopped = Vec::new();
            for (k, o) in movers.iter().enumerate() {
                let [w, d, h] = size(&o.shape);
                assert!(p.mover_width_m.contains(w) && p.mover_width_m.contains(d), "{}: {w} × {d}", o.name);
                assert!(p.mover_height_m.contains(h));
                assert!(
                    o.footprint_distance(a, 0.0) >= clear - 1e-12,
                    "task {index}: {} starts on the robot",
                    o.name
                );
                let motion = o.motion.as_ref().unwrap();
                assert!(!motion.looping);
                let mut path = vec![(0.0, Vector2::new(o.centre[0], o.centre[1]))];
                let mut headings = Vec::new();
                for w in &motion.waypoints {
                    assert!(
                        w.yaw == o.yaw && w.centre[2] == o.centre[2],
                        "task {index}: it neither turns nor lifts"
                    );
                    path.push((w.t, Vector2::new(w.centre[0], w.centre[1])));
                }
                for (n, pair) in path.windows(2).enumerate() {
                    let ((t0, p0), (t1, p1)) = (pair[0], pair[1]);
                    let moved = (p1 - p0).norm();
                    if moved == 0.0 {
                        assert_eq!(n, 0, "task {index}: {} holds only before it leaves", o.name);
                        waits += 1;
                        continue;
                    }
                    if n == 0 {
                        immediate += 1;
                    }
                    let speed = moved / (t1 - t0);
                    assert!(
                        p.mover_speed.min - 1e-9 <= speed && speed <= p.mover_speed.max + 1e-9,
                        "task {index}: {} at {speed} m/s",
                        o.name
                    );
                    assert!(inside(&room, o, p1, o.yaw), "task {index}: {} leaves the room", o.name);
                    headings.push((p1 - p0) / moved);
                }
                // Every segment heads the same way across the line, within the angle range,
                // and a bend turns within its range.
                for (n, h) in headings.iter().enumerate() {
                    let angle = h.dot(&along).clamp(-1.0, 1.0).acos().to_degrees();
                    assert!(
                        p.crossing_angle_deg.min - 1e-9 <= angle && angle <= p.crossing_angle_deg.max + 1e-9,
                        "task {index}: {} segment {n} at {angle}° to the route",
                        o.name
                    );
                    assert_eq!(h.dot(&left).signum(), headings[0].dot(&left).signum(), "task {index}");
                }
                if let Some(w) = headings.windows(2).find(|w| (w[0] - w[1]).norm() > 1e-9) {
                    let turn = w[0].dot(&w[1]).clamp(-1.0, 1.0).acos().to_degrees();
                    assert!(
                        p.bend_deg.min - 1e-6 <= turn && turn <= p.bend_deg.max + 1e-6,
                        "task {index}: turns {turn}°"
                    );
                }
                corners.insert(path.len() - usize::from(path[0].1 == path[1].1));
                let meetings = line_meetings(&path, a, left);
                assert_eq!(meetings.len(), 1, "task {index}: {} meets the line once: {meetings:?}", o.name);
                let (t_cross, cross) = meetings[0];
                let c = (cross - a).dot(&along);
                assert!(p.crossing_m.contains(c) && c < length, "task {index}: {} crosses at {c} m", o.name);
                let robot_s = c / horizon_speed;
                assert!(
                    (t_cross - robot_s).abs() <= p.timing_s + 1e-9,
                    "task {index}: {t_cross} s vs {robot_s} s"
                );
                if t_cross < robot_s {
                    early += 1
                } else {
                    late += 1
                }
                // The direction it crosses in, against the route's.
                let n = path.iter().position(|&(t, _)| t >= t_cross - 1e-9).unwrap();
                let dir = (path[n].1 - path[n - 1].1).normalize();
                let angle = dir.dot(&along).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(
                    p.crossing_angle_deg.min - 1e-9 <= angle && angle <= p.crossing_angle_deg.max + 1e-9,
                    "task {index}: {angle}°"
                );
                if angle < 90.0 {
                    behind += 1
                } else {
                    ahead += 1
                }
                if dir.dot(&left) > 0.0 {
                    rights += 1
                } else {
                    lefts += 1
                }
                let last = path.last().unwrap().1;
                if (last - cross).norm() < 1e-9 {
                    stopped.push(k);
                } else {
                    // A passing mover ends on the far side, clear of the goal.
                    assert!((last - a).dot(&left).signum() == dir.dot(&left).signum(), "task {index}");
                    assert!(o.footprint_distance(b, 1e9) >= clear - 1e-12, "task {index}: parks on the goal");
                }
            }
            assert!(
                stopped.is_empty() || stopped == [0],
                "task {index}: only the first mover stops: {stopped:?}"
            );
            // Kinematic movers would pass through statics: their paths keep clear.
            for m in &movers {
                let radius = match m.shape {
                    Shape::Box { half_extents: [x, y, _] } => x.hypot(y),
                    Shape::Cylinder { radius, .. } => radius,
                };
                let end = m.motion.as_ref().unwrap().waypoints.last().unwrap().t;
                for o in &statics {
                    for n in 0..=(end * 4.0).ceil() as usize {
                        let centre = m.pose_at(n as f64 / 4.0).0.xy();
                        assert!(
                            o.footprint_distance(centre, 0.0) >= radius,
                            "task {index}: {} meets {}",
                            m.name,
                            o.name
                        );
                    }
                }
            }
            stop_tasks += stopped.len();
            let plans: Vec<bool> = t.movers.iter().map(|m| m.stops).collect();
            assert_eq!(plans.iter().filter(|&&s| s).count(), stopped.len());
        }
        let share = stop_tasks as f64 / p.tasks as f64;
        assert!((0.27..=0.40).contains(&share), "a third of the tasks stop a mover: {share}");
        // Variety: low statics, waiting and immediate starts, both sides,
        // from behind and ahead, before and after the robot, straight and two-segment paths.
        for (what, n) in [
            ("low statics", low_statics),
            ("waits", waits),
            ("immediate starts", immediate),
            ("from behind", behind),
            ("from ahead", ahead),
            ("from the left", lefts),
            ("from the right", rights),
            ("before the robot", early),
            ("after the robot", late),
        ] {
            assert!(n >= 20, "{what}: {n}");
        }
        assert!(corners.len() >= 3, "straight and two-segment, stopping and passing: {corners:?}");
        starts.sort_by(|x, y| x.x.total_cmp(&y.x));
        assert!(starts.windows(2).all(|w| w[0] != w[1]), "every task its own geometry");
    }

    #[test]
    fn an_exported_task_loads_to_the_generated_scene() {
        let dir = tempfile::tempdir().unwrap();
        let p = params(3);
        let path = export(&p, 7, dir.path()).unwrap();
        assert_eq!(path, dir.path().join("dynamic_0007.ron"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("// `bench dynamic` task 7 of seed 11"), "{text}");
        assert!(text.contains("mover_0: from the"), "{text}");
        let loaded = Scene::load(&path).unwrap();
        assert_eq!(loaded.scene, task(&p, 7).unwrap().scene);
    }

    #[test]
    fn bad_ranges_are_refused() {
        let message = |p: ParamsDynamic| match p.validate() {
            Err(BenchError::Invalid(m)) => m,
            other => panic!("{other:?}"),
        };
        let d = ParamsDynamic::DEFAULT;
        assert!(d.validate().is_ok());
        assert!(message(ParamsDynamic { tasks: 0, ..d }).starts_with("--tasks"));
        let m = message(ParamsDynamic { mover_speed: Span::new(0.2, 0.1), ..d });
        assert!(m.starts_with("--mover-speed") && m.contains("above the maximum"), "{m}");
        assert!(message(ParamsDynamic { statics: Span::new(3, 2), ..d }).starts_with("--statics"));
        assert!(message(ParamsDynamic { movers: Span::new(0, 2), ..d }).starts_with("--movers"));
        assert!(
            message(ParamsDynamic { static_width_m: Span::new(0.0, 0.5), ..d }).starts_with("--static-width")
        );
        assert!(
            message(ParamsDynamic { crossing_angle_deg: Span::new(30.0, 180.0), ..d })
                .starts_with("--crossing-angle")
        );
        assert!(message(ParamsDynamic { stop_share: 1.5, ..d }).starts_with("--stop-share"));
        assert!(message(ParamsDynamic { timing_s: f64::NAN, ..d }).starts_with("--timing"));
        assert!(message(ParamsDynamic { time_limit_s: 0.0, ..d }).starts_with("--time-limit"));
        assert!(message(ParamsDynamic { gaze_period_s: 0.0, ..d }).starts_with("--gaze-period"));
        assert!(message(ParamsDynamic { gaze_period_s: f64::NAN, ..d }).starts_with("--gaze-period"));
        // Ranges that fit no task in the room are an error, not a hang.
        let err = task(&ParamsDynamic { min_start_goal_m: 20.0, ..d }, 0).unwrap_err().to_string();
        assert!(err.contains("task 0") && err.contains("satisfies"), "{err}");
        assert_eq!("0.2..0.8".parse::<Span<f64>>(), Ok(Span::new(0.2, 0.8)));
        assert_eq!("3".parse::<Span<usize>>(), Ok(Span::new(3, 3)));
        assert!("0.8..0.2".parse::<Span<f64>>().unwrap_err().contains("above the maximum"));
        assert!("NaN..1".parse::<Span<f64>>().is_err() && "a..b".parse::<Span<f64>>().is_err());
    }
}
