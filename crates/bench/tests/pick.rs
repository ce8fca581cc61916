//! The pick scene (the paper's hardware experiment in simulation, its
//! geometry and rationale in `scenes/pick.ron`) over eight seeds: the
//! optimised head reaches the whole-body goal without contact in every one;
//! what each baseline did is reported, not asserted (the scene is there to
//! measure them).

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
        methods: &GazeMethod::PAPER,
        shard: Shard::WHOLE,
        jobs: 2,
        progress: false,
    };
    run_scenes("scenes", &[scene], 8, 1, &settings, &AtomicBool::new(false)).expect("the pick runs");
    let rows = read_rows(out.path()).unwrap();
    assert_eq!(rows.len(), 8 * GazeMethod::PAPER.len());
    let report: Vec<String> = GazeMethod::PAPER
        .iter()
        .map(|&method| {
            let mine: Vec<_> = rows.iter().filter(|r| r.method == method).collect();
            let goals = mine.iter().filter(|r| r.outcome == Outcome::Goal).count();
            let others: Vec<String> = mine
                .iter()
                .filter(|r| r.outcome != Outcome::Goal)
                .map(|r| format!("seed {}: {:?}", r.seed, r.outcome))
                .collect();
            format!("{}: {goals}/8 at the goal {others:?}", method.as_str())
        })
        .collect();
    eprintln!("pick, seeds 1-8: {}", report.join("; "));
    for row in rows.iter().filter(|r| r.method == GazeMethod::Optimised) {
        assert_eq!(
            row.outcome,
            Outcome::Goal,
            "optimised, seed {}: {:?} ({})",
            row.seed,
            row.collision,
            report.join("; ")
        );
    }
}
