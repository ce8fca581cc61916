//! The scene format: one RON file describes a whole episode — workspace,
//! robot, room and obstacles (static or moving along timed waypoints), sensor
//! and gaze parameters, tick rate, time limit and seed. Every section has
//! defaults so a minimal scene is a few lines; unknown fields are rejected.
//! Every field is documented in `scenes/README.md`.

use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::pose::BasePose;
use crate::robot::{JointState, RobotError, RobotModel};

/// Largest voxel count a workspace may have (the mapping crate indexes voxels with `u32`).
pub const MAX_VOXELS: u64 = 1 << 31;

/// A scene error: the file, the position in it where there is one, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {message}", path.display(), position.map(|(l, c)| format!(":{l}:{c}")).unwrap_or_default())]
pub struct SceneError {
    pub path: PathBuf,
    /// Line and column (1-based) where the parser found the problem.
    pub position: Option<(usize, usize)>,
    pub message: String,
}

impl SceneError {
    fn new(path: &Path, message: impl Into<String>) -> Self {
        Self { path: path.to_owned(), position: None, message: message.into() }
    }
}

fn default_tick_hz() -> f64 {
    30.0
}
fn default_time_limit_s() -> f64 {
    180.0
}

/// A whole scene, as written in a `.ron` file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Name used for the recording and the summary; defaults to the file stem.
    #[serde(default)]
    pub name: String,
    /// Seed for every random choice of the episode (sensor noise, ...).
    #[serde(default)]
    pub seed: u64,
    /// Simulation ticks per second.
    #[serde(default = "default_tick_hz")]
    pub tick_hz: f64,
    /// The episode fails when it has not reached the goal after this long (simulated seconds).
    #[serde(default = "default_time_limit_s")]
    pub time_limit_s: f64,
    #[serde(default)]
    pub workspace: Workspace,
    pub robot: RobotConfig,
    /// A walled rectangular room, expanded into wall boxes named `wall_*`.
    #[serde(default)]
    pub room: Option<Room>,
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    #[serde(default)]
    pub sensor: SensorConfig,
    #[serde(default)]
    pub gaze: GazeConfig,
    #[serde(default)]
    pub planner: PlannerConfig,
    #[serde(default)]
    pub driver: Driver,
}

/// The mapped workspace: a box of `nx × ny × nz` voxels of `voxel_size` metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Workspace {
    pub nx: u32,
    pub ny: u32,
    pub nz: u32,
    pub voxel_size: f64,
    /// The workspace's minimum corner in the world; by default centred on the
    /// origin in x and y, with z from the floor.
    pub origin: Option<[f64; 3]>,
}

impl Default for Workspace {
    fn default() -> Self {
        // The paper's 3D map: 256 × 256 × 64 voxels at 5 cm.
        Self { nx: 256, ny: 256, nz: 64, voxel_size: 0.05, origin: None }
    }
}

impl Workspace {
    pub fn min_corner(&self) -> Vector3<f64> {
        match self.origin {
            Some(o) => Vector3::from(o),
            None => Vector3::new(
                -(self.nx as f64) * self.voxel_size / 2.0,
                -(self.ny as f64) * self.voxel_size / 2.0,
                0.0,
            ),
        }
    }

    pub fn max_corner(&self) -> Vector3<f64> {
        self.min_corner() + Vector3::new(self.nx as f64, self.ny as f64, self.nz as f64) * self.voxel_size
    }

    pub fn voxel_count(&self) -> u64 {
        self.nx as u64 * self.ny as u64 * self.nz as u64
    }

    /// Whether a floor position lies inside the workspace's xy extent.
    pub fn contains_xy(&self, x: f64, y: f64) -> bool {
        let (lo, hi) = (self.min_corner(), self.max_corner());
        (lo.x..=hi.x).contains(&x) && (lo.y..=hi.y).contains(&y)
    }
}

/// Limits of a holonomic base, per axis of the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseLimits {
    /// m/s (or m/s²) along the base's x.
    pub x: f64,
    /// m/s (or m/s²) along the base's y.
    pub y: f64,
    /// rad/s (or rad/s²) about z.
    pub theta: f64,
}

