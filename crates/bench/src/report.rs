//! The paper's tables and plots, computed from result rows.
//!
//! Rows are grouped by `scene` (the 3D scene, or `2d`); within a group a task
//! instance is a `(task, seed)`: a 2D task, or one repetition of a 3D scene.
//! - **success rate**: per method, over every instance, and over the
//!   *solvable* instances (at least one method succeeded; the paper kept only
//!   those in 2D);
//! - **coverage**: mean coverage over the instances where every method
//!   succeeded, and `optimised`'s mean over each baseline's;
//! - **rank first**: over solvable instances run with every method, methods
//!   ordered by success, then coverage; the share of instances where a method
//!   is first (ties count for each method tied first);
//! - **age at occupancy**: the summed histograms per method over the solvable
//!   instances (the paper's Fig. 7).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use sightline_gaze::GazeMethod;

use crate::results::{BenchError, Row};

/// The age histogram's clip (its last bin), as a bin count.
const AGE_CLIP: usize = sightline_runner::AGE_CLIP as usize;

/// One method's numbers in one group.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodStats {
    pub method: GazeMethod,
    pub episodes: usize,
    pub successes: usize,
    pub solvable_episodes: usize,
    pub solvable_successes: usize,
    /// Mean coverage (%) over the instances where every method succeeded.
    pub mean_coverage_all_succeeded: Option<f64>,
    /// 2D: mean over the same instances of coverage ÷ the cells within camera
    /// range of the method's own path (how much of what its path allowed it saw).
    pub mean_share_of_bound: Option<f64>,
    /// Share of solvable, complete instances where this method ranks first.
    pub rank_first: Option<f64>,
    /// Summed age-at-occupancy histogram over solvable instances.
    pub ages: Vec<u64>,
    /// Median over episodes of each stage's per-episode median (ms).
    pub stage_median_ms: BTreeMap<String, f64>,
}

impl MethodStats {
    pub fn success_rate(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.successes as f64 / self.episodes as f64)
    }

    pub fn solvable_success_rate(&self) -> Option<f64> {
        (self.solvable_episodes > 0).then(|| self.solvable_successes as f64 / self.solvable_episodes as f64)
    }

    /// Mean age at occupancy (ages ≥ the clip count as the clip).
    pub fn mean_age(&self) -> Option<f64> {
        let total: u64 = self.ages.iter().sum();
        (total > 0).then(|| {
            self.ages.iter().enumerate().map(|(a, &n)| a as f64 * n as f64).sum::<f64>() / total as f64
        })
    }
}

/// One group's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupStats {
    pub scene: String,
    pub instances: usize,
    pub solvable: usize,
    /// Instances where every method succeeded.
    pub all_succeeded: usize,
    /// Solvable instances run with every method (the rank's denominator).
    pub ranked: usize,
    pub methods: Vec<MethodStats>,
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}

/// The report's numbers, one entry per group in name order (`2d` first).
pub fn compute(rows: &[Row]) -> Vec<GroupStats> {
    let mut groups: BTreeMap<&str, Vec<&Row>> = BTreeMap::new();
    for row in rows {
        groups.entry(&row.scene).or_default().push(row);
    }
    groups.into_iter().map(|(scene, rows)| group(scene, &rows)).collect()
}

