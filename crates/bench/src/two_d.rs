//! The paper's 2D benchmark (Sec. V-A) through the runner's episode on a flat map.
//!
//! The workspace is 1000 × 1000 cells of [`CELL_M`] = 5 cm (50 m × 50 m) with
//! `nz = 1`, perimeter walls one cell thick and five random axis-aligned
//! rectangles (sides 10–30 cells) per environment; start and goal `(x, y, θ)`
//! lie in free space at least a robot radius plus one cell from every
//! obstacle and at least [`MIN_TASK_CELLS`] apart. Everything derives from one
//! seed: environment `e` draws its rectangles and then its pairs from the
//! ChaCha8 stream `e` of that seed, so a run with fewer environments or pairs
//! is a prefix of the full benchmark.
//!
//! The robot is the built-in HSR model (footprint radius ≈ 0.23 m ≈ 4.6
//! cells, one planner body sphere of that radius); the planner runs at
//! [`STEP_S`] = 0.5 s per support step with velocity limits of [`SPEED`] m/s
//! and a horizon speed of [`HORIZON_SPEED`] m/s, so a typical task (≈ 26 m)
//! takes 50–100 steps. One step is one planning period: the receding-horizon
//! check (replanning when needed) on the distance field of what has been seen,
//! one gaze decision (pan only, clamped to [−π/2, π/2]), the base following
//! the plan exactly for one step while the head pans towards its target, then
//! one sensor update at the new pose.
//!
//! Every head turns under the same joint speed limit ([`Head2d::head_speed`],
//! the HSR pan joint's 1 rad/s: at most 0.5 rad per step), so a method that
//! asks for a far pan waits for it as Panning does. The head speed, Panning's
//! rate, the camera range and the reward's age clip are [`Head2d`], flags of
//! `bench 2d` written to its `config.json`.
//!
//! It is the runner's [`Episode`] with a scene built in code ([`scene`]: one
//! layer, a tick of one planning period, the paper's 2D gaze) and its two
//! seams filled by this module: [`FlatPlant`] (the base jumps to the plan's
//! next state, the head towards its target under the speed limit, collision
//! is the footprint circle against the rectangles) and [`FlatCast`] (the exact 2D
//! ray cast). Everything else, from the map update to the age at occupancy,
//! is the 3D loop's own code.
//!
//! The sensor is an exact 2D ray cast against the ground-truth rectangles:
//! a one-row depth image of [`PIXELS`] pixels over the π/2 field of view (one
//! pixel per 0.6 cells of arc at the default 200-cell range), integrated by
//! the same [`VoxelMap::integrate`](sightline_mapping::VoxelMap::integrate)
//! as in 3D, and the same FOV stamp (the camera's range).
//! Ground-truth collision is the robot's footprint circle against the
//! rectangles, checked every cell of travel. Before the first step the
//! camera looks towards the goal (pan clamped to the range) and takes one
//! frame, as in the paper's 3D protocol; Constant then holds the base front.

use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::atomic::AtomicBool;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sightline_core::world::{BaseLimits, Driver, Obstacle, RobotConfig, Shape, Workspace};
use sightline_core::{
    BasePose, DepthFrame, DepthImage, JointLimits, JointState, PinholeCamera, RobotModel, wrap_angle,
};
use sightline_gaze::{CameraPlacement, GazeConfig, GazeMethod};
use sightline_mapping::{GridGeometry, OccupancyParams, RowBits};
use sightline_planner::{BaseState, BodySphere, PlannerConfig};
use sightline_runner::observer::{self, Observer, ObserverError};
use sightline_runner::{Act, BaseAct, CollisionRecord, Episode, Plant, Sensor};
use sightline_scene::{Scene, TrialVariation};
use sightline_sensor::SensorConfig;

use crate::results::{BenchError, Row};
use crate::tasks::TaskSpec;

