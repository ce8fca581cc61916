//! One optimised gaze decision at the paper's configurations.
//!
//! 3D: the 256 × 256 × 64 map at 5 cm, the HSR with 144 relative candidates,
//! 58° × 45° frusta cut at 3.5 m, a 42-state plan (40 swept states from
//! `current + 2`) and stamps from 400 sensor updates of a head panning along
//! the first part of the path (so ages span fresh, recent and old).
//! 2D: a 1000 × 1000 × 1 map, 17 absolute pans, opening π/2, range 200 cells.
//!
//! The 3D case also times the receding-horizon decision (H = 3) and the
//! predictive one. A second 3D case has every voxel just observed: every
//! reward 1, the worst case for pruning the candidates that cannot win.
//!
//! Each is measured on a rayon pool of one thread and of two.

use std::f64::consts::{FRAC_PI_2, PI};
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sightline_core::world::Workspace;
use sightline_core::{BasePose, JointState, PinholeCamera, RobotModel};
use sightline_gaze::GazeConfig;
use sightline_gaze::{
    BoundScratch, CameraPlacement, GazeContext, GazeController, Horizon, HorizonConfig, Observations,
    Optimised, OptimisedConfig, PredictionParams, Predictive, RewardMap, score_bounds, score_frusta,
    score_frustum,
};
use sightline_mapping::{Frustum, LayerRows, SweptVolume, VoxelBox, VoxelMap};

fn plan(start: BasePose, states: usize) -> Vec<BasePose> {
    // 0.15 m/s at 0.5 s per step, gently curving.
    (0..states)
        .map(|n| {
            let s = n as f64 * 0.075;
            BasePose::new(start.x + s, start.y + 0.4 * (s / 1.5).sin(), start.theta + 0.25 * (s / 1.5).cos())
        })
        .collect()
}

fn stamped_map(
    ws: &Workspace,
    robot: &RobotModel,
    path: &[BasePose],
    updates: u32,
    hfov: f64,
    vfov: f64,
    range: f64,
) -> VoxelMap {
    let mut map = VoxelMap::new(ws);
    for n in 0..updates {
        let base = path[(n as usize / 20).min(path.len() - 1)];
        let joints = JointState::head(1.5 * (n as f64 * 0.05).sin(), -0.6 + 0.4 * (n as f64 * 0.03).cos());
        map.stamp_frustum(&Frustum::new(robot.world_from_camera(&base, &joints), hfov, vfov, range));
    }
    map
}

struct Case {
    name: &'static str,
    map: VoxelMap,
    robot: RobotModel,
    plan: Vec<BasePose>,
    joints: JointState,
    config: OptimisedConfig,
}

impl Case {
    fn ctx(&self) -> GazeContext<'_> {
        GazeContext {
            observations: Observations::from(&self.map),
            robot: &self.robot,
            plan: &self.plan,
            current_index: 0,
            step_dt: 0.5,
            base: self.plan[0],
            joints: self.joints,
            plan_arm: &[],
            time: 100.0,
        }
    }
}

fn case_3d() -> Case {
    let ws = Workspace::default();
    let robot = RobotModel::builtin_hsr();
    let camera = PinholeCamera::from_fov(640, 480, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0);
    let config = OptimisedConfig::from_config(&GazeConfig::default(), &camera, CameraPlacement::Robot);
    let plan = plan(BasePose::new(-2.0, 0.0, 0.0), 42);
    let map = stamped_map(&ws, &robot, &plan[..10], 400, config.hfov, config.vfov, config.view_range);
    let joints = JointState::head(0.2, -0.35);
    Case { name: "3D 256x256x64, 144 candidates", map, robot, plan, joints, config }
}