fn default_max_velocity() -> BaseLimits {
    // The HSR's base is capable of about 0.2 m/s and 1 rad/s; the planner uses lower limits.
    BaseLimits { x: 0.2, y: 0.2, theta: 1.0 }
}
fn default_max_acceleration() -> BaseLimits {
    BaseLimits { x: 0.5, y: 0.5, theta: 1.5 }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF file, relative to the scene file; the built-in simplified HSR when absent.
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    pub start: BasePose,
    pub goal: BasePose,
    /// Initial head pan (rad).
    #[serde(default)]
    pub head_pan: f64,
    /// Initial head tilt (rad, positive = up).
    #[serde(default)]
    pub head_tilt: f64,
    /// Torso lift (m), held for the whole episode.
    #[serde(default)]
    pub torso_lift: f64,
    #[serde(default = "default_max_velocity")]
    pub max_velocity: BaseLimits,
    #[serde(default = "default_max_acceleration")]
    pub max_acceleration: BaseLimits,
}

impl RobotConfig {
    pub fn initial_joints(&self) -> JointState {
        JointState { torso_lift: self.torso_lift, head_pan: self.head_pan, head_tilt: self.head_tilt }
    }
}

/// A rectangular room: four walls around the interior, with optional doors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// Interior minimum corner (x, y).
    pub min: [f64; 2],
    /// Interior maximum corner (x, y).
    pub max: [f64; 2],
    #[serde(default = "default_wall_thickness")]
    pub wall_thickness: f64,
    #[serde(default = "default_wall_height")]
    pub wall_height: f64,
    #[serde(default)]
    pub doors: Vec<Door>,
}

fn default_wall_thickness() -> f64 {
    0.055
}
fn default_wall_height() -> f64 {
    1.99
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Wall {
    North,
    South,
    East,
    West,
}

/// A gap in one wall: its centre along the wall (x for north/south, y for east/west) and its width.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    pub wall: Wall,
    pub centre: f64,
    pub width: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// A box, centred on the obstacle's centre.
    Box { half_extents: [f64; 3] },
    /// A vertical cylinder, centred on the obstacle's centre.
    Cylinder { radius: f64, half_height: f64 },
}

impl Shape {
    /// Half of the vertical extent.
    pub fn half_height(&self) -> f64 {
        match *self {
            Shape::Box { half_extents } => half_extents[2],
            Shape::Cylinder { half_height, .. } => half_height,
        }
    }
}

/// An obstacle: static, or moving along timed waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub name: String,
    pub shape: Shape,
    /// Centre at time 0.
    pub centre: [f64; 3],
    /// Heading about z at time 0 (rad).
    #[serde(default)]
    pub yaw: f64,
    #[serde(default)]
    pub motion: Option<Motion>,
}

/// Piecewise-linear motion: from the obstacle's initial pose at t = 0 to each
/// waypoint in turn, arriving at its time; it then stays at the last one, or
/// with `looping` starts over from the initial pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    pub waypoints: Vec<Waypoint>,
    #[serde(default)]
    pub looping: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Arrival time (s), strictly increasing along the list and after 0.
    pub t: f64,
    pub centre: [f64; 3],
    #[serde(default)]
    pub yaw: f64,
}

impl Obstacle {
    pub fn is_static(&self) -> bool {
        self.motion.is_none()
    }

    /// Centre and yaw at simulated time `t` (seconds).
    pub fn pose_at(&self, t: f64) -> (Vector3<f64>, f64) {
        let start = (Vector3::from(self.centre), self.yaw);
        let Some(motion) = &self.motion else { return start };
        let Some(last) = motion.waypoints.last() else { return start };
        let t = if motion.looping && last.t > 0.0 { t.rem_euclid(last.t) } else { t };
        let mut from = (0.0, start.0, start.1);
        for w in &motion.waypoints {
            let to = (w.t, Vector3::from(w.centre), w.yaw);
            if t < to.0 {
                let s = ((t - from.0) / (to.0 - from.0)).clamp(0.0, 1.0);
                return (from.1 + (to.1 - from.1) * s, from.2 + (to.2 - from.2) * s);
            }
            from = to;
        }
        (from.1, from.2)
    }