/// Cells per side of the square workspace (paper: 1000 × 1000).
pub const GRID_CELLS: u32 = 1000;
/// Cell size (m): the workspace is 50 m × 50 m.
pub const CELL_M: f64 = 0.05;
/// Rectangles per environment and their side range in cells (paper).
pub const OBSTACLES: usize = 5;
pub const SIDE_CELLS: [u32; 2] = [10, 30];
/// Default camera range (paper: 200 cells) and the opening angle (paper: π/2).
pub const RANGE_CELLS: f64 = 200.0;
pub const FOV: f64 = FRAC_PI_2;
/// Pixels of the one-row depth image.
pub const PIXELS: u32 = 512;
/// One planning period (s): one step.
pub const STEP_S: f64 = 0.5;
/// Base velocity limits (m/s, and rad/s for the heading).
pub const SPEED: f64 = 1.0;
/// The planner's horizon: distance to goal / this speed.
pub const HORIZON_SPEED: f64 = 0.8;
/// The planner's obstacle safety margin ε (m).
pub const EPSILON: f64 = 0.3;
/// Start and goal are at least this far apart (cells).
pub const MIN_TASK_CELLS: f64 = 100.0;
/// An episode fails when it has not reached the goal after this many steps.
pub const MAX_STEPS: u64 = 400;

/// What decides a 2D run's tasks, and the head and camera they run with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Params2d {
    pub envs: usize,
    pub pairs: usize,
    pub seed: u64,
    pub head: Head2d,
}

impl Params2d {
    /// The paper's benchmark size (150 environments × 20 pairs) and the default head.
    pub const PAPER: Params2d = Params2d { envs: 150, pairs: 20, seed: 0, head: Head2d::DEFAULT };

    /// Counts of at least one, and a valid head ([`Head2d::validate`]).
    pub fn validate(&self) -> Result<(), BenchError> {
        if self.envs == 0 || self.pairs == 0 {
            return Err(BenchError::Invalid("--envs and --pairs must be at least 1".into()));
        }
        self.head.validate()
    }
}

/// The knobs of the 2D head and camera, every one a `bench 2d` flag recorded
/// in `config.json`. The defaults are the HSR's joint and the paper's camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Head2d {
    /// Panning's sweep rate (rad/s; the reference code's 1.1).
    pub pan_rate: f64,
    /// The pan joint's speed limit for every head (rad/s; the HSR's
    /// `head_pan_joint`, 1.0): no head turns faster, whatever it asks for.
    pub head_speed: f64,
    /// The camera's range and the gaze frustum's, in cells (paper: 200).
    pub range_cells: f64,
    /// The exploration reward's age clip (`gaze.max_age`, sensor updates).
    /// The age-at-occupancy histogram is clipped at
    /// [`AGE_CLIP`](sightline_runner::AGE_CLIP) whatever this is.
    pub max_age: u32,
}

/// Fastest head speed a flag may ask for (rad/s): π in a few milliseconds of a step.
pub const MAX_HEAD_SPEED: f64 = 1000.0;

impl Head2d {
    pub const DEFAULT: Head2d =
        Head2d { pan_rate: 1.1, head_speed: 1.0, range_cells: RANGE_CELLS, max_age: 1000 };

    /// A pan rate and a head speed in (0, their maxima], a range of more than
    /// one cell and at most the workspace's side, an age clip of at least the
    /// 2D τc. Errors name the flag.
    pub fn validate(&self) -> Result<(), BenchError> {
        let bad = |flag: &str, what: String| Err(BenchError::Invalid(format!("--{flag}: {what}")));
        let max_rate = sightline_gaze::MAX_PANNING_RATE;
        if !(self.pan_rate > 0.0 && self.pan_rate <= max_rate) {
            return bad("pan-rate", format!("must lie in (0, {max_rate}] rad/s, got {}", self.pan_rate));
        }
        if !(self.head_speed > 0.0 && self.head_speed <= MAX_HEAD_SPEED) {
            return bad(
                "head-speed",
                format!("must lie in (0, {MAX_HEAD_SPEED}] rad/s, got {}", self.head_speed),
            );
        }
        if !(self.range_cells > 1.0 && self.range_cells <= GRID_CELLS as f64) {
            return bad(
                "range-cells",
                format!("must lie in (1, {GRID_CELLS}] cells, got {}", self.range_cells),
            );
        }
        let tau_c = GazeConfig::paper_2d(1.0).tau_c;
        if self.max_age < tau_c {
            return bad("max-age", format!("must be at least the 2D τc = {tau_c}, got {}", self.max_age));
        }
        Ok(())
    }

