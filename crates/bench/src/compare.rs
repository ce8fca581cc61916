//! `bench compare`: one benchmark's runs under different settings (the gaze
//! period, a planner flag, a head speed), method by method, each setting's
//! rows paired by instance with the first setting's.
//!
//! A setting is a run's parameters (`config.json`'s `params`). Directories
//! with the same parameters are one setting (shards, or methods run apart);
//! a setting is labelled by the parameters that differ between the settings.
//! Per method, over the instances (task, seed) it ran in every setting that
//! ran it, the first of them being its reference:
//! - successes, with their Wilson 95 % interval;
//! - instances gained and lost against the reference, with the exact McNemar p;
//! - collisions with a moving obstacle;
//! - mean coverage (the paper's figure) and seen coverage, over the instances
//!   it succeeds in at every setting;
//! - the gaze stage's time per decision (median of the episodes' medians:
//!   wall clock, so it depends on the machine and its load), and its
//!   decisions per simulated second;
//! - rows identical to the reference's (everything but the wall clock).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use sightline_gaze::GazeMethod;

use crate::report::{mcnemar_exact, mean_if_all, median, p_value, wilson_interval};
use crate::results::{
    ABSENT, BenchError, CONFIG_FILE, Key, Row, differing_params, flat_params, read_config, read_rows,
};

/// One setting's rows, pooled from the directories that ran it.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// The parameters that differ from the other settings', `name=value`.
    pub label: String,
    pub rows: Vec<Row>,
}

/// One method across the settings that ran it.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodComparison {
    pub method: GazeMethod,
    /// Instances the method ran in every one of these settings.
    pub instances: usize,
    /// Of those, the instances it succeeded in at every setting.
    pub all_succeeded: usize,
    /// The settings that ran the method, the reference first.
    pub settings: Vec<SettingResult>,
}

/// One method at one setting, on the comparison's instances.
#[derive(Debug, Clone, PartialEq)]
pub struct SettingResult {
    pub label: String,
    pub successes: usize,
    /// Succeeded here and failed at the reference; failed here and succeeded there.
    pub gained: usize,
    pub lost: usize,
    /// Two-sided exact McNemar p-value of `gained` against `lost`.
    pub p_value: f64,
    pub moving_collisions: usize,
    /// Means over the instances succeeded in at every setting (%).
    pub mean_coverage: Option<f64>,
    pub mean_seen_coverage: Option<f64>,
    /// Median over instances of the episode's median gaze time per decision (ms).
    pub gaze_median_ms: Option<f64>,
    /// Median over instances of the episode's gaze decisions per simulated second.
    pub decisions_per_s: Option<f64>,
    /// Rows equal to the reference's apart from the wall clock.
    pub identical_to_reference: usize,
}

/// One setting's rows so far, each with the directory it came from.
type Pooled<'a> = BTreeMap<Key, (Row, &'a PathBuf)>;

/// One method's rows at one setting, by instance (task, seed).
type ByInstance<'a> = BTreeMap<(&'a str, u64), &'a Row>;

/// Reads the run directories `dirs` as settings: one per distinct parameter
/// set, in order of first appearance; an episode in two directories of one
/// setting counts once. Rejects directories of different benchmarks, an
/// episode with two different results at one setting, and a single setting
/// (nothing to compare).
/// With `only`, the other methods' rows are left out (each named method must
/// be in a directory's rows).
pub fn load(dirs: &[PathBuf], only: Option<&[GazeMethod]>) -> Result<Vec<Setting>, BenchError> {
    let mut benchmark: Option<(String, &PathBuf)> = None;
    let mut settings: Vec<(serde_json::Value, Pooled)> = Vec::new();
    for dir in dirs {
        let config = read_config(dir)?.ok_or_else(|| {
            BenchError::Invalid(format!("{}: no {CONFIG_FILE}; not a run directory", dir.display()))
        })?;
        match &benchmark {
            Some((name, first)) if *name != config.benchmark => {
                return Err(BenchError::Invalid(format!(
                    "{} is a `{name}` run but {} is a `{}` run",
                    first.display(),
                    dir.display(),
                    config.benchmark
                )));
            }
            Some(_) => {}
            None => benchmark = Some((config.benchmark.clone(), dir)),
        }
        let n = match settings.iter().position(|(params, _)| *params == config.params) {
            Some(n) => n,
            None => {
                settings.push((config.params.clone(), BTreeMap::new()));
                settings.len() - 1
            }
        };
        let rows = &mut settings[n].1;
        for row in read_rows(dir)?.into_iter().filter(|r| only.is_none_or(|only| only.contains(&r.method))) {
            let key = row.key();
            match rows.get(&key) {
                // The same episode in two runs of the setting (a method kept in both).
                Some((kept, _)) if kept.deterministic() == row.deterministic() => {}
                Some((_, from)) => {
                    return Err(BenchError::Invalid(format!(
                        "{key} is in both {} and {} with different results, at the same setting",
                        from.display(),
                        dir.display()
                    )));
                }
                None => {
                    rows.insert(key, (row, dir));
                }
            }
        }
    }
    for method in only.unwrap_or_default() {
        if !settings.iter().any(|(_, rows)| rows.values().any(|(r, _)| r.method == *method)) {
            return Err(BenchError::Invalid(format!("no directory has rows of {}", method.as_str())));
        }
    }
    if settings.len() < 2 {
        return Err(BenchError::Invalid(
            "nothing to compare: the directories hold one setting (their parameters are the same)".into(),
        ));
    }
    let labels = labels(&settings.iter().map(|(params, _)| params).collect::<Vec<_>>());
    Ok(settings
        .into_iter()
        .zip(labels)
        .map(|((_, rows), label)| Setting { label, rows: rows.into_values().map(|(row, _)| row).collect() })
        .collect())
}

