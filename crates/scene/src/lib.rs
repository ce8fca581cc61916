//! `sightline-scene`: the scene file.
//!
//! It owns the format of a scene (one RON file per episode, documented field
//! by field in `scenes/README.md`): [`Scene`] gathers the world of
//! `sightline-core` (workspace, robot, room, obstacles, driver) with the
//! sections that their own crates define and check (`sensor`:
//! [`SensorConfig`], `mapping`: [`OccupancyParams`], `gaze`: [`GazeConfig`],
//! `planner`: [`PlannerConfig`]),
//! and [`Scene::load`] reads, parses and validates it as a whole: every section
//! whatever the gaze method, plus what only the whole scene can tell (unique
//! obstacle names, a start and goal clear of obstacles, a horizon the planner
//! can hold, the tick rate and time limit). A bad value is a [`SceneError`]
//! naming the file, the field's path (`gaze.view_range_m`,
//! `planner.body_spheres[2].radius`) and, where the parser has one, the line
//! and column.
//!
//! It does not run anything: the runner does.

use std::path::{Path, PathBuf};

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sightline_core::field::{self, FieldError};
use sightline_core::world::{Driver, Obstacle, RobotConfig, Room, Workspace};
use sightline_core::{RobotError, RobotModel};
use sightline_gaze::GazeConfig;
use sightline_mapping::{GridGeometry, HeightBand, OccupancyParams};
use sightline_planner::{MAX_HORIZON_INTERVALS, ObstacleField, PlannerConfig};
use sightline_sensor::SensorConfig;

/// Fastest simulation tick rate (Hz).
pub const MAX_TICK_HZ: f64 = 1000.0;

/// Longest episode (simulated seconds): one day.
pub const MAX_TIME_LIMIT_S: f64 = 86_400.0;

/// The robot's top (m): an obstacle whose bottom is above it cannot touch the footprint.
const ROBOT_TOP: f64 = 1.5;

/// Mixed into the seed for [`Scene::trial`]'s draws ("trial" in ASCII).
const TRIAL_STREAM: u64 = 0x74_72_69_61_6c;

/// A scene that cannot be used: the file, the position in it where the parser
/// has one, and what is wrong ([`SceneErrorKind`], also the error's source).
#[derive(Debug)]
pub struct SceneError {
    pub path: PathBuf,
    /// Line and column (1-based) where the parser found the problem.
    pub position: Option<(usize, usize)>,
    pub kind: SceneErrorKind,
}

impl std::fmt::Display for SceneError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some((line, col)) = self.position {
            write!(f, ":{line}:{col}")?;
        }
        Ok(())
    }
}

impl std::error::Error for SceneError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.kind)
    }
}