    /// The camera's range (m).
    pub fn range_m(&self) -> f64 {
        self.range_cells * CELL_M
    }
}

impl Default for Head2d {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// An axis-aligned rectangle in world metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Rect {
    fn cells(i: u32, j: u32, w: u32, h: u32) -> Self {
        let m = |c: u32| c as f64 * CELL_M;
        Self { min: [m(i), m(j)], max: [m(i + w), m(j + h)] }
    }

    /// The rectangle as a scene obstacle: a box one cell high on the floor.
    fn obstacle(&self, name: String) -> Obstacle {
        let half = |a: usize| (self.max[a] - self.min[a]) / 2.0;
        let centre = |a: usize| (self.min[a] + self.max[a]) / 2.0;
        Obstacle {
            name,
            shape: Shape::Box { half_extents: [half(0), half(1), CELL_M / 2.0] },
            centre: [centre(0), centre(1), CELL_M / 2.0],
            yaw: 0.0,
            motion: None,
        }
    }

    /// The first `t ≥ 0` at which the ray `origin + t·dir` is inside (slab method).
    fn ray_hit(&self, origin: [f64; 2], dir: [f64; 2]) -> Option<f64> {
        let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
        for a in 0..2 {
            if dir[a].abs() < 1e-15 {
                if origin[a] < self.min[a] || origin[a] > self.max[a] {
                    return None;
                }
            } else {
                let t0 = (self.min[a] - origin[a]) / dir[a];
                let t1 = (self.max[a] - origin[a]) / dir[a];
                lo = lo.max(t0.min(t1));
                hi = hi.min(t0.max(t1));
            }
        }
        (lo <= hi).then_some(lo)
    }
}

/// One environment: its obstacles (walls first) and its start/goal pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    pub index: usize,
    /// The four perimeter walls followed by the [`OBSTACLES`] rectangles.
    pub rects: Vec<Rect>,
    /// The same rectangles as scene obstacles (`wall_*`, `box_*`).
    obstacles: Vec<Obstacle>,
    pub pairs: Vec<(BasePose, BasePose)>,
}

impl Environment {
    pub fn new(index: usize, rects: Vec<Rect>, pairs: Vec<(BasePose, BasePose)>) -> Self {
        let obstacles = rects.iter().enumerate().map(|(n, r)| r.obstacle(rect_name(n))).collect();
        Self { index, rects, obstacles, pairs }
    }

    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// The nearest obstacle to a point (index and planar distance, 0 inside).
    fn nearest(&self, x: f64, y: f64) -> (usize, f64) {
        let p = nalgebra::Vector2::new(x, y);
        self.obstacles
            .iter()
            .map(|o| o.footprint_distance(p, 0.0))
            .enumerate()
            .fold((usize::MAX, f64::INFINITY), |best, (n, d)| if d < best.1 { (n, d) } else { best })
    }

    /// The clearance of a point: its distance to the nearest rectangle.
    pub fn clearance(&self, x: f64, y: f64) -> f64 {
        self.nearest(x, y).1
    }

    /// The distance along a unit ray to the first rectangle, if any.
    pub fn cast(&self, origin: [f64; 2], dir: [f64; 2]) -> Option<f64> {
        self.rects.iter().filter_map(|r| r.ray_hit(origin, dir)).min_by(f64::total_cmp)
    }
}

/// The workspace of the 2D benchmark: one layer, origin at the world origin.
pub fn workspace() -> Workspace {
    Workspace { nx: GRID_CELLS, ny: GRID_CELLS, nz: 1, voxel_size: CELL_M, origin: Some([0.0, 0.0, 0.0]) }
}

/// The robot's footprint radius (m): the HSR's, at its initial joints.
pub fn robot_radius(robot: &RobotModel) -> f64 {
    robot.footprint_radius(&JointState::default())
}

