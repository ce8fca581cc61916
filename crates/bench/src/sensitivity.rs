//! The 2D sensitivity grid: how much of the optimised head's coverage lead
//! over Panning depends on Panning's rate and the camera's range.
//!
//! Every cell of the grid is an ordinary `bench 2d` run of Panning and
//! optimised on the same first tasks (environment-major, so 15 environments
//! × 20 pairs are the benchmark's first 300 tasks) with one pan rate and one
//! range, in its own run directory (`pan_rate_R-range_C`, resumable like any
//! run). The table reads the cells back from their `config.json` and rows,
//! through the report's own [`compute`]: optimised ÷ Panning mean coverage
//! over the tasks both succeeded on.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use sightline_gaze::GazeMethod;

use crate::report::{GroupStats, MethodStats, compute};
use crate::results::{BenchError, read_config, read_rows};
use crate::tasks::Execution;
use crate::two_d::Params2d;
use crate::{RunSettings, run_2d};

/// The two methods each cell compares.
pub const METHODS: [GazeMethod; 2] = [GazeMethod::Panning, GazeMethod::Optimised];

/// The grid: the tasks and the head every cell shares, and the values of the two knobs.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub base: Params2d,
    pub pan_rates: Vec<f64>,
    pub ranges_cells: Vec<f64>,
}

/// The default grid (issue 15): the first 300 tasks, 15 environments × 20
/// pairs, for Panning rate {0.55, 1.1} rad/s × range {70, 200} cells.
pub const ENVS: usize = 15;
pub const PAIRS: usize = 20;
pub const PAN_RATES: [f64; 2] = [0.55, 1.1];
pub const RANGES_CELLS: [f64; 2] = [70.0, 200.0];

impl Grid {
    /// Every cell's parameters, pan rate outermost.
    pub fn cells(&self) -> Vec<Params2d> {
        let mut cells = Vec::new();
        for &pan_rate in &self.pan_rates {
            for &range_cells in &self.ranges_cells {
                cells.push(Params2d {
                    head: crate::Head2d { pan_rate, range_cells, ..self.base.head },
                    ..self.base
                });
            }
        }
        cells
    }

    /// At least one value of each knob, no value twice, and every cell valid.
    pub fn validate(&self) -> Result<(), BenchError> {
        for (flag, values) in [("pan-rates", &self.pan_rates), ("ranges", &self.ranges_cells)] {
            if values.is_empty() {
                return Err(BenchError::Invalid(format!("--{flag}: at least one value")));
            }
            if let Some(v) = values.iter().enumerate().find_map(|(i, v)| values[..i].contains(v).then_some(v))
            {
                return Err(BenchError::Invalid(format!("--{flag}: {v} appears twice")));
            }
        }
        self.cells().iter().try_for_each(Params2d::validate)
    }
}

/// The run directory of one cell inside `out`.
pub fn cell_dir(out: &Path, params: &Params2d) -> PathBuf {
    out.join(format!("pan_rate_{}-range_{}", params.head.pan_rate, params.head.range_cells))
}

/// Runs (or resumes) every cell into `settings.out`, Panning and optimised
/// only (`settings.methods` is ignored), then writes the table to
/// `settings.out/report.md`. Returns the summed execution and the table.
pub fn run(
    grid: &Grid,
    settings: &RunSettings,
    interrupt: &AtomicBool,
) -> Result<(Execution, String), BenchError> {
    grid.validate()?;
    let mut total = Execution { ran: 0, skipped: 0, wall_time_s: 0.0, interrupted: false };
    for cell in grid.cells() {
        let out = cell_dir(settings.out, &cell);
        let cell_settings = RunSettings { out: &out, methods: &METHODS, ..settings.clone() };
        let done = run_2d(&cell, &cell_settings, interrupt)?;
        total.ran += done.ran;
        total.skipped += done.skipped;
        total.wall_time_s += done.wall_time_s;
        if done.interrupted || interrupt.load(Ordering::SeqCst) {
            total.interrupted = true;
            return Ok((total, String::new()));
        }
    }
    let md = table(settings.out)?.expect("every cell was just run");
    let path = settings.out.join("report.md");
    std::fs::write(&path, &md).map_err(|err| BenchError::io(&path, err))?;
    Ok((total, md))
}

/// One cell read back: its knobs and its 2D group.
#[derive(Debug, Clone)]
pub struct Cell {
    pub pan_rate: f64,
    pub range_cells: f64,
    pub head_speed: f64,
    pub group: GroupStats,
}

