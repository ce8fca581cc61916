//! The depth camera against analytic geometry, the optical frame convention,
//! the self-filter, the noise model's determinism and the reference caster.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use proptest::prelude::*;
use sightline_core::{BasePose, DepthFrame, DepthImage};
use sightline_scene::Scene;
use sightline_sensor::{DepthCamera, points_in_world};
use sightline_sensor::{DepthNoise, SensorConfig};
use sightline_sim::{Command, World};

/// A world with the robot at the origin facing +x, the given obstacles and head tilt, the arm stowed.
fn world(obstacles: &str, head_tilt: f64) -> World {
    world_with_arm(obstacles, head_tilt, "Go")
}

fn world_with_arm(obstacles: &str, head_tilt: f64, arm: &str) -> World {
    let text = format!(
        // The world is built at the exact start (no trial's offset), so obstacles may stand close.
        "(obstacles: [{obstacles}], robot: (start: (x: 0.0, y: 0.0, theta: 0.0), goal: (x: -2.0, y: 2.0, theta: 0.0), \
          head_tilt: {head_tilt}, arm: {arm}), trial: (start_xy_m: 0.0))"
    );
    let loaded = Scene::load_str(&text, Path::new("test.ron")).unwrap();
    World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt())
}

fn scene_file(name: &str) -> sightline_scene::LoadedScene {
    Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes").join(name)).unwrap()
}

fn boxed(name: &str, half: [f64; 3], centre: [f64; 3], yaw: f64) -> String {
    format!(
        "(name: \"{name}\", shape: Box(half_extents: ({}, {}, {})), centre: ({}, {}, {}), yaw: {yaw})",
        half[0], half[1], half[2], centre[0], centre[1], centre[2]
    )
}

fn bits(frame: &DepthFrame) -> Vec<u32> {
    frame.image.depth.iter().map(|d| d.to_bits()).collect()
}

fn pixels(frame: &DepthFrame) -> impl Iterator<Item = (u32, u32, f32)> + '_ {
    let image = &frame.image;
    (0..image.height).flat_map(move |v| (0..image.width).map(move |u| (u, v, image.get(u, v))))
}

fn camera_with(config: SensorConfig) -> DepthCamera {
    DepthCamera::new(&config, 7).expect("a valid sensor")
}

fn in_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(f)
}

#[test]
fn an_angled_wall_has_the_analytic_depth_at_every_pixel() {
    let (yaw, centre, half_thickness) = (0.3_f64, Vector3::new(2.5, 0.2, 1.0), 0.05);
    let world = world(&boxed("wall", [half_thickness, 6.0, 3.0], centre.into(), yaw), 0.0);
    let camera = DepthCamera::new(&SensorConfig::default(), 1).expect("a valid sensor");
    let frame = camera.capture(&world);
    assert_eq!(bits(&frame), bits(&camera.capture_reference(&world)));

    let pose = world.world_from_camera();
    assert!((pose.rotation * Vector3::z() - Vector3::x()).norm() < 1e-9, "tilt 0 looks along the base's x");
    let normal = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let on_face = centre - half_thickness * normal;
    let origin = pose.translation.vector;
    let model = camera.model();
    for (u, v, depth) in pixels(&frame) {
        let ray_in_world = pose.rotation * model.ray_in_camera(u, v);
        // The ray is scaled to unit depth, so its parameter at the plane is the depth.
        let analytic = normal.dot(&(on_face - origin)) / normal.dot(&ray_in_world);
        assert!((depth as f64 - analytic).abs() < 1e-4, "pixel ({u}, {v}): {depth} vs analytic {analytic}");
    }
    // Back-projected, every return lies on the face.
    let points = points_in_world(&frame);
    assert_eq!(points.len(), frame.image.valid_count());
    assert_eq!(points.len(), (model.width * model.height) as usize);
    for p in points {
        assert!(normal.dot(&(p.coords - on_face)).abs() < 1e-4, "{p}");
    }
}