/// Environment `index` of the benchmark seeded by `seed`, with `pairs` start/goal pairs.
pub fn environment(seed: u64, index: usize, pairs: usize, radius: f64) -> Environment {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    let n = GRID_CELLS;
    let mut rects = vec![
        Rect::cells(0, 0, n, 1),
        Rect::cells(0, n - 1, n, 1),
        Rect::cells(0, 0, 1, n),
        Rect::cells(n - 1, 0, 1, n),
    ];
    for _ in 0..OBSTACLES {
        let w = rng.random_range(SIDE_CELLS[0]..=SIDE_CELLS[1]);
        let h = rng.random_range(SIDE_CELLS[0]..=SIDE_CELLS[1]);
        let i = rng.random_range(1..=n - 1 - w);
        let j = rng.random_range(1..=n - 1 - h);
        rects.push(Rect::cells(i, j, w, h));
    }
    let mut env = Environment::new(index, rects, Vec::with_capacity(pairs));
    let side = n as f64 * CELL_M;
    let clear = radius + CELL_M;
    let free_pose = |rng: &mut ChaCha8Rng| loop {
        let (x, y) = (rng.random_range(0.0..side), rng.random_range(0.0..side));
        let theta = rng.random_range(-PI..PI);
        if env.clearance(x, y) >= clear {
            break BasePose::new(x, y, theta);
        }
    };
    let mut found = Vec::with_capacity(pairs);
    while found.len() < pairs {
        let start = free_pose(&mut rng);
        let goal = free_pose(&mut rng);
        if start.distance_to(&goal) >= MIN_TASK_CELLS * CELL_M {
            found.push((start, goal));
        }
    }
    env.pairs = found;
    env
}

/// The tasks of a 2D run: environments × pairs × methods, environment outermost.
pub fn tasks(params: &Params2d, methods: &[GazeMethod]) -> Vec<TaskSpec> {
    let mut tasks = Vec::new();
    for env in 0..params.envs {
        for pair in 0..params.pairs {
            for &method in methods {
                tasks.push(TaskSpec {
                    task: task_name(env, pair),
                    scene: "2d".into(),
                    method,
                    seed: params.seed,
                    env,
                    pair,
                });
            }
        }
    }
    tasks
}

pub fn task_name(env: usize, pair: usize) -> String {
    format!("env{env:03}/pair{pair:02}")
}

/// The planner of the 2D benchmark (see the module doc).
pub fn planner_config(radius: f64, eye_height: f64) -> PlannerConfig {
    PlannerConfig {
        support_dt: STEP_S,
        horizon_speed: HORIZON_SPEED,
        max_velocity: BaseLimits { x: SPEED, y: SPEED, theta: SPEED },
        epsilon: EPSILON,
        body_spheres: vec![BodySphere::on_base([0.0, 0.0, eye_height], radius)],
        ..PlannerConfig::default()
    }
}

/// The scene of one 2D task: the workspace, the start and goal, a tick of one
/// planning period, the one-row camera, the paper's 2D gaze with `method`,
/// and the 2D planner. The rectangles are the plant's, not the scene's.
pub fn scene(
    env: &Environment,
    pair: usize,
    method: GazeMethod,
    seed: u64,
    head: &Head2d,
    robot: &RobotModel,
) -> Result<Scene, BenchError> {
    let (start, goal) = *env
        .pairs
        .get(pair)
        .ok_or_else(|| BenchError::Invalid(format!("environment {} has no pair {pair}", env.index)))?;
    let workspace = workspace();
    let eye_height = GridGeometry::new(&workspace).centre_z(0);
    let limits = BaseLimits { x: SPEED, y: SPEED, theta: SPEED };
    Ok(Scene {
        name: task_name(env.index, pair),
        seed,
        tick_hz: 1.0 / STEP_S,
        time_limit_s: MAX_STEPS as f64 * STEP_S,
        workspace,
        robot: RobotConfig {
            urdf: None,
            start,
            goal,
            head_pan: 0.0,
            head_tilt: 0.0,
            arm: Default::default(),
            goal_arm: None,
            max_velocity: limits,
            max_acceleration: limits,
        },
        room: None,
        obstacles: Vec::new(),
        sensor: SensorConfig {
            width: PIXELS,
            height: 1,
            hfov_deg: FOV.to_degrees(),
            vfov_deg: FOV.to_degrees(),
            min_range: 0.0,
            max_range: head.range_m(),
            rate_hz: None,
            noise: None,
            record_every: 1,
        },
        mapping: OccupancyParams::default(),
        gaze: GazeConfig {
            method,
            panning_rate: head.pan_rate,
            max_age: head.max_age,
            ..GazeConfig::paper_2d(head.range_m())
        },
        planner: PlannerConfig { replan_hz: 1.0 / STEP_S, ..planner_config(robot_radius(robot), eye_height) },
        driver: Driver::Planner,
        // Every 2D task is its own geometry and start.
        trial: TrialVariation::NONE,
    })
}

