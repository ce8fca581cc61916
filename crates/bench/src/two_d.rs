//! The paper's 2D benchmark (Sec. V-A) through the 3D stack on a flat map.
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
//! the plan exactly for one step, then one sensor update at the new pose.
//!
//! The sensor is an exact 2D ray cast against the ground-truth rectangles:
//! a one-row depth image of [`PIXELS`] pixels over the π/2 field of view (one
//! pixel per 0.6 cells of arc at the 200-cell range), integrated by the same
//! [`VoxelMap::integrate`] as in 3D, and the same FOV stamp (range 200 cells).
//! Ground-truth collision is the robot's footprint circle against the
//! rectangles, checked every cell of travel. Before the first step the
//! camera looks towards the goal (pan clamped to the range) and takes one
//! frame, as in the paper's 3D protocol; Constant then holds the base front.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sightline_core::world::{BaseLimits, Workspace};
use sightline_core::{BasePose, DepthFrame, DepthImage, JointState, PinholeCamera, RobotModel, wrap_angle};
use sightline_gaze::{
    CameraPlacement, Constant, GazeContext, GazeController, HeadTarget, LookAhead, Observations, Optimised,
    OptimisedConfig, Panning,
};
use sightline_gaze::{GazeConfig, GazeMethod};
use sightline_mapping::{DistanceField, Frustum, HeightBand, VoxelBox, VoxelMap};
use sightline_planner::{BaseState, Planner, RecedingHorizon, Trajectory, Update};
use sightline_planner::{BodySphere, PlannerConfig};

use crate::results::{AGE_CLIP, BenchError, Row, Timing};
use crate::tasks::TaskSpec;

/// Cells per side of the square workspace (paper: 1000 × 1000).
pub const GRID_CELLS: u32 = 1000;
/// Cell size (m): the workspace is 50 m × 50 m.
pub const CELL_M: f64 = 0.05;
/// Rectangles per environment and their side range in cells (paper).
pub const OBSTACLES: usize = 5;
pub const SIDE_CELLS: [u32; 2] = [10, 30];
/// Camera range (paper: 200 cells) and opening angle (paper: π/2).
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

/// What decides a 2D run's tasks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Params2d {
    pub envs: usize,
    pub pairs: usize,
    pub seed: u64,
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

    /// Distance from a point to the rectangle (0 inside).
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let dx = (self.min[0] - x).max(0.0).max(x - self.max[0]);
        let dy = (self.min[1] - y).max(0.0).max(y - self.max[1]);
        dx.hypot(dy)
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
    pub pairs: Vec<(BasePose, BasePose)>,
}

impl Environment {
    /// The clearance of a point: its distance to the nearest rectangle.
    pub fn clearance(&self, x: f64, y: f64) -> f64 {
        self.rects.iter().map(|r| r.distance(x, y)).fold(f64::INFINITY, f64::min)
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
    let mut env = Environment { index, rects, pairs: Vec::with_capacity(pairs) };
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
        body_spheres: vec![BodySphere { centre: [0.0, 0.0, eye_height], radius }],
        ..PlannerConfig::default()
    }
}

fn controller(
    method: GazeMethod,
    grid: &sightline_mapping::GridGeometry,
) -> Result<Box<dyn GazeController>, BenchError> {
    let placement = CameraPlacement::Planar { eye_height: grid.centre_z(0) };
    let defaults = GazeConfig::default();
    let err = |e: sightline_gaze::GazeError| BenchError::Invalid(e.to_string());
    Ok(match method {
        GazeMethod::Constant => Box::new(Constant::new(HeadTarget { pan: 0.0, tilt: 0.0 })),
        GazeMethod::Panning => {
            Box::new(Panning::new(defaults.panning_rate, STEP_S, [-FRAC_PI_2, FRAC_PI_2], 0.0).map_err(err)?)
        }
        GazeMethod::LookAhead => Box::new(LookAhead::new(defaults.look_ahead_s, placement).map_err(err)?),
        GazeMethod::Optimised => Box::new(Optimised::new(OptimisedConfig::paper_2d(grid)).map_err(err)?),
    })
}

/// The one-row camera: π/2 wide, range 200 cells.
pub fn camera() -> PinholeCamera {
    PinholeCamera::from_fov(PIXELS, 1, FOV, FOV, 0.0, RANGE_CELLS * CELL_M)
}

/// One frame of the exact 2D ray cast from `world_from_camera`.
fn capture(
    env: &Environment,
    camera: &PinholeCamera,
    world_from_camera: nalgebra::Isometry3<f64>,
) -> DepthFrame {
    let origin = [world_from_camera.translation.x, world_from_camera.translation.y];
    let depth = (0..camera.width)
        .map(|u| {
            let ray_in_camera = camera.ray_in_camera(u, 0);
            let ray: Vector3<f64> = world_from_camera.rotation * ray_in_camera;
            let planar = ray.x.hypot(ray.y);
            let dir = [ray.x / planar, ray.y / planar];
            match env.cast(origin, dir) {
                // The optical-axis depth of a hit `d` metres along the ray.
                Some(d) if d <= camera.max_range => (d / ray_in_camera.norm()) as f32,
                _ => f32::NAN,
            }
        })
        .collect();
    DepthFrame {
        tick: 0,
        world_from_camera,
        camera: *camera,
        image: DepthImage { width: camera.width, height: 1, depth },
    }
}

