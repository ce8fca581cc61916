//! The pick scene (the paper's hardware experiment in simulation, its
//! geometry and rationale in `scenes/pick.ron`) over eight seeds: the
//! optimised head reaches the whole-body goal without contact in every one.
//! The baselines are measured by `bench 3d` (the README's pick rows), not
//! here: a test runs what it asserts.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use sightline_bench::{RunSettings, Shard, read_rows, run_scenes};
use sightline_gaze::GazeMethod;
use sightline_runner::Outcome;

#[test]
fn the_optimised_head_picks_without_contact_over_eight_seeds() {
    let out = tempfile::tempdir().unwrap();
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scenes/pick.ron");
    let settings = RunSettings {
        out: out.path(),
        methods: &[GazeMethod::Optimised],
        shard: Shard::WHOLE,
        jobs: 2,
        progress: false,
    };
    run_scenes("scenes", &[scene], 8, 1, &settings, &AtomicBool::new(false)).expect("the pick runs");
    let rows = read_rows(out.path()).unwrap();
    assert_eq!(rows.len(), 8);
    let failures: Vec<String> = rows
        .iter()
        .filter(|r| r.outcome != Outcome::Goal)
        .map(|r| format!("seed {}: {:?} {:?}", r.seed, r.outcome, r.collision))
        .collect();
    eprintln!("pick, seeds 1-8, optimised: {}/8 at the goal", 8 - failures.len());
    assert!(failures.is_empty(), "optimised: {failures:?}");
    assert!(rows.iter().all(|r| r.method == GazeMethod::Optimised));
}
