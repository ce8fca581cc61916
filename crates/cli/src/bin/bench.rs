//! `bench`: the paper's benchmarks (2D, 3D, any folder of scenes), the
//! randomized dynamic benchmark, their merging and their report. See the
//! README's "Benchmarks" section.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Args, Parser, Subcommand};
use sightline_bench::{
    BenchError, Execution, Head2d, Params2d, ParamsDynamic, RunSettings, SCENES_3D, Shard, Span, sensitivity,
};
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
        head: HeadArgs,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The 2D sensitivity grid: Panning and optimised on the first 2D tasks for
    /// every Panning rate × camera range; one `bench 2d` run per cell, then the
    /// table of optimised ÷ Panning coverage (also DIR/report.md, and in
    /// `bench report` of the 2D run when DIR is its `sensitivity` folder).
    Sensitivity {
        /// Environments (15 × 20 pairs: the first 300 tasks of `bench 2d`).
        #[arg(long, default_value_t = sensitivity::ENVS)]
        envs: usize,
        #[arg(long, default_value_t = sensitivity::PAIRS)]
        pairs: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Panning rates (rad/s), comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = sensitivity::PAN_RATES)]
        pan_rates: Vec<f64>,
        /// Camera ranges (cells), comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = sensitivity::RANGES_CELLS)]
        ranges: Vec<f64>,
        /// Every head's pan speed limit (rad/s; the HSR's head_pan_joint).
        #[arg(long, value_name = "RAD_S", default_value_t = H.head_speed)]
        head_speed: f64,
        /// The exploration reward's age clip (gaze max_age, sensor updates).
        #[arg(long, value_name = "UPDATES", default_value_t = H.max_age)]
        max_age: u32,
        /// Episodes run in parallel (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// The grid's folder, one run directory per cell; rerun to resume.
        #[arg(long, default_value = "bench-results/2d/sensitivity")]
        out: PathBuf,
        #[arg(long)]
        no_progress: bool,
    },
    /// The 3D benchmark: scenes/{free,one_obstacle,occluded,clutter,dynamic,overhang,pick}.ron.
    #[command(name = "3d")]
    ThreeD {
        /// The folder holding the seven scenes.
        #[arg(long, default_value = "scenes")]
        scenes_dir: PathBuf,
        #[command(flatten)]
        reps: Reps,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Generated tasks in the reference room: static obstacles and movers crossing the route.
    Dynamic {
        // Boxed: the ranges make this variant much larger than the others.
        #[command(flatten)]
        params: Box<DynamicArgs>,
        /// Write task K as the scene DIR/dynamic_000K.ron (K in four digits; for `sim` and `bench scenes`) instead of running.
        #[arg(long, num_args = 2, value_names = ["K", "DIR"])]
        export: Option<Vec<String>>,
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
    /// Combines shard directories, or runs of the same parameters with other methods, into one; rejects overlaps.
    Merge {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Comma-separated gaze methods to keep (default: every input's).
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
    },
    /// The paper's tables (Markdown, also written as DIR/report.md) and plots (PNG, SVG).
    Report { dir: PathBuf },
    /// One benchmark's runs at different settings (e.g. `--gaze-period`), per method, paired by task against the first directory's setting (Markdown on stdout); directories of one setting are pooled.
    Compare {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Comma-separated gaze methods to compare (default: every method in the directories).
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
    },
}

/// The 2D head and camera, written to config.json (defaults: the HSR and the paper).
#[derive(Debug, Args)]
struct HeadArgs {
    /// Panning's sweep rate (rad/s).
    #[arg(long, value_name = "RAD_S", default_value_t = H.pan_rate)]
    pan_rate: f64,
    /// Every head's pan speed limit (rad/s; the HSR's head_pan_joint).
    #[arg(long, value_name = "RAD_S", default_value_t = H.head_speed)]
    head_speed: f64,
    /// The camera's range and the gaze frustum's (cells).
    #[arg(long, value_name = "CELLS", default_value_t = H.range_cells)]
    range_cells: f64,
    /// The exploration reward's age clip (gaze max_age, sensor updates; the
    /// age-at-occupancy histogram is clipped at 100 whatever this is).
    #[arg(long, value_name = "UPDATES", default_value_t = H.max_age)]
    max_age: u32,
}

const H: Head2d = Head2d::DEFAULT;

impl HeadArgs {
    fn head(&self) -> Head2d {
        Head2d {
            pan_rate: self.pan_rate,
            head_speed: self.head_speed,
            range_cells: self.range_cells,
            max_age: self.max_age,
        }
    }
}

/// The dynamic benchmark's tasks: their number, seed and the ranges they are
/// drawn from (`MIN..MAX`, or one value), all written to config.json.
#[derive(Debug, Args)]
struct DynamicArgs {
    /// Tasks, each a distinct geometry; fewer tasks are a prefix of more.
    #[arg(long, default_value_t = D.tasks)]
    tasks: usize,
    /// The seed every task derives from.
    #[arg(long, default_value_t = D.seed)]
    seed: u64,
    /// Shortest start-to-goal distance (m).
    #[arg(long, value_name = "M", default_value_t = D.min_start_goal_m)]
    min_start_goal: f64,
    /// Static boxes and cylinders per task.
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.statics)]
    statics: Span<usize>,
    /// Their widths (each side of a box, a cylinder's diameter; m).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.static_width_m)]
    static_width: Span<f64>,
    /// Their heights (m): the low ones are under a level head's view.
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.static_height_m)]
    static_height: Span<f64>,
    /// Moving obstacles per task (at least 1).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.movers)]
    movers: Span<usize>,
    /// Their widths (m).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.mover_width_m)]
    mover_width: Span<f64>,
    /// Their heights (m).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.mover_height_m)]
    mover_height: Span<f64>,
    /// Where a mover crosses the straight start-to-goal line: metres from the start.
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.crossing_m)]
    crossing: Span<f64>,
    /// Mover speed (m/s).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.mover_speed)]
    mover_speed: Span<f64>,
    /// Angle between a mover's crossing direction and the route (degrees; below 90: from behind).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.crossing_angle_deg)]
    crossing_angle: Span<f64>,
    /// A mover's path length up to the crossing (m).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.approach_m)]
    approach: Span<f64>,
    /// Share of movers whose approach has two segments.
    #[arg(long, value_name = "SHARE", default_value_t = D.two_segment_share)]
    two_segment_share: f64,
    /// The turn between the two segments (degrees).
    #[arg(long, value_name = "MIN..MAX", default_value_t = D.bend_deg)]
    bend: Span<f64>,
    /// A mover reaches the crossing within ± this many seconds of a robot at the planner's horizon speed.
    #[arg(long, value_name = "S", default_value_t = D.timing_s)]
    timing: f64,
    /// Share of tasks whose first mover stops on the line.
    #[arg(long, value_name = "SHARE", default_value_t = D.stop_share)]
    stop_share: f64,
    /// Obstacles keep the robot's footprint plus this off the start and goal (m).
    #[arg(long, value_name = "M", default_value_t = D.clearance_m)]
    clearance: f64,
    /// Episode time limit (s).
    #[arg(long, value_name = "S", default_value_t = D.time_limit_s)]
    time_limit: f64,
    /// Seconds between gaze decisions, every method (gaze.period_s).
    #[arg(long, value_name = "S", default_value_t = D.gaze_period_s)]
    gaze_period: f64,
}