    /// Smallest planar distance from `p` to the obstacle's footprint at time `t` (0 inside).
    pub fn footprint_distance(&self, p: Vector2<f64>, t: f64) -> f64 {
        let (centre, yaw) = self.pose_at(t);
        let d = p - centre.xy();
        match self.shape {
            Shape::Box { half_extents } => {
                let (s, c) = yaw.sin_cos();
                let local = Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y);
                let outside = Vector2::new(
                    (local.x.abs() - half_extents[0]).max(0.0),
                    (local.y.abs() - half_extents[1]).max(0.0),
                );
                outside.norm()
            }
            Shape::Cylinder { radius, .. } => (d.norm() - radius).max(0.0),
        }
    }
}

/// Optional depth noise of a structured-light sensor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthNoise {
    /// Standard deviation of the depth error per squared metre of depth: σ(d) = k·d².
    pub sigma_per_m2: f64,
    /// Probability that a pixel returns nothing.
    #[serde(default)]
    pub dropout: f64,
}

/// The head's depth camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f64,
    /// Vertical field of view (degrees).
    pub vfov_deg: f64,
    /// Returns nearer than this are dropped (m).
    pub min_range: f64,
    /// Returns farther than this are dropped (m).
    pub max_range: f64,
    /// Captures per second; every tick when absent.
    pub rate_hz: Option<f64>,
    pub noise: Option<DepthNoise>,
    /// Record every n-th capture's depth image.
    pub record_every: u32,
}

impl Default for SensorConfig {
    fn default() -> Self {
        // ASUS Xtion field of view (paper); 0.8–7.0 m as the reference code's map insertion.
        Self {
            width: 160,
            height: 120,
            hfov_deg: 58.0,
            vfov_deg: 45.0,
            min_range: 0.8,
            max_range: 7.0,
            rate_hz: None,
            noise: None,
            record_every: 3,
        }
    }
}

/// Which gaze controller drives the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeMethod {
    Constant,
    Panning,
    LookAhead,
    #[default]
    Optimised,
}

impl GazeMethod {
    pub const ALL: [GazeMethod; 4] =
        [GazeMethod::Constant, GazeMethod::Panning, GazeMethod::LookAhead, GazeMethod::Optimised];

    /// The name used on the command line and in results.
    pub fn as_str(&self) -> &'static str {
        match self {
            GazeMethod::Constant => "constant",
            GazeMethod::Panning => "panning",
            GazeMethod::LookAhead => "look-ahead",
            GazeMethod::Optimised => "optimised",
        }
    }
}

impl std::fmt::Display for GazeMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for GazeMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        GazeMethod::ALL
            .into_iter()
            .find(|m| m.as_str() == s || (s == "look_ahead" && *m == GazeMethod::LookAhead))
            .ok_or_else(|| format!("unknown gaze method `{s}` (constant, panning, look-ahead, optimised)"))
    }
}

/// Gaze controller parameters; defaults are the paper's 3D values and the reference code's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GazeConfig {
    pub method: GazeMethod,
    /// Seconds between gaze decisions (the paper: one per plan step).
    pub period_s: f64,
    /// The chosen head target is to be reached this long after the decision (reference: 0.5 s).
    pub head_latency_s: f64,
    /// Reward of an unobserved swept voxel in the near part of the trajectory (Eq. 2).
    pub c1: f64,
    /// Reward of an unobserved swept voxel in the far part.
    pub c2: f64,
    /// Exploration reward per sensor update since a voxel was last observed.
    pub c3: f64,
    /// Last plan step (counted from the sweep start) that is "near" (3D: 15 steps = 7.5 s).
    pub tau_s: u32,
    /// A voxel observed fewer than this many sensor updates ago counts as recently observed.
    pub tau_c: u32,
    /// Ages (sensor updates) are clipped at this value before the exploration reward.
    pub max_age: u32,
    /// Range of the gaze's field-of-view frustum (m).
    pub view_range_m: f64,
    /// The sweep and the scored camera pose start this many plan steps ahead of the current one.
    pub sweep_offset: u32,
    /// Whether `pan_deltas` and `tilt_deltas` are offsets from the measured
    /// head (the reference code's 3D primitives) or joint positions (the
    /// paper's 2D primitives).
    pub primitives: Primitives,
    /// Candidate pan offsets from the measured head pan (rad), or pans with `primitives: Absolute`.
    pub pan_deltas: Vec<f64>,
    /// Candidate tilt offsets from the measured head tilt (rad), or tilts with `primitives: Absolute`.
    pub tilt_deltas: Vec<f64>,
    /// Candidates outside these pan / tilt ranges score −∞.
    pub candidate_pan_range: [f64; 2],
    pub candidate_tilt_range: [f64; 2],
    /// Look Ahead: how far ahead along the plan to look (s).
    pub look_ahead_s: f64,
    /// Panning: pan speed (rad/s) and the pan interval it sweeps.
    pub panning_rate: f64,
    pub panning_range: [f64; 2],
}

