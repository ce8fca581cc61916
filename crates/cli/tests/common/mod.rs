//! Helpers for tests that start `sim` serving the web viewer.

#![allow(dead_code, unreachable_pub)] // each test file uses a different part

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

pub const MINIMAL: &str =
    "(robot: (start: (x: -2.0, y: 0.0, theta: 0.0), goal: (x: -1.5, y: 0.0, theta: 0.0)))";

/// A running `sim` that serves the web viewer; killed when dropped.
pub struct Served {
    child: Child,
    pub url: String,
    lines: Receiver<String>,
    stderr: Arc<Mutex<String>>,
}

impl Served {
    /// Starts `sim ARGS` in `cwd` and waits (at most `timeout`) for the URL it prints.
    pub fn start(args: &[&str], cwd: &Path, timeout: Duration) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sim"))
            .args(args)
            .current_dir(cwd)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("sim starts");
        let stderr = Arc::new(Mutex::new(String::new()));
        let (tx, lines) = channel();
        {
            let pipe = child.stderr.take().expect("stderr is piped");
            let stderr = stderr.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                    stderr.lock().unwrap().push_str(&format!("{line}\n"));
                    let _ = tx.send(line);
                }
            });
        }
        {
            // Drain stdout so a full pipe never blocks sim.
            let pipe = child.stdout.take().expect("stdout is piped");
            std::thread::spawn(move || for _ in BufReader::new(pipe).lines().map_while(Result::ok) {});
        }
        let mut served = Self { child, url: String::new(), lines, stderr };
        let line = served
            .wait_for_line("Serving the web viewer: open ", timeout)
            .unwrap_or_else(|| panic!("sim printed no URL within {timeout:?}; stderr:\n{}", served.stderr()));
        served.url = line.split("open ").nth(1).expect("the URL follows `open `").trim().to_owned();
        served
    }

    /// Waits for a stderr line containing `needle`; `None` on timeout or when sim exits.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return Some(line),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return None,
            }
        }
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    pub fn is_running(&mut self) -> bool {
        self.child.try_wait().expect("sim can be polled").is_none()
    }

    /// Sends Ctrl-C (SIGINT) and waits at most `timeout` for sim to exit.
    pub fn interrupt(&mut self, timeout: Duration) -> ExitStatus {
        let status =
            Command::new("kill").args(["-INT", &self.child.id().to_string()]).status().expect("kill runs");
        assert!(status.success(), "kill -INT failed");
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("sim can be polled") {
                return status;
            }
            assert!(Instant::now() < deadline, "sim did not stop within {timeout:?} of Ctrl-C");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `host:port` pairs of the web viewer and the gRPC stream from a printed URL
/// `http://HOST:PORT/?url=rerun+http://HOST:GRPC/proxy`.
pub fn parse_url(url: &str) -> (String, String) {
    let rest = url.strip_prefix("http://").unwrap_or_else(|| panic!("an http URL: {url}"));
    let (web, query) = rest.split_once("/?url=").unwrap_or_else(|| panic!("a ?url= part: {url}"));
    let grpc = query
        .strip_prefix("rerun+http://")
        .and_then(|q| q.strip_suffix("/proxy"))
        .unwrap_or_else(|| panic!("?url=rerun+http://…/proxy: {url}"));
    (web.to_owned(), grpc.to_owned())
}

/// Records a run of `scene` to `rrd` (relative to `cwd`).
pub fn record(scene: &Path, rrd: &str, cwd: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args([scene.to_str().unwrap(), "--rrd", rrd, "--quiet"])
        .current_dir(cwd)
        .output()
        .expect("sim runs");
    assert!(out.status.success(), "recording failed: {}", String::from_utf8_lossy(&out.stderr));
}