/// The worst case for pruning: the 3D case with every voxel of the map just
/// observed, so every reward is 1 and nothing but the count of voxels in view
/// tells the candidates apart (a bound then exceeds its score only by the
/// cubes around the view).
fn case_3d_just_observed() -> Case {
    let mut case = case_3d();
    let grid = *case.map.grid();
    let centre = grid.origin + 0.5 * grid.voxel_size * Vector3::new(grid.nx as f64, grid.ny as f64, 0.0);
    // From 50 m above the map's centre, looking straight down.
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    let above = Isometry3::from_parts(Translation3::new(centre.x, centre.y, 50.0), down);
    case.map.stamp_frustum(&Frustum::new(above, 0.5, 0.5, 60.0));
    assert!(case.map.stamps().iter().all(|&s| s == case.map.update_count()), "every voxel in view");
    Case { name: "3D 256x256x64, 144 candidates, every voxel just observed", ..case }
}

fn case_2d() -> Case {
    let ws = Workspace { nx: 1000, ny: 1000, nz: 1, voxel_size: 0.05, origin: None };
    let robot = RobotModel::builtin_hsr();
    let map = VoxelMap::new(&ws);
    // The 2D benchmark's one-row camera and planar placement.
    let camera = PinholeCamera::from_fov(512, 1, FRAC_PI_2, FRAC_PI_2, 0.0, 10.0);
    let placement = CameraPlacement::Planar { eye_height: map.grid().centre_z(0) };
    let config = OptimisedConfig::from_config(&GazeConfig::paper_2d(10.0), &camera, placement);
    let plan = plan(BasePose::new(-5.0, 0.0, 0.0), 42);
    // Stamp with the planar camera of the 2D configuration.
    let mut map = map;
    for n in 0..400u32 {
        let base = plan[(n as usize / 20).min(9)];
        let joints = JointState::head(1.5 * (n as f64 * 0.05).sin(), 0.0);
        let pose = config.placement.world_from_camera(&robot, &base, &joints);
        map.stamp_frustum(&Frustum::new(pose, config.hfov, config.vfov, config.view_range));
    }
    Case { name: "2D 1000x1000, 17 candidates", map, robot, plan, joints: JointState::default(), config }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool")
}

