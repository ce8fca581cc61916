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
use plotters::style::text_anchor::{HPos, Pos, VPos};
use sightline_gaze::GazeMethod;

use sightline_runner::Outcome;

use crate::results::{BenchError, Row};

/// The folder of a run directory that `bench report` reads a sensitivity grid from.
pub const SENSITIVITY_DIR: &str = "sensitivity";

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
    /// Mean coverage (%) over the instances where every method succeeded:
    /// the paper's figure, then the room's interior stamped, then seen by a ray.
    pub mean_coverage_all_succeeded: Option<f64>,
    pub mean_room_coverage_all_succeeded: Option<f64>,
    pub mean_seen_coverage_all_succeeded: Option<f64>,
    /// Why the other episodes ended.
    pub failures: Failures,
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

/// Failed episodes by how they ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Failures {
    /// Collisions with a wall or a static obstacle.
    pub collision_static: usize,
    /// Collisions with a moving obstacle.
    pub collision_moving: usize,
    pub timeout: usize,
    pub unreachable: usize,
}

impl MethodStats {
    pub fn success_rate(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.successes as f64 / self.episodes as f64)
    }

    /// The Wilson score 95 % interval of the success rate.
    pub fn success_interval(&self) -> Option<(f64, f64)> {
        wilson_interval(self.successes, self.episodes)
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
    /// `optimised` against each baseline, on the instances both ran.
    pub paired: Vec<Paired>,
    /// Rows of one task and method that are identical apart from the seed:
    /// repetitions that were not distinct trials.
    pub identical_repetitions: Vec<IdenticalRows>,
}

impl GroupStats {
    /// One method's numbers, if it ran.
    pub fn method(&self, method: GazeMethod) -> Option<&MethodStats> {
        self.methods.iter().find(|s| s.method == method)
    }

    /// `optimised`'s figure ÷ `baseline`'s; `None` when either is missing or
    /// the baseline's is 0.
    pub fn optimised_over(&self, baseline: GazeMethod, figure: Figure) -> Option<f64> {
        let o = self.method(GazeMethod::Optimised).and_then(figure)?;
        let c = self.method(baseline).and_then(figure)?;
        (c > 0.0).then(|| o / c)
    }
}

/// `optimised` and one baseline on the same instances: the discordant pairs
/// and the exact McNemar test of "they succeed equally often".
#[derive(Debug, Clone, PartialEq)]
pub struct Paired {
    pub baseline: GazeMethod,
    /// Instances both methods ran.
    pub instances: usize,
    /// Optimised succeeded where the baseline failed.
    pub optimised_only: usize,
    /// The baseline succeeded where optimised failed.
    pub baseline_only: usize,
    /// Two-sided exact McNemar p-value (a binomial test on the discordant pairs).
    pub p_value: f64,
}

/// Seeds whose rows of one task and method agree in everything but the seed
/// (and the wall clock).
#[derive(Debug, Clone, PartialEq)]
pub struct IdenticalRows {
    pub task: String,
    pub method: GazeMethod,
    pub seeds: Vec<u64>,
}

/// The Wilson score interval at 95 % (z = 1.96) for `successes` of `n`.
pub fn wilson_interval(successes: usize, n: usize) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    const Z: f64 = 1.959_963_984_540_054;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let z2 = Z * Z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

