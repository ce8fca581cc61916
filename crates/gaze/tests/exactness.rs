//! The fast scorer against the brute-force reference: identical scores and
//! the identical winner, whatever the number of threads; bounds that hold
//! every score, and pruning that keeps the best.

mod common;

use common::{assert_matches_reference, camera_pose, context};
use nalgebra::Point3;
use proptest::prelude::*;
use sightline_core::world::Workspace;
use sightline_core::{ArmJoints, BasePose, JointState, PinholeCamera, RobotModel};
use sightline_gaze::GazeConfig;
use sightline_gaze::{
    BoundScratch, CameraPlacement, GazeController, HeadTarget, Observations, Optimised, OptimisedConfig,
    RewardMap, RewardParams, STAMP_CUBE, Score, Sweep, bonus_inside_reference, score_bounds, score_frusta,
    score_frusta_pruned, score_frustum, score_frustum_reference,
};
use sightline_mapping::{Frustum, GridGeometry, VoxelBox};

fn grid_strategy() -> impl Strategy<Value = GridGeometry> {
    (1u32..16, 1u32..16, 1u32..10, 0.05f64..0.3, -1.0f64..0.0, -1.0f64..0.0, -0.5f64..0.5).prop_map(
        |(nx, ny, nz, voxel_size, ox, oy, oz)| {
            GridGeometry::new(&Workspace { nx, ny, nz, voxel_size, origin: Some([ox, oy, oz]) })
        },
    )
}

/// Integer reward parameters (so that every sum is exact). A `c1` of 4·10⁸
/// or more makes a row of 11 voxels or more overflow 32 bits, so the reward
/// map keeps some grids' sums in `u32` and others' in `f64`.
fn params_strategy() -> impl Strategy<Value = RewardParams> {
    let c1 = prop_oneof![1u32..2_000_000, 400_000_000u32..1_000_000_000];
    (c1, 1u32..2_000, 1u32..5, 0u32..8, 0u32..12, 12u32..40).prop_map(
        |(c1, c2, c3, near_steps, tau_c, max_age)| RewardParams {
            c1: c1 as f64,
            c2: c2 as f64,
            c3: c3 as f64,
            near_steps,
            tau_c,
            max_age,
        },
    )
}

/// Per-voxel stamps (often 0 = never, or near the update count) and swept
/// times (often 0; in some cases nearly always, so that a sweep's box is a
/// small part of the grid, as a robot's is).
fn voxel_data(len: usize) -> impl Strategy<Value = (u32, Vec<u32>, Vec<u16>)> {
    (0u32..60, prop_oneof![Just(3u32), Just(60)]).prop_flat_map(move |(update_count, unswept)| {
        let stamp = prop_oneof![Just(0u32), 0..=update_count, Just(update_count)];
        let time = prop_oneof![unswept => Just(0u16), 1 => 1u16..12];
        (Just(update_count), prop::collection::vec(stamp, len), prop::collection::vec(time, len))
    })
}

fn frustum_strategy(grid: GridGeometry) -> impl Strategy<Value = Frustum> {
    let quarter = std::f64::consts::FRAC_PI_2;
    let angle = prop_oneof![-3.2f64..3.2, (-2i32..=2).prop_map(move |n| n as f64 * quarter)];
    let tilt = prop_oneof![-1.5f64..1.5, Just(0.0)];
    let roll = prop_oneof![Just(0.0), -1.0f64..1.0];
    let fov = prop_oneof![0.05f64..3.0, Just(quarter)];
    let size = [grid.nx, grid.ny, grid.nz].map(|n| n as f64 * grid.voxel_size);
    let coord = move |axis: usize| (-0.5f64..1.5).prop_map(move |t| grid.origin[axis] + t * size[axis]);
    let max_range = 1.5 * size.iter().cloned().fold(0.0, f64::max);
    (coord(0), coord(1), coord(2), angle, tilt, roll, fov.clone(), fov, 0.0..max_range).prop_map(
        |(x, y, z, yaw, pitch, roll, hfov, vfov, range)| {
            Frustum::new(camera_pose(Point3::new(x, y, z), yaw, pitch, roll), hfov, vfov, range)
        },
    )
}