/// The cells within camera range of a camera position the head could take
/// along the driven path: an upper bound on any head's coverage of that path
/// (the FOV stamp ignores occlusion, so a 360° camera would stamp them all).
struct ReachableCells {
    seen: Vec<bool>,
    count: u64,
    /// Camera range plus the camera's largest distance from the base centre.
    radius: f64,
}

impl ReachableCells {
    fn new(grid: &sightline_mapping::GridGeometry, robot: &RobotModel, placement: CameraPlacement) -> Self {
        let origin = BasePose { x: 0.0, y: 0.0, theta: 0.0 };
        let offset = (0..=64)
            .map(|n| {
                let head =
                    JointState { head_pan: -FRAC_PI_2 + PI * n as f64 / 64.0, ..JointState::default() };
                let t = placement.world_from_camera(robot, &origin, &head).translation;
                t.x.hypot(t.y)
            })
            .fold(0.0, f64::max);
        Self { seen: vec![false; grid.len()], count: 0, radius: RANGE_CELLS * CELL_M + offset + 1e-6 }
    }

    /// Adds the disc around a base position.
    fn add(&mut self, grid: &sightline_mapping::GridGeometry, x: f64, y: f64) {
        let r = self.radius;
        for j in grid.centre_range(1, y - r, y + r) {
            let dy = grid.centre_y(j) - y;
            let half = (r * r - dy * dy).max(0.0).sqrt();
            for i in grid.centre_range(0, x - half, x + half) {
                let seen = &mut self.seen[grid.index(i, j, 0)];
                self.count += !*seen as u64;
                *seen = true;
            }
        }
    }

    fn percent(&self) -> f64 {
        100.0 * self.count as f64 / self.seen.len() as f64
    }
}

/// The cells whose centres lie within `radius` of the pose.
fn footprint_cells(grid: &sightline_mapping::GridGeometry, pose: &BasePose, radius: f64) -> Vec<usize> {
    let mut cells = Vec::new();
    for j in grid.centre_range(1, pose.y - radius, pose.y + radius) {
        for i in grid.centre_range(0, pose.x - radius, pose.x + radius) {
            if (grid.centre_x(i) - pose.x).hypot(grid.centre_y(j) - pose.y) <= radius {
                cells.push(grid.index(i, j, 0));
            }
        }
    }
    cells
}

#[derive(Debug, Default)]
struct Stages {
    samples: BTreeMap<&'static str, Vec<f64>>,
}

impl Stages {
    fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.samples.entry(stage).or_default().push(start.elapsed().as_secs_f64() * 1e3);
        out
    }

    fn summarise(mut self) -> BTreeMap<String, Timing> {
        self.samples.iter_mut().filter_map(|(k, v)| Timing::of(v).map(|t| (k.to_string(), t))).collect()
    }
}

