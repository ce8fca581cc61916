//! Rays per second of the depth camera from the start pose of the clutter scene
//! (its cylinders go through the query pipeline) and of the occluded one
//! (boxes only, so the noise is a larger share).

use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sightline_scene::Scene;
use sightline_sensor::DepthCamera;
use sightline_sensor::SensorConfig;
use sightline_sim::World;

fn capture(c: &mut Criterion) {
    for scene in ["clutter", "occluded"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenes/{scene}.ron"));
        let loaded = Scene::load(&path).expect("the scene loads");
        let world =
            World::new(&loaded.robot, &loaded.scene.robot, loaded.scene.all_obstacles(), loaded.scene.dt());
        let mut group = c.benchmark_group(format!("capture_{scene}"));
        group
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2))
            .sample_size(20);
        for (width, height) in [(160, 120), (320, 240), (640, 480)] {
            let config = SensorConfig { width, height, ..loaded.scene.sensor };
            let camera = DepthCamera::new(&config, loaded.scene.seed).expect("a valid sensor");
            group.throughput(Throughput::Elements(u64::from(width * height)));
            group.bench_function(format!("fast_{width}x{height}"), |b| b.iter(|| camera.capture(&world)));
            group.bench_function(format!("reference_{width}x{height}"), |b| {
                b.iter(|| camera.capture_reference(&world))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, capture);
criterion_main!(benches);