/// The two-sided exact McNemar p-value for `b` and `c` discordant pairs:
/// twice the binomial(b + c, ½) tail at min(b, c), at most 1.
pub fn mcnemar_exact(b: usize, c: usize) -> f64 {
    let n = b + c;
    let k = b.min(c);
    // log C(n, i) − n log 2, summed in linear space from the log terms.
    let ln_half_n = n as f64 * std::f64::consts::LN_2;
    let mut ln_choose = 0.0; // ln C(n, 0)
    let mut tail = 0.0;
    for i in 0..=k {
        if i > 0 {
            ln_choose += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (ln_choose - ln_half_n).exp();
    }
    (2.0 * tail).min(1.0)
}

/// The mean of `values` when there is at least one and every one is known.
pub(crate) fn mean_if_all(values: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    let values: Option<Vec<f64>> = values.into_iter().collect();
    values.filter(|v| !v.is_empty()).map(|v| v.iter().sum::<f64>() / v.len() as f64)
}

/// The upper median (the middle value, or the larger of the two middle ones).
pub(crate) fn median(values: &mut [f64]) -> Option<f64> {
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
            mean_room_coverage_all_succeeded: None,
            mean_seen_coverage_all_succeeded: None,
            failures: Failures::default(),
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
            match row.outcome {
                Outcome::Collision if row.hit_a_mover() => s.failures.collision_moving += 1,
                Outcome::Collision => s.failures.collision_static += 1,
                Outcome::Timeout => s.failures.timeout += 1,
                Outcome::Unreachable => s.failures.unreachable += 1,
                _ => {}
            }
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
        // A mean over the all-succeeded instances, when every one of them has the figure.
        let mean =
            |figure: &dyn Fn(&Row) -> Option<f64>| mean_if_all(all_succeeded.iter().map(|i| figure(i[&m])));
        s.mean_coverage_all_succeeded = mean(&|r| Some(r.coverage_percent));
        s.mean_room_coverage_all_succeeded = mean(&|r| r.room_coverage_percent);
        s.mean_seen_coverage_all_succeeded = mean(&|r| r.seen_coverage_percent);
        s.mean_share_of_bound =
            mean(&|r| r.coverage_bound_percent.filter(|&b| b > 0.0).map(|b| r.coverage_percent / b));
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
    let paired = match methods.iter().position(|m| *m == GazeMethod::Optimised) {
        None => Vec::new(),
        Some(opt) => (0..methods.len())
            .filter(|&b| b != opt)
            .map(|b| {
                let both: Vec<_> =
                    instances.values().filter_map(|i| Some((i.get(&opt)?, i.get(&b)?))).collect();
                let optimised_only = both.iter().filter(|(o, r)| o.success && !r.success).count();
                let baseline_only = both.iter().filter(|(o, r)| !o.success && r.success).count();
                Paired {
                    baseline: methods[b],
                    instances: both.len(),
                    optimised_only,
                    baseline_only,
                    p_value: mcnemar_exact(optimised_only, baseline_only),
                }
            })
            .collect(),
    };
    GroupStats {
        scene: scene.to_owned(),
        instances: instances.len(),
        solvable: instances.values().filter(|i| solvable(i)).count(),
        all_succeeded: all_succeeded.len(),
        ranked: ranked.len(),
        methods: stats,
        paired,
        identical_repetitions: identical_repetitions(rows),
    }
}

/// Per task and method, the seeds whose rows agree apart from the seed and
/// the wall clock (compared as their JSON).
fn identical_repetitions(rows: &[&Row]) -> Vec<IdenticalRows> {
    let mut by_content: BTreeMap<(&str, &str, String), (GazeMethod, Vec<u64>)> = BTreeMap::new();
    for row in rows {
        let content = serde_json::to_string(&Row { seed: 0, ..row.deterministic() }).unwrap_or_default();
        let entry =
            by_content.entry((&row.task, row.method.as_str(), content)).or_insert((row.method, Vec::new()));
        entry.1.push(row.seed);
    }
    by_content
        .into_iter()
        .filter(|(_, (_, seeds))| seeds.len() > 1)
        .map(|((task, _, _), (method, mut seeds))| {
            seeds.sort_unstable();
            IdenticalRows { task: task.to_owned(), method, seeds }
        })
        .collect()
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
        let Some(opt) = g.method(GazeMethod::Optimised) else {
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

/// One coverage figure of a method's stats.
/// One of a method's figures (a coverage mean, ...).
pub type Figure = fn(&MethodStats) -> Option<f64>;

/// Sets of identical rows listed by name in the report (the count is always given).
const MAX_LISTED: usize = 20;

/// "p = 0.034", or "p < 0.001".
pub(crate) fn p_value(p: f64) -> String {
    if p < 0.001 { "p < 0.001".into() } else { format!("p = {p:.3}") }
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
    md.push_str("### Success rate (all tasks), with its Wilson 95 % interval\n\n");
    header(&mut md, "scene (tasks)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.instances);
        cells(&mut md, g, &|s| {
            let interval = s
                .success_interval()
                .map_or(String::new(), |(lo, hi)| format!(" [{:.1}–{:.1}]", 100.0 * lo, 100.0 * hi));
            format!("{} ({}/{}){interval}", pct(s.success_rate()), s.successes, s.episodes)
        });
    }
    if groups.iter().any(|g| !g.paired.is_empty()) {
        md.push_str(
            "\n### Optimised against each baseline, paired by task: optimised-only / baseline-only successes, exact McNemar p\n\n",
        );
        header(&mut md, "scene (tasks)");
        for g in groups.iter().filter(|g| !g.paired.is_empty()) {
            let _ = write!(md, "| {} ({}) |", g.scene, g.instances);
            cells(&mut md, g, &|s| {
                g.paired.iter().find(|p| p.baseline == s.method).map_or("–".into(), |p| {
                    format!("{} / {}, {}", p.optimised_only, p.baseline_only, p_value(p.p_value))
                })
            });
        }
    }
    md.push_str(
        "\n### Failures: collision with a static obstacle or wall / with a moving one / timeout / unreachable\n\n",
    );
    header(&mut md, "scene");
    for g in groups {
        let _ = write!(md, "| {} |", g.scene);
        cells(&mut md, g, &|s| {
            let f = &s.failures;
            format!("{} / {} / {} / {}", f.collision_static, f.collision_moving, f.timeout, f.unreachable)
        });
    }
    md.push_str("\n### Success rate (solvable tasks: at least one method succeeded)\n\n");
    header(&mut md, "scene (solvable)");
    for g in groups {
        let _ = write!(md, "| {} ({}) |", g.scene, g.solvable);
        cells(&mut md, g, &|s| pct(s.solvable_success_rate()));
    }
    let figures: [(&str, Figure); 3] = [
        ("coverage (the paper's: FOV-stamped voxels / all map voxels)", |s| s.mean_coverage_all_succeeded),
        ("room coverage (FOV-stamped voxels of the room's interior below the walls)", |s| {
            s.mean_room_coverage_all_succeeded
        }),
        ("seen coverage (voxels of the room's interior a ray observed)", |s| {
            s.mean_seen_coverage_all_succeeded
        }),
    ];
    for (name, figure) in figures {
        if !groups.iter().any(|g| g.methods.iter().any(|s| figure(s).is_some())) {
            continue;
        }
        let _ = write!(md, "\n### Mean {name}, over tasks where every method succeeded\n\n");
        header(&mut md, "scene (tasks)");
        for g in groups {
            let _ = write!(md, "| {} ({}) |", g.scene, g.all_succeeded);
            cells(&mut md, g, &|s| figure(s).map_or("–".into(), |c| format!("{c:.2} %")));
        }
        let _ =
            write!(md, "\n### Optimised ÷ each baseline: {}\n\n", name.split(" (").next().unwrap_or(name));
        header(&mut md, "scene");
        for g in groups {
            let _ = write!(md, "| {} |", g.scene);
            cells(&mut md, g, &|s| {
                g.optimised_over(s.method, figure).map_or("–".into(), |r| format!("{r:.2}×"))
            });
        }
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
    let _ = write!(
        md,
        "\n### Age at occupancy (sensor updates since last observed, clipped at {AGE_CLIP} as the paper's Fig. 7; solvable tasks)\n\n"
    );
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
    let identical: Vec<&IdenticalRows> = groups.iter().flat_map(|g| &g.identical_repetitions).collect();
    md.push_str("\n### Repetitions identical apart from the seed\n\n");
    if identical.is_empty() {
        md.push_str("None: every repetition of a task and method is a distinct trial.\n");
    } else {
        let _ = writeln!(
            md,
            "{} sets of rows (same task and method) are identical apart from the seed: they are one trial, not several.\n",
            identical.len()
        );
        for rows in identical.iter().take(MAX_LISTED) {
            let _ = writeln!(md, "- {} / {}: seeds {:?}", rows.task, rows.method, rows.seeds);
        }
        if identical.len() > MAX_LISTED {
            let _ = writeln!(md, "- … and {} more", identical.len() - MAX_LISTED);
        }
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
    // A 2D run's sensitivity grid lives beside its rows (`bench sensitivity`'s default folder).
    let grid = dir.join(SENSITIVITY_DIR);
    if grid.is_dir()
        && let Some(table) = crate::sensitivity::table(&grid)?
    {
        md.push_str(&table);
    }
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

const COLOURS: [RGBColor; GazeMethod::ALL.len()] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

fn colour(method: GazeMethod) -> RGBColor {
    COLOURS[GazeMethod::ALL.iter().position(|m| *m == method).unwrap_or(0)]
}

fn plots(dir: &Path, groups: &[GroupStats]) -> Result<Vec<PathBuf>, String> {
    register_font()?;
    let mut files = Vec::new();
    let bars: [Bars; 3] = [
        Bars {
            name: "success",
            label: "success rate (%), with its 95 % interval",
            fixed_max: 100.0,
            empty: "no episode",
            value: &|s| s.success_rate().map(|x| 100.0 * x),
            interval: Some(&|s| s.success_interval().map(|(lo, hi)| (100.0 * lo, 100.0 * hi))),
        },
        Bars {
            name: "coverage",
            label: "mean coverage where all succeed (%)",
            fixed_max: 0.0,
            empty: "no task where all succeed",
            value: &|s| s.mean_coverage_all_succeeded,
            interval: None,
        },
        Bars {
            name: "rank_first",
            label: "ranks first (%)",
            fixed_max: 100.0,
            empty: "no solvable task",
            value: &|s| s.rank_first.map(|x| 100.0 * x),
            interval: None,
        },
    ];
    for bars in &bars {
        for ext in ["png", "svg"] {
            let path = dir.join(format!("{}.{ext}", bars.name));
            let size = (240 + 160 * groups.len() as u32, 420);
            let result = if ext == "png" {
                png(&path, size, |area| bar_chart(area, groups, bars))
            } else {
                bar_chart(SVGBackend::new(&path, size).into_drawing_area(), groups, bars)
            };
            result.map_err(|err| format!("{}: {err}", path.display()))?;
            files.push(path);
        }
    }
    for g in groups {
        for ext in ["png", "svg"] {
            let path = dir.join(format!("age_{}.{ext}", g.scene));
            let result = if ext == "png" {
                png(&path, (640, 420), |area| age_chart(area, g))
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

/// Draws a chart into an RGB buffer and writes it as a PNG file.
fn png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend, plotters::coord::Shift>) -> DrawResult,
) -> DrawResult {
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    draw(BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area())?;
    image::save_buffer(path, &pixels, width, height, image::ExtendedColorType::Rgb8)?;
    Ok(())
}
/// One number per method, plotted as a bar.
type Metric = dyn Fn(&MethodStats) -> Option<f64>;

/// A 95 % interval of a method's number, plotted as an error bar.
type Interval = dyn Fn(&MethodStats) -> Option<(f64, f64)>;

/// One bar chart: its file name, axis label, y range (`fixed_max`, or the
/// data's when 0), numbers, and what a group without a number lacks.
struct Bars<'a> {
    name: &'a str,
    label: &'a str,
    fixed_max: f64,
    empty: &'a str,
    value: &'a Metric,
    interval: Option<&'a Interval>,
}

/// Grouped bars: one group per scene (named below it), one bar per method
/// (named in the legend above the plot), with each bar's interval where
/// there is one. Nothing is drawn in the plot's own space but the data, so
/// the y axis ends where the data can (100 % for a rate).
fn bar_chart<DB: DrawingBackend>(
    area: DrawingArea<DB, plotters::coord::Shift>,
    groups: &[GroupStats],
    bars: &Bars,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    const Y_LABEL_WIDTH: u32 = 56;
    const MARGIN: u32 = 12;
    area.fill(&WHITE)?;

    // The legend: the methods present, left to right, in as many rows as the width needs.
    let font = ("sans-serif", 14).into_font().into_text_style(&area);
    let left = (MARGIN + Y_LABEL_WIDTH) as i32;
    let right = area.dim_in_pixel().0 as i32 - MARGIN as i32;
    let mut entries = Vec::new();
    let (mut x, mut row) = (left, 0);
    for method in GazeMethod::ALL {
        if groups.iter().any(|g| g.methods.iter().any(|s| s.method == method)) {
            let width = 18 + area.estimate_text_size(method.as_str(), &font)?.0 as i32;
            if x > left && x + width > right {
                (x, row) = (left, row + 1);
            }
            entries.push((method, x, row));
            x += width + 22;
        }
    }
    let (legend, plot) = area.split_vertically(12 + 20 * (row as u32 + 1));
    for (method, x, row) in entries {
        let y = 12 + 20 * row;
        legend.draw(&Rectangle::new([(x, y), (x + 12, y + 12)], colour(method).filled()))?;
        legend.draw(&Text::new(method.as_str(), (x + 18, y - 1), font.clone()))?;
    }

    let intervals = |s: &MethodStats| bars.interval.and_then(|interval| interval(s));
    let top = groups
        .iter()
        .flat_map(|g| g.methods.iter())
        .flat_map(|s| (bars.value)(s).into_iter().chain(intervals(s).map(|(_, hi)| hi)))
        .fold(0.0f64, f64::max);
    let y_max = if bars.fixed_max > 0.0 { bars.fixed_max } else { (top * 1.15).max(1.0) };
    let n = groups.len();
    let mut chart = ChartBuilder::on(&plot)
        .margin(MARGIN)
        .margin_top(4)
        .x_label_area_size(28)
        .y_label_area_size(Y_LABEL_WIDTH)
        // A little above the top so that a cap at 100 % is not cut.
        .build_cartesian_2d(0.0..n as f64, 0.0..y_max * 1.02)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc(bars.label)
        .y_label_formatter(&|v| tick_label(*v))
        .draw()?;
    for (gi, g) in groups.iter().enumerate() {
        let width = 0.8 / g.methods.len().max(1) as f64;
        for (mi, s) in g.methods.iter().enumerate() {
            let x0 = gi as f64 + 0.1 + mi as f64 * width;
            if let Some(v) = (bars.value)(s) {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x0 + width * 0.9, v)],
                    colour(s.method).filled(),
                )))?;
            }
            if let Some((lo, hi)) = intervals(s) {
                let (mid, cap) = (x0 + width * 0.45, width * 0.15);
                let ink = BLACK.stroke_width(1);
                chart.draw_series([
                    PathElement::new(vec![(mid, lo), (mid, hi)], ink),
                    PathElement::new(vec![(mid - cap, lo), (mid + cap, lo)], ink),
                    PathElement::new(vec![(mid - cap, hi), (mid + cap, hi)], ink),
                ])?;
            }
        }
        // The scene's name under its group (a numeric x axis has no category
        // labels), and why a group has no bar.
        let (centre, axis) = chart.backend_coord(&(gi as f64 + 0.5, 0.0));
        let centred = |size| {
            ("sans-serif", size).into_font().into_text_style(&area).pos(Pos::new(HPos::Center, VPos::Top))
        };
        area.draw(&Text::new(g.scene.clone(), (centre, axis + 8), centred(15)))?;
        if g.methods.iter().all(|s| (bars.value)(s).is_none()) {
            area.draw(&Text::new(bars.empty, (centre, axis - 24), centred(12)))?;
        }
    }
    area.present()?;
    Ok(())
}

/// An axis tick as a reader writes it: `100`, not `100.0`, and `0.1`, not
/// `0.10000000000000002` (a log axis's ticks are products of rounded steps).
fn tick_label(v: f64) -> String {
    let text = format!("{v:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" { "0".to_string() } else { text.to_string() }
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
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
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

    use crate::results::test_row as row;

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
    fn wilson_intervals_and_exact_mcnemar_match_known_values() {
        let (lo, hi) = wilson_interval(7, 10).unwrap();
        assert!((lo - 0.3968).abs() < 1e-4 && (hi - 0.8922).abs() < 1e-4, "{lo} {hi}");
        let (lo, hi) = wilson_interval(10, 10).unwrap();
        assert!((lo - 0.7225).abs() < 1e-4 && (hi - 1.0).abs() < 1e-12, "{lo} {hi}");
        assert_eq!(wilson_interval(0, 0), None);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert!((mcnemar_exact(5, 0) - 0.0625).abs() < 1e-12);
        assert!((mcnemar_exact(2, 10) - 2.0 * 79.0 / 4096.0).abs() < 1e-12);
        assert!((mcnemar_exact(10, 2) - mcnemar_exact(2, 10)).abs() < 1e-15);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        // Large counts stay finite and tiny.
        assert!(mcnemar_exact(150, 0) < 1e-40 && mcnemar_exact(150, 0) > 0.0);
    }

    #[test]
    fn paired_counts_failures_coverage_figures_and_identical_repetitions() {
        use GazeMethod::*;
        let seeded = |seed: u64, r: Row| Row { seed, ..r };
        let hit = |moving: bool, r: Row| Row {
            collision: Some(sightline_runner::CollisionRecord {
                tick: 1,
                time_s: 0.1,
                obstacle: "box".into(),
                moving,
            }),
            ..r
        };
        let timeout = |r: Row| Row { outcome: Outcome::Timeout, ..r };
        let rows = vec![
            // Seeds 0 and 1 of panning are the same trial; seed 2 differs in coverage.
            seeded(0, hit(true, row("t", Panning, false, 5.0))),
            seeded(1, hit(true, row("t", Panning, false, 5.0))),
            seeded(2, hit(false, row("t", Panning, false, 6.0))),
            seeded(3, row("t", Panning, true, 8.0)),
            seeded(4, timeout(row("t", Panning, false, 7.0))),
            seeded(5, row("t", Panning, true, 9.0)),
            seeded(0, row("t", Optimised, true, 20.0)),
            seeded(1, row("t", Optimised, true, 21.0)),
            seeded(2, row("t", Optimised, true, 22.0)),
            seeded(3, row("t", Optimised, true, 24.0)),
            seeded(4, row("t", Optimised, true, 23.0)),
            seeded(5, hit(false, row("t", Optimised, false, 25.0))),
        ];
        let groups = compute(&rows);
        let g = &groups[0];
        assert_eq!(g.paired.len(), 1);
        let p = &g.paired[0];
        assert_eq!((p.baseline, p.instances, p.optimised_only, p.baseline_only), (Panning, 6, 4, 1));
        assert!((p.p_value - mcnemar_exact(4, 1)).abs() < 1e-15);
        let by = |m: GazeMethod| g.methods.iter().find(|s| s.method == m).unwrap();
        let f = by(Panning).failures;
        assert_eq!((f.collision_static, f.collision_moving, f.timeout, f.unreachable), (1, 2, 1, 0));
        assert_eq!(by(Optimised).failures.collision_static, 1);
        // Only seed 3 has both succeeding.
        assert_eq!(by(Optimised).mean_room_coverage_all_succeeded, Some(48.0));
        assert_eq!(by(Panning).mean_seen_coverage_all_succeeded, Some(4.0));
        assert_eq!(
            g.identical_repetitions,
            vec![IdenticalRows { task: "t".into(), method: Panning, seeds: vec![0, 1] }]
        );
        let md = markdown(&groups);
        assert!(md.contains("| s (6) | 33.3 % (2/6) [9.7–70.0] | 83.3 % (5/6) [43.6–97.0] |"), "{md}");
        assert!(md.contains("| s (6) | 4 / 1, p = 0.375 | – |"), "{md}");
        assert_eq!(p_value(2e-4), "p < 0.001");
        assert!(md.contains("| s | 1 / 2 / 1 / 0 | 1 / 0 / 0 / 0 |"), "{md}");
        assert!(md.contains("- t / panning: seeds [0, 1]"), "{md}");
        assert_eq!(md.matches("| s | 3.00× | 1.00× |").count(), 3, "three coverage ratios: {md}");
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

    #[test]
    fn success_bars_carry_their_intervals_and_an_empty_group_says_why() {
        use GazeMethod::*;
        let rows = vec![
            row("t1", Constant, true, 10.0),
            row("t1", Optimised, false, 40.0),
            row("t2", Constant, true, 5.0),
            row("t2", Optimised, true, 30.0),
        ];
        let groups = compute(&rows);
        register_font().unwrap();
        let svg = |interval: Option<&Interval>, value: &Metric| {
            let bars = Bars {
                name: "success",
                label: "rate",
                fixed_max: 100.0,
                empty: "nothing here",
                value,
                interval,
            };
            let mut out = String::new();
            bar_chart(SVGBackend::with_string(&mut out, (400, 300)).into_drawing_area(), &groups, &bars)
                .unwrap();
            out
        };
        let rate: &Metric = &|s| s.success_rate().map(|x| 100.0 * x);
        let paths = |svg: &str| svg.matches("<polyline").count();
        let with = svg(Some(&|s| s.success_interval().map(|(lo, hi)| (100.0 * lo, 100.0 * hi))), rate);
        // One stroke and two caps per bar, nothing else added.
        assert_eq!(paths(&with), paths(&svg(None, rate)) + 3 * 2);
        let text = |t: &str| format!("\n{t}\n</text>");
        for label in ["constant", "optimised", groups[0].scene.as_str()] {
            assert!(with.contains(&text(label)), "{label} missing: {with}");
        }
        assert!(!with.contains("nothing here"));
        assert!(svg(None, &|_| None).contains("nothing here"));
    }

    #[test]
    fn ticks_read_as_written_by_hand() {
        for (v, text) in [(100.0, "100"), (10.0, "10"), (0.0, "0"), (-0.0, "0"), (12.5, "12.5")] {
            assert_eq!(tick_label(v), text);
        }
        // A log axis's ticks: 0.1 and 0.3 are not exact in binary.
        assert_eq!(tick_label(0.1 * 3.0), "0.3");
        assert_eq!(tick_label(0.01f64.powf(0.5)), "0.1");
        assert_eq!(tick_label(-2.0), "-2");
    }
}