#[test]
fn pixels_outside_every_obstacle_see_nothing_in_range() {
    let world = world(&boxed("post", [0.2, 0.2, 0.2], [3.0, 0.0, 0.97], 0.0), 0.0);
    let camera = DepthCamera::new(&SensorConfig::default(), 1).expect("a valid sensor");
    let frame = camera.capture(&world);
    let (w, h) = (camera.model().width, camera.model().height);
    let centre = frame.image.get(w / 2, h / 2);
    let camera_x = world.world_from_camera().translation.x;
    assert!((centre as f64 - (2.8 - camera_x)).abs() < 1e-4, "centre {centre}");
    // The box spans ≈ 0.4 / 2.86 of the image each way: the rest sees nothing.
    for (u, v) in [(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1), (w / 2, 0), (0, h / 2)] {
        assert_eq!(frame.image.get(u, v), DepthImage::NOTHING_IN_RANGE, "pixel ({u}, {v})");
    }
    let fraction = frame.image.valid_count() as f64 / (w * h) as f64;
    assert!((0.01..0.1).contains(&fraction), "{fraction}");
}

#[test]
fn returns_beyond_max_or_below_min_range_are_dropped() {
    let wall_at = |x: f64| world(&boxed("wall", [0.05, 8.0, 5.0], [x + 0.05, 0.0, 1.0], 0.0), 0.0);
    let default = SensorConfig::default();
    // Camera at x ≈ −0.04: the wall's face at 7.5 m depth is beyond 7 m, in range of a 9 m sensor.
    let far = wall_at(7.46);
    let beyond = camera_with(default).capture(&far);
    assert!(beyond.image.depth.iter().all(|&d| d == DepthImage::NOTHING_IN_RANGE), "beyond max_range");
    let long = SensorConfig { max_range: 9.0, ..default };
    assert_eq!(camera_with(long).capture(&far).image.valid_count(), 160 * 120);
    // At 0.6 m it is nearer than 0.8 m, in range of a 0.5 m sensor.
    let near = wall_at(0.56);
    // Too near is no return at all, not "nothing in range": the wall is there.
    let too_near = camera_with(default).capture(&near);
    assert!(too_near.image.depth.iter().all(|d| d.is_nan()), "below min_range");
    let short = SensorConfig { min_range: 0.5, ..default };
    assert_eq!(camera_with(short).capture(&near).image.valid_count(), 160 * 120);
}

#[test]
fn a_return_below_min_range_hides_what_lies_behind_it() {
    let scene = [
        boxed("near", [0.05, 0.1, 0.1], [0.65, 0.0, 0.97], 0.0),
        boxed("wall", [0.05, 6.0, 3.0], [3.0, 0.0, 1.0], 0.0),
    ]
    .join(",");
    let world = world(&scene, 0.0);
    let camera = DepthCamera::new(&SensorConfig::default(), 1).expect("a valid sensor");
    let frame = camera.capture(&world);
    assert_eq!(bits(&frame), bits(&camera.capture_reference(&world)));
    assert!(frame.image.get(80, 60).is_nan(), "the near box hides the wall: no return, not nothing in range");
    assert!(frame.image.get(0, 0).is_finite(), "the wall is seen around it");
}

#[test]
fn a_box_to_the_left_is_in_the_left_half_and_one_above_in_the_upper_half() {
    let camera = DepthCamera::new(&SensorConfig::default(), 1).expect("a valid sensor");
    let (w, h) = (camera.model().width, camera.model().height);
    // The robot faces +x: +y is to its left.
    let left = camera.capture(&world(&boxed("left", [0.2, 0.2, 0.2], [3.0, 1.0, 0.97], 0.0), 0.0));
    assert!(left.image.valid_count() > 50);
    assert!(pixels(&left).filter(|p| p.2.is_finite()).all(|(u, _, _)| u < w / 2));
    let above = camera.capture(&world(&boxed("above", [0.2, 0.2, 0.2], [3.0, 0.0, 1.8], 0.0), 0.0));
    assert!(above.image.valid_count() > 50);
    assert!(pixels(&above).filter(|p| p.2.is_finite()).all(|(_, v, _)| v < h / 2));
}

#[test]
fn looking_straight_down_the_robot_never_sees_itself() {
    // A flat slab on the floor in front of the base; nothing else.
    let slab = boxed("slab", [0.15, 0.5, 0.025], [0.5, 0.0, 0.025], 0.0);
    let world = world(&slab, -1.57);
    // No minimum range, so the body (≈ 0.8 m below the camera) would be reported if it were hit.
    let camera = camera_with(SensorConfig { min_range: 0.0, ..SensorConfig::default() });
    let pose = world.world_from_camera();
    assert!((pose.rotation * Vector3::z()).z < -0.99, "the camera looks down");

    // The base's top (z ≈ 0.155, radius ≥ 0.2) is in view: some pixel rays cross it.
    let model = camera.model();
    let origin = pose.translation.vector;
    let crosses_base = (0..model.height)
        .flat_map(|v| (0..model.width).map(move |u| (u, v)))
        .filter(|&(u, v)| {
            let ray = pose.rotation * model.ray_in_camera(u, v);
            let p = origin + ray * ((0.155 - origin.z) / ray.z);
            p.xy().norm() < 0.2
        })
        .count();
    assert!(crosses_base > 100, "{crosses_base} pixels look at the base");

    only_the_slab_returns(&camera, &world, [0.5, 0.0, 0.025], [0.15, 0.5, 0.025]);
}