impl Default for GazeConfig {
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            method: GazeMethod::Optimised,
            period_s: 0.5,
            head_latency_s: 0.5,
            c1: 1e6,
            c2: 1e3,
            c3: 1.0,
            tau_s: 15,
            tau_c: 150,
            max_age: 1000,
            view_range_m: 3.5,
            sweep_offset: 2,
            primitives: Primitives::Relative,
            // The reference code's 16 pan × 9 tilt primitives (its ±3.14 are literal values, not π).
            pan_deltas: vec![
                -3.14, -2.0, -1.5, -1.25, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.14,
            ],
            tilt_deltas: vec![-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0],
            candidate_pan_range: [-3.0, 1.7],
            candidate_tilt_range: [-1.2, 0.1],
            look_ahead_s: 2.0,
            panning_rate: 1.1,
            panning_range: [-3.5, 1.6],
        }
    }
}

impl GazeConfig {
    /// The paper's 2D benchmark (Sec. V-A) on a flat map: 17 pans every π/16
    /// over [−π/2, π/2] from the base front (joint positions), tilt 0,
    /// c1 = 1e6, c2 = 1e3, c3 = 1, τs = 3, τc = 3, Panning over the same pan
    /// range, the gaze frustum's range `view_range_m` (the paper: 200 cells).
    pub fn paper_2d(view_range_m: f64) -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        Self {
            c1: 1e6,
            c2: 1e3,
            c3: 1.0,
            tau_s: 3,
            tau_c: 3,
            view_range_m,
            primitives: Primitives::Absolute,
            pan_deltas: (0..17).map(|n| (n as f64 - 8.0) * (PI / 16.0)).collect(),
            tilt_deltas: vec![0.0],
            candidate_pan_range: [-FRAC_PI_2, FRAC_PI_2],
            candidate_tilt_range: [0.0, 0.0],
            panning_range: [-FRAC_PI_2, FRAC_PI_2],
            ..Self::default()
        }
    }
}

/// How the optimised gaze's candidate lists are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Primitives {
    /// Offsets from the measured head pan and tilt.
    #[default]
    Relative,
    /// Pan and tilt joint positions.
    Absolute,
}

/// A sphere of the planner's body model, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySphere {
    pub centre: [f64; 3],
    pub radius: f64,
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
    /// How often the current plan is checked (Hz).
    pub replan_hz: f64,
    /// Goal tolerance: |x|, |y| (m) and |θ| (rad).
    pub goal_tolerance: BaseLimits,
    /// The body model for obstacle costs (base frame).
    pub body_spheres: Vec<BodySphere>,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        let s = |x: f64, y: f64, z: f64, radius: f64| BodySphere { centre: [x, y, z], radius };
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
                s(0.0, 0.0, 0.87, 0.27),
            ],
        }
    }
}

/// How the base is driven.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum Driver {
    /// The GPMP2 planner in receding horizon, on the map built from the camera (the paper's setup).
    #[default]
    Planner,
    /// Turn towards the goal and drive straight to it at `speed` (m/s), then
    /// turn to the goal heading: the proportional driver used before and
    /// beside the planner, e.g. in tests.
    StraightLine { speed: f64 },
}

/// A validated scene with its robot model.
#[derive(Debug, Clone)]
pub struct LoadedScene {
    pub scene: Scene,
    pub robot: RobotModel,
    /// The scene file, as given.
    pub path: PathBuf,
}