/// The one-row camera: π/2 wide, with the head's range.
pub fn camera(head: &Head2d) -> PinholeCamera {
    PinholeCamera::from_fov(PIXELS, 1, FOV, FOV, 0.0, head.range_m())
}

/// The 2D plant: the base takes the plan's state one step ahead exactly (or
/// stays without a plan), the head pans towards its target within
/// [−π/2, π/2] at the commanded speed but never faster than the head speed
/// limit, the same for every method (tilt stays level), and the robot
/// collides when its footprint circle, checked every cell of travel,
/// overlaps a rectangle.
#[derive(Debug)]
pub struct FlatPlant<'e> {
    env: &'e Environment,
    radius: f64,
    /// The pan joint's speed limit (rad/s).
    head_speed: f64,
    tick: u64,
    state: BaseState,
    joints: JointState,
}

impl<'e> FlatPlant<'e> {
    /// The plant at `start`, the head turned towards `goal` as far as it pans
    /// (the paper's protocol: the episode starts looking at the goal).
    pub fn new(env: &'e Environment, start: BasePose, goal: &BasePose, radius: f64, head_speed: f64) -> Self {
        let toward_goal = wrap_angle((goal.y - start.y).atan2(goal.x - start.x) - start.theta);
        let joints =
            JointState { head_pan: toward_goal.clamp(-FRAC_PI_2, FRAC_PI_2), ..JointState::default() };
        Self { env, radius, head_speed, tick: 0, state: BaseState::at_rest(start), joints }
    }
}

/// The name of rectangle `n` of an environment: the four walls, then the boxes.
fn rect_name(n: usize) -> String {
    match n {
        0 => "wall_south".into(),
        1 => "wall_north".into(),
        2 => "wall_west".into(),
        3 => "wall_east".into(),
        n => format!("box_{}", n - 4),
    }
}

impl Plant for FlatPlant<'_> {
    fn tick(&self) -> u64 {
        self.tick
    }

    fn time_s(&self) -> f64 {
        self.tick as f64 * STEP_S
    }

    fn base_pose(&self) -> BasePose {
        self.state.pose
    }

    fn base_state(&self) -> BaseState {
        self.state
    }

    fn joints(&self) -> JointState {
        self.joints
    }

    fn head_pan_limits(&self) -> JointLimits {
        JointLimits { lower: -FRAC_PI_2, upper: FRAC_PI_2, velocity: self.head_speed }
    }

    fn step(&mut self, act: &Act) -> Option<CollisionRecord> {
        let target = act.head.pan.clamp(-FRAC_PI_2, FRAC_PI_2);
        let max_step = act.head.pan_speed.min(self.head_speed) * STEP_S;
        let (pan, delta) = (self.joints.head_pan, target - self.joints.head_pan);
        // Within reach the head lands on the target itself, not on `pan + delta` rounded.
        self.joints.head_pan = if delta.abs() <= max_step { target } else { pan + max_step.copysign(delta) };
        let from = self.state.pose;
        let next = match act.base {
            BaseAct::Follow(desired) => desired,
            BaseAct::Stop | BaseAct::StraightTo(_) => BaseState::at_rest(from),
        };
        let checks = ((from.distance_to(&next.pose) / CELL_M).ceil() as usize).max(1);
        let hit = (1..=checks).find_map(|n| {
            let s = n as f64 / checks as f64;
            let x = from.x + (next.pose.x - from.x) * s;
            let y = from.y + (next.pose.y - from.y) * s;
            let (nearest, clearance) = self.env.nearest(x, y);
            (clearance < self.radius).then_some(nearest)
        });
        self.state = next;
        self.tick += 1;
        hit.map(|n| CollisionRecord {
            tick: self.tick,
            time_s: self.time_s(),
            obstacle: rect_name(n),
            moving: false,
        })
    }

    fn obstacles(&self) -> &[Obstacle] {
        self.env.obstacles()
    }

    fn obstacle_poses(&self) -> Vec<(Vector3<f64>, f64)> {
        self.env.obstacles().iter().map(|o| o.pose_at(0.0)).collect()
    }
}