fn group(scene: &str, rows: &[&Row]) -> GroupStats {
    let methods: Vec<GazeMethod> =
        GazeMethod::ALL.into_iter().filter(|m| rows.iter().any(|r| r.method == *m)).collect();
    let mut instances: BTreeMap<(&str, u64), BTreeMap<usize, &Row>> = BTreeMap::new();
    for row in rows {
        let m = methods.iter().position(|m| *m == row.method).expect("listed above");
        instances.entry((&row.task, row.seed)).or_default().insert(m, row);
    }
    let solvable = |inst: &BTreeMap<usize, &Row>| inst.values().any(|r| r.success);
    let complete = |inst: &BTreeMap<usize, &Row>| inst.len() == methods.len();
    let all_succeeded: Vec<_> =
        instances.values().filter(|i| complete(i) && i.values().all(|r| r.success)).collect();
    let ranked: Vec<_> = instances.values().filter(|i| complete(i) && solvable(i)).collect();

    let mut stats: Vec<MethodStats> = methods
        .iter()
        .map(|&method| MethodStats {
            method,
            episodes: 0,
            successes: 0,
            solvable_episodes: 0,
            solvable_successes: 0,
            mean_coverage_all_succeeded: None,
            mean_share_of_bound: None,
            rank_first: None,
            ages: vec![0; AGE_CLIP + 1],
            stage_median_ms: BTreeMap::new(),
        })
        .collect();
    let mut stage_samples: Vec<BTreeMap<String, Vec<f64>>> = vec![BTreeMap::new(); methods.len()];
    for inst in instances.values() {
        let is_solvable = solvable(inst);
        for (&m, row) in inst {
            let s = &mut stats[m];
            s.episodes += 1;
            s.successes += row.success as usize;
            for (stage, t) in &row.timings_ms {
                stage_samples[m].entry(stage.clone()).or_default().push(t.median);
            }
            if is_solvable {
                s.solvable_episodes += 1;
                s.solvable_successes += row.success as usize;
                for (bin, &n) in s.ages.iter_mut().zip(&row.age_at_occupancy) {
                    *bin += n;
                }
            }
        }
    }
    for (m, s) in stats.iter_mut().enumerate() {
        if !all_succeeded.is_empty() {
            s.mean_coverage_all_succeeded = Some(
                all_succeeded.iter().map(|i| i[&m].coverage_percent).sum::<f64>()
                    / all_succeeded.len() as f64,
            );
        }
        let shares: Option<Vec<f64>> = all_succeeded
            .iter()
            .map(|i| i[&m].coverage_bound_percent.filter(|&b| b > 0.0).map(|b| i[&m].coverage_percent / b))
            .collect();
        s.mean_share_of_bound =
            shares.filter(|v| !v.is_empty()).map(|v| v.iter().sum::<f64>() / v.len() as f64);
        s.stage_median_ms = stage_samples[m]
            .iter_mut()
            .filter_map(|(stage, v)| median(v).map(|x| (stage.clone(), x)))
            .collect();
    }
    if !ranked.is_empty() {
        let mut firsts = vec![0usize; methods.len()];
        for inst in &ranked {
            let score = |r: &Row| (r.success, r.coverage_percent);
            let best = inst
                .values()
                .map(|r| score(r))
                .max_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)))
                .expect("a complete instance has rows");
            for (&m, row) in inst.iter() {
                firsts[m] += (score(row) == best) as usize;
            }
        }
        for (s, n) in stats.iter_mut().zip(firsts) {
            s.rank_first = Some(n as f64 / ranked.len() as f64);
        }
    }
    GroupStats {
        scene: scene.to_owned(),
        instances: instances.len(),
        solvable: instances.values().filter(|i| solvable(i)).count(),
        all_succeeded: all_succeeded.len(),
        ranked: ranked.len(),
        methods: stats,
    }
}

/// One of the paper's qualitative results, checked on a run.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetCheck {
    pub target: String,
    pub measured: String,
    pub holds: bool,
}

