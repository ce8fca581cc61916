//! The `sim` binary as a user meets it: bad input is a short error naming the
//! file (with line and column where there is one) and exit status 2, never a
//! panic; a good run writes its recording and summary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sim(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim")).args(args).current_dir(cwd).output().expect("sim runs")
}

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

const MINIMAL: &str = "(robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: -1.5, y: 0.0, theta: 0.0)))";

/// Writes `text` as `bad.ron`, runs `sim` on it and checks the error.
fn rejects(text: &str, expected: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bad.ron"), text).unwrap();
    let out = sim(&["bad.ron", "--no-record", "--quiet"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.starts_with("error: bad.ron"), "names the file: {stderr}");
    for word in expected {
        assert!(stderr.contains(word), "expected `{word}` in: {stderr}");
    }
    assert!(!stderr.contains("panicked") && !stderr.contains("backtrace"), "{stderr}");
    assert!(stderr.lines().count() <= 3, "short: {stderr}");
}

#[test]
fn missing_scene_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = sim(&["nowhere.ron"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(String::from_utf8_lossy(&out.stderr).trim(), "error: nowhere.ron: scene file not found");
}

#[test]
fn ron_syntax_error_has_line_and_column() {
    rejects("(\n  robot: (start: (x: -2.0 y: 0.0)))", &["bad.ron:2:"]);
}

#[test]
fn unknown_field() {
    rejects(&MINIMAL.replace("(robot:", "(colour: 3, robot:"), &["bad.ron:1:", "colour"]);
}

#[test]
fn wrong_type() {
    rejects(&MINIMAL.replace("(robot:", "(seed: \"seven\", robot:"), &["bad.ron:1:"]);
}

#[test]
fn zero_or_negative_size() {
    rejects(
        &MINIMAL.replace("(robot:", "(workspace: (voxel_size: 0.0), robot:"),
        &["voxel_size", "positive"],
    );
    rejects(&MINIMAL.replace("(robot:", "(workspace: (nz: 0), robot:"), &["workspace.nz"]);
}

#[test]
fn too_many_voxels() {
    rejects(&MINIMAL.replace("(robot:", "(workspace: (nx: 2048, ny: 2048, nz: 1024), robot:"), &["2^31"]);
}

#[test]
fn start_or_goal_outside_the_workspace() {
    rejects(
        &MINIMAL.replace("y: 0.0, theta: 0.0), goal", "y: 9.0, theta: 0.0), goal"),
        &["robot.start", "outside"],
    );
    rejects(&MINIMAL.replace("x: -1.5", "x: 100.0"), &["robot.goal", "outside"]);
}

#[test]
fn start_inside_an_obstacle() {
    rejects(
        &MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"pillar\", shape: Cylinder(radius: 0.2, half_height: 1.0), centre: (-2.1, 0.1, 1.0))], robot:",
        ),
        &["robot.start", "pillar"],
    );
}

#[test]
fn waypoint_times_not_increasing() {
    rejects(
        &MINIMAL.replace(
            "(robot:",
            "(obstacles: [(name: \"m\", shape: Box(half_extents: (0.1, 0.1, 0.1)), centre: (1, 1, 0.1), \
             motion: (waypoints: [(t: 0.0, centre: (1, 2, 0.1))]))], robot:",
        ),
        &["waypoint 0", "increase"],
    );
}

#[test]
fn bad_gaze_and_planner_values_are_named_whatever_the_method() {
    // Once an assert deep in the frustum (a panic), or a late exit 1 without the file.
    rejects(
        &MINIMAL.replace("(robot:", "(gaze: (method: constant, view_range_m: -1.0), robot:"),
        &["bad.ron: gaze.view_range_m", "-1"],
    );
    rejects(&MINIMAL.replace("(robot:", "(gaze: (method: panning, c1: NaN), robot:"), &["gaze.c1", "NaN"]);
    rejects(
        &MINIMAL.replace(
            "(robot:",
            "(planner: (body_spheres: [(centre: (0, 0, 0.1), radius: 0.2), (centre: (0, 0, 0.5), radius: 0.2), \
             (centre: (0, 0, 0.9), radius: 0.0)]), robot:",
        ),
        &["planner.body_spheres[2].radius", "positive"],
    );
    rejects(&MINIMAL.replace("(robot:", "(sensor: (width: 4000000000), robot:"), &["sensor.width", "4096"]);
}

#[test]
fn a_wrongly_typed_value_is_named_with_its_position() {
    rejects(&MINIMAL.replace("(robot:", "(gaze: (tau_c: -1), robot:"), &["bad.ron:1:", "gaze.tau_c"]);
}

#[test]
fn an_unreadable_scene_is_an_os_failure_not_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("folder.ron")).unwrap();
    let out = sim(&["folder.ron", "--no-record"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.starts_with("error: folder.ron: cannot read scene file: "), "{stderr}");
}

