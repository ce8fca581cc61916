//! The paper's qualitative results, as deterministic closed-loop episodes on
//! the shipped scenes (Sec. V-B): the optimised gaze avoids what the baselines
//! run into, and explores far more on the way.

use std::sync::atomic::AtomicBool;

use rayon::prelude::*;
use sightline_gaze::GazeMethod;
use sightline_runner::{NoObserver, Outcome, RunOptions, Summary, run_episode};
use sightline_scene::Scene;
use sightline_tests::scene_path;

fn run(scene: &str, method: GazeMethod) -> Summary {
    run_seed(scene, method, None)
}

fn run_seed(scene: &str, method: GazeMethod, seed: Option<u64>) -> Summary {
    let loaded = Scene::load(&scene_path(scene)).unwrap();
    let options = RunOptions { method: Some(method), seed };
    run_episode(&loaded, &options, &mut NoObserver, &AtomicBool::new(false), &mut |_| {}).unwrap()
}

/// Every (seed, method) episode of a scene, in parallel (each one is deterministic).
fn repetitions(scene: &str, seeds: std::ops::RangeInclusive<u64>, methods: &[GazeMethod]) -> Vec<Summary> {
    let tasks: Vec<(u64, GazeMethod)> =
        seeds.flat_map(|seed| methods.iter().map(move |m| (seed, *m))).collect();
    tasks.into_par_iter().map(|(seed, method)| run_seed(scene, method, Some(seed))).collect()
}

fn collided_with(summary: &Summary, obstacle: &str) -> bool {
    summary.outcome == Outcome::Collision && summary.collisions[0].obstacle == obstacle
}

fn humans<'a>(summaries: impl IntoIterator<Item = &'a Summary>) -> Vec<String> {
    summaries.into_iter().map(Summary::human).collect()
}

/// The scenes add seeded depth noise, so each seed is a distinct repetition, as
/// the paper's ten runs per method; the claims are checked over four of them.
#[test]
fn occluded_optimised_always_succeeds_and_a_baseline_hits_the_hidden_box() {
    let runs = repetitions("occluded.ron", 1..=4, &GazeMethod::ALL);
    let (optimised, baselines): (Vec<&Summary>, Vec<&Summary>) =
        runs.iter().partition(|s| s.method == GazeMethod::Optimised);
    assert!(optimised.iter().all(|s| s.success), "{:#?}", humans(optimised));
    assert!(
        baselines.iter().any(|s| collided_with(s, "hidden_low_box")),
        "no baseline hit the hidden box: {:#?}",
        humans(baselines)
    );
}

#[test]
fn dynamic_optimised_always_succeeds_constant_and_panning_mostly_collide() {
    let methods = [GazeMethod::Optimised, GazeMethod::Constant, GazeMethod::Panning];
    let runs = repetitions("dynamic.ron", 1..=3, &methods);
    let of = |m: GazeMethod| runs.iter().filter(move |s| s.method == m);
    assert!(of(GazeMethod::Optimised).all(|s| s.success), "{:#?}", humans(of(GazeMethod::Optimised)));
    for method in [GazeMethod::Constant, GazeMethod::Panning] {
        let collisions = of(method).filter(|s| collided_with(s, "crossing_box")).count();
        assert!(collisions >= 2, "{method} collided in {collisions} of 3: {:#?}", humans(of(method)));
    }
}

#[test]
fn free_every_method_succeeds_and_optimised_explores_twice_as_much() {
    let summaries: Vec<Summary> = GazeMethod::ALL.map(|m| run("free.ron", m)).into();
    for summary in &summaries {
        assert!(summary.success, "{}", summary.human());
        assert!(summary.age_at_occupancy.total() > 1000, "the body enters voxels: {}", summary.human());
    }
    let coverage = |m: GazeMethod| summaries.iter().find(|s| s.method == m).unwrap().coverage_percent;
    assert!(
        coverage(GazeMethod::Optimised) >= 2.0 * coverage(GazeMethod::Constant),
        "optimised {:.2} % vs constant {:.2} %",
        coverage(GazeMethod::Optimised),
        coverage(GazeMethod::Constant)
    );
}

#[test]
fn same_scene_and_seed_give_the_same_json_with_one_or_two_threads() {
    let on_threads = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let summary = pool.install(|| run("occluded.ron", GazeMethod::Optimised));
        let mut value = serde_json::to_value(&summary).unwrap();
        for field in ["wall_time_s", "speed_factor", "timings_ms"] {
            value.as_object_mut().unwrap().remove(field);
        }
        value
    };
    assert_eq!(on_threads(1), on_threads(2));
}
