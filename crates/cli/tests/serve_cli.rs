//! `sim --serve-web` and `sim view` as a user meets them, without a browser
//! (the browser test is `web_viewer.rs`): the printed URL, the servers
//! answering on loopback, serving on after the run until Ctrl-C, and clear
//! errors for a missing or corrupt recording.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use common::{MINIMAL, Served, parse_url, record};

fn sim(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim")).args(args).current_dir(cwd).output().expect("sim runs")
}

fn sim_with_path(args: &[&str], cwd: &Path, path: &str) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(args)
        .current_dir(cwd)
        .env("PATH", path)
        .output()
        .expect("sim runs")
}

/// A plain HTTP GET; returns the whole response.
fn http_get(addr: &str, path: &str) -> String {
    let mut stream = TcpStream::connect(addr).unwrap_or_else(|err| panic!("connect {addr}: {err}"));
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).unwrap();
    String::from_utf8_lossy(&response).into_owned()
}

/// Both servers answer on loopback: the viewer's page and the gRPC port.
fn assert_serving(url: &str) {
    let (web, grpc) = parse_url(url);
    assert!(web.starts_with("127.0.0.1:") && grpc.starts_with("127.0.0.1:"), "loopback by default: {url}");
    assert_ne!(web, grpc);
    let page = http_get(&web, "/");
    assert!(page.starts_with("HTTP/1.") && page.contains(" 200 "), "{}", &page[..page.len().min(200)]);
    assert!(page.contains("re_viewer.js"), "the page loads the viewer");
    TcpStream::connect(&grpc).unwrap_or_else(|err| panic!("gRPC at {grpc}: {err}"));
}

#[test]
fn a_live_run_is_served_and_kept_serving_until_ctrl_c() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    let mut served =
        Served::start(&["short.ron", "--serve-web", "--no-record"], dir.path(), Duration::from_secs(60));
    assert!(
        served.wait_for_line("still serving", Duration::from_secs(120)).is_some(),
        "keeps serving after the run: {}",
        served.stderr()
    );
    assert_serving(&served.url);
    std::thread::sleep(Duration::from_millis(300));
    assert!(served.is_running(), "still serving after the run");
    let status = served.interrupt(Duration::from_secs(20));
    assert_eq!(status.code(), Some(0), "Ctrl-C after a finished run: {}", served.stderr());
}

