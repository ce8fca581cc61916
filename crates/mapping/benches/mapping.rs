//! Hot paths of the map on the default 256 × 256 × 64 workspace at 5 cm, with
//! the HSR's camera at the "free" scene's start pose in the reference code's
//! walled room (walls, floor and three boxes rendered analytically), and one
//! sensor update of the episode's loop in steady state along a drive with
//! the head sweeping, at 160 × 120 and 640 × 480; the 3D distance field
//! rebuilt over the whole room and updated at each 10 Hz check of that drive;
//! and `bench 2d`'s sensor update over its one-row camera and its reachable
//! cells in a [`RowBits`] beside the cell-by-cell reference.

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Vector3};
use proptest::prelude::Rng;
use proptest::test_runner::{RngAlgorithm, TestRng};
use sightline_core::world::Workspace;
use sightline_core::{BasePose, DepthFrame, DepthImage, JointState, PinholeCamera, RobotModel};
use sightline_mapping::{
    DistanceField, DistanceField3d, Frustum, GridGeometry, HeightBand, RowBits, SweptVolume, VoxelBox,
    VoxelMap,
};

/// Axis-aligned boxes: (min, max).
type Aabb = ([f64; 3], [f64; 3]);

fn room() -> Vec<Aabb> {
    // Interior x −3.46…4.78, y −3.94…4.29, walls 0.055 m thick and 1.99 m high (FACTS.md).
    let (x0, x1, y0, y1, t, h) = (-3.46, 4.78, -3.94, 4.29, 0.055, 1.99);
    vec![
        ([-10.0, -10.0, -1.0], [10.0, 10.0, 0.0]), // floor
        ([x0 - t, y0 - t, 0.0], [x0, y1 + t, h]),
        ([x1, y0 - t, 0.0], [x1 + t, y1 + t, h]),
        ([x0, y0 - t, 0.0], [x1, y0, h]),
        ([x0, y1, 0.0], [x1, y1 + t, h]),
        ([-0.2, -0.3, 0.0], [0.2, 0.3, 0.63]), // one obstacle
        ([1.0, 0.8, 0.0], [1.6, 1.4, 1.6]),
        ([2.3, -1.2, 0.0], [2.7, -0.8, 0.3]),
    ]
}