/// A grid, reward parameters, (update count, stamps, swept times) and frusta.
type ScoringCase = (GridGeometry, RewardParams, (u32, Vec<u32>, Vec<u16>), Vec<Frustum>);

fn scoring_case() -> impl Strategy<Value = ScoringCase> {
    grid_strategy().prop_flat_map(|grid| {
        (
            Just(grid),
            params_strategy(),
            voxel_data(grid.len()),
            prop::collection::vec(frustum_strategy(grid), 1..6),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn fast_scores_equal_the_brute_force_exactly(
        (grid, params, (update_count, stamps, swept), frusta) in scoring_case(),
        full_region in any::<bool>(),
    ) {
        let observations = Observations::new(grid, &stamps, update_count);
        let region = if full_region {
            grid.full_box()
        } else {
            frusta.iter().fold(frusta[0].bounding_box(&grid), |b, f| b.union(&f.bounding_box(&grid)))
        };
        let mut rewards = RewardMap::new();
        rewards.build(&observations, &swept, &params, region);
        // The decision's scorer, layer by layer.
        let by_layer = score_frusta(&observations, &swept, &params, &[], &frusta);
        for (frustum, layered) in frusta.iter().zip(by_layer) {
            let fast = score_frustum(&rewards, frustum);
            let reference = score_frustum_reference(&observations, &swept, &params, frustum);
            prop_assert_eq!(fast.to_bits(), reference.to_bits(), "{} vs {}", fast, reference);
            prop_assert_eq!(layered.to_bits(), reference.to_bits(), "{} vs {}", layered, reference);
        }
    }

    #[test]
    fn fractional_rewards_agree_to_1e_9(
        (grid, params, (update_count, stamps, swept), frusta) in scoring_case(),
        c3 in 0.01f64..3.0,
    ) {
        // A c1 of 10⁹ would put the prefix sums' rounding (relative to the row
        // totals) above 1e-9 of a small score: the bound is for moderate rewards.
        let params = RewardParams { c3, c1: params.c1.min(2e6) + 0.37, ..params };
        let observations = Observations::new(grid, &stamps, update_count);
        let mut rewards = RewardMap::new();
        rewards.build(&observations, &swept, &params, grid.full_box());
        let by_layer = score_frusta(&observations, &swept, &params, &[], &frusta);
        for (frustum, layered) in frusta.iter().zip(by_layer) {
            let fast = score_frustum(&rewards, frustum);
            let reference = score_frustum_reference(&observations, &swept, &params, frustum);
            prop_assert!((fast - reference).abs() <= 1e-9 * reference.abs(), "{} vs {}", fast, reference);
            prop_assert!((layered - reference).abs() <= 1e-9 * reference.abs(), "{} vs {}", layered, reference);
        }
    }
}

/// Cube stamps that hold for these voxel stamps: each cube's oldest stamp (0
/// when a voxel of it was never observed), less `shave` (any lower stamp holds too).
fn cube_stamps(grid: &GridGeometry, stamps: &[u32], shave: u32) -> Vec<u32> {
    let cubes = grid.cubes(STAMP_CUBE);
    let mut oldest = vec![u32::MAX; cubes.len()];
    for (n, &stamp) in stamps.iter().enumerate() {
        let [i, j, k] = grid.coords(n).map(|c| c / STAMP_CUBE);
        let cube = &mut oldest[cubes.index(i, j, k)];
        *cube = (*cube).min(stamp);
    }
    oldest.into_iter().map(|s| s.saturating_sub(shave)).collect()
}

/// The box of the voxels with a swept time (what a sweep's bounds hold).
fn sweep_box(grid: &GridGeometry, swept: &[u16]) -> VoxelBox {
    (0..grid.len())
        .filter(|&n| swept[n] != 0)
        .fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, n| b.union(&VoxelBox::of_voxel(grid.coords(n))))
}

/// Whole-number bonuses on a few voxels, sorted by index, each once.
fn bonus_strategy(len: usize) -> impl Strategy<Value = Vec<(usize, f64)>> {
    prop::collection::btree_map(0..len, 0u32..5_000, 0..6)
        .prop_map(|bonus| bonus.into_iter().map(|(n, b)| (n, b as f64)).collect())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// Every bound is at least its frustum's score, with cube stamps as a
    /// map keeps them, lower ones, or none; with a bonus or without.
    #[test]
    fn bounds_hold_every_score(
        (grid, params, (update_count, stamps, swept), frusta) in scoring_case(),
        cubes in prop_oneof![Just(None), (0u32..3).prop_map(Some)],
        bonus in bonus_strategy(16 * 16 * 10),
        tight_box in any::<bool>(),
    ) {
        let bonus: Vec<(usize, f64)> = bonus.into_iter().filter(|&(n, _)| n < grid.len()).collect();
        let cube_stamps = cubes.map(|shave| cube_stamps(&grid, &stamps, shave));
        let mut observations = Observations::new(grid, &stamps, update_count);
        if let Some(cube_stamps) = &cube_stamps {
            observations = observations.with_cube_stamps(cube_stamps);
        }
        let bounds = if tight_box { sweep_box(&grid, &swept) } else { grid.full_box() };
        let sweep = Sweep { times: &swept, bounds };
        let bounds = score_bounds(&observations, sweep, &params, &bonus, &frusta, &mut BoundScratch::default())
            .expect("whole rewards have bounds");
        for (frustum, bound) in frusta.iter().zip(bounds) {
            let score = score_frustum_reference(&observations, &swept, &params, frustum)
                + bonus_inside_reference(&grid, &bonus, frustum);
            prop_assert!(bound as f64 >= score, "bound {} below the score {}", bound, score);
        }
        // Fractional rewards have none.
        let fractional = RewardParams { c3: params.c3 + 0.5, ..params };
        prop_assert!(score_bounds(&observations, sweep, &fractional, &bonus, &frusta, &mut BoundScratch::default()).is_none());
    }

    /// Pruned scoring: every frustum scored is exact, every one pruned has a
    /// bound at least its score and below the `keep`-th best, so the `keep`
    /// best are all scored.
    #[test]
    fn pruning_keeps_the_best_exact(
        (grid, params, (update_count, stamps, swept), frusta) in scoring_case(),
        shave in 0u32..2,
        bonus in bonus_strategy(16 * 16 * 10),
        keep in 1usize..4,
    ) {
        let bonus: Vec<(usize, f64)> = bonus.into_iter().filter(|&(n, _)| n < grid.len()).collect();
        let cube_stamps = cube_stamps(&grid, &stamps, shave);
        let observations = Observations::new(grid, &stamps, update_count).with_cube_stamps(&cube_stamps);
        let exact = score_frusta(&observations, &swept, &params, &bonus, &frusta);
        let pruned = score_frusta_pruned(
            &observations, Sweep { times: &swept, bounds: sweep_box(&grid, &swept) }, &params, &bonus, &frusta, keep, &mut BoundScratch::default(),
        );
        let mut ranked = exact.clone();
        ranked.sort_by(|a, b| b.total_cmp(a));
        let kth = ranked[keep.min(ranked.len()) - 1];
        for (got, &score) in pruned.iter().zip(&exact) {
            match *got {
                Score::Exact(got) => prop_assert_eq!(got.to_bits(), score.to_bits()),
                Score::Below(bound) => {
                    prop_assert!(bound >= score && bound < kth, "bound {} of {} against the k-th best {}", bound, score, kth);
                }
            }
        }
    }
}

/// A view holding the whole grid, whose cubes each hold one stamp: its bound
/// is its score exactly (every cube counted is wholly inside, every swept
/// reward above every exploration reward), so a bound one short anywhere
/// fails. A second copy of the view has the same bound, which reaches the
/// first one's score: it is scored too.
#[test]
fn a_view_of_the_whole_grid_is_bounded_exactly() {
    // 9 × 7 × 5 voxels: cubes of 4, the last of each axis cut short.
    let grid = GridGeometry::new(&Workspace { nx: 9, ny: 7, nz: 5, voxel_size: 0.1, origin: Some([0.0; 3]) });
    let cubes = grid.cubes(STAMP_CUBE);
    let cube_of = |n: usize| {
        let [i, j, k] = grid.coords(n).map(|c| c / STAMP_CUBE);
        cubes.index(i, j, k)
    };
    // Per cube a stamp (some never observed), per voxel its cube's.
    let per_cube: Vec<u32> =
        (0..cubes.len() as u32).map(|c| if c % 5 == 0 { 0 } else { 3 + 7 * c }).collect();
    let stamps: Vec<u32> = (0..grid.len()).map(|n| per_cube[cube_of(n)]).collect();
    let swept: Vec<u16> = (0..grid.len()).map(|n| [0, 0, 1, 9][n % 4]).collect();
    let params = RewardParams { c1: 1e6, c2: 1e4, c3: 2.0, near_steps: 4, tau_c: 10, max_age: 40 };
    let observations = Observations::new(grid, &stamps, 60).with_cube_stamps(&per_cube);
    let bonus = [(3, 7.0), (100, 250.0), (grid.len() - 1, 1.0)];
    let eye = Point3::new(-5.0, 0.35, 0.25);
    let view = Frustum::new(camera_pose(eye, 0.0, 0.0, 0.0), 1.0, 1.0, 20.0);
    assert!((0..grid.len()).all(|n| view.contains(&grid.centre_of_index(n))));
    let score = score_frustum_reference(&observations, &swept, &params, &view)
        + bonus_inside_reference(&grid, &bonus, &view);
    let sweep = Sweep { times: &swept, bounds: sweep_box(&grid, &swept) };
    let bounds = score_bounds(&observations, sweep, &params, &bonus, &[view], &mut BoundScratch::default());
    assert_eq!(bounds, Some(vec![score as u64]));
    let scores = score_frusta_pruned(
        &observations,
        sweep,
        &params,
        &bonus,
        &[view, view],
        1,
        &mut BoundScratch::default(),
    );
    assert_eq!(scores, vec![Score::Exact(score), Score::Exact(score)]);
}

/// A sweep whose box shares the views' rows and layers but none of their
/// columns: the bounds must skip it, not walk a row of negative length (the
/// bounds proptest found this case on CI).
#[test]
fn a_sweep_beside_the_views_along_x_adds_nothing() {
    // 16 × 4 × 4 voxels: four cubes along x, one along y and z.
    let grid =
        GridGeometry::new(&Workspace { nx: 16, ny: 4, nz: 4, voxel_size: 0.1, origin: Some([0.0; 3]) });
    let stamps = vec![0u32; grid.len()];
    // Swept only in the last column of voxels, x = 15.
    let swept: Vec<u16> = (0..grid.len()).map(|n| u16::from(grid.coords(n)[0] == 15)).collect();
    let params = RewardParams { c1: 1e6, c2: 1e4, c3: 2.0, near_steps: 4, tau_c: 0, max_age: 40 };
    let observations = Observations::new(grid, &stamps, 10);
    // From x = -0.5 looking along +x, 0.7 m: only the first cube's columns.
    let view = Frustum::new(camera_pose(Point3::new(-0.5, 0.2, 0.2), 0.0, 0.0, 0.0), 1.0, 1.0, 0.7);
    let sweep = Sweep { times: &swept, bounds: sweep_box(&grid, &swept) };
    assert_eq!(sweep.bounds.min[0], 15);
    assert!(view.bounding_box(&grid).end[0] <= 8, "the view reaches the sweep's columns");
    let score = score_frustum_reference(&observations, &swept, &params, &view);
    assert!(score > 0.0, "the view sees nothing");
    let bounds = score_bounds(&observations, sweep, &params, &[], &[view], &mut BoundScratch::default())
        .expect("whole rewards have bounds");
    assert!(bounds[0] as f64 >= score, "bound {} below the score {}", bounds[0], score);
}

/// 2.4 m × 2.4 m × 1.6 m around the origin.
fn small_workspace(voxel_size: f64) -> Workspace {
    let n = |m: f64| (m / voxel_size).round() as u32;
    Workspace { nx: n(2.4), ny: n(2.4), nz: n(1.6), voxel_size, origin: Some([-1.2, -1.2, 0.0]) }
}

fn plan_strategy() -> impl Strategy<Value = Vec<BasePose>> {
    let pose = (-1.0f64..1.0, -1.0f64..1.0, -3.2f64..3.2).prop_map(|(x, y, t)| BasePose::new(x, y, t));
    prop::collection::vec(pose, 1..7)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn whole_decisions_equal_the_reference_on_one_and_two_threads(
        voxel_size in 0.1f64..0.2,
        plan in plan_strategy(),
        current in 0usize..8,
        pan in -3.6f64..1.8,
        tilt in -1.4f64..0.4,
        torso in 0.0f64..0.345,
        params in params_strategy(),
        seed in any::<u64>(),
        update_count in 0u32..80,
        planar in any::<bool>(),
    ) {
        let ws = small_workspace(voxel_size);
        let grid = GridGeometry::new(&ws);
        // Stamps from a cheap deterministic generator: one in three never observed.
        let mut state = seed | 1;
        let stamps: Vec<u32> = (0..grid.len())
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                if state % 3 == 0 { 0 } else { (state >> 8) as u32 % (update_count + 1) }
            })
            .collect();
        let robot = RobotModel::builtin_hsr();
        let camera = PinholeCamera::from_fov(160, 120, 58f64.to_radians(), 45f64.to_radians(), 0.8, 7.0);
        let mut config = OptimisedConfig::from_config(
            &GazeConfig { view_range_m: 1.5, ..GazeConfig::default() },
            &camera,
            CameraPlacement::Robot,
        );
        config.reward = params;
        if planar {
            config.placement = sightline_gaze::CameraPlacement::Planar { eye_height: 0.9 };
        }
        let current = current.min(plan.len() - 1);
        let joints = JointState { arm: ArmJoints { lift: 2.0 * torso, ..ArmJoints::GO }, head_pan: pan, head_tilt: tilt };
        let cube_stamps = cube_stamps(&grid, &stamps, 0);
        let observations = Observations::new(grid, &stamps, update_count).with_cube_stamps(&cube_stamps);
        let ctx = context(observations, &robot, &plan, current, joints);

        let mut reference = Optimised::new(config.clone()).unwrap();
        let expected = reference.decide_reference(&ctx);
        for threads in [1, 2] {
            let mut fast = Optimised::new(config.clone()).unwrap();
            let got = pool(threads).install(|| fast.decide(&ctx));
            prop_assert_eq!(got.candidates.len(), 144);
            assert_matches_reference(&got, &expected);
            // The measured head itself is a candidate (zero deltas).
            if config.in_range(&HeadTarget { pan, tilt }) {
                prop_assert!(got.chosen.is_some());
            }
            prop_assert_eq!(got.target, expected.target);
            prop_assert_eq!(got.view_index, expected.view_index);
            // Out-of-range candidates are never chosen.
            if let Some(n) = got.chosen {
                let head = HeadTarget { pan: got.candidates[n].pan, tilt: got.candidates[n].tilt };
                prop_assert!(config.in_range(&head));
                prop_assert!(got.candidates[n].score.is_finite());
            }
            for c in &got.candidates {
                let in_range = config.in_range(&HeadTarget { pan: c.pan, tilt: c.tilt });
                prop_assert_eq!(in_range, c.score.is_finite());
            }
        }
    }
}
