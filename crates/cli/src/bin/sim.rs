//! `sim`: run one scene, record it, print a summary.
//!
//! Exit status: 0 when the episode ran (whatever its outcome), 2 for bad input
//! (scene, paths, flags), 130 when interrupted with Ctrl-C.

use std::io::IsTerminal;
use std::net::IpAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::Parser;
use sightline_core::scene::{GazeMethod, Scene};
use sightline_runner::{Outcome, RunOptions, run_episode};
use sightline_viz::{Recorder, ServeWebOptions, Sinks};

/// Runs a Sightline scene: the robot drives to its goal in a simulated room
/// while the chosen gaze method points its head camera.
#[derive(Debug, Parser)]
#[command(name = "sim", version)]
struct Args {
    /// The scene file (RON), e.g. scenes/occluded.ron.
    scene: PathBuf,
    /// Where to write the recording; default `<scene name>.rrd` in the current folder.
    #[arg(long, value_name = "PATH", conflicts_with = "no_record")]
    rrd: Option<PathBuf>,
    /// Write no .rrd file.
    #[arg(long)]
    no_record: bool,
    /// Stream to a running rerun viewer (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    connect: Option<String>,
    /// Serve rerun's bundled web viewer from this process (works offline) and keep serving after the run until Ctrl-C.
    #[arg(long)]
    serve_web: bool,
    /// Address the web viewer and its gRPC stream bind to.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1", requires = "serve_web")]
    bind: IpAddr,
    /// gRPC port of the served stream (default: a free port).
    #[arg(long, value_name = "PORT", requires = "serve_web")]
    grpc_port: Option<u16>,
    /// HTTP port of the served web viewer (default: a free port).
    #[arg(long, value_name = "PORT", requires = "serve_web")]
    web_port: Option<u16>,
    /// History the served stream keeps for late-joining viewers (e.g. 512MiB, 25%).
    #[arg(long, value_name = "SIZE", default_value = sightline_viz::DEFAULT_SERVER_MEMORY_LIMIT, requires = "serve_web")]
    server_memory_limit: String,
    /// Write the summary as JSON to this file.
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
    /// Override the scene's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scene's gaze method: constant, panning, look-ahead, optimised.
    #[arg(long)]
    method: Option<GazeMethod>,
    /// No progress bar and no summary line.
    #[arg(long)]
    quiet: bool,
}

/// Bad input: reported without a backtrace, exit status 2.
#[derive(Debug)]
struct UsageError(String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.downcast_ref::<UsageError>().is_some() { ExitCode::from(2) } else { ExitCode::FAILURE }
        }
    }
}

fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError(message.into()).into()
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let loaded = Scene::load(&args.scene).map_err(|err| usage(err.to_string()))?;
    let name = loaded.scene.name.clone();

    let rrd = if args.no_record {
        None
    } else {
        Some(args.rrd.clone().unwrap_or_else(|| PathBuf::from(format!("{name}.rrd"))))
    };
    for path in rrd.iter().chain(args.json.iter()) {
        sightline_viz::check_writable(path)
            .map_err(|err| usage(format!("{}: cannot write: {err}", path.display())))?;
    }
    if args.serve_web && !args.bind.is_loopback() {
        eprintln!(
            "warning: serving on {} makes the viewer reachable from other machines; the stream is not authenticated",
            args.bind
        );
    }
    if let Some(url) = &args.connect {
        warn_if_unreachable(url);
    }

    let sinks = Sinks {
        file: rrd.clone(),
        connect: args.connect.clone(),
        serve_web: args.serve_web.then(|| ServeWebOptions {
            bind: args.bind,
            grpc_port: args.grpc_port,
            web_port: args.web_port,
            memory_limit: args.server_memory_limit.clone(),
        }),
    };
    let mut recorder = if rrd.is_some() || args.connect.is_some() || args.serve_web {
        Some(Recorder::new(&name, &sinks).map_err(|err| usage(err.to_string()))?)
    } else {
        None
    };
    if let Some(server) = recorder.as_ref().and_then(Recorder::web_server) {
        eprintln!("Serving the web viewer: open {}", server.url());
    }

    let interrupt = Arc::new(AtomicBool::new(false));
    {
        let interrupt = interrupt.clone();
        ctrlc::set_handler(move || interrupt.store(true, Ordering::Relaxed))
            .context("installing the Ctrl-C handler")?;
    }

    let show_progress = !args.quiet && std::io::stderr().is_terminal();
    let bar = show_progress.then(|| {
        let bar = indicatif::ProgressBar::new(loaded.scene.max_ticks());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len} ticks ({eta})")
                .expect("the template is valid")
                .progress_chars("=> "),
        );
        bar.set_message(name.clone());
        bar
    });
    let mut progress = |tick: u64| {
        if let Some(bar) = &bar
            && tick.is_multiple_of(15)
        {
            bar.set_position(tick);
        }
    };

    let options = RunOptions { seed: args.seed, method: args.method };
    let summary = run_episode(&loaded, &options, recorder.as_mut(), &interrupt, &mut progress)?;
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    if let Some(recorder) = &recorder
        && let Err(err) = recorder.flush(std::time::Duration::from_secs(10))
    {
        // A viewer that went away must not cost the run; the file sink has been flushed regardless.
        eprintln!("warning: {err}");
    }

    if !args.quiet {
        println!("{}", summary.human());
        if let Some(path) = &rrd {
            println!("recording: {} (view with `rerun {}`)", path.display(), path.display());
        }
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&summary).context("serialising the summary")?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }

    if let Some(server) = recorder.as_mut().and_then(Recorder::take_web_server)
        && summary.outcome != Outcome::Interrupted
    {
        eprintln!("The run has ended; still serving {} — press Ctrl-C to stop.", server.url());
        while !interrupt.load(Ordering::Relaxed) {
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        drop(recorder);
        drop(server);
    }
    Ok(if summary.outcome == Outcome::Interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// A viewer that cannot be reached is worth a warning, not a failed run.
fn warn_if_unreachable(url: &str) {
    let address = url.split("://").nth(1).and_then(|rest| rest.split('/').next()).unwrap_or("");
    let reachable = address
        .parse::<std::net::SocketAddr>()
        .ok()
        .or_else(|| std::net::ToSocketAddrs::to_socket_addrs(address).ok().and_then(|mut a| a.next()))
        .is_some_and(|addr| {
            std::net::TcpStream::connect_timeout(&addr, std::time::Duration::from_millis(500)).is_ok()
        });
    if !reachable {
        eprintln!("warning: no viewer answers at {url}; the run goes on and the file recording is kept");
    }
}