const D: ParamsDynamic = ParamsDynamic::DEFAULT;

impl DynamicArgs {
    fn params(&self) -> ParamsDynamic {
        ParamsDynamic {
            tasks: self.tasks,
            seed: self.seed,
            min_start_goal_m: self.min_start_goal,
            statics: self.statics,
            static_width_m: self.static_width,
            static_height_m: self.static_height,
            movers: self.movers,
            mover_width_m: self.mover_width,
            mover_height_m: self.mover_height,
            crossing_m: self.crossing,
            mover_speed: self.mover_speed,
            crossing_angle_deg: self.crossing_angle,
            approach_m: self.approach,
            two_segment_share: self.two_segment_share,
            bend_deg: self.bend,
            timing_s: self.timing,
            stop_share: self.stop_share,
            clearance_m: self.clearance,
            time_limit_s: self.time_limit,
            gaze_period_s: self.gaze_period,
        }
    }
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
    /// Comma-separated gaze methods (default: the paper's four).
    #[arg(long, value_delimiter = ',', default_values_t = GazeMethod::PAPER.map(|m| m.as_str().to_owned()))]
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
        Command::TwoD { envs, pairs, seed, head, run } => {
            let out = run.out.clone().unwrap_or_else(|| PathBuf::from("bench-results/2d"));
            let methods = methods(&run.methods)?;
            let settings = settings(&run, &out, &methods)?;
            install_interrupt()?;
            let params = Params2d { envs, pairs, seed, head: head.head() };
            let done = sightline_bench::run_2d(&params, &settings, &INTERRUPTED)?;
            Ok(finish(&out, &done))
        }
        Command::Sensitivity {
            envs,
            pairs,
            seed,
            pan_rates,
            ranges,
            head_speed,
            max_age,
            jobs,
            out,
            no_progress,
        } => {
            let base =
                Params2d { envs, pairs, seed, head: Head2d { head_speed, max_age, ..Head2d::DEFAULT } };
            let grid = sensitivity::Grid { base, pan_rates, ranges_cells: ranges };
            let settings = RunSettings {
                out: &out,
                methods: &sensitivity::METHODS,
                shard: Shard::WHOLE,
                jobs: jobs_or_cores(jobs)?,
                progress: !no_progress,
            };
            install_interrupt()?;
            let (done, table) = sensitivity::run(&grid, &settings, &INTERRUPTED)?;
            println!("{table}");
            Ok(finish_with(
                &out,
                &done,
                &format!("table: {} (rerun to recompute)", out.join("report.md").display()),
            ))
        }
        Command::Dynamic { params, export, run } => {
            let params = params.params();
            if let Some(export) = export {
                let [k, dir] = &export[..] else { unreachable!("clap takes exactly two values") };
                let k: usize = k.parse().map_err(|_| {
                    BenchError::Invalid(format!("--export: task index `{k}` is not a number"))
                })?;
                let path = sightline_bench::dynamic::export(&params, k, Path::new(dir))?;
                eprintln!("wrote {}", path.display());
                return Ok(ExitCode::SUCCESS);
            }
            let out = run.out.clone().unwrap_or_else(|| PathBuf::from("bench-results/dynamic"));
            let methods = methods(&run.methods)?;
            let settings = settings(&run, &out, &methods)?;
            install_interrupt()?;
            let done = sightline_bench::run_dynamic(&params, &settings, &INTERRUPTED)?;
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
        Command::Merge { dirs, out, methods: only } => {
            let only = only.as_deref().map(methods).transpose()?;
            let n = sightline_bench::merge(&dirs, &out, only.as_deref())?;
            eprintln!("merged {n} rows from {} directories into {}", dirs.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Compare { dirs, methods: only } => {
            let only = only.as_deref().map(methods).transpose()?;
            let settings = sightline_bench::compare::load(&dirs, only.as_deref())?;
            let comparisons = sightline_bench::compare::compare(&settings);
            println!("{}", sightline_bench::compare::markdown(&settings, &comparisons));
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
    Ok(RunSettings {
        out,
        methods,
        shard: run.shard,
        jobs: jobs_or_cores(run.jobs)?,
        progress: !run.no_progress,
    })
}

fn jobs_or_cores(jobs: Option<usize>) -> Result<usize, BenchError> {
    match jobs {
        Some(0) => Err(BenchError::Invalid("--jobs must be at least 1".into())),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

fn install_interrupt() -> anyhow::Result<()> {
    use anyhow::Context;
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")
}

fn finish(out: &Path, done: &Execution) -> ExitCode {
    finish_with(out, done, &format!("tables and plots: bench report {}", out.display()))
}

fn finish_with(out: &Path, done: &Execution, next: &str) -> ExitCode {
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
    eprintln!("{next}");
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