fn ray_box(b: &Aabb, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        let inv = 1.0 / dir[a];
        let (near, far) = ((b.0[a] - origin[a]) * inv, (b.1[a] - origin[a]) * inv);
        t0 = t0.max(near.min(far));
        t1 = t1.min(near.max(far));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

/// What a pixel whose ray meets nothing within range reads: the first
/// benchmarks' frame has no returns there ([`DepthImage::NO_RETURN`]); the
/// episode's depth camera reads [`DepthImage::NOTHING_IN_RANGE`] beyond
/// `max_range` and no return nearer than `min_range`, as the sequences use.
#[derive(Clone, Copy)]
enum Empty {
    NoReturn,
    AsTheSensor,
}

fn render(world_from_camera: Isometry3<f64>, camera: PinholeCamera, boxes: &[Aabb]) -> DepthFrame {
    render_with(world_from_camera, camera, boxes, Empty::NoReturn)
}

fn render_with(
    world_from_camera: Isometry3<f64>,
    camera: PinholeCamera,
    boxes: &[Aabb],
    empty: Empty,
) -> DepthFrame {
    let origin = Point3::from(world_from_camera.translation.vector);
    let mut depth = Vec::with_capacity((camera.width * camera.height) as usize);
    for v in 0..camera.height {
        for u in 0..camera.width {
            // The camera ray has optical z = 1, so the ray parameter is the depth.
            let ray = camera.ray_in_camera(u, v);
            let dir = world_from_camera.rotation * ray;
            let t = boxes.iter().filter_map(|b| ray_box(b, &origin, &dir)).fold(f64::INFINITY, f64::min);
            let range = t * ray.norm();
            depth.push(match empty {
                _ if range >= camera.min_range && range <= camera.max_range => t as f32,
                Empty::AsTheSensor if range > camera.max_range => DepthImage::NOTHING_IN_RANGE,
                _ => DepthImage::NO_RETURN,
            });
        }
    }
    DepthFrame {
        tick: 0,
        world_from_camera,
        camera,
        image: DepthImage { width: camera.width, height: camera.height, depth },
    }
}

fn xtion() -> PinholeCamera {
    // 640 × 480, 58° × 45° (paper), 0.8–7.0 m (reference code's map insertion).
    PinholeCamera::from_fov(640, 480, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0)
}

fn start_view(model: &RobotModel) -> Isometry3<f64> {
    model.world_from_camera(&BasePose::new(-2.0, 0.0, 0.0), &JointState::head(0.2, -0.35))
}

fn benches(c: &mut Criterion) {
    let ws = Workspace::default();
    let model = RobotModel::builtin_hsr();
    let view = start_view(&model);
    let frame = render(view, xtion(), &room());
    let valid = frame.image.valid_count();
    assert!(valid > 250_000, "the frame should see the room: {valid} returns");

    c.bench_function("integrate 640x480 (default map)", |b| {
        let mut map = VoxelMap::new(&ws);
        b.iter(|| map.integrate(&frame).unwrap())
    });

    // One sensor update of the episode's loop (integrate, then stamp the
    // 3.5 m gaze frustum) in steady state: the robot drives the occluded
    // scene's line while the head sweeps ±1 rad, 30 frames a second, over a
    // map that has seen the sequence before (most seen-through voxels sit at
    // the free clamp, as in a run).
    let drive = |width: u32, height: u32, head_tilt: f64| -> Vec<DepthFrame> {
        let camera = PinholeCamera::from_fov(width, height, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0);
        (0..60)
            .map(|n| {
                let s = n as f64 / 30.0;
                let base = BasePose::new(-2.0 + 0.15 * s, 0.0, 0.0);
                let joints = JointState::head((s * 1.5).sin(), head_tilt);
                render_with(model.world_from_camera(&base, &joints), camera, &room(), Empty::AsTheSensor)
            })
            .collect()
    };
    let sequence = |width: u32, height: u32| drive(width, height, -0.5);
    // Structured-light noise (σ = 0.002·d², the shipped scenes'), a fresh
    // draw for every frame: a surface's returns then move between two or
    // three voxels along their rays, as in an episode.
    let noisy = |mut frames: Vec<DepthFrame>| {
        let mut rng = TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]);
        for depth in frames.iter_mut().flat_map(|f| f.image.depth.iter_mut()).filter(|d| d.is_finite()) {
            // Box–Muller from two uniforms in (0, 1].
            let mut uniform = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let (u1, u2) = (1.0 - uniform(), uniform());
            let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            let d = *depth as f64;
            *depth = (d + 0.002 * d * d * normal) as f32;
        }
        frames
    };
    for (width, height) in [(160, 120), (640, 480)] {
        let frames = sequence(width, height);
        let update = |map: &mut VoxelMap, frame: &DepthFrame| {
            map.integrate(frame).unwrap();
            map.stamp_frustum(&Frustum::new(
                frame.world_from_camera,
                58f64.to_radians(),
                45f64.to_radians(),
                3.5,
            ));
        };
        c.bench_function(&format!("sensor update {width}x{height}, head sweeping (steady state)"), |b| {
            let mut map = VoxelMap::new(&ws);
            for frame in frames.iter().chain(&frames) {
                update(&mut map, frame);
            }
            let mut next = frames.iter().cycle();
            b.iter(|| update(&mut map, next.next().unwrap()))
        });
        // The same with noisy depth (the drive three times over, fresh noise
        // each time): what the integration's branch-free counts are for.
        let noisy_frames = noisy(std::iter::repeat_n(frames.clone(), 3).flatten().collect());
        c.bench_function(
            &format!("sensor update {width}x{height}, head sweeping, noisy depth (steady state)"),
            |b| {
                let mut map = VoxelMap::new(&ws);
                for frame in &noisy_frames {
                    update(&mut map, frame);
                }
                let mut next = noisy_frames.iter().cycle();
                b.iter(|| update(&mut map, next.next().unwrap()))
            },
        );
        // The first second of the same drive on a map new to the room, as an
        // episode starts: few voxels at the free clamp, so most of what the
        // frusta hold is projected (the time is for 30 updates; the map is a
        // clone so that its pages are in memory, as in a running episode).
        c.bench_function(&format!("sensor update {width}x{height}, 30 frames over a new map"), |b| {
            let new_map = VoxelMap::new(&ws);
            b.iter_batched(
                || new_map.clone(),
                |mut map| {
                    for frame in &frames[..30] {
                        update(&mut map, frame);
                    }
                    map
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }

    c.bench_function("stamp_frustum 58x45 deg, 3.5 m", |b| {
        let mut map = VoxelMap::new(&ws);
        let frustum = Frustum::new(view, 58f64.to_radians(), 45f64.to_radians(), 3.5);
        b.iter(|| map.stamp_frustum(&frustum))
    });

    // Two maps that differ by one box, so every update changes obstacle cells.
    let mut with_box = VoxelMap::new(&ws);
    let report = with_box.integrate(&frame).unwrap();
    let mut without = VoxelMap::new(&ws);
    let mut emptier = room();
    emptier.truncate(5);
    without.integrate(&render(view, xtion(), &emptier)).unwrap();
    c.bench_function("distance field rebuild (2D band, default map)", |b| {
        let mut field = DistanceField::new(with_box.grid(), HeightBand::HSR);
        b.iter(|| field.rebuild(&with_box))
    });
    // Untruncated, and truncated as the runner uses it: at the default
    // planner's reach (0.27 m sphere + ε 0.5 m) + 2 voxels.
    for (name, max_distance) in
        [("(changed cells)", None), ("(changed cells, truncated at 0.87 m)", Some(0.87))]
    {
        c.bench_function(&format!("distance field update after a frame {name}"), |b| {
            let mut field = DistanceField::truncated(
                with_box.grid(),
                HeightBand::HSR,
                max_distance.unwrap_or(f64::INFINITY),
            );
            field.rebuild(&with_box);
            let mut flip = false;
            b.iter(|| {
                flip = !flip;
                let changed = field.update(if flip { &without } else { &with_box }, &report.occupied_changed);
                assert!(changed);
            })
        });
    }

    // The whole-body planner's 3D field. Rebuild: the room seen all round
    // (eight views from its centre line), truncated as the runner would at
    // the planner's reach (0.27 m sphere + ε 0.5 m + 2 voxels), and not.
    let mut room_map = VoxelMap::new(&ws);
    for n in 0..8 {
        let base = BasePose::new(
            -2.0 + n as f64 * 0.5,
            0.3 * n as f64 - 1.0,
            n as f64 * std::f64::consts::FRAC_PI_4,
        );
        let joints = JointState::head(0.0, -0.3);
        room_map.integrate(&render(model.world_from_camera(&base, &joints), xtion(), &room())).unwrap();
    }
    for (name, max_distance) in [("", None), (", truncated at 0.87 m", Some(0.87))] {
        c.bench_function(&format!("distance field 3D rebuild (room seen all round{name})"), |b| {
            let mut field = DistanceField3d::truncated(
                room_map.grid(),
                HeightBand::ABOVE_FLOOR,
                max_distance.unwrap_or(f64::INFINITY),
            );
            b.iter(|| field.rebuild(&room_map))
        });
    }
    // The same room with every box solid (a map known beforehand, as the
    // planner's bench voxelises its room): thick obstacles, the free-space
    // distances' worst case (they visit every obstacle voxel).
    c.bench_function("distance field 3D rebuild (room's boxes solid, truncated at 0.87 m)", |b| {
        let mut field = DistanceField3d::truncated(room_map.grid(), HeightBand::ABOVE_FLOOR, 0.87);
        let boxes = room();
        let solid =
            |p: &Point3<f64>| boxes.iter().any(|(lo, hi)| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]));
        b.iter(|| field.rebuild_from_obstacles(solid))
    });
    // Update: one 10 Hz check of the sweeping drive at 160 × 120 (three
    // frames' regions), truncated at 0.87 m, in steady state; with the head
    // tilted down as in the sensor bench, and level with structured-light
    // noise (σ = 0.002·d², the shipped scenes'; the drive six times over,
    // fresh noise each time), so that every check sees walls whose surface
    // voxels flip, as in the episode.
    for (name, frames) in [
        ("head sweeping", sequence(160, 120)),
        ("level head, noisy depth", noisy(std::iter::repeat_n(drive(160, 120, 0.0), 6).flatten().collect())),
    ] {
        update_per_check(c, &ws, name, &frames);
    }

    // 40 plan states 0.5 s apart at 0.15 m/s, curving, head panning.
    let states: Vec<(BasePose, JointState)> = (0..40)
        .map(|n| {
            let s = n as f64 * 0.075;
            let pose = BasePose::new(-2.0 + s, 0.4 * (s / 1.5).sin(), 0.25 * (s / 1.5).cos());
            (pose, JointState::head(0.5 * (n as f64 * 0.3).sin(), -0.4))
        })
        .collect();
    c.bench_function("swept volume 40 states (default map)", |b| {
        let mut swept = SweptVolume::new(&ws);
        b.iter(|| swept.compute(&model, &states, 3, Some(&states[0])).unwrap())
    });
    reachable_discs(c);
    flat_drive(c);
}

/// `bench 2d`'s sensor update (integrate, then stamp the camera's frustum):
/// its 512-pixel one-row camera, π/2 wide with a 10 m range, at the layer's
/// height on its 1000 × 1000 map at 5 cm, over the first 20 steps of an
/// episode (0.5 m a step, the head panning) on a map new to the scene, with
/// five rectangles about (denser than `bench 2d`'s: about half the first
/// frame's rays meet one). A ray that meets nothing in range clears its
/// whole length, so most of each wedge is seen free.
fn flat_drive(c: &mut Criterion) {
    let ws = Workspace { nx: 1000, ny: 1000, nz: 1, voxel_size: 0.05, origin: Some([0.0, 0.0, 0.0]) };
    let grid = GridGeometry::new(&ws);
    let fov = std::f64::consts::FRAC_PI_2;
    let camera = PinholeCamera::from_fov(512, 1, fov, fov, 0.0, 10.0);
    let rectangle = |x: f64, y: f64, side: f64| -> Aabb { ([x, y, -1.0], [x + side, y + side, 1.0]) };
    let rectangles = [
        rectangle(18.0, 22.0, 1.5),
        rectangle(24.0, 27.0, 1.0),
        rectangle(29.0, 21.0, 0.5),
        rectangle(33.0, 26.0, 1.2),
        rectangle(21.0, 30.0, 0.8),
    ];
    // The HSR's camera at head tilt 0 (level), moved down to the layer's
    // height as `bench 2d`'s planar camera is.
    let model = RobotModel::builtin_hsr();
    let frames: Vec<DepthFrame> = (0..20)
        .map(|n| {
            let base = BasePose::new(15.0 + 0.5 * n as f64, 25.0 + 0.5 * (n as f64 * 0.3).sin(), 0.0);
            let joints = JointState::head(0.6 * (n as f64 * 0.7).sin(), 0.0);
            let mut pose = model.world_from_camera(&base, &joints);
            assert!((pose.rotation * Vector3::z()).z.abs() < 1e-9, "a level optical axis");
            pose.translation.vector.z = grid.centre_z(0);
            render_with(pose, camera, &rectangles, Empty::AsTheSensor)
        })
        .collect();
    let free = frames[0].image.depth.iter().filter(|d| **d == DepthImage::NOTHING_IN_RANGE).count();
    assert!(free > 0 && free < 512, "the first frame sees rectangles and beyond: {free} rays meet nothing");
    c.bench_function("sensor update 512x1 (bench 2d), 20 steps over a new 1000 x 1000 map", |b| {
        let new_map = VoxelMap::new(&ws);
        b.iter_batched(
            || new_map.clone(),
            |mut map| {
                for frame in &frames {
                    map.integrate(frame).unwrap();
                    map.stamp_frustum(&Frustum::new(frame.world_from_camera, fov, fov, 10.0));
                }
                map
            },
            criterion::BatchSize::LargeInput,
        )
    });
}

/// `bench 2d`'s reachable cells: a disc of 10 m (its camera range; its planar
/// camera sits on the base centre) added at each of 60 frames along a 3 m drive on its
/// 1000 × 1000 map at 5 cm, counting the cells new to the set; by runs of a
/// [`RowBits`], and by the cell-by-cell reference.
fn reachable_discs(c: &mut Criterion) {
    let grid = GridGeometry::new(&Workspace { nx: 1000, ny: 1000, nz: 1, voxel_size: 0.05, origin: None });
    let radius = 10.0;
    let centres: Vec<(f64, f64)> =
        (0..60).map(|n| (-1.5 + 0.05 * n as f64, 0.3 * (n as f64 * 0.1).sin())).collect();
    // Each disc row's cells, as `bench 2d` computes them.
    let runs = |(x, y): (f64, f64)| {
        grid.centre_range(1, y - radius, y + radius).map(move |j| {
            let dy = grid.centre_y(j) - y;
            let half = (radius * radius - dy * dy).max(0.0).sqrt();
            (j as usize, grid.centre_range(0, x - half, x + half))
        })
    };
    let mut bits = RowBits::for_grid(&grid);
    let by_runs = |bits: &mut RowBits| {
        bits.clear();
        centres
            .iter()
            .map(|&c| runs(c).map(|(row, cells)| bits.set_run(row, cells)).sum::<u64>())
            .sum::<u64>()
    };
    let mut cells = vec![false; grid.len()];
    let nx = grid.nx as usize;
    let by_cells = |cells: &mut Vec<bool>| {
        cells.fill(false);
        let mut new = 0u64;
        for &c in &centres {
            for (row, run) in runs(c) {
                for i in run {
                    let cell = &mut cells[row * nx + i as usize];
                    new += u64::from(!*cell);
                    *cell = true;
                }
            }
        }
        new
    };
    assert_eq!(by_runs(&mut bits), by_cells(&mut cells), "the bitset counts as the reference");
    c.bench_function("reachable cells: 60 discs of 10 m by RowBits runs (1000 x 1000)", |b| {
        b.iter(|| by_runs(&mut bits))
    });
    c.bench_function("reachable cells: 60 discs of 10 m cell by cell (reference)", |b| {
        b.iter(|| by_cells(&mut cells))
    });
}

/// The 3D field's update at each 10 Hz check of `frames` (three frames a
/// check), truncated at 0.87 m, in steady state (the drive seen twice before).
fn update_per_check(c: &mut Criterion, ws: &Workspace, name: &str, frames: &[DepthFrame]) {
    c.bench_function(
        &format!("distance field 3D update per 10 Hz check, {name} (truncated at 0.87 m)"),
        |b| {
            let mut map = VoxelMap::new(ws);
            let mut field = DistanceField3d::truncated(map.grid(), HeightBand::ABOVE_FLOOR, 0.87);
            // The map's part of a check: integrating its three frames.
            let integrate = |map: &mut VoxelMap, frames: &[DepthFrame]| {
                frames.iter().fold(VoxelBox { min: [0; 3], end: [0; 3] }, |r, f| {
                    r.union(&map.integrate(f).unwrap().occupied_changed)
                })
            };
            for chunk in frames.chunks(3).chain(frames.chunks(3)) {
                let region = integrate(&mut map, chunk);
                field.update(&map, &region);
            }
            let mut next = frames.chunks(3).cycle();
            b.iter_batched_ref(
                || {
                    let region = integrate(&mut map, next.next().unwrap());
                    (map.clone(), region)
                },
                |(map, region)| field.update(map, region),
                criterion::BatchSize::LargeInput,
            )
        },
    );
}

criterion_group! {
    name = mapping;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(mapping);
