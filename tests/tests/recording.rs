//! A recorded run reads back with rerun's own decoder and holds the robot's poses.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use rerun::external::re_chunk_store::{ChunkStore, ChunkStoreConfig};
use sightline_runner::{RunOptions, Summary, run_episode};
use sightline_scene::Scene;
use sightline_tests::scene_path;
use sightline_viz::{EpisodeRecorder, Recorder, Sinks};

/// Runs a scene into an .rrd file and returns the summary and the base's
/// logged translation per tick.
fn record(scene: &str, dir: &std::path::Path) -> (Summary, BTreeMap<i64, [f32; 3]>) {
    let (summary, path) = record_to_file(scene, dir);
    (summary, translations(&path, "/world/robot"))
}

fn record_to_file(scene: &str, dir: &std::path::Path) -> (Summary, std::path::PathBuf) {
    let loaded = Scene::load(&scene_path(scene)).unwrap();
    let path = dir.join(format!("{scene}.rrd"));
    let mut recorder =
        Recorder::new("test", &Sinks { file: Some(path.clone()), ..Default::default() }).unwrap();
    let mut observer =
        EpisodeRecorder::new(&mut recorder, loaded.scene.sensor.record_every, loaded.scene.tick_hz);
    let summary =
        run_episode(&loaded, &RunOptions::default(), &mut observer, &AtomicBool::new(false), &mut |_| {})
            .unwrap();
    recorder.flush(std::time::Duration::from_secs(10)).unwrap();
    drop(recorder);
    (summary, path)
}

/// The translations logged at `entity`, by tick.
fn translations(path: &std::path::Path, entity: &str) -> BTreeMap<i64, [f32; 3]> {
    let mut file = std::fs::File::open(path).unwrap();
    let stores = ChunkStore::from_rrd_reader(&ChunkStoreConfig::ALL_DISABLED, &mut file).unwrap();
    let component = rerun::Transform3D::descriptor_translation().component;
    let tick = rerun::TimelineName::from("tick");
    let mut poses = BTreeMap::new();
    for store in stores.values() {
        for chunk in store.iter_physical_chunks() {
            if chunk.entity_path().to_string() != entity {
                continue;
            }
            let times = chunk.iter_component_indices(tick, component).map(|(t, _)| t.as_i64());
            let values = chunk.iter_component::<rerun::components::Translation3D>(component);
            for (t, value) in times.zip(values) {
                let v = value[0];
                poses.insert(t, [v.x(), v.y(), v.z()]);
            }
        }
    }
    poses
}

#[test]
fn recorded_poses_follow_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let (summary, path) = record_to_file("free.ron", dir.path());
    let poses = translations(&path, "/world/robot");
    assert!(summary.success, "{summary:?}");
    // A link's pose on the base is logged when it changes: the base link's and
    // the held arm's once, the head's whenever the head turns.
    for link in ["base_link", "arm_flex_link", "hand_palm_link"] {
        assert_eq!(translations(&path, &format!("/world/robot/{link}")).len(), 1, "{link} once");
    }
    assert!(translations(&path, "/world/robot/head_tilt_link").len() > 100, "the head turns");
    assert_eq!(poses.len() as u64, summary.ticks + 1, "one base pose per tick, tick 0 included");
    let first = poses[&0];
    let start = summary.start_pose;
    assert!(
        (first[0] as f64 - start.x).abs() < 1e-6 && (first[1] as f64 - start.y).abs() < 1e-6,
        "starts at the trial's start {start:?}: {first:?}"
    );
    // The trial moved free.ron's start (−2, 0) by at most its ± 5 cm.
    assert!((start.x + 2.0).abs() <= 0.05 && start.y.abs() <= 0.05, "{start:?}");
    let last = poses[&(summary.ticks as i64)];
    assert!((last[0] as f64 - summary.final_pose.x).abs() < 1e-5);
    assert!((last[1] as f64 - summary.final_pose.y).abs() < 1e-5);
    // The base moves at most 0.2 m/s: consecutive ticks are at most 0.2 / 30 m apart.
    for (a, b) in poses.values().zip(poses.values().skip(1)) {
        let step = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        assert!(step <= 0.2 / 30.0 + 1e-5, "step {step}");
    }
}

#[test]
fn same_scene_and_seed_give_the_same_json_and_poses() {
    let dir_a = tempfile::tempdir().unwrap();
    let dir_b = tempfile::tempdir().unwrap();
    let (a, poses_a) = record("dynamic.ron", dir_a.path());
    let (b, poses_b) = record("dynamic.ron", dir_b.path());
    assert_eq!(without_wall_clock(&a), without_wall_clock(&b));
    assert_eq!(poses_a, poses_b);
}

fn without_wall_clock(summary: &Summary) -> serde_json::Value {
    let mut value = serde_json::to_value(summary).unwrap();
    let object = value.as_object_mut().unwrap();
    for field in ["wall_time_s", "speed_factor", "timings_ms"] {
        assert!(object.remove(field).is_some(), "the summary has `{field}`");
    }
    value
}
