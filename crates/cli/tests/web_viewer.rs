//! The served web viewer, proven in a real headless browser: `sim --serve-web`
//! (live) and `sim view FILE.rrd --serve-web` (recorded) are opened in
//! headless Chromium by `tests/browser/screenshot.mjs`, which waits until the
//! recording is open, takes a screenshot and checks what a person would see —
//! the application id `sightline` on screen (OCR) and a 3D view that is not a
//! blank background.
//!
//! Needs node, the npm packages of `tests/browser` (`npm ci --prefix
//! tests/browser`), Chromium at /usr/bin/chromium and tesseract. Without them
//! the tests are skipped with a printed reason — unless `SIGHTLINE_BROWSER_TESTS`
//! is set (as `.ci/run` does), which makes a missing tool a failure.
//! Everything binds to loopback and is bounded in time.

mod common;

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::{Served, record, repo};

const REQUIRE: &str = "SIGHTLINE_BROWSER_TESTS";
/// The script's own deadline for the viewer to open the recording and draw it. On a
/// loaded 2-core CI machine the recording took 77 s to open.
const BROWSER_TIMEOUT_S: u64 = 180;
/// Ours, on top of it: Chromium start-up and shutdown, OCR, and the last two
/// screenshots, which may each take up to the script's 120 s past its deadline.
const WATCHDOG: Duration = Duration::from_secs(BROWSER_TIMEOUT_S + 2 * 120 + 60);

/// One browser at a time: software rendering of two viewers at once on a small machine
/// would only make both slow.
static BROWSER: Mutex<()> = Mutex::new(());

fn script() -> PathBuf {
    repo("tests/browser/screenshot.mjs")
}

fn required() -> bool {
    std::env::var_os(REQUIRE).is_some_and(|value| !value.is_empty() && value != "0")
}

/// Whether the browser tools are installed; the reason when they are not.
fn tools() -> Result<(), String> {
    let out = match Command::new("node").arg(script()).arg("--check").output() {
        Ok(out) => out,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => return Err("node not found".to_owned()),
        Err(err) => return Err(format!("cannot run node: {err}")),
    };
    let verdict = last_json_line(&out.stdout);
    match out.status.code() {
        Some(0) => Ok(()),
        Some(3) => Err(verdict["missing"].as_str().unwrap_or("a tool is missing").to_owned()),
        _ => panic!(
            "the browser script's tool check failed: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    }
}

/// True when the test can go on; prints why it is skipped otherwise (straight to stderr,
/// past the test harness's capture, so that a skip is never silent).
fn browser_available() -> bool {
    match tools() {
        Ok(()) => true,
        Err(reason) if required() => panic!("{REQUIRE} is set but the browser test cannot run: {reason}"),
        Err(reason) => {
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED (browser test): {reason}; set {REQUIRE}=1 to make this a failure"
            );
            false
        }
    }
}

fn last_json_line(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text.lines().rev().find(|line| line.trim_start().starts_with('{')).unwrap_or("{}");
    serde_json::from_str(line).unwrap_or_else(|err| panic!("a JSON verdict ({err}): {text}"))
}

/// Runs the browser script against `url`; returns its verdict.
fn browse(url: &str, screenshot: &Path) -> serde_json::Value {
    let start = Instant::now();
    let mut child = Command::new("node")
        .arg(script())
        .args(["--url", url, "--out"])
        .arg(screenshot)
        .args(["--timeout-s", &BROWSER_TIMEOUT_S.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    let mut stdout = child.stdout.take().expect("piped");
    let reader = std::thread::spawn(move || {
        let mut text = Vec::new();
        let _ = stdout.read_to_end(&mut text);
        text
    });
    let status = loop {
        if let Some(status) = child.try_wait().expect("node can be polled") {
            break status;
        }
        if start.elapsed() > WATCHDOG {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the browser script did not finish within {WATCHDOG:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut stderr = String::new();
    if let Some(mut pipe) = child.stderr.take() {
        let _ = pipe.read_to_string(&mut stderr);
    }
    let verdict = last_json_line(&reader.join().expect("reader thread"));
    let _ = writeln!(
        std::io::stderr(),
        "browser verdict after {:.1} s (exit {status}): {verdict}",
        start.elapsed().as_secs_f64()
    );
    assert!(status.code() != Some(3), "a tool went missing mid-test: {verdict}");
    assert!(!stderr.contains("screenshot.mjs:"), "script error: {stderr}");
    verdict
}

/// What a person would see, as reported by the script.
fn assert_seen(verdict: &serde_json::Value, screenshot: &Path) {
    let shown = screenshot.display();
    assert_eq!(verdict["ok"], true, "the browser checks failed (screenshot {shown}): {verdict}");
    assert_eq!(verdict["app_id_on_screen"], true, "`sightline` on screen: {verdict}");
    assert!(verdict["recording_id"].is_string(), "a recording is open: {verdict}");
    assert!(verdict["tick_range"]["max"].as_i64().unwrap_or(0) > 0, "ticks arrived: {verdict}");
    assert!(verdict["view_3d"]["edge_fraction"].as_f64().unwrap_or(0.0) >= 0.01, "3D view drawn: {verdict}");
    let png = std::fs::read(screenshot).expect("the screenshot is written");
    assert!(png.starts_with(b"\x89PNG") && png.len() > 20_000, "a real screenshot at {shown}");
}

fn screenshot_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name)
}

#[test]
fn a_live_run_is_seen_in_a_headless_browser() {
    if !browser_available() {
        return;
    }
    let _one_browser = BROWSER.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/free.ron");
    let mut served = Served::start(
        &[scene.to_str().unwrap(), "--serve-web", "--no-record", "--quiet"],
        dir.path(),
        Duration::from_secs(60),
    );
    let screenshot = screenshot_path("web-viewer-live.png");
    let verdict = browse(&served.url, &screenshot);
    assert_seen(&verdict, &screenshot);
    assert!(
        served.wait_for_line("still serving", Duration::from_secs(120)).is_some(),
        "sim keeps serving after the run: {}",
        served.stderr()
    );
    assert!(served.is_running(), "sim serves until Ctrl-C: {}", served.stderr());
    let status = served.interrupt(Duration::from_secs(20));
    assert_eq!(status.code(), Some(0), "{}", served.stderr());
}

#[test]
fn a_recorded_run_is_seen_in_a_headless_browser() {
    if !browser_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    record(&repo("scenes/free.ron"), "free.rrd", dir.path());
    let _one_browser = BROWSER.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let mut served = Served::start(&["view", "free.rrd", "--serve-web"], dir.path(), Duration::from_secs(60));
    let screenshot = screenshot_path("web-viewer-recorded.png");
    let verdict = browse(&served.url, &screenshot);
    assert_seen(&verdict, &screenshot);
    assert!(served.is_running(), "sim serves until Ctrl-C: {}", served.stderr());
    let status = served.interrupt(Duration::from_secs(20));
    assert_eq!(status.code(), Some(0), "{}", served.stderr());
}