/// The targets, from the paper's results: in 2D `optimised` succeeds
/// at least as often as every baseline, covers ≥ 1.5× the best baseline and
/// ranks first on ≥ 90 % of tasks; on every 3D scene it has the highest
/// success rate, on `dynamic` it always succeeds, and on the static scenes it
/// covers ≥ 2× each baseline. Groups without `optimised` are skipped.
pub fn targets(groups: &[GroupStats]) -> Vec<TargetCheck> {
    let mut checks = Vec::new();
    for g in groups {
        let Some(opt) = g.methods.iter().find(|s| s.method == GazeMethod::Optimised) else {
            continue;
        };
        let baselines: Vec<&MethodStats> = g.methods.iter().filter(|s| s.method != opt.method).collect();
        let two_d = g.scene == "2d";
        // Success: over solvable tasks in 2D (the paper's filter), over every episode in 3D.
        let rate = |s: &MethodStats| if two_d { s.solvable_success_rate() } else { s.success_rate() };
        let best = baselines
            .iter()
            .filter_map(|s| rate(s).map(|r| (r, s.method)))
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let (Some(o), Some((b, method))) = (rate(opt), best) {
            checks.push(TargetCheck {
                target: format!("{}: optimised success ≥ every baseline's", g.scene),
                measured: format!("{} vs {} ({method})", pct(Some(o)), pct(Some(b))),
                holds: o >= b,
            });
        }
        if g.scene == "dynamic" {
            checks.push(TargetCheck {
                target: "dynamic: optimised succeeds on every repetition".into(),
                measured: format!("{}/{}", opt.successes, opt.episodes),
                holds: opt.episodes > 0 && opt.successes == opt.episodes,
            });
            continue;
        }
        let factor = if two_d { 1.5 } else { 2.0 };
        if let Some(o) = opt.mean_coverage_all_succeeded {
            let covered: Vec<(f64, GazeMethod)> = baselines
                .iter()
                .filter_map(|s| s.mean_coverage_all_succeeded.map(|c| (c, s.method)))
                .collect();
            if let Some(&(c, method)) = covered.iter().max_by(|a, b| a.0.total_cmp(&b.0)) {
                let ratio = if c > 0.0 { o / c } else { f64::INFINITY };
                checks.push(TargetCheck {
                    target: format!(
                        "{}: optimised coverage ≥ {factor}× {}",
                        g.scene,
                        if two_d { "the best baseline's" } else { "each baseline's" }
                    ),
                    measured: format!("{ratio:.2}× {method} ({o:.2} % vs {c:.2} %)"),
                    holds: ratio >= factor,
                });
            }
        }
        if two_d && let Some(r) = opt.rank_first {
            checks.push(TargetCheck {
                target: "2d: optimised ranks first on ≥ 90 % of tasks".into(),
                measured: pct(Some(r)),
                holds: r >= 0.9,
            });
        }
    }
    checks
}

fn pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x))
}

