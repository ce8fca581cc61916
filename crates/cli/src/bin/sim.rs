//! `sim`: run one scene, record it, print a summary; or show a recorded run.
//!
//! `sim SCENE [--serve-web]` runs a scene; `sim view FILE.rrd [--serve-web]`
//! shows a recording, in the native viewer or served to a browser.
//!
//! Exit status: 0 when the episode ran (whatever its outcome) or the viewer
//! was closed, 2 for bad input (scene, recording, paths, flags), 130 when
//! interrupted with Ctrl-C during a run.

use std::io::IsTerminal;
use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::Parser;
use sightline_gaze::GazeMethod;
use sightline_runner::{NoObserver, Outcome, RunOptions, run_episode};
use sightline_scene::{Scene, SceneError};
use sightline_viz::{EpisodeRecorder, Recorder, ServeWebOptions, Sinks};

/// Runs a Sightline scene: the robot drives to its goal in a simulated room
/// while the chosen gaze method points its head camera.
#[derive(Debug, Parser)]
#[command(name = "sim", version, args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: Args,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Shows a recorded run: in the native viewer (`rerun`, from `pip install rerun-sdk==0.36.3`),
    /// or, with --serve-web, served to a browser from this process (no display needed).
    View(ViewArgs),
}

#[derive(Debug, clap::Args)]
struct ViewArgs {
    /// The recording, e.g. occluded.rrd as written by `sim scenes/occluded.ron`.
    rrd: PathBuf,
    #[command(flatten)]
    web: WebArgs,
}

/// Serving rerun's web viewer from this process.
#[derive(Debug, clap::Args)]
struct WebArgs {
    /// Serve rerun's bundled web viewer from this process (works offline, no display needed) and keep
    /// serving until Ctrl-C; prints the URL to open.
    #[arg(long)]
    serve_web: bool,
    /// Address the web viewer and its gRPC stream bind to; anything but loopback exposes the
    /// (unauthenticated) stream to other machines.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1", requires = "serve_web")]
    bind: IpAddr,
    /// gRPC port of the served stream (default: a free port).
    #[arg(long, value_name = "PORT", requires = "serve_web")]
    grpc_port: Option<u16>,
    /// HTTP port of the served web viewer (default: a free port).
    #[arg(long, value_name = "PORT", requires = "serve_web")]
    web_port: Option<u16>,
    /// History the served stream keeps so that a browser opened late still sees everything; beyond
    /// it the oldest messages are dropped, so memory stays bounded on long runs (e.g. 512MiB,
    /// 25% of RAM, unlimited).
    #[arg(long, value_name = "SIZE", default_value = sightline_viz::DEFAULT_SERVER_MEMORY_LIMIT, requires = "serve_web")]
    server_memory_limit: String,
}

impl WebArgs {
    /// The serving options, after warning about a bind address other machines can reach.
    fn options(&self) -> Option<ServeWebOptions> {
        if !self.serve_web {
            return None;
        }
        if !self.bind.is_loopback() {
            eprintln!(
                "warning: serving on {} makes the viewer reachable from other machines; the stream is not authenticated",
                self.bind
            );
            if self.bind.is_unspecified() {
                eprintln!(
                    "warning: from another machine, open the URL below with this machine's address in place of \
                     127.0.0.1 (in both places)"
                );
            }
        }
        Some(ServeWebOptions {
            bind: self.bind,
            grpc_port: self.grpc_port,
            web_port: self.web_port,
            memory_limit: self.server_memory_limit.clone(),
        })
    }
}

/// `sim SCENE`: run one scene.
#[derive(Debug, clap::Args)]
struct Args {
    /// The scene file (RON), e.g. scenes/occluded.ron.
    #[arg(required = true)]
    scene: Option<PathBuf>,
    /// Where to write the recording; default `<scene name>.rrd` in the current folder.
    #[arg(long, value_name = "PATH", conflicts_with = "no_record")]
    rrd: Option<PathBuf>,
    /// Write no .rrd file.
    #[arg(long)]
    no_record: bool,
    /// Stream to a running rerun viewer (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    connect: Option<String>,
    #[command(flatten)]
    web: WebArgs,
    /// Write the summary as JSON to this file.
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
    /// Override the scene's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scene's gaze method: constant, panning, look-ahead, optimised (the paper's),
    /// or horizon, predictive, horizon-predictive.
    #[arg(long)]
    method: Option<GazeMethod>,
    /// No progress bar and no summary line.
    #[arg(long)]
    quiet: bool,
}