impl Scene {
    /// Reads, parses and validates a scene file and loads its robot.
    pub fn load(path: &Path) -> Result<LoadedScene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|err| {
            let what = match err.kind() {
                std::io::ErrorKind::NotFound => "scene file not found".to_owned(),
                _ => format!("cannot read scene file: {err}"),
            };
            SceneError::new(path, what)
        })?;
        Self::load_str(&text, path)
    }

    /// Parses and validates scene text; `path` names it in errors and anchors a relative URDF path.
    pub fn load_str(text: &str, path: &Path) -> Result<LoadedScene, SceneError> {
        let options =
            ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
        let mut scene: Scene = options.from_str(text).map_err(|err| SceneError {
            path: path.to_owned(),
            position: Some((err.span.start.line, err.span.start.col)),
            message: err.code.to_string(),
        })?;
        if scene.name.is_empty() {
            scene.name =
                path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
        }
        let robot = match &scene.robot.urdf {
            None => RobotModel::builtin_hsr(),
            Some(urdf) => {
                let urdf = path.parent().unwrap_or(Path::new("")).join(urdf);
                RobotModel::from_urdf_file(&urdf).map_err(|err| match err {
                    RobotError::NotFound { path: urdf } => {
                        SceneError::new(path, format!("robot.urdf: {} not found", urdf.display()))
                    }
                    other => SceneError::new(path, format!("robot.urdf: {other}")),
                })?
            }
        };
        scene.validate(&robot).map_err(|message| SceneError::new(path, message))?;
        Ok(LoadedScene { scene, robot, path: path.to_owned() })
    }

    /// Room walls followed by the listed obstacles: the obstacle ids used everywhere.
    pub fn all_obstacles(&self) -> Vec<Obstacle> {
        let mut all = self.room.as_ref().map(Room::walls).unwrap_or_default();
        all.extend(self.obstacles.iter().cloned());
        all
    }

    pub fn dt(&self) -> f64 {
        1.0 / self.tick_hz
    }

    /// Number of ticks until the time limit.
    pub fn max_ticks(&self) -> u64 {
        (self.time_limit_s * self.tick_hz).ceil() as u64
    }

    fn validate(&self, robot: &RobotModel) -> Result<(), String> {
        let positive = |v: f64, what: &str| -> Result<(), String> {
            if v > 0.0 && v.is_finite() { Ok(()) } else { Err(format!("{what} must be positive, got {v}")) }
        };
        positive(self.tick_hz, "tick_hz")?;
        positive(self.time_limit_s, "time_limit_s")?;

        let ws = &self.workspace;
        for (n, what) in [(ws.nx, "workspace.nx"), (ws.ny, "workspace.ny"), (ws.nz, "workspace.nz")] {
            if n == 0 {
                return Err(format!("{what} must be positive, got 0"));
            }
        }
        positive(ws.voxel_size, "workspace.voxel_size")?;
        if ws.voxel_count() > MAX_VOXELS {
            return Err(format!(
                "workspace of {} × {} × {} = {} voxels exceeds the limit of 2^31 = {MAX_VOXELS}",
                ws.nx,
                ws.ny,
                ws.nz,
                ws.voxel_count()
            ));
        }
        if let Some(o) = ws.origin
            && o.iter().any(|v| !v.is_finite())
        {
            return Err("workspace.origin must be finite".into());
        }

        let r = &self.robot;
        for (pose, what) in [(&r.start, "robot.start"), (&r.goal, "robot.goal")] {
            if !pose.is_finite() {
                return Err(format!("{what} must be finite"));
            }
            if !ws.contains_xy(pose.x, pose.y) {
                let (lo, hi) = (ws.min_corner(), ws.max_corner());
                return Err(format!(
                    "{what} ({}, {}) is outside the workspace x {:.2}…{:.2}, y {:.2}…{:.2}",
                    pose.x, pose.y, lo.x, hi.x, lo.y, hi.y
                ));
            }
        }
        for (limits, what) in
            [(r.max_velocity, "robot.max_velocity"), (r.max_acceleration, "robot.max_acceleration")]
        {
            positive(limits.x, &format!("{what}.x"))?;
            positive(limits.y, &format!("{what}.y"))?;
            positive(limits.theta, &format!("{what}.theta"))?;
        }
        let joints = r.initial_joints();
        for (value, limits, what) in [
            (joints.torso_lift, robot.torso_lift_limits(), "robot.torso_lift"),
            (joints.head_pan, robot.head_pan_limits(), "robot.head_pan"),
            (joints.head_tilt, robot.head_tilt_limits(), "robot.head_tilt"),
        ] {
            if !limits.contains(value) {
                return Err(format!(
                    "{what} {value} is outside the joint range {}…{}",
                    limits.lower, limits.upper
                ));
            }
        }

        if let Some(room) = &self.room {
            positive(room.max[0] - room.min[0], "room width (max.x − min.x)")?;
            positive(room.max[1] - room.min[1], "room depth (max.y − min.y)")?;
            positive(room.wall_thickness, "room.wall_thickness")?;
            positive(room.wall_height, "room.wall_height")?;
            for door in &room.doors {
                positive(door.width, "room door width")?;
            }
        }

        let mut names = std::collections::BTreeSet::new();
        let footprint = robot.footprint_radius(&joints);
        for obstacle in self.all_obstacles() {
            let what = format!("obstacle `{}`", obstacle.name);
            if !names.insert(obstacle.name.clone()) {
                return Err(format!("{what}: two obstacles share this name"));
            }
            match obstacle.shape {
                Shape::Box { half_extents } => {
                    for (v, axis) in half_extents.iter().zip(["x", "y", "z"]) {
                        positive(*v, &format!("{what}: half_extents.{axis}"))?;
                    }
                }
                Shape::Cylinder { radius, half_height } => {
                    positive(radius, &format!("{what}: radius"))?;
                    positive(half_height, &format!("{what}: half_height"))?;
                }
            }
            if obstacle.centre.iter().any(|v| !v.is_finite()) || !obstacle.yaw.is_finite() {
                return Err(format!("{what}: centre and yaw must be finite"));
            }
            if let Some(motion) = &obstacle.motion {
                if motion.waypoints.is_empty() {
                    return Err(format!("{what}: motion needs at least one waypoint"));
                }
                let mut previous = 0.0;
                for (i, w) in motion.waypoints.iter().enumerate() {
                    if !w.t.is_finite() || w.t <= previous {
                        return Err(format!(
                            "{what}: waypoint times must increase from 0, but waypoint {i} has t = {} after {previous}",
                            w.t
                        ));
                    }
                    previous = w.t;
                }
            }
            let (centre, _) = obstacle.pose_at(0.0);
            let below_robot_top = centre.z - obstacle.shape.half_height() < 1.5;
            let start = Vector2::new(r.start.x, r.start.y);
            if below_robot_top && obstacle.footprint_distance(start, 0.0) < footprint {
                return Err(format!(
                    "robot.start ({}, {}) is inside {what}: the robot's footprint (radius {footprint:.3} m) overlaps it",
                    r.start.x, r.start.y
                ));
            }
            let goal = Vector2::new(r.goal.x, r.goal.y);
            if obstacle.is_static() && below_robot_top && obstacle.footprint_distance(goal, 0.0) < footprint {
                return Err(format!(
                    "robot.goal ({}, {}) is inside {what}: the robot's footprint (radius {footprint:.3} m) overlaps it",
                    r.goal.x, r.goal.y
                ));
            }
        }

        let s = &self.sensor;
        if s.width == 0 || s.height == 0 {
            return Err(format!("sensor resolution must be positive, got {} × {}", s.width, s.height));
        }
        for (fov, what) in [(s.hfov_deg, "sensor.hfov_deg"), (s.vfov_deg, "sensor.vfov_deg")] {
            if !(fov > 0.0 && fov < 180.0) {
                return Err(format!("{what} must be between 0 and 180 degrees, got {fov}"));
            }
        }
        if !(s.min_range >= 0.0 && s.max_range > s.min_range && s.max_range.is_finite()) {
            return Err(format!(
                "sensor range must satisfy 0 <= min_range < max_range, got {}…{}",
                s.min_range, s.max_range
            ));
        }
        if let Some(rate) = s.rate_hz {
            positive(rate, "sensor.rate_hz")?;
        }
        if let Some(noise) = s.noise
            && !(noise.sigma_per_m2 >= 0.0 && (0.0..=1.0).contains(&noise.dropout))
        {
            return Err("sensor.noise needs sigma_per_m2 >= 0 and dropout in 0…1".into());
        }
        if s.record_every == 0 {
            return Err("sensor.record_every must be at least 1".into());
        }
        if let Driver::StraightLine { speed } = self.driver {
            positive(speed, "driver speed")?;
        }
        Ok(())
    }
}