/// The report as Markdown.
pub fn markdown(groups: &[GroupStats]) -> String {
    let mut md = String::new();
    let methods: Vec<GazeMethod> = GazeMethod::ALL
        .into_iter()
        .filter(|m| groups.iter().any(|g| g.methods.iter().any(|s| s.method == *m)))
        .collect();
    let header = |md: &mut String, first: &str| {
        let _ = write!(md, "| {first} |");
        for m in &methods {
            let _ = write!(md, " {m} |");
        }
        md.push('\n');
        md.push_str(&"|---".repeat(methods.len() + 1));
        md.push_str("|\n");
    };
    let cells = |md: &mut String, g: &GroupStats, f: &dyn Fn(&MethodStats) -> String| {
        for m in &methods {
            let cell = g.methods.iter().find(|s| s.method == *m).map_or("–".into(), f);
            let _ = write!(md, " {cell} |");
        }
        md.push('\n');
    };

    let checks = targets(groups);
    if !checks.is_empty() {
        md.push_str(
            "### The paper's results: do they hold here?\n\n| target | measured | holds |\n|---|---|---|\n",
        );
        for c in &checks {
            let _ = writeln!(
                md,
                "| {} | {} | {} |",
                c.target,
                c.measured,
                if c.holds { "yes" } else { "**no**" }
            );
        }
        md.push('\n');
    }
    md.push_str("### Success rate (all tasks)\n\n");
    header(&mut md, "scene (tasks)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.instances);
        cells(&mut md, g, &|s| format!("{} ({}/{})", pct(s.success_rate()), s.successes, s.episodes));
    }
    md.push_str("\n### Success rate (solvable tasks: at least one method succeeded)\n\n");
    header(&mut md, "scene (solvable)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.solvable);
        cells(&mut md, g, &|s| pct(s.solvable_success_rate()));
    }
    md.push_str("\n### Mean coverage over tasks where every method succeeded\n\n");
    header(&mut md, "scene (tasks)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.all_succeeded);
        cells(&mut md, g, &|s| s.mean_coverage_all_succeeded.map_or("–".into(), |c| format!("{c:.2} %")));
    }
    md.push_str("\n### Optimised coverage ÷ each baseline's (same tasks)\n\n");
    header(&mut md, "scene");
    for g in groups {
        let _ = write!(md, "| {} |", g.scene);
        let opt = g
            .methods
            .iter()
            .find(|s| s.method == GazeMethod::Optimised)
            .and_then(|s| s.mean_coverage_all_succeeded);
        cells(&mut md, g, &|s| match (opt, s.mean_coverage_all_succeeded) {
            (Some(o), Some(c)) if c > 0.0 => format!("{:.2}×", o / c),
            _ => "–".into(),
        });
    }
    if groups.iter().any(|g| g.methods.iter().any(|s| s.mean_share_of_bound.is_some())) {
        md.push_str(
            "\n### Coverage ÷ the cells within camera range of the method's own path (same tasks; 100 % is all a head could see)\n\n",
        );
        header(&mut md, "scene");
        for g in groups.iter().filter(|g| g.methods.iter().any(|s| s.mean_share_of_bound.is_some())) {
            let _ = write!(md, "| {} |", g.scene);
            cells(&mut md, g, &|s| pct(s.mean_share_of_bound));
        }
    }
    md.push_str("\n### Ranks first (success, then coverage; solvable tasks run with every method)\n\n");
    header(&mut md, "scene (tasks)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.ranked);
        cells(&mut md, g, &|s| pct(s.rank_first));
    }
    md.push_str("\n### Age at occupancy (sensor updates since last observed; solvable tasks)\n\n");
    header(&mut md, "scene: mean age / share ≥ 10");
    for g in groups {
        let _ = write!(md, "| {} |", g.scene);
        cells(&mut md, g, &|s| {
            let total: u64 = s.ages.iter().sum();
            let old: u64 = s.ages[10..].iter().sum();
            match s.mean_age() {
                Some(mean) => format!("{mean:.1} / {:.1} %", 100.0 * old as f64 / total as f64),
                None => "–".into(),
            }
        });
    }
    md.push_str("\n### Compute: median per call (ms), median over episodes\n\n");
    header(&mut md, "scene: stage");
    for g in groups {
        let stages: std::collections::BTreeSet<&String> =
            g.methods.iter().flat_map(|s| s.stage_median_ms.keys()).collect();
        for stage in stages {
            let _ = write!(md, "| {}: {stage} |", g.scene);
            cells(&mut md, g, &|s| s.stage_median_ms.get(stage).map_or("–".into(), |t| format!("{t:.3}")));
        }
    }
    md
}

/// Writes `DIR/report.md` and the plots; returns the Markdown and the files written.
pub fn write_report(dir: &Path, rows: &[Row]) -> Result<(String, Vec<PathBuf>), BenchError> {
    if rows.is_empty() {
        return Err(BenchError::Invalid(format!("{}: no results to report", dir.display())));
    }
    let groups = compute(rows);
    let mut md = markdown(&groups);
    let mut files = Vec::new();
    match plots(dir, &groups) {
        Ok(written) => {
            md.push_str("\n### Plots\n\n");
            for f in &written {
                if f.extension().is_some_and(|e| e == "png") {
                    let name = f.file_name().unwrap_or_default().to_string_lossy();
                    let _ = writeln!(md, "![{name}]({name})");
                }
            }
            files.extend(written);
        }
        Err(why) => {
            let _ = write!(md, "\n(No plots: {why}.)\n");
        }
    }
    let path = dir.join("report.md");
    std::fs::write(&path, &md).map_err(|err| BenchError::io(&path, err))?;
    files.insert(0, path);
    Ok((md, files))
}