/// Bad input other than a scene's: reported without a backtrace, exit status 2.
#[derive(Debug)]
struct UsageError(String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::View(args)) => view(&args),
        None => run(cli.run),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            let bad_input = err.downcast_ref::<UsageError>().is_some()
                || err.downcast_ref::<SceneError>().is_some_and(SceneError::is_bad_input);
            if bad_input { ExitCode::from(2) } else { ExitCode::FAILURE }
        }
    }
}

fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError(message.into()).into()
}

/// Sets a flag on Ctrl-C instead of dying, so that sinks are flushed and servers shut down cleanly.
fn interrupt_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    Ok(interrupt)
}

fn wait_for_interrupt(interrupt: &AtomicBool) {
    while !interrupt.load(Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let scene = args.scene.as_deref().ok_or_else(|| usage("no scene file given"))?;
    let loaded = Scene::load(scene)?;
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
    let serve_web = args.web.options();
    if let Some(url) = &args.connect {
        warn_if_unreachable(url);
    }

    let sinks = Sinks { file: rrd.clone(), connect: args.connect.clone(), serve_web };
    let mut recorder = if rrd.is_some() || args.connect.is_some() || sinks.serve_web.is_some() {
        Some(Recorder::new(&name, &sinks).map_err(|err| usage(err.to_string()))?)
    } else {
        None
    };
    if let Some(server) = recorder.as_ref().and_then(Recorder::web_server) {
        eprintln!("Serving the web viewer: open {}", server.url());
    }

    let interrupt = interrupt_flag()?;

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
    let summary = match recorder.as_mut() {
        Some(rec) => {
            let (image_every, tick_hz) = (loaded.scene.sensor.record_every, loaded.scene.tick_hz);
            let mut observer = EpisodeRecorder::new(rec, image_every, tick_hz);
            run_episode(&loaded, &options, &mut observer, &interrupt, &mut progress)?
        }
        None => run_episode(&loaded, &options, &mut NoObserver, &interrupt, &mut progress)?,
    };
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
        wait_for_interrupt(&interrupt);
        drop(recorder);
        drop(server);
    }
    Ok(if summary.outcome == Outcome::Interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// `sim view FILE.rrd [--serve-web]`.
fn view(args: &ViewArgs) -> anyhow::Result<ExitCode> {
    // Decode the whole file first: a missing or corrupt recording is reported before anything starts.
    let recording = sightline_viz::read_recording(&args.rrd).map_err(|err| usage(err.to_string()))?;
    if let Some(reason) = recording.truncated() {
        eprintln!(
            "warning: {} is cut short after {} messages ({reason}); showing what could be read",
            args.rrd.display(),
            recording.num_messages()
        );
    }
    let Some(options) = args.web.options() else {
        return native_viewer(&args.rrd);
    };
    if let Some(limit) = options.history_limit_bytes().map_err(|err| usage(err.to_string()))?
        && recording.size_bytes() > limit
    {
        eprintln!(
            "warning: the recording ({} bytes) is larger than the served history ({}): a browser will miss its \
             beginning; raise --server-memory-limit",
            recording.size_bytes(),
            options.memory_limit
        );
    }
    let interrupt = interrupt_flag()?;
    let messages = recording.num_messages();
    let apps = recording.application_ids().join(", ");
    let served = sightline_viz::serve_recording(recording, &options).map_err(|err| usage(err.to_string()))?;
    eprintln!("Serving the web viewer: open {}", served.web_server().url());
    eprintln!(
        "Serving {} ({messages} messages, application `{apps}`) — press Ctrl-C to stop.",
        args.rrd.display()
    );
    wait_for_interrupt(&interrupt);
    drop(served);
    Ok(ExitCode::SUCCESS)
}

/// Opens the recording in rerun's native viewer, if it is installed.
fn native_viewer(rrd: &Path) -> anyhow::Result<ExitCode> {
    match std::process::Command::new("rerun").arg(rrd).status() {
        Ok(status) if status.success() => Ok(ExitCode::SUCCESS),
        Ok(status) => {
            let code = status.code().and_then(|code| u8::try_from(code).ok()).filter(|&code| code != 0);
            eprintln!("error: the rerun viewer exited with {status}");
            Ok(code.map_or(ExitCode::FAILURE, ExitCode::from))
        }
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Err(anyhow::anyhow!(
            "the native viewer `rerun` is not on PATH: install it with `pip install rerun-sdk==0.36.3`, or serve \
             the recording to a browser with `sim view {} --serve-web`",
            rrd.display()
        )),
        Err(err) => Err(anyhow::anyhow!("cannot start the native viewer `rerun`: {err}")),
    }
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
        eprintln!("warning: no viewer answers at {url} yet; the run goes on and the file recording is kept");
    }
}