impl Room {
    /// The four walls, split where doors are, named `wall_north`, `wall_north_1`, ...
    pub fn walls(&self) -> Vec<Obstacle> {
        let t = self.wall_thickness;
        let h = self.wall_height;
        let [x0, y0] = self.min;
        let [x1, y1] = self.max;
        let mut walls = Vec::new();
        // Each wall spans its side plus the corners, as an interval along the wall.
        let sides = [
            (Wall::North, "north", (x0 - t, x1 + t), y1 + t / 2.0, true),
            (Wall::South, "south", (x0 - t, x1 + t), y0 - t / 2.0, true),
            (Wall::East, "east", (y0, y1), x1 + t / 2.0, false),
            (Wall::West, "west", (y0, y1), x0 - t / 2.0, false),
        ];
        for (wall, name, (lo, hi), offset, along_x) in sides {
            let mut doors: Vec<&Door> = self.doors.iter().filter(|d| d.wall == wall).collect();
            doors.sort_by(|a, b| a.centre.total_cmp(&b.centre));
            let mut segments = Vec::new();
            let mut start = lo;
            for door in doors {
                segments.push((start, door.centre - door.width / 2.0));
                start = door.centre + door.width / 2.0;
            }
            segments.push((start, hi));
            let segments: Vec<(f64, f64)> = segments.into_iter().filter(|(a, b)| b - a > 1e-6).collect();
            for (i, (a, b)) in segments.iter().enumerate() {
                let mid = (a + b) / 2.0;
                let half_len = (b - a) / 2.0;
                let (centre, half_extents) = if along_x {
                    ([mid, offset, h / 2.0], [half_len, t / 2.0, h / 2.0])
                } else {
                    ([offset, mid, h / 2.0], [t / 2.0, half_len, h / 2.0])
                };
                walls.push(Obstacle {
                    name: if i == 0 { format!("wall_{name}") } else { format!("wall_{name}_{i}") },
                    shape: Shape::Box { half_extents },
                    centre,
                    yaw: 0.0,
                    motion: None,
                });
            }
        }
        walls
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str =
        "(robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: 2.0, y: 0.0, theta: 0.0)))";

    fn load(text: &str) -> Result<LoadedScene, SceneError> {
        Scene::load_str(text, Path::new("test.ron"))
    }

    fn error(text: &str) -> SceneError {
        load(text).unwrap_err()
    }

    #[test]
    fn minimal_scene_has_the_paper_defaults() {
        let loaded = load(MINIMAL).unwrap();
        let s = &loaded.scene;
        assert_eq!(s.name, "test");
        assert_eq!((s.workspace.nx, s.workspace.ny, s.workspace.nz), (256, 256, 64));
        assert_eq!(s.workspace.voxel_count(), 4_194_304);
        assert_eq!(s.workspace.min_corner(), Vector3::new(-6.4, -6.4, 0.0));
        assert_eq!(s.tick_hz, 30.0);
        assert_eq!(s.sensor.width, 160);
        assert_eq!(s.gaze.method, GazeMethod::Optimised);
    }

    #[test]
    fn moving_obstacle_interpolates_and_loops() {
        let obstacle = Obstacle {
            name: "m".into(),
            shape: Shape::Box { half_extents: [0.1; 3] },
            centre: [0.0, 0.0, 0.1],
            yaw: 0.0,
            motion: Some(Motion {
                waypoints: vec![
                    Waypoint { t: 2.0, centre: [2.0, 0.0, 0.1], yaw: 0.0 },
                    Waypoint { t: 4.0, centre: [2.0, 4.0, 0.1], yaw: 1.0 },
                ],
                looping: false,
            }),
        };
        assert!((obstacle.pose_at(1.0).0 - Vector3::new(1.0, 0.0, 0.1)).norm() < 1e-12);
        let (centre, yaw) = obstacle.pose_at(3.0);
        assert!((centre - Vector3::new(2.0, 2.0, 0.1)).norm() < 1e-12 && (yaw - 0.5).abs() < 1e-12);
        assert!((obstacle.pose_at(10.0).0 - Vector3::new(2.0, 4.0, 0.1)).norm() < 1e-12);
        let looping = Obstacle {
            motion: Some(Motion { looping: true, ..obstacle.motion.clone().unwrap() }),
            ..obstacle
        };
        assert!((looping.pose_at(5.0).0 - Vector3::new(1.0, 0.0, 0.1)).norm() < 1e-12);
    }

    #[test]
    fn room_walls_leave_the_door_open() {
        let room = Room {
            min: [-1.0, -1.0],
            max: [1.0, 1.0],
            wall_thickness: 0.1,
            wall_height: 2.0,
            doors: vec![Door { wall: Wall::North, centre: 0.0, width: 0.8 }],
        };
        let walls = room.walls();
        assert_eq!(walls.len(), 5);
        let north: Vec<&Obstacle> = walls.iter().filter(|w| w.name.starts_with("wall_north")).collect();
        assert_eq!(north.len(), 2);
        for wall in &walls {
            assert!(wall.footprint_distance(Vector2::new(0.0, 1.05), 0.0) > 0.35, "{}", wall.name);
        }
        assert!(walls.iter().any(|w| w.footprint_distance(Vector2::new(1.05, 0.0), 0.0) == 0.0));
    }

    #[test]
    fn ron_syntax_error_names_line_and_column() {
        let err = error("(robot: (start: (x: -2.0 y: 0.0, theta: 0.0)))");
        assert_eq!(err.path, Path::new("test.ron"));
        let (line, col) = err.position.unwrap();
        assert_eq!(line, 1);
        assert!(col > 20, "{err}");
        assert!(err.to_string().starts_with("test.ron:1:"), "{err}");
    }

    #[test]
    fn unknown_field_is_rejected_with_its_position() {
        let err = error(&MINIMAL.replace("theta: 0.0)))", "theta: 0.0), wheels: 4))"));
        assert!(err.message.contains("wheels"), "{err}");
        assert!(err.position.is_some());
    }

    #[test]
    fn wrong_type_is_rejected() {
        let err = error(&MINIMAL.replace("(robot:", "(tick_hz: \"fast\", robot:"));
        assert!(err.position.is_some() && err.message.to_lowercase().contains("expected"), "{err}");
    }

    #[test]
    fn zero_or_negative_sizes_are_rejected() {
        let err = error(&MINIMAL.replace("(robot:", "(workspace: (nx: 0), robot:"));
        assert!(err.message.contains("workspace.nx"), "{err}");
        let err = error(&MINIMAL.replace("(robot:", "(workspace: (voxel_size: -0.05), robot:"));
        assert!(err.message.contains("voxel_size"), "{err}");
        let err = error(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"b\", shape: Box(half_extents: (0.1, 0.0, 0.1)), centre: (1, 1, 0.1))], robot:",
        ));
        assert!(err.message.contains("half_extents.y"), "{err}");
    }

