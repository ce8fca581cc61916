//! A missing return never erases an obstacle (issue 15, part 4). The robot's
//! camera closes in on a 0.4 m deep box until its front face is 0.5 m away,
//! nearer than the sensor's 0.8 m `min_range`, with a second box hidden behind
//! it. The near frames have no return where the box is; they must clear
//! nothing, so the box stays occupied in the map and in the planner's field,
//! and the hidden box stays unseen.

use std::path::Path;

use nalgebra::Point3;
use sightline_core::BasePose;
use sightline_core::world::RobotConfig;
use sightline_mapping::{DistanceField, HeightBand, Occupancy, VoxelMap};
use sightline_scene::{LoadedScene, Scene};
use sightline_sensor::{DepthCamera, SensorConfig};
use sightline_sim::World;

/// The front box: x ∈ [0, 0.4], y ∈ [−0.5, 0.5], z ∈ [0, 1.6] (taller than the
/// camera, so nothing is seen over it). The hidden box: x ∈ [0.9, 1.2],
/// y ∈ [−0.15, 0.15], z ∈ [0, 0.6], in the front box's shadow from every
/// camera position on the approach (the camera stays on y = 0, below 1.6 m).
const SCENE: &str = r#"(
    obstacles: [
        (name: "front", shape: Box(half_extents: (0.2, 0.5, 0.8)), centre: (0.2, 0.0, 0.8)),
        (name: "hidden", shape: Box(half_extents: (0.15, 0.15, 0.3)), centre: (1.05, 0.0, 0.3)),
    ],
    robot: (start: (x: -3.0, y: 0.0, theta: 0.0), goal: (x: -3.0, y: 2.0, theta: 0.0), head_tilt: -0.3),
)"#;

const FRONT_FACE_X: f64 = 0.0;

fn world_at(loaded: &LoadedScene, base_x: f64) -> World {
    let robot =
        RobotConfig { start: BasePose { x: base_x, y: 0.0, theta: 0.0 }, ..loaded.scene.robot.clone() };
    World::new(&loaded.robot, &robot, loaded.scene.all_obstacles(), loaded.scene.dt())
}

fn inside(p: &Point3<f64>, min: [f64; 3], max: [f64; 3]) -> bool {
    (0..3).all(|a| p[a] >= min[a] && p[a] <= max[a])
}

#[test]
fn closing_in_below_min_range_keeps_the_box_occupied_and_what_it_hides_unseen() {
    let loaded = Scene::load_str(SCENE, Path::new("too_near.ron")).unwrap();
    let config = SensorConfig { noise: None, ..loaded.scene.sensor };
    assert!(config.min_range > 0.5, "the test needs the face nearer than min_range");
    let camera = DepthCamera::new(&config, 1).unwrap();
    let mut map = VoxelMap::new(&loaded.scene.workspace);
    let voxel = map.grid().voxel_size;
    let mut field = DistanceField::new(map.grid(), HeightBand::HSR);
    // Where the camera is for a base at x (the head's offset along the heading).
    let offset = world_at(&loaded, 0.0).world_from_camera().translation.x;
    let base_for = |face_distance: f64| FRONT_FACE_X - face_distance - offset;

    let integrate = |map: &mut VoxelMap, face_distance: f64| {
        let frame = camera.capture(&world_at(&loaded, base_for(face_distance)));
        map.integrate(&frame).unwrap();
        frame
    };
    let front_voxels = |map: &VoxelMap| -> Vec<usize> {
        let grid = map.grid();
        (0..grid.len())
            .filter(|&i| {
                let c = grid.centre_of_index(i);
                map.occupancy(i) == Occupancy::Occupied
                    && inside(&c, [-voxel, -0.5 - voxel, 0.0], [0.4 + voxel, 0.5 + voxel, 1.6 + voxel])
            })
            .collect()
    };

    // The approach from 2.5 m to 1 m: the face is seen and mapped.
    for k in 0..=15 {
        integrate(&mut map, 2.5 - 0.1 * k as f64);
    }
    let seen_far = front_voxels(&map);
    assert!(seen_far.len() > 100, "{} occupied voxels on the front box", seen_far.len());
    field.rebuild(&map);
    let on_face = Point3::new(FRONT_FACE_X + 0.5 * voxel, 0.0, 0.0);
    assert!(field.distance(&on_face) <= voxel, "field at the face {}", field.distance(&on_face));

    // Closing in to 0.5 m: most of the image has no return, none of it clears.
    for k in 1..=5 {
        let frame = integrate(&mut map, 1.0 - 0.1 * k as f64);
        if k == 5 {
            let no_return = frame.image.depth.iter().filter(|d| d.is_nan()).count();
            assert!(
                no_return > frame.image.depth.len() / 2,
                "at 0.5 m the box fills the image without a return ({no_return} pixels)"
            );
        }
    }
    let seen_near = front_voxels(&map);
    let lost: Vec<_> = seen_far.iter().filter(|i| !seen_near.contains(i)).collect();
    assert!(lost.is_empty(), "{} of {} front-box voxels no longer occupied", lost.len(), seen_far.len());
    field.rebuild(&map);
    assert!(
        field.distance(&on_face) <= voxel,
        "field at the face {} after closing in",
        field.distance(&on_face)
    );

    // The hidden box was never observed, free or occupied.
    let grid = map.grid();
    let mut hidden = 0;
    for i in 0..grid.len() {
        let c = grid.centre_of_index(i);
        if inside(&c, [0.9, -0.15, 0.0], [1.2, 0.15, 0.6]) {
            hidden += 1;
            assert_eq!(map.occupancy(i), Occupancy::Unknown, "hidden-box voxel at {c} was observed");
        }
    }
    assert!(hidden > 0);
}