/// Font files tried for plot labels, after `$SIGHTLINE_FONT` (Debian's
/// fonts-dejavu-core and fonts-liberation).
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn register_font() -> Result<(), String> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let candidates = std::env::var("SIGHTLINE_FONT").into_iter().chain(FONT_PATHS.map(String::from));
            for path in candidates {
                if let Ok(bytes) = std::fs::read(&path) {
                    // Registered once per process and used until it exits.
                    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                    if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                        return Ok(());
                    }
                }
            }
            Err(format!(
                "no TTF font found (set SIGHTLINE_FONT or install fonts-dejavu-core; tried {FONT_PATHS:?})"
            ))
        })
        .clone()
}

const COLOURS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40)];

fn colour(method: GazeMethod) -> RGBColor {
    COLOURS[GazeMethod::ALL.iter().position(|m| *m == method).unwrap_or(0)]
}

fn plots(dir: &Path, groups: &[GroupStats]) -> Result<Vec<PathBuf>, String> {
    register_font()?;
    let mut files = Vec::new();
    let bars: [(&str, &str, f64, &Metric); 3] = [
        ("success", "success rate (%)", 100.0, &|s| s.success_rate().map(|x| 100.0 * x)),
        ("coverage", "mean coverage where all succeed (%)", 0.0, &|s| s.mean_coverage_all_succeeded),
        ("rank_first", "ranks first (%)", 100.0, &|s| s.rank_first.map(|x| 100.0 * x)),
    ];
    for (name, label, fixed_max, value) in bars {
        for ext in ["png", "svg"] {
            let path = dir.join(format!("{name}.{ext}"));
            let size = (240 + 160 * groups.len() as u32, 420);
            let result = if ext == "png" {
                bar_chart(
                    BitMapBackend::new(&path, size).into_drawing_area(),
                    groups,
                    label,
                    fixed_max,
                    value,
                )
            } else {
                bar_chart(SVGBackend::new(&path, size).into_drawing_area(), groups, label, fixed_max, value)
            };
            result.map_err(|err| format!("{}: {err}", path.display()))?;
            files.push(path);
        }
    }
    for g in groups {
        for ext in ["png", "svg"] {
            let path = dir.join(format!("age_{}.{ext}", g.scene));
            let result = if ext == "png" {
                age_chart(BitMapBackend::new(&path, (640, 420)).into_drawing_area(), g)
            } else {
                age_chart(SVGBackend::new(&path, (640, 420)).into_drawing_area(), g)
            };
            result.map_err(|err| format!("{}: {err}", path.display()))?;
            files.push(path);
        }
    }
    Ok(files)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;
/// One number per method, plotted as a bar.
type Metric = dyn Fn(&MethodStats) -> Option<f64>;

/// Grouped bars: one group per scene, one bar per method.
fn bar_chart<DB: DrawingBackend>(
    area: DrawingArea<DB, plotters::coord::Shift>,
    groups: &[GroupStats],
    label: &str,
    fixed_max: f64,
    value: &dyn Fn(&MethodStats) -> Option<f64>,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE)?;
    let top = groups.iter().flat_map(|g| g.methods.iter().filter_map(value)).fold(0.0f64, f64::max);
    let y_max = if fixed_max > 0.0 { fixed_max } else { (top * 1.15).max(1.0) };
    let n = groups.len();
    let mut chart = ChartBuilder::on(&area)
        .margin(12)
        .x_label_area_size(10)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..n as f64, 0.0..y_max * 1.4)?;
    chart.configure_mesh().disable_x_mesh().x_labels(0).y_desc(label).draw()?;
    // Scene names above their bar groups (a numeric x axis has no category
    // labels); the legend goes in the headroom above both.
    chart.draw_series(groups.iter().enumerate().map(|(gi, g)| {
        Text::new(g.scene.clone(), (gi as f64 + 0.1, y_max * 1.06), ("sans-serif", 15).into_font())
    }))?;
    for (gi, g) in groups.iter().enumerate() {
        let width = 0.8 / g.methods.len().max(1) as f64;
        for (mi, s) in g.methods.iter().enumerate() {
            if let Some(v) = value(s) {
                let x0 = gi as f64 + 0.1 + mi as f64 * width;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x0 + width * 0.9, v)],
                    colour(s.method).filled(),
                )))?;
            }
        }
    }
    for method in GazeMethod::ALL {
        if groups.iter().any(|g| g.methods.iter().any(|s| s.method == method)) {
            let c = colour(method);
            chart
                .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())?
                .label(method.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], c.filled()));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    area.present()?;
    Ok(())
}