/// What is wrong with a scene file.
#[derive(Debug, thiserror::Error)]
pub enum SceneErrorKind {
    #[error("scene file not found")]
    NotFound,
    /// The file exists but cannot be read: an OS failure, not bad input.
    #[error("cannot read scene file")]
    Read(#[source] std::io::Error),
    /// Not valid RON, an unknown field or a value of the wrong type; `field` is
    /// the path the parser was in, when it was in one.
    #[error("{}", field.as_deref().unwrap_or("invalid RON"))]
    Parse {
        field: Option<String>,
        #[source]
        source: Box<ron::Error>,
    },
    #[error("robot.urdf")]
    Robot(#[source] RobotError),
    /// A value out of range, its path from the top of the file.
    #[error(transparent)]
    Invalid(#[from] FieldError),
}

impl SceneError {
    fn new(path: &Path, kind: SceneErrorKind) -> Self {
        Self { path: path.to_owned(), position: None, kind }
    }

    /// Whether the input is at fault: everything but an unreadable scene or robot file.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self.kind, SceneErrorKind::Read(_) | SceneErrorKind::Robot(RobotError::Read { .. }))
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
    /// The occupancy map: its probabilities, and whether a ray that met
    /// nothing in range clears free space.
    #[serde(default)]
    pub mapping: OccupancyParams,
    #[serde(default)]
    pub gaze: GazeConfig,
    #[serde(default)]
    pub planner: PlannerConfig,
    #[serde(default)]
    pub driver: Driver,
    /// How the seed makes each repetition a distinct trial.
    #[serde(default)]
    pub trial: TrialVariation,
}

/// The scene's `trial` section: how far the seed moves the start pose and
/// shifts the moving obstacles' timing, so that the repetitions of a scene
/// over seeds are distinct trials and not one trial with different sensor
/// noise. [`Scene::trial`] draws the changes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrialVariation {
    /// The start moves by up to this much along x and along y (m, ≤ [`MAX_START_OFFSET_M`]).
    pub start_xy_m: f64,
    /// The start heading turns by up to this much either way (degrees, ≤ 180).
    pub start_theta_deg: f64,
    /// Each moving obstacle sets off up to this much earlier or later (s, ≤ [`MAX_MOTION_SHIFT_S`]).
    pub motion_delay_s: f64,
}

/// Largest [`TrialVariation::start_xy_m`] (m).
pub const MAX_START_OFFSET_M: f64 = 0.5;
/// Largest [`TrialVariation::motion_delay_s`] (s).
pub const MAX_MOTION_SHIFT_S: f64 = 60.0;

impl TrialVariation {
    /// Every repetition the same but for the sensor noise.
    pub const NONE: Self = Self { start_xy_m: 0.0, start_theta_deg: 0.0, motion_delay_s: 0.0 };

    pub fn validate(&self) -> Result<(), FieldError> {
        field::within("start_xy_m", self.start_xy_m, 0.0, MAX_START_OFFSET_M)?;
        field::within("start_theta_deg", self.start_theta_deg, 0.0, 180.0)?;
        field::within("motion_delay_s", self.motion_delay_s, 0.0, MAX_MOTION_SHIFT_S)
    }
}

impl Default for TrialVariation {
    /// ± 5 cm, ± 3°, ± 1 s (issue 15).
    fn default() -> Self {
        Self { start_xy_m: 0.05, start_theta_deg: 3.0, motion_delay_s: 1.0 }
    }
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
            let kind = match err.kind() {
                std::io::ErrorKind::NotFound => SceneErrorKind::NotFound,
                _ => SceneErrorKind::Read(err),
            };
            SceneError::new(path, kind)
        })?;
        Self::load_str(&text, path)
    }

    /// Parses and validates scene text; `path` names it in errors and anchors a relative URDF path.
    pub fn load_str(text: &str, path: &Path) -> Result<LoadedScene, SceneError> {
        let mut scene = Self::parse(text, path)?;
        if scene.name.is_empty() {
            scene.name =
                path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
        }
        let robot = match &scene.robot.urdf {
            None => RobotModel::builtin_hsr(),
            Some(urdf) => {
                let urdf = path.parent().unwrap_or(Path::new("")).join(urdf);
                RobotModel::from_urdf_file(&urdf)
                    .map_err(|err| SceneError::new(path, SceneErrorKind::Robot(err)))?
            }
        };
        scene.validate(&robot).map_err(|err| SceneError::new(path, SceneErrorKind::Invalid(err)))?;
        Ok(LoadedScene { scene, robot, path: path.to_owned() })
    }

    /// The RON text as a scene; an error names the field the parser was in, if any.
    fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let error = |field: Option<String>, err: ron::error::SpannedError| SceneError {
            path: path.to_owned(),
            position: Some((err.span.start.line, err.span.start.col)),
            kind: SceneErrorKind::Parse { field, source: Box::new(err.code) },
        };
        let options =
            ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
        let mut de =
            ron::Deserializer::from_str_with_options(text, &options).map_err(|err| error(None, err))?;
        let scene: Scene = serde_path_to_error::deserialize(&mut de).map_err(|err| {
            let field = err.path().iter().next().is_some().then(|| err.path().to_string());
            error(field, de.span_error(err.into_inner()))
        })?;
        de.end().map_err(|err| error(None, de.span_error(err)))?;
        Ok(scene)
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

    /// The scene as its seed runs it: the start moved within
    /// `trial.start_xy_m` along each axis and `trial.start_theta_deg`, and
    /// each moving obstacle's motion delayed within ± `trial.motion_delay_s`,
    /// every draw uniform and made from the seed alone (the same seed, the
    /// same trial). With [`TrialVariation::NONE`] it is the scene itself.
    pub fn trial(&self) -> Scene {
        let mut scene = self.clone();
        let v = self.trial;
        // Its own stream: the sensor noise draws from the seed too.
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ TRIAL_STREAM);
        let mut symmetric = |half_width: f64| (2.0 * rng.random::<f64>() - 1.0) * half_width;
        let start = &mut scene.robot.start;
        start.x += symmetric(v.start_xy_m);
        start.y += symmetric(v.start_xy_m);
        start.theta += symmetric(v.start_theta_deg.to_radians());
        for motion in scene.obstacles.iter_mut().filter_map(|o| o.motion.as_mut()) {
            motion.delay_s += symmetric(v.motion_delay_s);
        }
        scene
    }

    /// Number of ticks until the time limit.
    pub fn max_ticks(&self) -> u64 {
        (self.time_limit_s * self.tick_hz).ceil() as u64
    }

    /// Every section by its own crate's check, then what only the whole scene can tell.
    fn validate(&self, robot: &RobotModel) -> Result<(), FieldError> {
        field::positive_at_most("tick_hz", self.tick_hz, MAX_TICK_HZ)?;
        field::positive_at_most("time_limit_s", self.time_limit_s, MAX_TIME_LIMIT_S)?;
        self.workspace.validate().map_err(|e| e.within("workspace"))?;
        self.robot.validate(&self.workspace, robot).map_err(|e| e.within("robot"))?;
        if let Some(room) = &self.room {
            room.validate().map_err(|e| e.within("room"))?;
        }
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            obstacle.validate().map_err(|e| e.within(format!("obstacles[{i}]")))?;
        }
        self.sensor.validate().map_err(|e| e.within("sensor"))?;
        self.mapping.validate().map_err(|e| e.within("mapping"))?;
        self.gaze.validate().map_err(|e| e.within("gaze"))?;
        // The planner's own check: its parameters, and the body's and the
        // arm's spheres on links the robot has.
        sightline_planner::Planner::new(self.planner.clone(), robot, &self.robot.initial_joints()).map_err(
            |e| match e {
                sightline_planner::PlanError::InvalidConfig(e) => e.within("planner"),
                other => FieldError::new("planner", other.to_string()),
            },
        )?;
        self.driver.validate().map_err(|e| e.within("driver"))?;
        self.trial.validate().map_err(|e| e.within("trial"))?;
        self.validate_obstacles_against_robot(robot)?;
        self.validate_obstacle_field()?;
        self.validate_horizon()
    }

    /// The 3D field counts the voxels above the floor's layer: a workspace
    /// without any (a floor plan) would leave the body's spheres blind.
    fn validate_obstacle_field(&self) -> Result<(), FieldError> {
        let layers = HeightBand::ABOVE_FLOOR.layers(&GridGeometry::new(&self.workspace));
        if self.planner.obstacle_field == ObstacleField::Volume && layers.is_empty() {
            return Err(FieldError::new(
                "planner.obstacle_field",
                format!(
                    "Volume needs voxel layers above the floor's (centres at z ≥ {} m), and this workspace \
                     has none; use Ground",
                    HeightBand::ABOVE_FLOOR.min_z
                ),
            ));
        }
        // The arm reaches over and under things: a whole-body goal needs the
        // spheres to read the 3D field, and the planner to drive.
        if self.robot.goal_arm.is_some() {
            if self.planner.obstacle_field != ObstacleField::Volume {
                return Err(FieldError::new(
                    "robot.goal_arm",
                    "a whole-body goal needs `planner: (obstacle_field: Volume)`: on the ground field the arm \
                     could not reach over anything",
                ));
            }
            if matches!(self.driver, Driver::StraightLine { .. }) {
                return Err(FieldError::new(
                    "robot.goal_arm",
                    "a whole-body goal needs the planner to drive; the straight-line driver moves the base only",
                ));
            }
        }
        Ok(())
    }

    /// Unique names; a start clear of every obstacle and a goal clear of the static ones.
    fn validate_obstacles_against_robot(&self, robot: &RobotModel) -> Result<(), FieldError> {
        let walls = self.room.as_ref().map_or(0, |room| room.walls().len());
        let mut names = std::collections::BTreeSet::new();
        let r = &self.robot;
        let footprint = robot.footprint_radius(&r.initial_joints());
        for (i, obstacle) in self.all_obstacles().iter().enumerate() {
            if !names.insert(obstacle.name.as_str().to_owned()) {
                let field = i
                    .checked_sub(walls)
                    .map_or_else(|| "room".to_owned(), |i| format!("obstacles[{i}].name"));
                return Err(FieldError::new(field, format!("`{}` names two obstacles", obstacle.name)));
            }
            let (centre, _) = obstacle.pose_at(0.0);
            let below_robot_top = centre.z - obstacle.shape.half_height() < ROBOT_TOP;
            // The trial may move the start by up to start_xy_m along each axis.
            let start_reach = footprint + self.trial.start_xy_m * std::f64::consts::SQRT_2;
            for (pose, name, moving_counts, reach) in
                [(&r.start, "robot.start", true, start_reach), (&r.goal, "robot.goal", false, footprint)]
            {
                let overlaps = obstacle.footprint_distance(Vector2::new(pose.x, pose.y), 0.0) < reach;
                if below_robot_top && (moving_counts || obstacle.is_static()) && overlaps {
                    return Err(FieldError::new(
                        name,
                        format!(
                            "({}, {}) is inside obstacle `{}`: the robot's footprint (radius {footprint:.3} m, {reach:.3} m with the trial's start offset) overlaps it",
                            pose.x, pose.y, obstacle.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The planner's first horizon, start to goal, fits [`MAX_HORIZON_INTERVALS`].
    fn validate_horizon(&self) -> Result<(), FieldError> {
        let intervals = self.planner.horizon_intervals(&self.robot.start, &self.robot.goal);
        if intervals > MAX_HORIZON_INTERVALS {
            return Err(FieldError::new(
                "planner.horizon_speed",
                format!(
                    "{} with support_dt {} makes a horizon of {intervals} support intervals from start to goal, \
                     more than {MAX_HORIZON_INTERVALS}",
                    self.planner.horizon_speed, self.planner.support_dt
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use sightline_gaze::GazeMethod;

    const MINIMAL: &str =
        "(robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: 2.0, y: 0.0, theta: 0.0)))";

    fn load(text: &str) -> Result<LoadedScene, SceneError> {
        Scene::load_str(text, Path::new("test.ron"))
    }

    /// The error and its sources, as `sim` prints them.
    fn error(text: &str) -> (SceneError, String) {
        let err = load(text).unwrap_err();
        let mut message = err.to_string();
        let mut source = std::error::Error::source(&err);
        while let Some(s) = source {
            message += &format!(": {s}");
            source = s.source();
        }
        (err, message)
    }

    fn invalid_field(text: &str) -> FieldError {
        match error(text).0.kind {
            SceneErrorKind::Invalid(err) => err,
            other => panic!("not a bad value: {other:?}"),
        }
    }

    #[test]
    fn a_trial_moves_the_start_and_delays_motions_within_its_bounds_from_the_seed_alone() {
        let text = "(robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: 2.0, y: 0.0, theta: 0.0)), \
                    obstacles: [(name: \"m\", shape: Box(half_extents: (0.1, 0.1, 0.1)), centre: (0.0, 2.0, 0.1), \
                    motion: (waypoints: [(t: 10.0, centre: (0.0, -2.0, 0.1))]))])";
        let scene = load(text).unwrap().scene;
        let mut starts = Vec::new();
        for seed in 0..200 {
            let trial = Scene { seed, ..scene.clone() }.trial();
            assert_eq!(trial, Scene { seed, ..scene.clone() }.trial(), "the same seed, the same trial");
            let (s, nominal) = (trial.robot.start, scene.robot.start);
            assert!((s.x - nominal.x).abs() <= 0.05 && (s.y - nominal.y).abs() <= 0.05);
            assert!((s.theta - nominal.theta).abs() <= 3f64.to_radians());
            let delay = trial.obstacles[0].motion.as_ref().unwrap().delay_s;
            assert!(delay.abs() <= 1.0);
            starts.push((s.x, s.y, s.theta, delay));
        }
        // Distinct trials, spread over the range.
        starts.sort_by(|a, b| a.0.total_cmp(&b.0));
        starts.dedup();
        assert_eq!(starts.len(), 200);
        assert!(starts[0].0 < -2.04 && starts[199].0 > -1.96);
        let none = Scene { trial: TrialVariation::NONE, ..scene.clone() };
        assert_eq!(none.trial(), none);
    }

    #[test]
    fn a_start_within_reach_of_the_trial_offset_is_refused() {
        // The footprint (level head) is 0.225 m; the box's face 0.26 m from the start leaves less than 0.05·√2.
        let text = "(robot: (start: (x: 0.0, y: 0.0, theta: 0.0), goal: (x: -2.0, y: 2.0, theta: 0.0)), \
                    obstacles: [(name: \"b\", shape: Box(half_extents: (0.1, 0.5, 0.5)), centre: (0.36, 0.0, 0.5))]TRIAL)";
        let (_, message) = error(&text.replace("TRIAL", ""));
        assert!(message.contains("robot.start") && message.contains("trial's start offset"), "{message}");
        assert!(load(&text.replace("TRIAL", ", trial: (start_xy_m: 0.0)")).is_ok());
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
    fn every_shipped_scene_loads_and_round_trips_through_ron() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
        let mut count = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "ron") {
                let loaded = Scene::load(&path).unwrap_or_else(|err| panic!("{}: {err:?}", path.display()));
                let text = ron::to_string(&loaded.scene).unwrap();
                let again = Scene::load_str(&text, &path).unwrap();
                assert_eq!(again.scene, loaded.scene, "{}", path.display());
                count += 1;
            }
        }
        assert!(count >= 5, "{count} scenes");
    }

    #[test]
    fn ron_syntax_error_names_line_and_column() {
        let (err, message) = error("(robot: (start: (x: -2.0 y: 0.0, theta: 0.0)))");
        assert_eq!(err.path, Path::new("test.ron"));
        let (line, col) = err.position.unwrap();
        assert_eq!(line, 1);
        assert!(col > 20, "{message}");
        assert!(message.starts_with("test.ron:1:"), "{message}");
    }

    #[test]
    fn unknown_field_is_rejected_with_its_position_and_path() {
        let (err, message) = error(&MINIMAL.replace("theta: 0.0)))", "theta: 0.0), wheels: 4))"));
        assert!(message.contains("robot.wheels") && message.contains("`wheels`"), "{message}");
        assert!(err.position.is_some());
    }

    #[test]
    fn wrong_type_is_rejected_naming_the_field() {
        let (err, message) = error(&MINIMAL.replace("(robot:", "(tick_hz: \"fast\", robot:"));
        assert!(err.position.is_some() && message.contains(": tick_hz: Expected"), "{message}");
        let (err, message) = error(&MINIMAL.replace("(robot:", "(gaze: (tau_c: -1), robot:"));
        assert!(
            matches!(err.kind, SceneErrorKind::Parse { field: Some(ref f), .. } if f == "gaze.tau_c"),
            "{message}"
        );
    }

    #[test]
    fn zero_or_negative_sizes_are_rejected() {
        assert_eq!(
            invalid_field(&MINIMAL.replace("(robot:", "(workspace: (nx: 0), robot:")).field,
            "workspace.nx"
        );
        let err = invalid_field(&MINIMAL.replace("(robot:", "(workspace: (voxel_size: -0.05), robot:"));
        assert_eq!(err.field, "workspace.voxel_size");
        let err = invalid_field(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"b\", shape: Box(half_extents: (0.1, 0.0, 0.1)), centre: (1, 1, 0.1))], robot:",
        ));
        assert_eq!(err.field, "obstacles[0].shape.Box.half_extents[1]");
    }

    #[test]
    fn every_section_is_checked_whatever_the_gaze_method() {
        let scene = |section: &str| {
            MINIMAL.replace("(robot:", &format!("(gaze: (method: constant), {section}, robot:"))
        };
        for (section, field) in [
            ("gaze: (method: constant, view_range_m: -1.0)", "gaze.view_range_m"),
            ("sensor: (hfov_deg: 0.0)", "sensor.hfov_deg"),
            ("planner: (interpolation: 4000000000)", "planner.interpolation"),
            (
                "planner: (body_spheres: [(centre: (0, 0, 0.1), radius: 0.2), (centre: (0, 0, 0.5), radius: -1)])",
                "planner.body_spheres[1].radius",
            ),
            (
                "planner: (body_spheres: [(centre: (0, 0, 0.1), radius: 0.2), (link: \"arm\", centre: (0, 0, 0), radius: 0.1)])",
                "planner.body_spheres[1].link",
            ),
            (
                "planner: (arm_spheres: [(link: \"forearm\", centre: (0, 0, 0), radius: 0.1)])",
                "planner.arm_spheres[0].link",
            ),
            (
                "workspace: (nx: 128, ny: 128, nz: 1, voxel_size: 0.05), planner: (obstacle_field: Volume)",
                "planner.obstacle_field",
            ),
            ("tick_hz: 1e12", "tick_hz"),
            ("time_limit_s: 1e12", "time_limit_s"),
            ("driver: StraightLine(speed: 0.0)", "driver.StraightLine.speed"),
            (
                "room: (min: (-3, -3), max: (3, 3), doors: [(wall: North, centre: 0.0, width: inf)])",
                "room.doors[0].width",
            ),
        ] {
            // A field given twice is an error: the gaze cases carry their own method.
            let text = if section.starts_with("gaze:") {
                MINIMAL.replace("(robot:", &format!("({section}, robot:"))
            } else {
                scene(section)
            };
            assert_eq!(invalid_field(&text).field, field, "{section}");
        }
    }

    #[test]
    fn a_whole_body_goal_is_checked_joint_by_joint_and_needs_the_3d_field_and_the_planner() {
        use sightline_core::ArmJoints;
        let goal_arm = |pose: &str, rest: &str| {
            MINIMAL
                .replace("(robot:", &format!("({rest}robot:"))
                .replace("goal:", &format!("goal_arm: {pose}, goal:"))
        };
        let volume = "planner: (obstacle_field: Volume), ";
        let loaded = load(&goal_arm("Neutral", volume)).unwrap();
        assert_eq!(loaded.scene.robot.goal_arm.map(|a| a.joints()), Some(ArmJoints::NEUTRAL));
        assert_eq!(load(MINIMAL).unwrap().scene.robot.goal_arm, None);
        let given = "Joints((lift: 0.3, flex: -0.5, roll: 0.0, wrist_flex: -1.0, wrist_roll: 0.2))";
        let err = invalid_field(&goal_arm(&given.replace("lift: 0.3", "lift: 0.9"), volume));
        assert_eq!(err.field, "robot.goal_arm.lift");
        let err = invalid_field(&goal_arm(given, ""));
        assert!(err.field == "robot.goal_arm" && err.problem.contains("Volume"), "{err}");
        let straight = "planner: (obstacle_field: Volume), driver: StraightLine(speed: 0.1), ";
        let err = invalid_field(&goal_arm(given, straight));
        assert!(err.field == "robot.goal_arm" && err.problem.contains("straight-line"), "{err}");
    }

    #[test]
    fn the_arm_is_stowed_unless_named_or_given_joint_by_joint_within_the_urdf() {
        use sightline_core::ArmJoints;
        let arm = |pose: &str| MINIMAL.replace("goal:", &format!("arm: {pose}, goal:"));
        assert_eq!(load(MINIMAL).unwrap().scene.robot.initial_joints().arm, ArmJoints::GO);
        assert_eq!(load(&arm("Neutral")).unwrap().scene.robot.initial_joints().arm, ArmJoints::NEUTRAL);
        let given = "Joints((lift: 0.3, flex: -0.5, roll: 0.0, wrist_flex: -1.0, wrist_roll: 0.2))";
        let joints = load(&arm(given)).unwrap().scene.robot.initial_joints().arm;
        assert_eq!(joints, ArmJoints { lift: 0.3, flex: -0.5, roll: 0.0, wrist_flex: -1.0, wrist_roll: 0.2 });
        let err = invalid_field(&arm(&given.replace("flex: -0.5", "flex: 0.5")));
        assert_eq!(err.field, "robot.arm.flex");
        assert!(err.problem.contains("outside the joint range -2.62…0"), "{err}");
        let err = invalid_field(&arm(&given.replace("lift: 0.3", "lift: NaN")));
        assert_eq!(err.field, "robot.arm.lift");
        let (_, message) = error(&MINIMAL.replace("goal:", "torso_lift: 0.1, goal:"));
        assert!(message.contains("torso_lift") && message.contains("arm"), "{message}");
    }

    #[test]
    fn a_horizon_too_long_for_the_planner_is_rejected() {
        let err = invalid_field(&MINIMAL.replace("(robot:", "(planner: (horizon_speed: 1e-6), robot:"));
        assert_eq!(err.field, "planner.horizon_speed");
        assert!(err.problem.contains("support intervals"), "{err}");
    }

    #[test]
    fn too_many_voxels_are_rejected() {
        let (_, message) = error(
            &MINIMAL
                .replace("(robot:", "(workspace: (nx: 4096, ny: 4096, nz: 256, voxel_size: 0.01), robot:"),
        );
        assert!(message.contains("workspace of") && message.contains("2^31"), "{message}");
    }

    #[test]
    fn start_or_goal_outside_the_workspace_is_rejected() {
        let err = invalid_field(&MINIMAL.replace("x: -2.0", "x: -20.0"));
        assert!(err.field == "robot.start" && err.problem.contains("outside"), "{err}");
        let err = invalid_field(&MINIMAL.replace("x: 2.0", "x: 7.0"));
        assert!(err.field == "robot.goal" && err.problem.contains("outside"), "{err}");
    }

    #[test]
    fn start_inside_an_obstacle_is_rejected() {
        let err = invalid_field(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"crate\", shape: Box(half_extents: (0.2, 0.2, 0.3)), centre: (-1.6, 0.1, 0.3))], robot:",
        ));
        assert!(err.field == "robot.start" && err.problem.contains("`crate`"), "{err}");
    }

    #[test]
    fn obstacle_names_are_unique() {
        let crate_at = |x: f64| {
            format!("(name: \"crate\", shape: Box(half_extents: (0.2, 0.2, 0.3)), centre: ({x}, 2.0, 0.3))")
        };
        let err = invalid_field(
            &MINIMAL
                .replace("(robot:", &format!("(obstacles: [{}, {}], robot:", crate_at(0.0), crate_at(1.0))),
        );
        assert_eq!(err.field, "obstacles[1].name");
    }

    #[test]
    fn waypoint_times_must_increase() {
        let err = invalid_field(&MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"m\", shape: Box(half_extents: (0.2, 0.2, 0.3)), centre: (1, 1, 0.3), \
             motion: (waypoints: [(t: 2.0, centre: (1, 2, 0.3)), (t: 1.0, centre: (1, 3, 0.3))]))], robot:",
        ));
        assert_eq!(err.field, "obstacles[0].motion.waypoints[1].t");
        assert!(err.problem.contains("waypoint 1") && err.problem.contains("increase"), "{err}");
    }

    #[test]
    fn obstacles_are_listed_walls_first() {
        let text = "(room: (min: (-1, -1), max: (4, 1)), obstacles: [(name: \"b\", shape: Box(half_extents: (0.1, 0.1, 0.1)), centre: (2, 0.5, 0.1))], robot: (start: (x: 0.0, y: 0.0, theta: 0.0), goal: (x: 3.0, y: 0.0, theta: 0.0)))";
        let loaded = load(text).unwrap();
        let names: Vec<String> = loaded.scene.all_obstacles().into_iter().map(|o| o.name).collect();
        assert_eq!(names, ["wall_north", "wall_south", "wall_east", "wall_west", "b"]);
    }

    #[test]
    fn missing_urdf_is_reported() {
        let (err, message) = error(&MINIMAL.replace("(start:", "(urdf: \"nowhere/robot.urdf\", start:"));
        assert!(matches!(err.kind, SceneErrorKind::Robot(RobotError::NotFound { .. })), "{message}");
        assert!(
            message.contains("robot.urdf")
                && message.contains("nowhere/robot.urdf")
                && message.contains("not found")
        );
        assert!(err.is_bad_input());
    }

    #[test]
    fn missing_scene_file_is_bad_input_and_an_unreadable_one_is_not() {
        let err = Scene::load(Path::new("/nonexistent/scene.ron")).unwrap_err();
        assert_eq!(format!("{err}: {}", err.kind), "/nonexistent/scene.ron: scene file not found");
        assert!(err.is_bad_input());
        // A directory exists but cannot be read as a file: an OS failure.
        let err = Scene::load(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap_err();
        assert!(matches!(err.kind, SceneErrorKind::Read(_)) && !err.is_bad_input(), "{err:?}");
    }
}