/// The 2D sensor: an exact ray cast against the rectangles into a one-row
/// depth image, from a planar camera at the layer's height.
#[derive(Debug)]
pub struct FlatCast<'r> {
    pub camera: PinholeCamera,
    pub placement: CameraPlacement,
    pub robot: &'r RobotModel,
}

impl<'e> Sensor<FlatPlant<'e>> for FlatCast<'_> {
    fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    fn placement(&self) -> CameraPlacement {
        self.placement
    }

    fn is_due(&self, _tick: u64, _tick_hz: f64) -> bool {
        true
    }

    fn capture(&self, plant: &FlatPlant<'e>) -> DepthFrame {
        let world_from_camera =
            self.placement.world_from_camera(self.robot, &plant.base_pose(), &plant.joints());
        let camera = &self.camera;
        let origin = [world_from_camera.translation.x, world_from_camera.translation.y];
        let depth = (0..camera.width)
            .map(|u| {
                let ray_in_camera = camera.ray_in_camera(u, 0);
                let ray: Vector3<f64> = world_from_camera.rotation * ray_in_camera;
                let planar = ray.x.hypot(ray.y);
                let dir = [ray.x / planar, ray.y / planar];
                match plant.env.cast(origin, dir) {
                    // The optical-axis depth of a hit `d` metres along the ray.
                    Some(d) if d <= camera.max_range => (d / ray_in_camera.norm()) as f32,
                    _ => DepthImage::NOTHING_IN_RANGE,
                }
            })
            .collect();
        DepthFrame {
            tick: plant.tick(),
            world_from_camera,
            camera: *camera,
            image: DepthImage { width: camera.width, height: 1, depth },
        }
    }
}

/// The cells within camera range of a camera position the head could take
/// along the driven path: an upper bound on any head's coverage of that path
/// (the FOV stamp ignores occlusion, so a 360° camera would stamp them all).
/// An observer: it adds the disc around the base at every frame.
#[derive(Debug)]
struct ReachableCells {
    grid: GridGeometry,
    seen: RowBits,
    count: u64,
    /// Camera range plus the camera's largest distance from the base centre.
    radius: f64,
}

impl ReachableCells {
    fn new(grid: &GridGeometry, robot: &RobotModel, placement: CameraPlacement, range_m: f64) -> Self {
        let origin = BasePose { x: 0.0, y: 0.0, theta: 0.0 };
        let offset = (0..=64)
            .map(|n| {
                let head =
                    JointState { head_pan: -FRAC_PI_2 + PI * n as f64 / 64.0, ..JointState::default() };
                let t = placement.world_from_camera(robot, &origin, &head).translation;
                t.x.hypot(t.y)
            })
            .fold(0.0, f64::max);
        Self { grid: *grid, seen: RowBits::for_grid(grid), count: 0, radius: range_m + offset + 1e-6 }
    }

    fn percent(&self) -> f64 {
        100.0 * self.count as f64 / self.grid.len() as f64
    }
}

impl Observer for ReachableCells {
    fn frame(&mut self, frame: &observer::Frame) -> Result<(), ObserverError> {
        let (grid, r) = (&self.grid, self.radius);
        let (x, y) = (frame.base.x, frame.base.y);
        for j in grid.centre_range(1, y - r, y + r) {
            let dy = grid.centre_y(j) - y;
            let half = (r * r - dy * dy).max(0.0).sqrt();
            self.count += self.seen.set_run(j as usize, grid.centre_range(0, x - half, x + half));
        }
        Ok(())
    }
}