/// Runs one 2D episode; `None` when interrupted.
pub fn run_episode(
    env: &Environment,
    pair: usize,
    method: GazeMethod,
    seed: u64,
    robot: &RobotModel,
    interrupt: &AtomicBool,
) -> Result<Option<Row>, BenchError> {
    let started = Instant::now();
    let (start, goal) = *env
        .pairs
        .get(pair)
        .ok_or_else(|| BenchError::Invalid(format!("environment {} has no pair {pair}", env.index)))?;
    let radius = robot_radius(robot);
    let mut map = VoxelMap::new(&workspace());
    let grid = *map.grid();
    let eye_height = grid.centre_z(0);
    let placement = CameraPlacement::Planar { eye_height };
    let planner = Planner::new(planner_config(radius, eye_height))
        .map_err(|err| BenchError::Invalid(format!("2D planner: {err}")))?;
    // Truncated where the planner stops telling distances apart: updates stay local.
    let mut field = DistanceField::new(&grid, HeightBand::ALL)
        .with_max_distance(planner.distance_range() + 2.0 * grid.voxel_size);
    let mut horizon = RecedingHorizon::new(planner.clone(), goal);
    let mut gaze = controller(method, &grid)?;
    let camera = camera();
    let mut stages = Stages::default();
    let mut ages = vec![0u64; AGE_CLIP + 1];
    let mut reachable = ReachableCells::new(&grid, robot, placement);

    let mut state = BaseState::at_rest(start);
    let mut joints = JointState::default();
    let sense = |map: &mut VoxelMap,
                 stages: &mut Stages,
                 reachable: &mut ReachableCells,
                 pose: &BasePose,
                 pan: f64| {
        reachable.add(&grid, pose.x, pose.y);
        let head = JointState { head_pan: pan, head_tilt: 0.0, ..JointState::default() };
        let world_from_camera = placement.world_from_camera(robot, pose, &head);
        let frame = stages.time("sensor", || capture(env, &camera, world_from_camera));
        stages.time("mapping", || {
            let report =
                map.integrate(&frame).map_err(|err| BenchError::Invalid(format!("2D map: {err}")))?;
            map.stamp_frustum(&Frustum::new(world_from_camera, FOV, FOV, camera.max_range));
            Ok::<_, BenchError>(report.region)
        })
    };
    // The start: look towards the goal.
    let toward_goal = wrap_angle((goal.y - start.y).atan2(goal.x - start.x) - start.theta);
    let first =
        sense(&mut map, &mut stages, &mut reachable, &start, toward_goal.clamp(-FRAC_PI_2, FRAC_PI_2))?;
    field.update(&map, &first);
    let mut dirty = VoxelBox { min: [0; 3], end: [0; 3] };

    let mut occupied: Vec<usize> = footprint_cells(&grid, &start, radius);
    let mut path_length_m = 0.0;
    let mut step = 0u64;
    let outcome = loop {
        if interrupt.load(Ordering::Relaxed) {
            return Ok(None);
        }
        let time = step as f64 * STEP_S;
        if planner.goal_reached(&state.pose, &goal) {
            break "goal";
        }
        if step >= MAX_STEPS {
            break "timeout";
        }
        // Plan on everything seen so far.
        if !dirty.is_empty() {
            stages.time("distance_field", || field.update(&map, &dirty));
            dirty = VoxelBox { min: [0; 3], end: [0; 3] };
        }
        let update = stages.time("planner", || horizon.update(time, &state, &field));
        let trajectory: Option<&Trajectory> = match update {
            Update::Failed { .. } => None,
            _ => horizon.trajectory(),
        };
        // Look: one decision on the current plan.
        if let Some(trajectory) = trajectory {
            let plan: Vec<BasePose> = trajectory.states().iter().map(|s| s.pose).collect();
            let current_index =
                (((time - trajectory.start_time()) / trajectory.support_dt()).floor().max(0.0) as usize)
                    .min(plan.len() - 1);
            let ctx = GazeContext {
                observations: Observations::from(&map),
                robot,
                plan: &plan,
                current_index,
                step_dt: trajectory.support_dt(),
                base: state.pose,
                joints,
                time,
            };
            let decision = stages.time("gaze", || gaze.decide(&ctx));
            joints.head_pan = decision.target.pan.clamp(-FRAC_PI_2, FRAC_PI_2);
        }
        // Act: the base follows the plan for one step (or waits without one).
        let next = match trajectory {
            Some(trajectory) => trajectory.state_at(time + STEP_S),
            None => BaseState::at_rest(state.pose),
        };
        let travelled = state.pose.distance_to(&next.pose);
        let checks = ((travelled / CELL_M).ceil() as usize).max(1);
        let hit = (1..=checks).any(|n| {
            let s = n as f64 / checks as f64;
            let x = state.pose.x + (next.pose.x - state.pose.x) * s;
            let y = state.pose.y + (next.pose.y - state.pose.y) * s;
            env.clearance(x, y) < radius
        });
        path_length_m += travelled;
        state = next;
        step += 1;
        // Ages of the cells the body enters, before this step's frame.
        let now = footprint_cells(&grid, &state.pose, radius);
        for &cell in now.iter().filter(|c| occupied.binary_search(c).is_err()) {
            ages[(map.age(cell) as usize).min(AGE_CLIP)] += 1;
        }
        occupied = now;
        if hit {
            break "collision";
        }
        // Sense at the new pose.
        let region = sense(&mut map, &mut stages, &mut reachable, &state.pose, joints.head_pan)?;
        dirty = dirty.union(&region);
    };
    let sim_time_s = step as f64 * STEP_S;
    Ok(Some(Row {
        task: task_name(env.index, pair),
        scene: "2d".into(),
        method,
        seed,
        outcome: outcome.into(),
        success: outcome == "goal",
        coverage_percent: map.coverage_percent(),
        coverage_bound_percent: Some(reachable.percent()),
        steps: step,
        sim_time_s,
        time_to_goal_s: (outcome == "goal").then_some(sim_time_s),
        path_length_m,
        age_at_occupancy: ages,
        wall_time_s: started.elapsed().as_secs_f64(),
        timings_ms: stages.summarise(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let env = Environment { index: 0, rects: vec![Rect::cells(100, 0, 10, 1000)], pairs: vec![] };
        let d = env.cast([1.0, 10.0], [1.0, 0.0]).unwrap();
        assert!((d - 4.0).abs() < 1e-12);
        assert!(env.cast([1.0, 10.0], [-1.0, 0.0]).is_none());
        let diagonal = env.cast([1.0, 10.0], [0.6, 0.8]).unwrap();
        assert!((diagonal - 4.0 / 0.6).abs() < 1e-9);
    }
}
