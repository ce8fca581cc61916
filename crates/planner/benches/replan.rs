//! One replan with 40 support states and 4 interpolated checks between them,
//! in the reference's room with a few boxes, on the exact field and on a
//! 5 cm grid sampling of it read back bilinearly (the voxel map's cost).
//! Prints the Levenberg–Marquardt iterations of each case, so that the time
//! per iteration can be read off the median. The whole body's replan (8 DoF,
//! 14 spheres more on the arm and the lift carriage) is timed on the same room built of
//! cuboids, from the stowed arm to one raised and reaching forward: on the
//! exact 3D field, and on the cuboids voxelised onto the paper's 256 × 256 × 64
//! map at 5 cm, whose 3D field (truncated at the planner's reach, as the
//! episode does) is read back trilinearly: the whole body's cost in the loop.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point3, Vector3};
use sightline_core::{ArmJoints, BasePose, JointState, RobotModel, world::Workspace};
use sightline_mapping::{DistanceField3d, GridGeometry, HeightBand};
use sightline_planner::PlannerConfig;
use sightline_planner::{
    ArmRequest, ArmState, BaseState, BoxField, BoxFootprint, Cuboid, CuboidField, DistanceQuery, PlanRequest,
    Planner, SampledField,
};

/// 39 intervals: 40 support states, the horizon of a 2.3 m move at 0.12 m/s.
const INTERVALS: usize = 39;

fn room_boxes() -> Vec<BoxFootprint> {
    let mut boxes = common::room_walls();
    boxes.push(BoxFootprint { centre: [0.9, -1.0], half_extents: [0.3, 0.2], yaw: 0.5 });
    boxes.push(BoxFootprint { centre: [-0.8, 1.2], half_extents: [0.25, 0.4], yaw: -0.3 });
    boxes.push(BoxFootprint::axis_aligned([2.2, 1.5], [0.4, 0.3]));
    boxes
}

/// The room with a box on the straight line, seen only later in the warm case.
fn room() -> BoxField {
    let mut boxes = room_boxes();
    boxes.push(BoxFootprint::axis_aligned([0.0, 0.1], [0.2, 0.2]));
    BoxField::new(boxes)
}

/// The room as the whole body sees it: walls and boxes 1 m tall (the walls 2 m).
fn room_cuboids(room: &BoxField) -> CuboidField {
    let walls = common::room_walls().len();
    let cuboids = room.boxes().iter().enumerate().map(|(i, &footprint)| Cuboid {
        footprint,
        bottom: 0.0,
        top: if i < walls { 2.0 } else { 1.0 },
    });
    CuboidField::new(cuboids.collect())
}

/// The map's 3D field, as the whole-body spheres read it in the episode.
#[derive(Debug)]
struct Volume(DistanceField3d);

impl DistanceQuery for Volume {
    fn distance_and_gradient(&self, p: &Point3<f64>) -> (f64, Vector3<f64>) {
        self.0.distance_and_gradient(p)
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        self.0.distance(p)
    }
}

/// `cuboids` voxelised onto the paper's map (a voxel is an obstacle when its
/// centre is inside one), truncated as the episode truncates.
fn voxelised(cuboids: &CuboidField, planner: &Planner) -> Volume {
    let grid = GridGeometry::new(&Workspace::default());
    let reach = planner.distance_range() + 2.0 * grid.voxel_size;
    let mut field = DistanceField3d::truncated(&grid, HeightBand::ABOVE_FLOOR, reach);
    field.rebuild_from_obstacles(|p| cuboids.distance(p) <= 0.0);
    Volume(field)
}

fn request() -> PlanRequest<'static> {
    PlanRequest {
        intervals: Some(INTERVALS),
        ..PlanRequest::new(
            0.0,
            BaseState::at_rest(BasePose::new(-1.2, 0.0, 0.0)),
            BasePose::new(1.1, 0.0, 0.0),
        )
    }
}

fn report(name: &str, planner: &Planner, field: &(impl DistanceQuery + ?Sized), request: &PlanRequest<'_>) {
    let plan = planner.plan(field, request).expect("the bench scene plans");
    eprintln!(
        "{name}: {} support states{}, {} iterations, cost {:.1} -> {:.2}, clearance {:.3} m",
        plan.trajectory.len(),
        if plan.trajectory.arm_states().is_some() { " of the whole body" } else { "" },
        plan.iterations,
        plan.initial_cost,
        plan.cost,
        plan.clearance
    );
}