/// Both casters see the slab (`centre`, `half` extents, axis-aligned), and nothing else.
fn only_the_slab_returns(camera: &DepthCamera, world: &World, centre: [f64; 3], half: [f64; 3]) {
    for frame in [camera.capture(world), camera.capture_reference(world)] {
        let points = points_in_world(&frame);
        assert!(points.len() > 100, "the slab is seen");
        for p in points {
            let inside = (0..3).all(|k| (p[k] - centre[k]).abs() < half[k] + 0.001);
            assert!(inside, "a return at {p} is not on the slab");
        }
    }
}

#[test]
fn the_arm_held_in_view_is_never_seen() {
    // The hand held forward (neutral, palm at x ≈ 0.29, z ≈ 0.67), the head tilted down onto it;
    // behind it along those rays, a slab on the floor.
    let slab = boxed("slab", [0.5, 0.6, 0.025], [1.2, 0.0, 0.025], 0.0);
    let world = world_with_arm(&slab, -0.8, "Neutral");
    let camera = camera_with(SensorConfig { min_range: 0.0, ..SensorConfig::default() });
    let pose = world.world_from_camera();
    let robot = world.robot();
    let hand = robot.collisions().iter().position(|c| c.name == "hand").unwrap();
    let hand_pose = robot.base_from_collisions(&world.joints())[hand];
    let shape = robot.collisions()[hand].shape;
    // Pixels whose ray passes through the hand's box on its way out.
    let model = camera.model();
    let origin = Point3::from(pose.translation.vector);
    let through_hand = (0..model.height)
        .flat_map(|v| (0..model.width).map(move |u| (u, v)))
        .filter(|&(u, v)| {
            let ray = pose.rotation * model.ray_in_camera(u, v);
            (1..200).any(|n| {
                let p = origin + ray * (n as f64 * 0.005);
                shape.contains_local_point(&hand_pose.inverse_transform_point(&p))
            })
        })
        .count();
    assert!(through_hand > 100, "{through_hand} pixels look through the hand");
    only_the_slab_returns(&camera, &world, [1.2, 0.0, 0.025], [0.5, 0.6, 0.025]);
}

fn noisy(sigma_per_m2: f64, dropout: f64) -> SensorConfig {
    SensorConfig { noise: Some(DepthNoise { sigma_per_m2, dropout }), ..SensorConfig::default() }
}

#[test]
fn noise_has_the_configured_spread_and_dropout_rate() {
    // A wall facing the camera: every pixel's true depth is the same.
    let world = world(&boxed("wall", [0.05, 6.0, 3.0], [3.05, 0.0, 1.0], 0.0), 0.0);
    let truth = camera_with(SensorConfig::default()).capture(&world);
    let depth = truth.image.get(0, 0) as f64;
    assert!(truth.image.depth.iter().all(|d| (*d as f64 - depth).abs() < 1e-5));

    let (k, dropout) = (0.01, 0.1);
    let frame = DepthCamera::new(&noisy(k, dropout), 3).expect("a valid sensor").capture(&world);
    let n = frame.image.depth.len() as f64;
    let kept: Vec<f64> = frame.image.depth.iter().filter(|d| d.is_finite()).map(|d| *d as f64).collect();
    let dropped = 1.0 - kept.len() as f64 / n;
    assert!((dropped - dropout).abs() < 0.01, "dropout rate {dropped}");
    let z: Vec<f64> = kept.iter().map(|d| (d - depth) / (k * depth * depth)).collect();
    let mean = z.iter().sum::<f64>() / z.len() as f64;
    let sd = (z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / z.len() as f64).sqrt();
    assert!(mean.abs() < 0.05 && (sd - 1.0).abs() < 0.03, "normalised error mean {mean}, sd {sd}");
}