/// Runs one 2D task through the runner's episode; `None` when interrupted.
pub fn run_episode(
    env: &Environment,
    task: &TaskSpec,
    head: &Head2d,
    robot: &RobotModel,
    interrupt: &AtomicBool,
) -> Result<Option<Row>, BenchError> {
    let scene = scene(env, task.pair, task.method, task.seed, head, robot)?.trial();
    let grid = GridGeometry::new(&scene.workspace);
    let placement = CameraPlacement::Planar { eye_height: grid.centre_z(0) };
    let plant =
        FlatPlant::new(env, scene.robot.start, &scene.robot.goal, robot_radius(robot), head.head_speed);
    let sensor = FlatCast { camera: camera(head), placement, robot };
    let mut reachable = ReachableCells::new(&grid, robot, placement, head.range_m());
    let episode = Episode::new(&scene, robot, plant, sensor).map_err(|err| BenchError::run(task, err))?;
    let summary = sightline_runner::run(episode, &mut reachable, interrupt, &mut |_| {})
        .map_err(|err| BenchError::run(task, err))?;
    Ok(Row::from_summary(task, summary, Some(reachable.percent())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_runner::HeadCommand;

    #[test]
    fn environments_are_seeded_prefixes_with_free_starts_and_goals() {
        let robot = RobotModel::builtin_hsr();
        let radius = robot_radius(&robot);
        let a = environment(7, 3, 5, radius);
        let b = environment(7, 3, 2, radius);
        assert_eq!(a.rects, b.rects);
        assert_eq!(&a.pairs[..2], &b.pairs[..]);
        assert_ne!(environment(7, 4, 2, radius).rects, a.rects);
        assert_eq!(a.rects.len(), 4 + OBSTACLES);
        for r in &a.rects[4..] {
            for axis in 0..2 {
                let side = ((r.max[axis] - r.min[axis]) / CELL_M).round() as u32;
                assert!((SIDE_CELLS[0]..=SIDE_CELLS[1]).contains(&side));
            }
        }
        for (s, g) in &a.pairs {
            assert!(a.clearance(s.x, s.y) >= radius && a.clearance(g.x, g.y) >= radius);
            assert!(s.distance_to(g) >= MIN_TASK_CELLS * CELL_M);
        }
    }

    #[test]
    fn ray_cast_hits_the_nearest_face() {
        let env = Environment::new(0, vec![Rect::cells(100, 0, 10, 1000)], vec![]);
        let d = env.cast([1.0, 10.0], [1.0, 0.0]).unwrap();
        assert!((d - 4.0).abs() < 1e-12);
        assert!(env.cast([1.0, 10.0], [-1.0, 0.0]).is_none());
        let diagonal = env.cast([1.0, 10.0], [0.6, 0.8]).unwrap();
        assert!((diagonal - 4.0 / 0.6).abs() < 1e-9);
    }

    #[test]
    fn the_flat_plant_follows_the_plan_exactly_and_stops_on_a_rectangle() {
        let robot = RobotModel::builtin_hsr();
        let radius = robot_radius(&robot);
        // A wall at x = 5 m; the robot starts at x = 4 m, heading for it.
        let env = Environment::new(0, vec![Rect::cells(100, 0, 10, 1000)], vec![]);
        let start = BasePose::new(4.0, 10.0, 0.0);
        let goal = BasePose::new(9.0, 10.0, 0.0);
        let mut plant = FlatPlant::new(&env, start, &goal, radius, 1.0);
        assert_eq!(plant.joints().head_pan, 0.0, "the goal is straight ahead");
        // The head is asked for 2.5 rad at once: it turns 0.5 rad per 0.5 s step.
        let head = HeadCommand { pan: 2.5, tilt: -0.3, pan_speed: 100.0, tilt_speed: 1.0 };
        let towards = |x: f64| BaseAct::Follow(BaseState::at_rest(BasePose::new(x, 10.0, 0.0)));
        assert_eq!(plant.step(&Act { base: towards(4.3), head, arm: None }), None);
        assert_eq!(plant.base_pose(), BasePose::new(4.3, 10.0, 0.0), "the plan's state, exactly");
        assert_eq!((plant.joints().head_pan, plant.joints().head_tilt), (0.5, 0.0), "pan only, at 1 rad/s");
        assert_eq!((plant.tick(), plant.time_s()), (1, STEP_S));
        assert_eq!(plant.step(&Act { base: BaseAct::Stop, head, arm: None }), None);
        assert_eq!(plant.base_pose().x, 4.3, "stop stays");
        assert_eq!(plant.joints().head_pan, 1.0);
        plant.step(&Act { base: BaseAct::Stop, head, arm: None });
        plant.step(&Act { base: BaseAct::Stop, head, arm: None });
        assert_eq!(plant.joints().head_pan, FRAC_PI_2, "within ±π/2");
        // A command slower than the limit is followed at its own speed.
        let slow = HeadCommand { pan: 0.0, pan_speed: 0.4, ..head };
        plant.step(&Act { base: BaseAct::Stop, head: slow, arm: None });
        assert!((plant.joints().head_pan - (FRAC_PI_2 - 0.2)).abs() < 1e-12);
        let contact =
            plant.step(&Act { base: towards(4.9), head, arm: None }).expect("the footprint reaches the wall");
        assert_eq!(contact.obstacle, "wall_south", "the first rectangle is named as the south wall");
        assert_eq!(contact.tick, 6);
        assert_eq!(plant.head_pan_limits().velocity, 1.0);
    }

    #[test]
    fn the_default_head_is_the_hsr_pan_joint_and_the_paper_camera() {
        let robot = RobotModel::builtin_hsr();
        assert_eq!(Head2d::DEFAULT.head_speed, robot.head_pan_limits().velocity);
        assert_eq!(Head2d::DEFAULT.max_age, GazeConfig::default().max_age);
        assert_eq!(Head2d::DEFAULT.pan_rate, GazeConfig::default().panning_rate);
        assert_eq!(Head2d::DEFAULT.range_cells, 200.0);
        Params2d::PAPER.validate().unwrap();
        let env = environment(0, 0, 1, robot_radius(&robot));
        let head = Head2d { pan_rate: 0.55, range_cells: 70.0, max_age: 100, ..Head2d::DEFAULT };
        let scene = scene(&env, 0, GazeMethod::Panning, 3, &head, &robot).unwrap();
        assert_eq!(scene.gaze.validate(), Ok(()));
        assert_eq!((scene.gaze.panning_rate, scene.gaze.max_age), (0.55, 100));
        assert!(
            (scene.sensor.max_range - 3.5).abs() < 1e-12 && (scene.gaze.view_range_m - 3.5).abs() < 1e-12
        );
        assert!((camera(&head).max_range - 3.5).abs() < 1e-12);
    }

    #[test]
    fn bad_heads_name_their_flag() {
        let flag = |head: Head2d| match head.validate() {
            Err(BenchError::Invalid(why)) => why.split(':').next().unwrap().to_owned(),
            other => panic!("{other:?}"),
        };
        let d = Head2d::DEFAULT;
        assert_eq!(flag(Head2d { pan_rate: 0.0, ..d }), "--pan-rate");
        assert_eq!(flag(Head2d { pan_rate: f64::NAN, ..d }), "--pan-rate");
        assert_eq!(flag(Head2d { head_speed: f64::INFINITY, ..d }), "--head-speed");
        assert_eq!(flag(Head2d { head_speed: -1.0, ..d }), "--head-speed");
        assert_eq!(flag(Head2d { range_cells: 1.0, ..d }), "--range-cells");
        assert_eq!(flag(Head2d { range_cells: 5000.0, ..d }), "--range-cells");
        assert_eq!(flag(Head2d { max_age: 2, ..d }), "--max-age");
        let none = Params2d { envs: 0, ..Params2d::PAPER };
        assert!(matches!(none.validate(), Err(BenchError::Invalid(_))));
    }

    #[test]
    fn a_2d_task_runs_through_the_episode_to_its_goal() {
        let robot = RobotModel::builtin_hsr();
        let env = environment(0, 0, 1, robot_radius(&robot));
        let params = Params2d { envs: 1, pairs: 1, ..Params2d::PAPER };
        let task = &tasks(&params, &[GazeMethod::Optimised])[0];
        let row = run_episode(&env, task, &params.head, &robot, &AtomicBool::new(false)).unwrap().unwrap();
        assert!(row.success, "{row:?}");
        assert_eq!(row.sim_time_s, row.steps as f64 * STEP_S);
        let bound = row.coverage_bound_percent.unwrap();
        assert!(
            row.coverage_percent > 0.0 && row.coverage_percent <= bound,
            "{} ≤ {bound}",
            row.coverage_percent
        );
        assert!(row.age_at_occupancy.iter().sum::<u64>() > 0);
        for stage in ["sensor", "mapping", "distance_field", "planner", "gaze", "physics"] {
            assert!(row.timings_ms.contains_key(stage), "{stage} timed");
        }
    }
}