#[test]
fn missing_urdf() {
    rejects(
        &MINIMAL.replace("(start:", "(urdf: \"robots/missing.urdf\", start:"),
        &["robots/missing.urdf", "not found"],
    );
}

#[test]
fn unwritable_output_paths() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("ok.ron"), MINIMAL).unwrap();
    for flag in ["--rrd", "--json"] {
        let out = sim(&["ok.ron", flag, "no/such/dir/out", "--quiet"], dir.path());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {stderr}");
        assert!(stderr.contains("no/such/dir/out") && stderr.contains("cannot write"), "{stderr}");
        assert!(!dir.path().join("ok.rrd").exists(), "nothing runs before the check");
    }
}

#[test]
fn a_run_writes_its_recording_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/free.ron");
    let out = sim(&[scene.to_str().unwrap(), "--json", "summary.json", "--seed", "7"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("reached the goal"));
    let rrd = std::fs::metadata(dir.path().join("free.rrd")).expect("default recording is <scene name>.rrd");
    assert!(rrd.len() > 10_000);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap()).unwrap();
    for field in [
        "scene",
        "seed",
        "method",
        "outcome",
        "success",
        "ticks",
        "sim_time_s",
        "wall_time_s",
        "speed_factor",
        "collisions",
    ] {
        assert!(json.get(field).is_some(), "summary has `{field}`: {json}");
    }
    assert_eq!(json["scene"], "free");
    assert_eq!(json["seed"], 7);
    assert_eq!(json["outcome"], "goal");
    assert_eq!(json["success"], true);
    assert_eq!(json["collisions"], serde_json::json!([]));
}

#[test]
fn the_overhang_is_reached_with_the_base_and_the_arm() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/overhang.ron");
    let args =
        [scene.to_str().unwrap(), "--method", "constant", "--no-record", "--quiet", "--json", "s.json"];
    let out = sim(&args, dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "goal", "{json}");
    assert_eq!(json["collisions"], serde_json::json!([]));
    // The scene's goal_arm, within the planner's 0.02.
    let goal = [("lift", 0.56), ("flex", -1.57), ("roll", 0.0), ("wrist_flex", 0.0), ("wrist_roll", 0.0)];
    for (joint, value) in goal {
        let reached = json["final_arm"][joint].as_f64().expect("the arm's end is reported");
        assert!((reached - value).abs() <= 0.02, "{joint} ended at {reached}, not {value}");
    }
    // Checked at the whole-body rate, 5 Hz.
    let checks = json["planner"]["checks"].as_f64().unwrap();
    let time = json["sim_time_s"].as_f64().unwrap();
    assert!((checks - 5.0 * time).abs() <= 10.0, "{checks} checks in {time} s");
}

#[test]
fn a_collision_ends_the_run_and_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    // The straight-line driver ignores the map, so it drives into the box.
    let scene = MINIMAL.replace("x: -1.5", "x: 1.0").replace(
        "(robot:",
        "(driver: StraightLine(speed: 0.15), obstacles: [(name: \"crate\", shape: Box(half_extents: (0.2, 0.5, 0.3)), \
         centre: (0.0, 0.0, 0.3))], robot:",
    );
    std::fs::write(dir.path().join("crash.ron"), scene).unwrap();
    let out = sim(&["crash.ron", "--no-record", "--json", "s.json", "--quiet"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "collision");
    assert_eq!(json["success"], false);
    assert_eq!(json["collisions"][0]["obstacle"], "crate");
    assert!(json["collisions"][0]["tick"].as_u64().unwrap() > 0);
}

#[test]
fn an_unreachable_viewer_is_only_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let out = sim(&["short.ron", "--connect", &url, "--quiet"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("warning") && stderr.contains(&url), "{stderr}");
    assert!(dir.path().join("short.rrd").exists(), "the file recording is kept");
}

#[test]
fn ctrl_c_ends_the_run_as_interrupted_with_a_valid_recording() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/clutter.ron");
    let child = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args([scene.to_str().unwrap(), "--rrd", "run.rrd", "--json", "s.json"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let the episode get going (clutter takes far longer than this), then interrupt it.
    std::thread::sleep(std::time::Duration::from_secs(3));
    let killed = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("interrupted"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "interrupted");
    assert_eq!(json["success"], false);
    let recording = sightline_viz::read_recording(&dir.path().join("run.rrd")).expect("a readable recording");
    assert_eq!(recording.truncated(), None, "flushed and complete");
    assert_eq!(recording.application_ids(), ["sightline"]);
    assert!(recording.num_messages() > 100);
}