/// The age-at-occupancy distribution of one group, one line per method (Fig. 7).
fn age_chart<DB: DrawingBackend>(area: DrawingArea<DB, plotters::coord::Shift>, g: &GroupStats) -> DrawResult
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE)?;
    let shares: Vec<(GazeMethod, Vec<f64>)> = g
        .methods
        .iter()
        .map(|s| {
            let total = s.ages.iter().sum::<u64>().max(1) as f64;
            (s.method, s.ages.iter().map(|&n| 100.0 * n as f64 / total).collect())
        })
        .collect();
    let top = shares.iter().flat_map(|(_, v)| v.iter().copied()).fold(0.0f64, f64::max).max(1.0);
    let mut chart = ChartBuilder::on(&area)
        .caption(format!("{}: age at occupancy", g.scene), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..AGE_CLIP as f64, (0.01f64..top * 1.5).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("sensor updates since last observed (clipped at 100)")
        .y_desc("entered cells (%)")
        .draw()?;
    for (method, v) in shares {
        let c = colour(method);
        chart
            .draw_series(LineSeries::new(
                v.iter().enumerate().filter(|&(_, &p)| p > 0.0).map(|(a, &p)| (a as f64, p)),
                c.stroke_width(2),
            ))?
            .label(method.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], c.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    area.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_runner::Outcome;

    fn row(task: &str, method: GazeMethod, success: bool, coverage: f64) -> Row {
        let mut ages = vec![0; AGE_CLIP + 1];
        ages[if success { 1 } else { 50 }] = 2;
        Row {
            task: task.into(),
            scene: "s".into(),
            method,
            seed: 0,
            outcome: if success { Outcome::Goal } else { Outcome::Collision },
            success,
            coverage_percent: coverage,
            coverage_bound_percent: None,
            steps: 10,
            sim_time_s: 5.0,
            time_to_goal_s: success.then_some(5.0),
            path_length_m: 1.0,
            age_at_occupancy: ages,
            wall_time_s: 0.1,
            timings_ms: BTreeMap::new(),
        }
    }

    #[test]
    fn ranking_filtering_and_coverage_follow_the_paper() {
        use GazeMethod::*;
        let rows = vec![
            // t1: everyone succeeds; optimised sees most.
            row("t1", Constant, true, 10.0),
            row("t1", LookAhead, true, 20.0),
            row("t1", Optimised, true, 40.0),
            // t2: only constant succeeds: it ranks first despite low coverage.
            row("t2", Constant, true, 5.0),
            row("t2", LookAhead, false, 30.0),
            row("t2", Optimised, false, 50.0),
            // t3: nobody succeeds: unsolvable, left out of the rank and the solvable rates.
            row("t3", Constant, false, 1.0),
            row("t3", LookAhead, false, 2.0),
            row("t3", Optimised, false, 3.0),
            // t4: a tie at the top counts for both.
            row("t4", Constant, false, 1.0),
            row("t4", LookAhead, true, 25.0),
            row("t4", Optimised, true, 25.0),
        ];
        let groups = compute(&rows);
        assert_eq!(groups.len(), 1);
        let g = &groups[0];
        assert_eq!((g.instances, g.solvable, g.all_succeeded, g.ranked), (4, 3, 1, 3));
        let by = |m: GazeMethod| g.methods.iter().find(|s| s.method == m).unwrap();
        assert_eq!((by(Constant).successes, by(Constant).episodes), (2, 4));
        assert_eq!(by(Constant).solvable_success_rate(), Some(2.0 / 3.0));
        assert_eq!(by(Optimised).solvable_success_rate(), Some(2.0 / 3.0));
        // Coverage only over t1, the one task where all succeed.
        assert_eq!(by(Optimised).mean_coverage_all_succeeded, Some(40.0));
        assert_eq!(by(Constant).mean_coverage_all_succeeded, Some(10.0));
        assert_eq!(by(Constant).rank_first, Some(1.0 / 3.0));
        assert_eq!(by(LookAhead).rank_first, Some(1.0 / 3.0));
        assert_eq!(by(Optimised).rank_first, Some(2.0 / 3.0));
        // Ages summed over solvable tasks only: optimised has t1, t4 (age 1) and t2 (age 50).
        assert_eq!(by(Optimised).ages[1], 4);
        assert_eq!(by(Optimised).ages[50], 2);
        let md = markdown(&groups);
        assert!(md.contains("| s (1) | 10.00 % | 20.00 % | 40.00 % |"), "{md}");
        assert!(md.contains("| s | 4.00× | 2.00× | 1.00× |"), "{md}");
    }

    #[test]
    fn targets_are_checked_per_scene_from_the_rows() {
        use GazeMethod::*;
        let scene = |scene: &str, r: Row| Row { scene: scene.into(), ..r };
        let bounded = |r: Row, bound: f64| Row { coverage_bound_percent: Some(bound), ..r };
        let rows = vec![
            // 2d: optimised succeeds as often and ranks first, but covers only 1.2× panning.
            scene("2d", bounded(row("a", Panning, true, 30.0), 40.0)),
            scene("2d", bounded(row("a", Optimised, true, 36.0), 40.0)),
            scene("2d", bounded(row("b", Panning, false, 30.0), 50.0)),
            scene("2d", bounded(row("b", Optimised, true, 20.0), 50.0)),
            // dynamic: optimised fails once out of two.
            scene("dynamic", row("dynamic", Panning, false, 5.0)),
            scene("dynamic", row("dynamic", Optimised, true, 15.0)),
            scene("dynamic", Row { seed: 1, ..scene("dynamic", row("dynamic", Panning, false, 5.0)) }),
            scene("dynamic", Row { seed: 1, ..scene("dynamic", row("dynamic", Optimised, false, 15.0)) }),
            // free: 2.5× panning, both always succeed.
            scene("free", row("free", Panning, true, 10.0)),
            scene("free", row("free", Optimised, true, 25.0)),
        ];
        let groups = compute(&rows);
        let two_d = groups.iter().find(|g| g.scene == "2d").unwrap();
        let share = two_d.methods.iter().find(|s| s.method == Optimised).unwrap().mean_share_of_bound;
        assert_eq!(share, Some(36.0 / 40.0), "only task a has every method succeeding");
        let checks: Vec<(String, bool)> = targets(&groups).into_iter().map(|c| (c.target, c.holds)).collect();
        let holds = |prefix: &str| {
            let found: Vec<_> = checks.iter().filter(|(t, _)| t.starts_with(prefix)).collect();
            assert_eq!(found.len(), 1, "{prefix}: {checks:?}");
            found[0].1
        };
        assert!(holds("2d: optimised success"));
        assert!(!holds("2d: optimised coverage ≥ 1.5×"));
        assert!(holds("2d: optimised ranks first"));
        assert!(holds("dynamic: optimised success ≥"), "1/2 beats 0/2");
        assert!(!holds("dynamic: optimised succeeds on every repetition"));
        assert!(holds("free: optimised coverage ≥ 2×"));
        assert!(holds("free: optimised success"));
        assert_eq!(checks.len(), 7, "no coverage target on dynamic: {checks:?}");
        let md = markdown(&groups);
        assert!(md.contains("| 2d: optimised coverage ≥ 1.5× the best baseline's | 1.20× panning (36.00 % vs 30.00 %) | **no** |"), "{md}");
    }
}
