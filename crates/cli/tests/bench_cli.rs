//! End-to-end tests of the `bench` binary: a tiny 2D benchmark runs, resumes
//! after a crash without rerunning finished episodes, its shards merge to the
//! unsharded result, merge rejects overlaps; a tiny 3D scene runs and resumes;
//! a tiny dynamic benchmark runs, resumes, shards, merges, compares with a
//! run at another gaze period and replays an exported task, and refuses bad
//! flags with exit 2; the 2D head flags go to config.json and the
//! sensitivity grid reports beside its 2D run.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("the bench binary runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn lines(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("results.jsonl")).unwrap().lines().map(str::to_owned).collect()
}

/// The rows without wall-clock fields, sorted by task, method and seed.
fn deterministic_rows(dir: &Path) -> Vec<Value> {
    let mut rows: Vec<Value> = lines(dir)
        .iter()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("wall_time_s");
            o.remove("timings_ms");
            v
        })
        .collect();
    let key = |v: &Value| format!("{} {} {}", v["task"], v["method"], v["seed"]);
    rows.sort_by_key(key);
    rows
}

const TINY_2D: [&str; 8] = ["2d", "--envs", "2", "--pairs", "2", "--methods", "constant,optimised", "--jobs"];

#[test]
fn tiny_2d_benchmark_resumes_shards_merges_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = |name: &str| tmp.path().join(name);
    let path = |name: &str| dir(name).to_string_lossy().into_owned();
    let run = |out: &str, extra: &[&str]| {
        let mut args: Vec<&str> = TINY_2D.to_vec();
        args.push("2");
        args.extend(["--out", out]);
        args.extend(extra);
        bench(&args)
    };

    // The whole run: 2 environments × 2 pairs × 2 methods.
    let whole = path("whole");
    let out = run(&whole, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = lines(&dir("whole"));
    assert_eq!(rows.len(), 8);
    for row in &rows {
        let v: Value = serde_json::from_str(row).unwrap();
        assert_eq!(v["scene"], "2d");
        assert_eq!(v["age_at_occupancy"].as_array().unwrap().len(), 101);
        let (coverage, bound) =
            (v["coverage_percent"].as_f64().unwrap(), v["coverage_bound_percent"].as_f64().unwrap());
        // The bound holds every cell within camera range of the path: at least what the head saw.
        assert!(coverage > 0.0 && coverage <= bound && bound < 100.0, "{coverage} {bound}");
    }

    // A crash: three rows kept, the fourth cut mid-write. The rerun keeps the
    // three rows as they were (their wall times prove they did not run again).
    let kept = rows[..3].to_vec();
    let cut = &rows[3][..rows[3].len() / 2];
    std::fs::write(dir("whole").join("results.jsonl"), format!("{}\n{cut}", kept.join("\n"))).unwrap();
    let out = run(&whole, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("ran 5 episodes, skipped 3"), "{}", stderr(&out));
    let resumed = lines(&dir("whole"));
    assert_eq!(resumed.len(), 8);
    assert_eq!(&resumed[..3], &kept[..]);
    let whole_rows = deterministic_rows(&dir("whole"));
    // A finished run reruns nothing.
    let out = run(&whole, &[]);
    assert!(stderr(&out).contains("ran 0 episodes, skipped 8"), "{}", stderr(&out));

    // Two shards merge to the unsharded result.
    for k in ["1/2", "2/2"] {
        let out = run(&path(&format!("shard{}", &k[..1])), &["--shard", k]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    assert_eq!(lines(&dir("shard1")).len() + lines(&dir("shard2")).len(), 8);
    let out = bench(&["merge", &path("shard1"), &path("shard2"), "--out", &path("merged")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(deterministic_rows(&dir("merged")), whole_rows);

    // Overlaps and inconsistent shards are rejected.
    let out = bench(&["merge", &path("shard1"), &path("shard1"), "--out", &path("twice")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("both shard 1/2"), "{}", stderr(&out));
    let out = bench(&["merge", &path("shard1"), &whole, "--out", &path("mixed")]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // A copy of shard 1 relabelled as shard 2, with one result altered: same keys, different results.
    std::fs::create_dir_all(dir("fake2")).unwrap();
    let config = std::fs::read_to_string(dir("shard1").join("config.json")).unwrap();
    let config = config.replace("\"index\": 1", "\"index\": 2");
    std::fs::write(dir("fake2").join("config.json"), config).unwrap();
    let altered = std::fs::read_to_string(dir("shard1").join("results.jsonl")).unwrap().replacen(
        "\"coverage_percent\":",
        "\"coverage_percent\":1",
        1,
    );
    std::fs::write(dir("fake2").join("results.jsonl"), altered).unwrap();
    let out = bench(&["merge", &path("shard1"), &path("fake2"), "--out", &path("bad")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("with different results"), "{}", stderr(&out));

    // Another configuration into the same directory is refused.
    let out =
        bench(&["2d", "--envs", "1", "--pairs", "2", "--methods", "constant,optimised", "--out", &whole]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("holds another run"), "{}", stderr(&out));
    let out = run(&path("x"), &["--shard", "3/2"]);
    assert_eq!(out.status.code(), Some(2));

    // The report: tables and plots from the merged rows.
    let out = bench(&["report", &path("merged")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(dir("merged").join("report.md")).unwrap();
    assert!(md.contains("### Success rate (all tasks)") && md.contains("| 2d (4) |"), "{md}");
    for f in ["success.png", "success.svg", "coverage.png", "rank_first.svg", "age_2d.png"] {
        assert!(dir("merged").join(f).is_file(), "{f} missing: {md}");
    }
}

#[test]
fn the_2d_head_flags_are_recorded_and_the_sensitivity_grid_reports_beside_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let path = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    let run = path("run");
    let head = ["--pan-rate", "0.55", "--head-speed", "0.5", "--range-cells", "70", "--max-age", "100"];
    let tiny =
        ["2d", "--envs", "1", "--pairs", "1", "--methods", "panning,optimised", "--jobs", "2", "--out", &run];
    let out = bench(&[&tiny[..], &head[..]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let config: Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("run/config.json")).unwrap()).unwrap();
    let params = &config["params"];
    assert_eq!(
        (&params["pan_rate"], &params["head_speed"], &params["range_cells"], &params["max_age"]),
        (&Value::from(0.55), &Value::from(0.5), &Value::from(70.0), &Value::from(100))
    );
    assert_eq!(params["age_histogram_clip"], 100);
    // The same tasks with another head speed are another run.
    let faster = ["--pan-rate", "0.55", "--head-speed", "1.0", "--range-cells", "70", "--max-age", "100"];
    let out = bench(&[&tiny[..], &faster[..]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("holds another run"), "{}", stderr(&out));
    for (flag, value) in
        [("--head-speed", "0"), ("--range-cells", "inf"), ("--pan-rate", "1e9"), ("--max-age", "2")]
    {
        let out = bench(&[&tiny[..9], &["--out", &path("bad"), flag, value]].concat());
        assert_eq!(out.status.code(), Some(2), "{flag} {value}");
        assert!(stderr(&out).contains(flag), "{}", stderr(&out));
    }

    // The grid in the run's `sensitivity` folder: one run per cell, then the table.
    let grid = path("run/sensitivity");
    let cells =
        ["sensitivity", "--envs", "1", "--pairs", "1", "--ranges", "70", "--jobs", "2", "--out", &grid];
    let out = bench(&cells);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(table.contains("| Panning rate (rad/s) | range 70 cells |"), "{table}");
    assert!(table.contains("\n| 0.55 | ") && table.contains("\n| 1.1 | "), "{table}");
    for cell in ["pan_rate_0.55-range_70", "pan_rate_1.1-range_70"] {
        assert_eq!(lines(&tmp.path().join("run/sensitivity").join(cell)).len(), 2, "{cell}");
    }
    let out = bench(&cells);
    assert!(stderr(&out).contains("ran 0 episodes, skipped 4"), "{}", stderr(&out));
    let out = bench(&["report", &run]);
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(tmp.path().join("run/report.md")).unwrap();
    let row = table.lines().find(|l| l.starts_with("| 0.55 | ")).unwrap();
    assert!(md.contains("### Sensitivity: optimised ÷ Panning coverage (2D)") && md.contains(row), "{md}");
    let out = bench(&["sensitivity", "--pan-rates", "1,1", "--out", &path("twice")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--pan-rates: 1 appears twice"), "{}", stderr(&out));
}

const TINY_SCENE: &str = r#"(
    seed: 1,
    time_limit_s: 30.0,
    workspace: (nx: 80, ny: 80, nz: 40, voxel_size: 0.05),
    room: (min: (-1.8, -1.8), max: (1.8, 1.8), wall_thickness: 0.055, wall_height: 1.99, doors: []),
    robot: (
        start: (x: -0.4, y: 0.0, theta: 0.0),
        goal: (x: 0.4, y: 0.0, theta: 0.0),
        head_tilt: -0.5,
    ),
)
"#;

#[test]
fn tiny_3d_scene_runs_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = tmp.path().join("scenes");
    std::fs::create_dir_all(&scenes).unwrap();
    std::fs::write(scenes.join("tiny.ron"), TINY_SCENE).unwrap();
    let out_dir = tmp.path().join("out");
    let (scenes, out_path) = (scenes.to_string_lossy().into_owned(), out_dir.to_string_lossy().into_owned());
    let args =
        ["scenes", &scenes, "--reps", "1", "--seed", "4", "--methods", "look-ahead", "--out", &out_path];
    let out = bench(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = lines(&out_dir);
    assert_eq!(rows.len(), 1);
    let row: Value = serde_json::from_str(&rows[0]).unwrap();
    assert_eq!(
        (row["task"].as_str(), row["method"].as_str(), row["seed"].as_u64()),
        (Some("tiny"), Some("look_ahead"), Some(4))
    );
    assert_eq!(row["success"], true, "{row}");
    assert!(row["timings_ms"]["gaze"]["calls"].as_u64().unwrap() > 0);
    let out = bench(&args);
    assert!(stderr(&out).contains("ran 0 episodes, skipped 1"), "{}", stderr(&out));
    assert_eq!(lines(&out_dir), rows);
}

#[test]
fn a_bad_scene_in_a_folder_is_exit_2_naming_the_file_and_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = tmp.path().join("scenes");
    std::fs::create_dir_all(&scenes).unwrap();
    std::fs::write(
        scenes.join("bad.ron"),
        "(gaze: (method: constant, view_range_m: -1.0), \
         robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: -1.5, y: 0.0, theta: 0.0)))",
    )
    .unwrap();
    let out_dir = tmp.path().join("out");
    let out = bench(&["scenes", scenes.to_str().unwrap(), "--reps", "1", "--out", out_dir.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("bad.ron") && err.contains("gaze.view_range_m"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// Two generated tasks, one method, a short time limit so that episodes are quick.
const TINY_DYNAMIC: [&str; 9] =
    ["dynamic", "--tasks", "2", "--seed", "3", "--methods", "look-ahead", "--time-limit", "12"];

#[test]
fn tiny_dynamic_benchmark_resumes_shards_merges_and_replays_an_export() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = |name: &str| tmp.path().join(name);
    let path = |name: &str| dir(name).to_string_lossy().into_owned();
    let run = |extra: &[&str]| {
        let mut args: Vec<&str> = TINY_DYNAMIC.to_vec();
        args.extend(extra);
        bench(&args)
    };

    let whole = path("whole");
    let out = run(&["--out", &whole, "--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = deterministic_rows(&dir("whole"));
    assert_eq!(rows.len(), 2);
    for (n, row) in rows.iter().enumerate() {
        assert_eq!(row["task"], format!("dynamic_{n:04}"));
        // Each task its own seed: the run's plus the task's index.
        assert_eq!(
            (row["scene"].as_str(), row["seed"].as_u64()),
            (Some("random_dynamic"), Some(3 + n as u64))
        );
        assert_eq!(row["sim_time_s"].as_f64(), Some(12.0), "{row}");
    }
    let config: Value =
        serde_json::from_str(&std::fs::read_to_string(dir("whole").join("config.json")).unwrap()).unwrap();
    assert_eq!(config["benchmark"], "dynamic");
    let params = &config["params"];
    assert_eq!((params["tasks"].as_u64(), params["time_limit_s"].as_f64()), (Some(2), Some(12.0)));
    assert_eq!(
        (params["crossing_m"]["min"].as_f64(), params["crossing_m"]["max"].as_f64()),
        (Some(1.5), Some(4.0))
    );
    assert_eq!(params["horizon_speed"].as_f64(), Some(0.12));

    // A finished run reruns nothing; other ranges into the same directory are refused.
    let out = run(&["--out", &whole]);
    assert!(stderr(&out).contains("ran 0 episodes, skipped 2"), "{}", stderr(&out));
    let out = run(&["--out", &whole, "--mover-speed", "0.05..0.1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("holds another run"), "{}", stderr(&out));

    // Two shards merge to the whole run.
    for k in ["1/2", "2/2"] {
        let out = run(&["--out", &path(&format!("shard{}", &k[..1])), "--shard", k]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let out = bench(&["merge", &path("shard1"), &path("shard2"), "--out", &path("merged")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(deterministic_rows(&dir("merged")), rows);

    // The same tasks at another gaze period, compared with the first run.
    let out = run(&["--out", &path("period"), "--gaze-period", "0.2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = bench(&["compare", &whole, &path("period")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("### look-ahead: 2 instances"), "{table}");
    assert!(table.contains("| | gaze_period_s=0.5 | gaze_period_s=0.2 |"), "{table}");
    let out = bench(&["compare", "--methods", "constant", &whole, &path("period")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no directory has rows of constant"), "{}", stderr(&out));
    let out = bench(&["compare", &whole]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("nothing to compare"), "{}", stderr(&out));

    // Task 1 exported is a scene file whose run is the benchmark's row.
    let out = run(&["--export", "1", &path("export")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir("export").join("dynamic_0001.ron").is_file());
    let out = bench(&[
        "scenes",
        &path("export"),
        "--reps",
        "1",
        // Task 1's own seed (the header names it).
        "--seed",
        "4",
        "--methods",
        "look-ahead",
        "--out",
        &path("replay"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let mut replayed = deterministic_rows(&dir("replay"));
    assert_eq!(replayed.len(), 1);
    assert_eq!(replayed[0]["scene"], "dynamic_0001");
    replayed[0]["scene"] = rows[1]["scene"].clone();
    assert_eq!(replayed[0], rows[1]);
}

#[test]
fn bad_dynamic_flags_are_exit_2_without_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("out");
    let out_path = out_dir.to_string_lossy().into_owned();
    for (flags, expected) in [
        (&["--tasks", "0"][..], "--tasks"),
        (&["--static-width", "0.8..0.2"][..], "above the maximum"),
        (&["--statics", "4..2"][..], "above the maximum"),
        (&["--stop-share", "2"][..], "--stop-share"),
        (&["--crossing-angle", "0..90"][..], "--crossing-angle"),
        (&["--min-start-goal", "20"][..], "no geometry"),
        (&["--export", "x", "dir"][..], "--export"),
    ] {
        let mut args = vec!["dynamic", "--methods", "constant", "--out", &out_path];
        args.extend(flags);
        let out = bench(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{flags:?}: {err}");
        assert!(err.contains(expected) && !err.contains("panicked"), "{flags:?}: {err}");
        assert!(err.lines().count() <= 3, "{flags:?}: {err}");
    }
    assert!(!out_dir.join("results.jsonl").exists(), "nothing ran");
}
