//! The sensor feeding the map (issue 4's integration test): the box of
//! `scenes/one_obstacle.ron`, seen once from the start pose, ends up occupied
//! where it is (within one voxel), the space in front of it free, behind it unknown.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use sightline_core::world::{Obstacle, Shape};
use sightline_mapping::{Occupancy, VoxelMap};
use sightline_scene::Scene;
use sightline_sensor::DepthCamera;
use sightline_sensor::SensorConfig;
use sightline_sim::World;

/// Distance from `p` to a (static, boxed) obstacle; 0 inside.
fn distance_to_box(obstacle: &Obstacle, p: &Point3<f64>) -> f64 {
    let Shape::Box { half_extents } = obstacle.shape else { panic!("{} is not a box", obstacle.name) };
    let (centre, yaw) = obstacle.pose_at(0.0);
    let d = p.coords - centre;
    let (s, c) = yaw.sin_cos();
    let local = Vector3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z);
    let outside = local.abs() - Vector3::from(half_extents);
    outside.sup(&Vector3::zeros()).norm()
}

#[test]
fn one_look_at_the_box_maps_it_occupied_with_free_space_in_front_and_unknown_behind() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/one_obstacle.ron");
    let loaded = Scene::load(&path).unwrap();
    let world =
        World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt());
    let obstacles = world.obstacles();
    let the_box = obstacles.iter().find(|o| o.name == "short_box").unwrap();
    let voxel = loaded.scene.workspace.voxel_size;

    for (width, height) in [(160, 120), (640, 480)] {
        // Noise-free: the test is about where things land in the map.
        let config = SensorConfig { width, height, noise: None, ..loaded.scene.sensor };
        let frame = DepthCamera::new(&config, loaded.scene.seed).expect("a valid sensor").capture(&world);
        let mut map = VoxelMap::new(&loaded.scene.workspace);
        map.integrate(&frame).unwrap();
        let at = |x: f64, y: f64, z: f64| map.occupancy_at(&Point3::new(x, y, z)).unwrap();

        // Every occupied voxel lies within one voxel of an obstacle (the box or a wall) ...
        let grid = map.grid();
        let mut near_box = 0;
        for index in 0..grid.len() {
            if map.occupancy(index) != Occupancy::Occupied {
                continue;
            }
            let centre = grid.centre_of_index(index);
            let nearest = obstacles.iter().map(|o| distance_to_box(o, &centre)).fold(f64::INFINITY, f64::min);
            assert!(
                nearest <= voxel,
                "{width}×{height}: occupied voxel at {centre} is {nearest} m from any obstacle"
            );
            near_box += usize::from(distance_to_box(the_box, &centre) <= voxel);
        }
        // ... and the box's front face (x = 0.4, facing the robot at x = −2) is occupied
        // within one voxel everywhere the camera sees it.
        assert!(near_box > 20, "{width}×{height}: {near_box} occupied voxels at the box");
        let (face_x, centre_y) = (the_box.centre[0] - 0.2, the_box.centre[1]);
        for dy in [-0.15, -0.05, 0.05, 0.15] {
            for z in [0.1, 0.3, 0.5] {
                let occupied_nearby = (-1..=1).any(|i| {
                    (-1..=1).any(|j| {
                        (-1..=1).any(|k| {
                            let (di, dj, dk) = (i as f64 * voxel, j as f64 * voxel, k as f64 * voxel);
                            at(face_x + di, centre_y + dy + dj, z + dk) == Occupancy::Occupied
                        })
                    })
                });
                assert!(occupied_nearby, "{width}×{height}: the face at y {dy}, z {z} is not occupied");
            }
        }

        // In front of the box, on the line from the robot: free.
        for x in [-0.8, -0.4, 0.0, 0.25] {
            for z in [0.2, 0.4] {
                assert_eq!(at(x, centre_y, z), Occupancy::Free, "{width}×{height}: in front at x {x}, z {z}");
            }
        }
        // In its shadow: unknown.
        for x in [0.95, 1.1, 1.3] {
            for (y, z) in [(0.0, 0.2), (0.1, 0.3), (-0.1, 0.25)] {
                assert_eq!(at(x, y, z), Occupancy::Unknown, "{width}×{height}: behind at ({x}, {y}, {z})");
            }
        }
    }
}
