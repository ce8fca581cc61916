//! `bench`: the paper's benchmarks (2D, 3D, any folder of scenes), their
//! merging and their report. See the README's "Benchmarks" section.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Args, Parser, Subcommand};
use sightline_bench::{BenchError, Execution, Params2d, RunSettings, SCENES_3D, Shard};
use sightline_gaze::GazeMethod;

#[derive(Debug, Parser)]
#[command(name = "bench", about = "Sightline's benchmarks: the paper's 2D and 3D experiments")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The 2D benchmark: 1000 × 1000 cells, five rectangles, start/goal pairs.
    #[command(name = "2d")]
    TwoD {
        /// Environments (paper: 150).
        #[arg(long, default_value_t = 150)]
        envs: usize,
        /// Start/goal pairs per environment (paper: 20).
        #[arg(long, default_value_t = 20)]
        pairs: usize,
        /// The seed every environment and pair derives from.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The 3D benchmark: scenes/{free,one_obstacle,occluded,clutter,dynamic}.ron.
    #[command(name = "3d")]
    ThreeD {
        /// The folder holding the five scenes.
        #[arg(long, default_value = "scenes")]
        scenes_dir: PathBuf,
        #[command(flatten)]
        reps: Reps,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Every `*.ron` scene of DIR, run like the 3D benchmark.
    Scenes {
        dir: PathBuf,
        #[command(flatten)]
        reps: Reps,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Combines shard directories into one; rejects overlapping or inconsistent shards.
    Merge {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's tables (Markdown, also written as DIR/report.md) and plots (PNG, SVG).
    Report { dir: PathBuf },
}

#[derive(Debug, Args)]
struct Reps {
    /// Repetitions per scene and method; repetition r runs with seed `--seed` + r (paper: 10).
    #[arg(long, default_value_t = 10)]
    reps: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Comma-separated gaze methods (default: all four).
    #[arg(long, value_delimiter = ',', default_values_t = GazeMethod::ALL.map(|m| m.as_str().to_owned()))]
    methods: Vec<String>,
    /// Episodes run in parallel (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// The run directory (results.jsonl, config.json); rerun to resume.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the K-th of N disjoint slices of the task list.
    #[arg(long, default_value = "1/1")]
    shard: Shard,
    /// No progress bar (there is none anyway when stderr is not a terminal).
    #[arg(long)]
    no_progress: bool,
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(err) => {
            // Bad input is exit 2; what the machine failed at (I/O, the Ctrl-C handler) is 1.
            let bad_input = match err.downcast_ref::<BenchError>() {
                Some(BenchError::Io { .. } | BenchError::Run { .. }) | None => false,
                Some(BenchError::Scene(err)) => err.is_bad_input(),
                Some(_) => true,
            };
            // The whole chain: a scene error names the file, its source the field.
            eprintln!("bench: {err:#}");
            if bad_input { ExitCode::from(2) } else { ExitCode::FAILURE }
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::TwoD { envs, pairs, seed, run } => {
            let out = run.out.clone().unwrap_or_else(|| PathBuf::from("bench-results/2d"));
            let methods = methods(&run.methods)?;
            let settings = settings(&run, &out, &methods)?;
            install_interrupt()?;
            let done = sightline_bench::run_2d(&Params2d { envs, pairs, seed }, &settings, &INTERRUPTED)?;
            Ok(finish(&out, &done))
        }
        Command::ThreeD { scenes_dir, reps, run } => {
            let paths = SCENES_3D.iter().map(|s| scenes_dir.join(format!("{s}.ron"))).collect();
            run_scenes("3d", paths, &reps, &run, "bench-results/3d")
        }
        Command::Scenes { dir, reps, run } => {
            let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map_err(|err| BenchError::Invalid(format!("{}: {err}", dir.display())))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "ron"))
                .collect();
            paths.sort();
            if paths.is_empty() {
                return Err(BenchError::Invalid(format!("{}: no .ron scenes", dir.display())).into());
            }
            run_scenes("scenes", paths, &reps, &run, "bench-results/scenes")
        }
        Command::Merge { dirs, out } => {
            let n = sightline_bench::merge(&dirs, &out)?;
            eprintln!("merged {n} rows from {} directories into {}", dirs.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Report { dir } => {
            let rows = sightline_bench::read_rows(&dir)?;
            let (md, files) = sightline_bench::report::write_report(&dir, &rows)?;
            println!("{md}");
            for f in files {
                eprintln!("wrote {}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn methods(names: &[String]) -> Result<Vec<GazeMethod>, BenchError> {
    let mut methods = Vec::new();
    for name in names {
        let m: GazeMethod = name.trim().parse().map_err(BenchError::Invalid)?;
        if methods.contains(&m) {
            return Err(BenchError::Invalid(format!("--methods names `{m}` twice")));
        }
        methods.push(m);
    }
    if methods.is_empty() {
        return Err(BenchError::Invalid("--methods is empty".into()));
    }
    Ok(methods)
}

fn settings<'a>(
    run: &RunArgs,
    out: &'a Path,
    methods: &'a [GazeMethod],
) -> Result<RunSettings<'a>, BenchError> {
    let jobs = match run.jobs {
        Some(0) => return Err(BenchError::Invalid("--jobs must be at least 1".into())),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    Ok(RunSettings { out, methods, shard: run.shard, jobs, progress: !run.no_progress })
}

fn install_interrupt() -> anyhow::Result<()> {
    use anyhow::Context;
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")
}

fn finish(out: &Path, done: &Execution) -> ExitCode {
    eprintln!(
        "ran {} episodes, skipped {} already in {}, in {:.1} s",
        done.ran,
        done.skipped,
        out.display(),
        done.wall_time_s
    );
    if done.interrupted {
        eprintln!("interrupted: finished rows are kept; rerun the same command to resume");
        return ExitCode::from(130);
    }
    eprintln!("tables and plots: bench report {}", out.display());
    ExitCode::SUCCESS
}

fn run_scenes(
    benchmark: &str,
    paths: Vec<PathBuf>,
    reps: &Reps,
    run: &RunArgs,
    default_out: &str,
) -> anyhow::Result<ExitCode> {
    let out = run.out.clone().unwrap_or_else(|| PathBuf::from(default_out));
    let methods = methods(&run.methods)?;
    let settings = settings(run, &out, &methods)?;
    install_interrupt()?;
    let done = sightline_bench::run_scenes(benchmark, &paths, reps.reps, reps.seed, &settings, &INTERRUPTED)?;
    Ok(finish(&out, &done))
}
