//! The paper's qualitative results (Sec. V-B), as deterministic closed-loop
//! episodes: on the shipped static scenes over eight distinct trials each,
//! and for moving obstacles on the first tasks of the randomized dynamic
//! benchmark. Each claim is the paper's direction against every baseline;
//! the counts and ratios are printed (`cargo test -- --nocapture`).

use std::sync::atomic::AtomicBool;

use rayon::prelude::*;
use sightline_bench::report::{self, GroupStats, MethodStats};
use sightline_bench::{ParamsDynamic, Row, TaskSpec, dynamic};
use sightline_gaze::GazeMethod;
use sightline_runner::{NoObserver, RunOptions, Summary, run_episode};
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

fn humans<'a>(summaries: impl IntoIterator<Item = &'a Summary>) -> Vec<String> {
    summaries.into_iter().map(Summary::human).collect()
}

/// The seeds of the claims: the first eight repetitions of `bench 3d` (seed r
/// for repetition r), each a distinct trial (noise, start pose, timing).
const SEEDS: std::ops::RangeInclusive<u64> = 0..=7;

/// The runs' numbers as the benchmark report computes them (one group: a
/// task instance is a (scene or task, seed)), so the claims read the same
/// success counts and coverage means as `bench report`.
struct Tally(GroupStats);

fn tally(runs: &[Summary]) -> Tally {
    let rows: Vec<Row> = runs
        .iter()
        .map(|s| {
            let task = TaskSpec {
                task: s.scene.clone(),
                scene: "claim".into(),
                method: s.method,
                seed: s.seed,
                env: 0,
                pair: 0,
            };
            Row::from_summary(&task, s.clone(), None).expect("a finished episode")
        })
        .collect();
    Tally(report::compute(&rows).remove(0))
}

impl Tally {
    fn method(&self, m: GazeMethod) -> &MethodStats {
        self.0.methods.iter().find(|s| s.method == m).expect("every method ran")
    }

    fn successes(&self, m: GazeMethod) -> usize {
        self.method(m).successes
    }

    fn print(&self, what: &str) {
        let counts: Vec<(GazeMethod, usize, usize)> =
            self.0.methods.iter().map(|s| (s.method, s.successes, s.episodes)).collect();
        eprintln!("{what}: successes {counts:?}");
    }