#[test]
fn noise_is_deterministic_per_seed_and_tick_and_independent_of_threads() {
    let loaded = scene_file("clutter.ron");
    let mut world =
        World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt());
    let config = noisy(0.005, 0.05);
    let camera = DepthCamera::new(&config, 11).expect("a valid sensor");
    let one = in_threads(1, || camera.capture(&world));
    let two = in_threads(2, || camera.capture(&world));
    assert!(one.image.valid_count() > 1000);
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(bits(&one), bits(&in_threads(2, || camera.capture_reference(&world))));
    assert_eq!(
        bits(&one),
        bits(&DepthCamera::new(&config, 11).expect("a valid sensor").capture(&world)),
        "same seed"
    );
    assert_ne!(
        bits(&one),
        bits(&DepthCamera::new(&config, 12).expect("a valid sensor").capture(&world)),
        "another seed"
    );
    assert_ne!(bits(&one), bits(&camera_with(SensorConfig::default()).capture(&world)), "noise is on");
    world.step(&Command::default());
    let moved = world.world_from_camera().inverse() * one.world_from_camera;
    assert!(
        moved.translation.vector.norm() < 1e-12 && moved.rotation.angle() < 1e-12,
        "the robot stands still"
    );
    let next = camera.capture(&world);
    assert_eq!(next.tick, 1);
    assert_ne!(bits(&one), bits(&next), "a new tick draws new noise");
}

#[test]
fn the_fast_caster_equals_the_reference_on_the_paper_scenes() {
    for name in ["free.ron", "one_obstacle.ron", "occluded.ron", "clutter.ron", "dynamic.ron"] {
        let loaded = scene_file(name);
        let mut world =
            World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt());
        for (width, height) in [(160, 120), (320, 240)] {
            let camera = camera_with(SensorConfig { width, height, ..loaded.scene.sensor });
            // A few seconds in, moving obstacles have moved.
            for _ in 0..2 {
                let fast = in_threads(2, || camera.capture(&world));
                let reference = in_threads(1, || camera.capture_reference(&world));
                assert_eq!(
                    bits(&fast),
                    bits(&reference),
                    "{name} at {width}×{height}, tick {}",
                    world.tick()
                );
                assert_eq!(fast.tick, world.tick());
                assert_eq!(fast.world_from_camera, world.world_from_camera());
                for _ in 0..90 {
                    world.step(&Command::default());
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn the_fast_caster_equals_the_reference_from_any_pose(
        x in -3.2f64..4.5, y in -3.7f64..4.0, theta in -3.2f64..3.2,
        pan in -3.8f64..1.7, tilt in -1.5f64..0.5,
    ) {
        let mut loaded = scene_file("clutter.ron");
        let robot = &mut loaded.scene.robot;
        robot.start = BasePose::new(x, y, theta);
        (robot.head_pan, robot.head_tilt) = (pan, tilt);
        let world = World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt());
        let camera = camera_with(SensorConfig { min_range: 0.3, ..loaded.scene.sensor });
        let fast = camera.capture(&world);
        prop_assert_eq!(bits(&fast), bits(&camera.capture_reference(&world)));
    }
}

#[test]
fn the_sensor_rate_picks_its_ticks() {
    let due = |rate_hz: Option<f64>, ticks: u64| {
        let camera = camera_with(SensorConfig { rate_hz, ..SensorConfig::default() });
        (0..ticks).filter(|&k| camera.is_due(k, 30.0)).collect::<Vec<u64>>()
    };
    assert_eq!(due(None, 5), [0, 1, 2, 3, 4]);
    assert_eq!(due(Some(60.0), 5), [0, 1, 2, 3, 4]);
    assert_eq!(due(Some(10.0), 10), [0, 3, 6, 9]);
    assert_eq!(due(Some(10.0), 300).len(), 100);
    assert_eq!(due(Some(7.0), 30).len(), 7);
    assert_eq!(due(Some(7.0), 300).len(), 70);
}

#[test]
fn points_in_world_are_the_pixels_back_projected() {
    let world = world(&boxed("post", [0.3, 0.3, 0.3], [2.5, -0.3, 0.8], 0.5), -0.2);
    let frame = DepthCamera::new(&SensorConfig::default(), 1).expect("a valid sensor").capture(&world);
    let points = points_in_world(&frame);
    assert_eq!(points.len(), frame.image.valid_count());
    let origin = Point3::from(frame.world_from_camera.translation.vector);
    for p in &points {
        // Each point is on the box's surface: its ray from the camera hits the box there.
        let dir = p - origin;
        let hit = world.cast_ray(&origin, &dir, 10.0).unwrap();
        assert!((hit.distance - dir.norm()).abs() < 1e-4);
    }
}