fn bench(c: &mut Criterion) {
    let planner = Planner::new(PlannerConfig::default(), &RobotModel::builtin_hsr(), &JointState::default())
        .expect("default configuration is valid");
    let exact = room();
    let sampled = SampledField::sample(&exact, [-6.4, -6.4], 0.05, 257, 257, 3.0);
    let cold = request();

    // A warm replan: the plan made before the box at the origin was seen,
    // replanned 2 s in, when it appears on the field.
    let before = BoxField::new(room_boxes());
    let old = planner.plan(&before, &cold).expect("the free plan plans");
    let state = old.trajectory.state_at(2.0);
    let warm = PlanRequest {
        time: 2.0,
        start: state,
        warm_start: Some(&old.trajectory),
        intervals: Some(INTERVALS),
        ..cold
    };

    report("cold, exact field", &planner, &exact, &cold);
    report("cold, sampled field", &planner, &sampled, &cold);
    report("warm, sampled field", &planner, &sampled, &warm);
    let cuboids = room_cuboids(&room());
    let reach = ArmJoints { lift: 0.3, flex: -1.0, roll: 0.0, wrist_flex: -0.5, wrist_roll: 0.0 };
    let whole_body = PlanRequest {
        arm: Some(ArmRequest { start: ArmState::at_rest(ArmJoints::GO), goal: reach }),
        ..cold
    };
    report("whole body, cold, exact field", &planner, &cuboids, &whole_body);
    let volume = voxelised(&cuboids, &planner);
    report("whole body, cold, voxel field", &planner, &volume, &whole_body);
    // The whole body's warm replan, as the base's: planned before the box at
    // the origin was seen, replanned 2 s in on the field that has it.
    let before = voxelised(&room_cuboids(&BoxField::new(room_boxes())), &planner);
    let old_whole_body = planner.plan(&before, &whole_body).expect("the free plan plans");
    let (state, arm) = (old_whole_body.trajectory.state_at(2.0), old_whole_body.trajectory.arm_at(2.0));
    let warm_whole_body = PlanRequest {
        time: 2.0,
        start: state,
        warm_start: Some(&old_whole_body.trajectory),
        intervals: Some(INTERVALS),
        arm: Some(ArmRequest { start: arm.expect("a whole-body plan has the arm"), goal: reach }),
        ..cold
    };
    report("whole body, warm, voxel field", &planner, &volume, &warm_whole_body);

    let mut group = c.benchmark_group("replan_40_states");
    group.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(30);
    group.bench_function("cold_exact", |b| b.iter(|| planner.plan(black_box(&exact), black_box(&cold))));
    group.bench_function("cold_sampled", |b| b.iter(|| planner.plan(black_box(&sampled), black_box(&cold))));
    group.bench_function("warm_sampled", |b| b.iter(|| planner.plan(black_box(&sampled), black_box(&warm))));
    group.bench_function("whole_body_cold_exact", |b| {
        b.iter(|| planner.plan(black_box(&cuboids), black_box(&whole_body)))
    });
    group.bench_function("whole_body_cold_voxels", |b| {
        b.iter(|| planner.plan(black_box(&volume), black_box(&whole_body)))
    });
    group.bench_function("whole_body_warm_voxels", |b| {
        b.iter(|| planner.plan(black_box(&volume), black_box(&warm_whole_body)))
    });
    group.finish();

    // A check's clearance over the whole warm plan on the sampled field: the
    // times read in parallel against one after the other.
    let plan = planner.plan(&sampled, &warm).expect("the warm replan plans");
    let mut group = c.benchmark_group("clearance_40_states");
    group.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(30);
    group.bench_function("parallel", |b| {
        b.iter(|| planner.clearance(black_box(&sampled), black_box(&plan.trajectory), 2.0))
    });
    group.bench_function("reference", |b| {
        b.iter(|| planner.clearance_reference(black_box(&sampled), black_box(&plan.trajectory), 2.0))
    });
    group.finish();

    // The guide across the whole 12.8 m map (128 × 128 cells of 0.1 m), corner
    // to corner of the room round its boxes; and a goal walled off in a ring,
    // where the search fails only after visiting every cell it can reach.
    let (start, goal) = (BasePose::new(-3.0, -3.4, 0.0), BasePose::new(4.2, 3.7, 0.0));
    let guide = planner.find_guide(&sampled, &start, &goal, 0).expect("the room has a route");
    eprintln!("guide: {} vertices, {:.2} m", guide.points().len(), guide.length());
    let mut ring = room_boxes();
    ring.extend([
        BoxFootprint::axis_aligned([3.0, 3.0], [1.0, 0.05]),
        BoxFootprint::axis_aligned([3.0, 1.0], [1.0, 0.05]),
        BoxFootprint::axis_aligned([2.0, 2.0], [0.05, 1.0]),
        BoxFootprint::axis_aligned([4.0, 2.0], [0.05, 1.0]),
    ]);
    let ring = SampledField::sample(&BoxField::new(ring), [-6.4, -6.4], 0.05, 257, 257, 3.0);
    let walled_off = BasePose::new(3.0, 2.0, 0.0);
    assert!(planner.find_guide(&ring, &start, &walled_off, 0).is_none());
    let mut group = c.benchmark_group("guide_128x128");
    group.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(30);
    group.bench_function("across_the_room", |b| {
        b.iter(|| planner.find_guide(black_box(&sampled), black_box(&start), black_box(&goal), 0))
    });
    group.bench_function("walled_off", |b| {
        b.iter(|| planner.find_guide(black_box(&ring), black_box(&start), black_box(&walled_off), 0))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