    /// Optimised's mean `figure` over the best baseline's, and that baseline.
    fn ratio_to_best_baseline(&self, figure: Figure) -> (f64, GazeMethod) {
        let opt = figure(self.method(GazeMethod::Optimised)).expect("some instance where all succeed");
        let (best, value) = self
            .0
            .methods
            .iter()
            .filter(|s| s.method != GazeMethod::Optimised)
            .filter_map(|s| figure(s).map(|v| (s.method, v)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .expect("baselines ran");
        (opt / value, best)
    }
}

/// Optimised succeeds at least as often as each baseline (the paper: the
/// highest success on every scene), and in at least `min_optimised` of the runs.
fn assert_success_direction(runs: &[Summary], min_optimised: usize) {
    let t = tally(runs);
    t.print("the runs");
    let opt = t.successes(GazeMethod::Optimised);
    assert!(opt >= min_optimised, "optimised {opt} < {min_optimised}: {:#?}", humans(runs));
    for m in GazeMethod::PAPER.into_iter().filter(|&m| m != GazeMethod::Optimised) {
        assert!(opt >= t.successes(m), "optimised {opt} < {m} {}: {:#?}", t.successes(m), humans(runs));
    }
}

/// One coverage figure of the report: its mean over the instances where every method succeeded.
type Figure = fn(&MethodStats) -> Option<f64>;

/// Optimised covers at least `factor` × the best baseline on the paper's
/// coverage figure over the seeds all methods succeed; the room and seen
/// figures' ratios are printed beside it.
fn assert_coverage_ratio(runs: &[Summary], factor: f64) {
    let figures: [(&str, Figure); 3] = [
        ("coverage", |s| s.mean_coverage_all_succeeded),
        ("room coverage", |s| s.mean_room_coverage_all_succeeded),
        ("seen coverage", |s| s.mean_seen_coverage_all_succeeded),
    ];
    let t = tally(runs);
    for (name, figure) in figures {
        let (ratio, best) = t.ratio_to_best_baseline(figure);
        eprintln!("{name}: optimised {ratio:.2}× {best}");
        if name == "coverage" {
            assert!(ratio >= factor, "{name}: optimised only {ratio:.2}× {best}");
        }
    }
}

/// Occluded (the paper: Optimised much more successful, as the baselines run
/// into the hidden box): here the claim checked is its direction, optimised
/// at least as successful as each baseline and successful in 7 of 8, and
/// 2× the best baseline's coverage.
#[test]
fn occluded_optimised_succeeds_at_least_as_often_as_each_baseline_and_covers_twice_the_best() {
    let runs = repetitions("occluded.ron", SEEDS, &GazeMethod::PAPER);
    assert_success_direction(&runs, 7);
    assert_coverage_ratio(&runs, 2.0);
}

/// Free (the paper: every method succeeds; Optimised 2–3× the coverage).
#[test]
fn free_every_method_always_succeeds_and_optimised_covers_twice_the_best_baseline() {
    let runs = repetitions("free.ron", SEEDS, &GazeMethod::PAPER);
    for summary in &runs {
        assert!(summary.success, "{}", summary.human());
        assert!(summary.age_at_occupancy.total() > 1000, "the body enters voxels: {}", summary.human());
    }
    assert_coverage_ratio(&runs, 2.0);
}

/// The first 12 generated tasks of `bench dynamic` (default ranges, seed 0),
/// by the given methods: the dynamic claims are checked on these rather than
/// on the one tuned `dynamic.ron`.
fn first_dynamic_tasks(methods: &[GazeMethod]) -> Tally {
    let params = ParamsDynamic::DEFAULT;
    let tasks: Vec<(usize, GazeMethod)> =
        (0..12).flat_map(|k| methods.iter().map(move |&m| (k, m))).collect();
    let runs: Vec<Summary> = tasks
        .into_par_iter()
        .map(|(k, method)| {
            let loaded = dynamic::task(&params, k).unwrap().load().unwrap();
            let options = RunOptions { method: Some(method), seed: None };
            run_episode(&loaded, &options, &mut NoObserver, &AtomicBool::new(false), &mut |_| {}).unwrap()
        })
        .collect();
    let t = tally(&runs);
    t.print("12 dynamic tasks");
    t
}

/// The paper's Dynamic (Optimised 10/10, Look Ahead 2/10): against Look
/// Ahead the direction holds on generated tasks.
#[test]
fn on_the_first_dynamic_benchmark_tasks_optimised_succeeds_more_often_than_look_ahead() {
    let t = first_dynamic_tasks(&[GazeMethod::Optimised, GazeMethod::LookAhead]);
    let (opt, look_ahead) = (t.successes(GazeMethod::Optimised), t.successes(GazeMethod::LookAhead));
    assert!(opt > look_ahead, "optimised {opt} vs look-ahead {look_ahead} of 12");
}

/// The paper's Dynamic against Constant and Panning (0/10 each there). This
/// does NOT hold on these 12 tasks: optimised 8, constant 11, panning 6
/// (over all 200 tasks optimised leads, 112 to 96 and 103, but not by the
/// paper's margin; see the README's results). Kept, ignored, so that
/// `cargo test -- --ignored` shows where the claim stands.
#[test]
#[ignore = "the paper's claim fails on these 12 tasks: optimised 8 vs constant 11 (README, Results)"]
fn on_the_first_dynamic_benchmark_tasks_optimised_succeeds_at_least_as_often_as_each_baseline() {
    let t = first_dynamic_tasks(&GazeMethod::PAPER);
    let opt = t.successes(GazeMethod::Optimised);
    for m in GazeMethod::PAPER.into_iter().filter(|&m| m != GazeMethod::Optimised) {
        assert!(opt >= t.successes(m), "optimised {opt} < {m} {} of 12", t.successes(m));
    }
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