fn bench_case(c: &mut Criterion, case: &Case) {
    let ctx = case.ctx();
    let mut gaze = Optimised::new(case.config.clone()).expect("valid configuration");
    let decision = gaze.decide(&ctx);
    let view = decision.view_index.expect("a plan");
    let frusta: Vec<Frustum> = decision
        .candidates
        .iter()
        .filter(|c| c.score.is_finite())
        .map(|c| gaze.candidate_frustum(&ctx, view, &sightline_gaze::HeadTarget { pan: c.pan, tilt: c.tilt }))
        .collect();
    let grid = *case.map.grid();
    let rows: usize = frusta.iter().map(|f| f.rows(&grid).count()).sum();
    let region =
        frusta.iter().fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, f| b.union(&f.bounding_box(&grid)));
    let swept = gaze.swept_volume().expect("swept after a decision").clone();
    eprintln!(
        "{}: {} of {} candidates in range, {} of them pruned, {:.0} rows per candidate, reward region {:?}, {} swept voxels, target {:?}",
        case.name,
        frusta.len(),
        decision.candidates.len(),
        decision.candidates.iter().filter(|c| c.pruned).count(),
        rows as f64 / frusta.len().max(1) as f64,
        region,
        swept.swept_count(),
        decision.target,
    );

    for threads in [1, 2] {
        let pool = pool(threads);
        c.bench_function(&format!("{}: decision ({threads} thread)", case.name), |b| {
            b.iter(|| pool.install(|| gaze.decide(&ctx)))
        });
        c.bench_function(&format!("{}: reward map ({threads} thread)", case.name), |b| {
            let mut rewards = RewardMap::new();
            b.iter(|| {
                pool.install(|| rewards.build(&ctx.observations, swept.times(), &case.config.reward, region))
            })
        });
    }
    c.bench_function(&format!("{}: all in-range candidates' bounds (1 thread)", case.name), |b| {
        let pool = pool(1);
        let mut scratch = BoundScratch::default();
        b.iter(|| {
            pool.install(|| {
                score_bounds(
                    &ctx.observations,
                    (&swept).into(),
                    &case.config.reward,
                    &[],
                    &frusta,
                    &mut scratch,
                )
            })
        })
    });
    let mut rewards = RewardMap::new();
    rewards.build(&ctx.observations, swept.times(), &case.config.reward, region);
    c.bench_function(&format!("{}: all in-range candidates' scores (1 thread)", case.name), |b| {
        b.iter(|| frusta.iter().map(|f| score_frustum(&rewards, f)).fold(f64::NEG_INFINITY, f64::max))
    });
    c.bench_function(
        &format!("{}: reward map and all in-range candidates' scores, layer by layer (1 thread)", case.name),
        |b| {
            let pool = pool(1);
            b.iter(|| {
                pool.install(|| {
                    score_frusta(&ctx.observations, swept.times(), &case.config.reward, &[], &frusta)
                })
            })
        },
    );
    // The row spans alone, walked as `score_frusta` walks them.
    let walks: Vec<LayerRows> = frusta.iter().map(|f| LayerRows::new(*f, &grid)).collect();
    c.bench_function(&format!("{}: all in-range candidates' row spans, layer by layer", case.name), |b| {
        b.iter(|| {
            let voxels = |k| walks.iter().flat_map(move |w| w.layer(k)).map(|s| (s.end - s.first) as usize);
            (region.min[2]..region.end[2]).flat_map(voxels).sum::<usize>()
        })
    });
    c.bench_function(&format!("{}: swept volume (1 thread)", case.name), |b| {
        let states: Vec<_> = ctx.plan[2..].iter().map(|&p| (p, ctx.joints)).collect();
        let mut swept = SweptVolume::new(&Workspace {
            nx: grid.nx,
            ny: grid.ny,
            nz: grid.nz,
            voxel_size: grid.voxel_size,
            origin: Some(grid.origin.into()),
        });
        let pool = pool(1);
        b.iter(|| {
            pool.install(|| swept.compute(ctx.robot, &states, 1, Some(&(ctx.base, ctx.joints))).unwrap())
        })
    });
}

/// The receding-horizon decision on the 3D case: H = 3 decisions, the
/// default beam of 8, one decision every 0.5 s (one plan step), the HSR's head speeds.
fn bench_horizon(c: &mut Criterion, case: &Case) {
    let ctx = case.ctx();
    let robot = RobotModel::builtin_hsr();
    let gaze = GazeConfig::default();
    let config = HorizonConfig::around(case.config.clone(), &gaze, &robot);
    let mut horizon = Horizon::new(config).expect("valid configuration");
    horizon.decide(&ctx);
    eprintln!("{}: horizon H = 3 plans {:?}", case.name, horizon.sequence());
    for threads in [1, 2] {
        let pool = pool(threads);
        c.bench_function(&format!("{}: horizon H=3 decision ({threads} thread)", case.name), |b| {
            b.iter(|| pool.install(|| horizon.decide(&ctx)))
        });
    }
    // The prediction term's own cost: the tracker's ground view of the
    // map's band and its clusters (the map's occupancy is unknown here, so
    // no track and no bonus), on top of the optimised decision.
    let mut predictive = Predictive::new(case.config.clone(), PredictionParams::from_config(&gaze))
        .expect("valid configuration");
    let pool = pool(1);
    c.bench_function(&format!("{}: predictive decision, no movers (1 thread)", case.name), |b| {
        b.iter(|| pool.install(|| predictive.decide(&ctx)))
    });
}

fn benches(c: &mut Criterion) {
    let case = case_3d();
    bench_case(c, &case);
    bench_horizon(c, &case);
    bench_case(c, &case_3d_just_observed());
    bench_case(c, &case_2d());
}

criterion_group! {
    name = gaze;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(gaze);