/// Each parameter set's values of the parameters (dotted paths into nested
/// objects) that are not the same in all of them.
fn labels(params: &[&serde_json::Value]) -> Vec<String> {
    let flat: Vec<BTreeMap<String, String>> = params.iter().map(|p| flat_params(p)).collect();
    let differing = differing_params(&flat);
    flat.iter()
        .map(|f| {
            let value = |name: &String| f.get(name).map_or(ABSENT, String::as_str).to_owned();
            differing.iter().map(|name| format!("{name}={}", value(name))).collect::<Vec<_>>().join(", ")
        })
        .collect()
}

/// Every method that ran in at least two settings, in [`GazeMethod::ALL`]'s order.
pub fn compare(settings: &[Setting]) -> Vec<MethodComparison> {
    GazeMethod::ALL.into_iter().filter_map(|method| compare_method(settings, method)).collect()
}

fn compare_method(settings: &[Setting], method: GazeMethod) -> Option<MethodComparison> {
    let runs: Vec<(&str, ByInstance)> = settings
        .iter()
        .map(|s| {
            let rows = s.rows.iter().filter(|r| r.method == method).map(|r| ((r.task.as_str(), r.seed), r));
            (s.label.as_str(), rows.collect::<ByInstance>())
        })
        .filter(|(_, rows)| !rows.is_empty())
        .collect();
    if runs.len() < 2 {
        return None;
    }
    let instances: Vec<(&str, u64)> =
        runs[0].1.keys().filter(|i| runs.iter().all(|(_, rows)| rows.contains_key(*i))).copied().collect();
    let all_succeeded: Vec<(&str, u64)> =
        instances.iter().filter(|i| runs.iter().all(|(_, rows)| rows[*i].success)).copied().collect();
    let reference = &runs[0].1;
    let results = runs
        .iter()
        .map(|(label, rows)| {
            let on = |set: &[(&str, u64)]| set.iter().map(|i| rows[i]).collect::<Vec<&Row>>();
            let (all, succeeded) = (on(&instances), on(&all_succeeded));
            let gained = instances.iter().filter(|i| rows[*i].success && !reference[*i].success).count();
            let lost = instances.iter().filter(|i| !rows[*i].success && reference[*i].success).count();
            let mean =
                |figure: &dyn Fn(&Row) -> Option<f64>| mean_if_all(succeeded.iter().map(|r| figure(r)));
            let mut gaze: Vec<f64> =
                all.iter().filter_map(|r| r.timings_ms.get("gaze")).map(|t| t.median).collect();
            let mut rate: Vec<f64> = all
                .iter()
                .filter(|r| r.sim_time_s > 0.0)
                .filter_map(|r| Some(r.timings_ms.get("gaze")?.calls as f64 / r.sim_time_s))
                .collect();
            SettingResult {
                label: (*label).to_owned(),
                successes: all.iter().filter(|r| r.success).count(),
                gained,
                lost,
                p_value: mcnemar_exact(gained, lost),
                moving_collisions: all.iter().filter(|r| r.hit_a_mover()).count(),
                mean_coverage: mean(&|r| Some(r.coverage_percent)),
                mean_seen_coverage: mean(&|r| r.seen_coverage_percent),
                gaze_median_ms: median(&mut gaze),
                decisions_per_s: median(&mut rate),
                identical_to_reference: instances
                    .iter()
                    .filter(|i| rows[*i].deterministic() == reference[*i].deterministic())
                    .count(),
            }
        })
        .collect();
    Some(MethodComparison {
        method,
        instances: instances.len(),
        all_succeeded: all_succeeded.len(),
        settings: results,
    })
}