    #[test]
    fn too_many_voxels_are_rejected() {
        let err = error(
            &MINIMAL
                .replace("(robot:", "(workspace: (nx: 4096, ny: 4096, nz: 256, voxel_size: 0.01), robot:"),
        );
        assert!(err.message.contains("2^31"), "{err}");
    }

    #[test]
    fn start_or_goal_outside_the_workspace_is_rejected() {
        let err = error(&MINIMAL.replace("x: -2.0", "x: -20.0"));
        assert!(err.message.contains("robot.start") && err.message.contains("outside"), "{err}");
        let err = error(&MINIMAL.replace("x: 2.0", "x: 7.0"));
        assert!(err.message.contains("robot.goal") && err.message.contains("outside"), "{err}");
    }

    #[test]
    fn start_inside_an_obstacle_is_rejected() {
        let err = error(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"crate\", shape: Box(half_extents: (0.2, 0.2, 0.3)), centre: (-1.6, 0.1, 0.3))], robot:",
        ));
        assert!(err.message.contains("robot.start") && err.message.contains("crate"), "{err}");
    }

    #[test]
    fn waypoint_times_must_increase() {
        let err = error(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"m\", shape: Box(half_extents: (0.2, 0.2, 0.3)), centre: (1, 1, 0.3), \
             motion: (waypoints: [(t: 2.0, centre: (1, 2, 0.3)), (t: 1.0, centre: (1, 3, 0.3))]))], robot:",
        ));
        assert!(err.message.contains("waypoint 1") && err.message.contains("increase"), "{err}");
    }

    #[test]
    fn missing_urdf_is_reported() {
        let err = error(&MINIMAL.replace("(start:", "(urdf: \"nowhere/robot.urdf\", start:"));
        assert!(err.message.contains("nowhere/robot.urdf") && err.message.contains("not found"), "{err}");
    }

    #[test]
    fn missing_scene_file_is_reported() {
        let err = Scene::load(Path::new("/nonexistent/scene.ron")).unwrap_err();
        assert_eq!(err.to_string(), "/nonexistent/scene.ron: scene file not found");
    }
}