impl Cell {
    /// Optimised ÷ Panning mean coverage on the tasks both succeeded on:
    /// the paper's figure and the seen-by-a-ray figure.
    pub fn ratios(&self) -> (Option<f64>, Option<f64>) {
        let g = &self.group;
        (
            g.optimised_over(GazeMethod::Panning, |s| s.mean_coverage_all_succeeded),
            g.optimised_over(GazeMethod::Panning, |s| s.mean_seen_coverage_all_succeeded),
        )
    }
}

/// Every cell under `dir` (subdirectories holding a 2D run), sorted by pan
/// rate then range; empty when there are none.
pub fn read_cells(dir: &Path) -> Result<Vec<Cell>, BenchError> {
    let entries = std::fs::read_dir(dir).map_err(|err| BenchError::io(dir, err))?;
    let mut cells = Vec::new();
    for entry in entries {
        let path = entry.map_err(|err| BenchError::io(dir, err))?.path();
        if !path.is_dir() {
            continue;
        }
        let Some(config) = read_config(&path)? else { continue };
        if config.benchmark != "2d" {
            continue;
        }
        let knob = |name: &str| {
            config.params[name].as_f64().ok_or_else(|| {
                BenchError::Invalid(format!("{}: config.json has no `{name}`", path.display()))
            })
        };
        let (pan_rate, range_cells, head_speed) =
            (knob("pan_rate")?, knob("range_cells")?, knob("head_speed")?);
        let rows = read_rows(&path)?;
        let Some(group) = compute(&rows).into_iter().find(|g| g.scene == "2d") else { continue };
        cells.push(Cell { pan_rate, range_cells, head_speed, group });
    }
    cells.sort_by(|a, b| a.pan_rate.total_cmp(&b.pan_rate).then(a.range_cells.total_cmp(&b.range_cells)));
    Ok(cells)
}

/// The sensitivity section (Markdown) of the cells under `dir`; `None` when there are none.
pub fn table(dir: &Path) -> Result<Option<String>, BenchError> {
    let cells = read_cells(dir)?;
    if cells.is_empty() {
        return Ok(None);
    }
    let knob = |f: fn(&Cell) -> f64| {
        let mut values: Vec<f64> = cells.iter().map(f).collect();
        values.sort_by(f64::total_cmp);
        values.dedup();
        values
    };
    let (rates, ranges) = (knob(|c| c.pan_rate), knob(|c| c.range_cells));
    let at = |rate: f64, range: f64| cells.iter().find(|c| c.pan_rate == rate && c.range_cells == range);
    let fmt = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.2}×"));

    let mut md = String::new();
    let _ = writeln!(md, "\n### Sensitivity: optimised ÷ Panning coverage (2D)\n");
    let _ = writeln!(
        md,
        "Each cell is a 2D run of Panning and optimised on the same tasks with one Panning rate and one camera \
         range (the gaze frustum's range with it); the ratio is of mean coverage over the tasks both succeeded \
         on, the paper's figure and, after the slash, the cells seen by a ray. Every head turns at most \
         {} rad/s, so a pan rate above that is capped by the joint.\n",
        cells[0].head_speed
    );
    let _ = write!(md, "| Panning rate (rad/s) |");
    for r in &ranges {
        let _ = write!(md, " range {r} cells |");
    }
    let _ = write!(md, "\n|---|");
    for _ in &ranges {
        let _ = write!(md, "---|");
    }
    md.push('\n');
    for &rate in &rates {
        let _ = write!(md, "| {rate} |");
        for &range in &ranges {
            let text = at(rate, range).map_or("not run".into(), |c| {
                let (paper, seen) = c.ratios();
                format!("{} / {}", fmt(paper), fmt(seen))
            });
            let _ = write!(md, " {text} |");
        }
        md.push('\n');
    }
    let _ = writeln!(
        md,
        "\n| pan rate | range | tasks | both succeeded | Panning success | optimised success | Panning coverage | optimised coverage |\n|---|---|---|---|---|---|---|---|"
    );
    let pct = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.2} %"));
    for c in &cells {
        let (Some(p), Some(o)) = (c.group.method(GazeMethod::Panning), c.group.method(GazeMethod::Optimised))
        else {
            continue;
        };
        let rate = |m: &MethodStats| format!("{}/{}", m.successes, m.episodes);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            c.pan_rate,
            c.range_cells,
            c.group.instances,
            c.group.all_succeeded,
            rate(p),
            rate(o),
            pct(p.mean_coverage_all_succeeded),
            pct(o.mean_coverage_all_succeeded)
        );
    }
    Ok(Some(md))
}