#[test]
fn requested_ports_are_used_and_a_busy_one_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port().to_string();
    for flag in ["--grpc-port", "--web-port"] {
        let out = sim(&["short.ron", "--serve-web", "--no-record", "--quiet", flag, &port], dir.path());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {stderr}");
        assert!(stderr.contains(&format!("127.0.0.1:{port}")), "names the address: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    }
    let out = sim(&["short.ron", "--serve-web", "--grpc-port", "9", "--web-port", "9"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("must differ"));

    drop(busy);
    let free = || std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (grpc, web) = (free(), free());
    let mut served = Served::start(
        &[
            "short.ron",
            "--serve-web",
            "--no-record",
            "--grpc-port",
            &grpc.to_string(),
            "--web-port",
            &web.to_string(),
        ],
        dir.path(),
        Duration::from_secs(60),
    );
    assert_eq!(served.url, format!("http://127.0.0.1:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"));
    assert_serving(&served.url);
    served.interrupt(Duration::from_secs(20));
}

#[test]
fn serving_flags_need_serve_web_and_a_valid_history_limit() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    let out = sim(&["short.ron", "--web-port", "8080"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--serve-web"));
    let out = sim(&["short.ron", "--serve-web", "--no-record", "--server-memory-limit", "lots"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("lots"), "{stderr}");
}

#[test]
fn help_documents_the_history_limit_and_the_view_command() {
    let dir = tempfile::tempdir().unwrap();
    let help = String::from_utf8(sim(&["--help"], dir.path()).stdout).unwrap();
    assert!(help.contains("view") && help.contains("--serve-web"), "{help}");
    assert!(help.contains("[default: 1GiB]"), "{help}");
    let help = String::from_utf8(sim(&["view", "--help"], dir.path()).stdout).unwrap();
    for word in ["--serve-web", "--bind", "--grpc-port", "--web-port", "--server-memory-limit", "pip install"]
    {
        assert!(help.contains(word), "`{word}` in: {help}");
    }
}

#[test]
fn view_rejects_a_missing_or_corrupt_recording() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("garbage.rrd"), b"this is not a rerun recording at all").unwrap();
    std::fs::write(dir.path().join("empty.rrd"), b"").unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    for (file, expected) in [
        ("missing.rrd", "error: missing.rrd: recording not found"),
        ("garbage.rrd", "error: garbage.rrd: not a valid rerun recording"),
        ("empty.rrd", "error: empty.rrd: the recording holds no data"),
        ("short.ron", "error: short.ron: not a valid rerun recording"),
    ] {
        for serve in [&[][..], &["--serve-web"][..]] {
            let args: Vec<&str> = ["view", file].iter().chain(serve).copied().collect();
            let out = sim(&args, dir.path());
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
            assert!(stderr.starts_with(expected), "{args:?}: {stderr}");
            assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
        }
    }
}

#[test]
fn view_opens_the_native_viewer_or_says_how_to_install_it() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    record(&dir.path().join("short.ron"), "run.rrd", dir.path());

    // No `rerun` on PATH.
    let empty = tempfile::tempdir().unwrap();
    let out = sim_with_path(&["view", "run.rrd"], dir.path(), empty.path().to_str().unwrap());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert_ne!(out.status.code(), Some(2), "not a usage error: {stderr}");
    assert!(stderr.contains("pip install rerun-sdk==0.36.3") && stderr.contains("--serve-web"), "{stderr}");

    // A `rerun` on PATH is handed the file, and its exit status is passed on.
    let bin = tempfile::tempdir().unwrap();
    let fake = bin.path().join("rerun");
    let log = dir.path().join("rerun-args.txt");
    std::fs::write(
        &fake,
        format!("#!/bin/sh\necho \"$@\" > '{}'\nexit ${{FAKE_RERUN_EXIT:-0}}\n", log.display()),
    )
    .unwrap();
    let mut perms = std::fs::metadata(&fake).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut perms, 0o755);
    std::fs::set_permissions(&fake, perms).unwrap();
    let path = format!("{}:/usr/bin:/bin", bin.path().display());
    let out = sim_with_path(&["view", "run.rrd"], dir.path(), &path);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read_to_string(&log).unwrap().trim(), "run.rrd");

    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(["view", "run.rrd"])
        .current_dir(dir.path())
        .env("PATH", &path)
        .env("FAKE_RERUN_EXIT", "3")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3));
}

#[test]
fn view_serves_a_recording_until_ctrl_c() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    record(&dir.path().join("short.ron"), "run.rrd", dir.path());
    let mut served = Served::start(&["view", "run.rrd", "--serve-web"], dir.path(), Duration::from_secs(60));
    assert_serving(&served.url);
    // The line naming the application comes after the URL that `start` waits
    // for: wait for it too, or the check races sim's next write.
    let named = served.wait_for_line("application `", Duration::from_secs(20));
    assert!(named.is_some_and(|line| line.contains("application `sightline`")), "{}", served.stderr());
    assert!(served.is_running());
    let status = served.interrupt(Duration::from_secs(20));
    assert_eq!(status.code(), Some(0), "{}", served.stderr());
}

#[test]
fn view_serves_what_is_readable_of_a_cut_short_recording() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    record(&dir.path().join("short.ron"), "run.rrd", dir.path());
    let bytes = std::fs::read(dir.path().join("run.rrd")).unwrap();
    std::fs::write(dir.path().join("cut.rrd"), &bytes[..bytes.len() * 2 / 3]).unwrap();
    let mut served = Served::start(&["view", "cut.rrd", "--serve-web"], dir.path(), Duration::from_secs(60));
    assert!(served.stderr().contains("warning: cut.rrd is cut short"), "{}", served.stderr());
    assert_serving(&served.url);
    served.interrupt(Duration::from_secs(20));
}

#[test]
fn view_warns_when_the_recording_outgrows_the_served_history() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("short.ron"), MINIMAL).unwrap();
    record(&dir.path().join("short.ron"), "run.rrd", dir.path());
    let mut served = Served::start(
        &["view", "run.rrd", "--serve-web", "--server-memory-limit", "1KiB"],
        dir.path(),
        Duration::from_secs(60),
    );
    assert!(served.stderr().contains("larger than the served history (1KiB)"), "{}", served.stderr());
    served.interrupt(Duration::from_secs(20));
}