/// The comparison as Markdown: one table per method, a column per setting;
/// then the methods that ran in one setting only.
pub fn markdown(settings: &[Setting], comparisons: &[MethodComparison]) -> String {
    let mut md = String::new();
    for c in comparisons {
        let _ = writeln!(
            md,
            "### {}: {} instances run at every setting (the first column is the reference)\n",
            c.method.as_str(),
            c.instances
        );
        let row = |md: &mut String, name: &str, cell: &dyn Fn(usize, &SettingResult) -> String| {
            let _ = write!(md, "| {name} |");
            for (n, s) in c.settings.iter().enumerate() {
                let _ = write!(md, " {} |", cell(n, s));
            }
            md.push('\n');
        };
        let _ = write!(md, "| |");
        for s in &c.settings {
            let _ = write!(md, " {} |", s.label);
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(c.settings.len()));
        md.push('\n');
        let reference_dash = |n: usize, text: String| if n == 0 { "–".to_owned() } else { text };
        row(&mut md, "success [Wilson 95 %]", &|_, s| match wilson_interval(s.successes, c.instances) {
            Some((lo, hi)) => {
                format!("{} / {} [{:.1}–{:.1} %]", s.successes, c.instances, 100.0 * lo, 100.0 * hi)
            }
            None => "–".into(),
        });
        row(&mut md, "gained / lost against the reference, exact McNemar p", &|n, s| {
            reference_dash(n, format!("{} / {}, {}", s.gained, s.lost, p_value(s.p_value)))
        });
        row(&mut md, "collisions with a moving obstacle", &|_, s| s.moving_collisions.to_string());
        let coverage =
            format!("coverage / seen, the {} instances it succeeds in at every setting", c.all_succeeded);
        row(&mut md, &coverage, &|_, s| match (s.mean_coverage, s.mean_seen_coverage) {
            (Some(cov), Some(seen)) => format!("{cov:.1} / {seen:.1} %"),
            (Some(cov), None) => format!("{cov:.1} % / –"),
            _ => "–".into(),
        });
        row(&mut md, "gaze per decision, median of the episodes' medians (wall clock)", &|_, s| {
            // The baselines decide in microseconds.
            s.gaze_median_ms
                .map_or("–".into(), |t| if t < 1.0 { format!("{t:.3} ms") } else { format!("{t:.1} ms") })
        });
        row(&mut md, "gaze decisions per simulated second, median", &|_, s| {
            s.decisions_per_s.map_or("–".into(), |r| format!("{r:.2}"))
        });
        row(&mut md, "rows identical to the reference's", &|n, s| {
            reference_dash(n, s.identical_to_reference.to_string())
        });
        md.push('\n');
    }
    for method in GazeMethod::ALL {
        let ran: Vec<&str> = settings
            .iter()
            .filter(|s| s.rows.iter().any(|r| r.method == method))
            .map(|s| s.label.as_str())
            .collect();
        if ran.len() == 1 {
            let _ = writeln!(md, "{} ran only at {}: nothing to compare.\n", method.as_str(), ran[0]);
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::{RunConfig, Shard, test_row};
    use GazeMethod::*;
    use sightline_runner::{CollisionRecord, StageTiming};

    fn setting(label: &str, rows: Vec<Row>) -> Setting {
        Setting { label: label.into(), rows }
    }

    #[test]
    fn settings_pair_by_instance_against_the_first() {
        let moving = |r: Row| Row {
            collision: Some(CollisionRecord {
                tick: 5,
                time_s: 1.0,
                obstacle: "mover_1".into(),
                moving: true,
            }),
            ..r
        };
        // One decision every 0.5 s or 0.1 s of the rows' 5 s, at 4 or 6 ms.
        let timed = |calls: usize, median: f64, r: Row| Row {
            timings_ms: [("gaze".to_owned(), StageTiming { median, p95: median, calls, total: 0.0 })].into(),
            ..r
        };
        let slow = setting(
            "period=0.5",
            vec![
                timed(10, 4.0, test_row("t1", Optimised, true, 10.0)),
                test_row("t2", Optimised, true, 20.0),
                test_row("t3", Optimised, false, 1.0),
                test_row("t4", Optimised, true, 30.0),
                test_row("t1", Panning, true, 5.0),
            ],
        );
        let fast = setting(
            "period=0.1",
            vec![
                // t1 identical; t2 seen less; t3 gained; t4 lost to a mover; t5 only here.
                timed(50, 6.0, test_row("t1", Optimised, true, 10.0)),
                test_row("t2", Optimised, true, 16.0),
                test_row("t3", Optimised, true, 2.0),
                moving(test_row("t4", Optimised, false, 3.0)),
                test_row("t5", Optimised, true, 50.0),
            ],
        );
        let settings = [slow, fast];
        let c = compare(&settings);
        assert_eq!(c.len(), 1, "panning ran at one setting only");
        let opt = &c[0];
        assert_eq!((opt.method, opt.instances, opt.all_succeeded), (Optimised, 4, 2));
        let [reference, other] = &opt.settings[..] else { panic!("two settings") };
        assert_eq!((reference.successes, reference.gained, reference.lost), (3, 0, 0));
        assert_eq!(reference.identical_to_reference, 4);
        assert_eq!((other.successes, other.gained, other.lost), (3, 1, 1));
        assert_eq!(other.p_value, 1.0);
        assert_eq!((reference.moving_collisions, other.moving_collisions), (0, 1));
        assert_eq!(other.identical_to_reference, 1);
        // Over t1 and t2, the instances succeeded in at both settings.
        assert_eq!(reference.mean_coverage, Some(15.0));
        assert_eq!(other.mean_coverage, Some(13.0));
        assert_eq!(other.mean_seen_coverage, Some(6.5));
        // Only t1 has timings; they are not part of a row's identity.
        assert_eq!((reference.gaze_median_ms, reference.decisions_per_s), (Some(4.0), Some(2.0)));
        assert_eq!((other.gaze_median_ms, other.decisions_per_s), (Some(6.0), Some(10.0)));

        let md = markdown(&settings, &c);
        assert!(md.contains("| | period=0.5 | period=0.1 |"), "{md}");
        assert!(md.contains("| success [Wilson 95 %] | 3 / 4 [30.1–95.4 %] | 3 / 4 [30.1–95.4 %] |"), "{md}");
        assert!(md.contains("| – | 1 / 1, p = 1.000 |"), "{md}");
        assert!(md.contains("panning ran only at period=0.5"), "{md}");
    }

    fn write_run(dir: &std::path::Path, methods: &[GazeMethod], params: serde_json::Value, rows: &[Row]) {
        std::fs::create_dir_all(dir).unwrap();
        let config =
            RunConfig { benchmark: "dynamic".into(), methods: methods.to_vec(), params, shard: Shard::WHOLE };
        std::fs::write(dir.join(CONFIG_FILE), serde_json::to_string(&config).unwrap()).unwrap();
        let text: String = rows.iter().map(|r| serde_json::to_string(r).unwrap() + "\n").collect();
        std::fs::write(dir.join(crate::results::RESULTS_FILE), text).unwrap();
    }

    #[test]
    fn directories_of_one_setting_pool_and_settings_are_labelled_by_what_differs() {
        let tmp = tempfile::tempdir().unwrap();
        let params =
            |period: f64| serde_json::json!({ "tasks": 2, "gaze": { "period_s": period, "beam": 8 } });
        let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
        write_run(&a, &[Optimised], params(0.5), &[test_row("t1", Optimised, true, 1.0)]);
        write_run(&b, &[Panning], params(0.5), &[test_row("t1", Panning, true, 1.0)]);
        write_run(&c, &[Optimised, Panning], params(0.2), &[test_row("t1", Optimised, false, 1.0)]);
        let settings = load(&[a.clone(), b.clone(), c.clone()], None).unwrap();
        let labels: Vec<&str> = settings.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["gaze.period_s=0.5", "gaze.period_s=0.2"]);
        assert_eq!(settings[0].rows.len(), 2, "a and b pooled");
        let only = load(&[a.clone(), b.clone(), c.clone()], Some(&[Panning])).unwrap();
        assert!(only.iter().all(|s| s.rows.iter().all(|r| r.method == Panning)));
        let none = load(&[a.clone(), c.clone()], Some(&[LookAhead])).unwrap_err().to_string();
        assert!(none.contains("no directory has rows of look-ahead"), "{none}");

        // One setting only; a row twice in one setting; another benchmark.
        let one = load(&[a.clone(), b.clone()], None).unwrap_err().to_string();
        assert!(one.contains("nothing to compare"), "{one}");
        let twice = load(&[a.clone(), a.clone(), c.clone()], None).unwrap();
        assert_eq!(twice[0].rows.len(), 1, "the same episode twice counts once");
        let a2 = tmp.path().join("a2");
        write_run(&a2, &[Optimised], params(0.5), &[test_row("t1", Optimised, false, 1.0)]);
        let differ = load(&[a.clone(), a2, c.clone()], None).unwrap_err().to_string();
        assert!(
            differ.contains("t1 / optimised / seed 0 is in both") && differ.contains("different results"),
            "{differ}"
        );
        let d = tmp.path().join("d");
        write_run(&d, &[Optimised], params(0.1), &[]);
        let config = std::fs::read_to_string(d.join(CONFIG_FILE)).unwrap().replace("\"dynamic\"", "\"2d\"");
        std::fs::write(d.join(CONFIG_FILE), config).unwrap();
        let other = load(&[a, d], None).unwrap_err().to_string();
        assert!(other.contains("is a `dynamic` run but") && other.contains("`2d` run"), "{other}");
    }
}
