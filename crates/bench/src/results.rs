//! Result rows, the run's configuration, the append-only results file, shards
//! and merging.
//!
//! A run directory holds `config.json` (what was run: the benchmark, its
//! parameters, the methods, the shard) and `results.jsonl`, one [`Row`] per
//! finished episode, appended and flushed as episodes finish. A rerun with the
//! same directory reads the rows back and skips their keys; a last line cut
//! short by a crash is dropped and rewritten.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sightline_gaze::GazeMethod;
use sightline_runner::{CollisionRecord, Outcome, RunError, StageTiming, Summary};
use sightline_scene::SceneError;

use crate::tasks::TaskSpec;

/// The results file of a run directory.
pub const RESULTS_FILE: &str = "results.jsonl";
/// A finished run's rows as published (`gzip -9n results.jsonl`), read when
/// there is no `results.jsonl`.
pub const RESULTS_FILE_GZ: &str = "results.jsonl.gz";
/// The configuration file of a run directory.
pub const CONFIG_FILE: &str = "config.json";
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: not a result row: {message}")]
    BadRow { path: PathBuf, line: usize, message: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("{task} ({method})")]
    Run {
        task: String,
        method: GazeMethod,
        #[source]
        source: RunError,
    },
}

impl BenchError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_owned(), source }
    }

    pub(crate) fn run(task: &TaskSpec, source: RunError) -> Self {
        Self::Run { task: task.task.clone(), method: task.method, source }
    }
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The task: a 3D scene's name, `env{e}/pair{p}` in 2D, `dynamic_{k}` (a generated scene's name).
    pub task: String,
    /// The group the report tabulates by: the 3D scene, `2d`, or `random_dynamic`.
    pub scene: String,
    pub method: GazeMethod,
    pub seed: u64,
    pub outcome: Outcome,
    pub success: bool,
    /// Ever-observed cells/voxels over the whole workspace, in percent (the
    /// paper's figure: FOV-stamped, occlusion ignored).
    pub coverage_percent: f64,
    /// FOV-stamped voxels of the room's interior below its walls' height (the
    /// whole map without a room), in percent of that region. Absent in rows
    /// written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub room_coverage_percent: Option<f64>,
    /// Voxels of the same region observed by a ray (free or occupied), in percent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seen_coverage_percent: Option<f64>,
    /// The first contact of a collision outcome: the obstacle and whether it moves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision: Option<CollisionRecord>,
    /// 2D only: the cells within camera range of the driven path, in percent
    /// of the workspace: no head could have covered more on that path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage_bound_percent: Option<f64>,
    /// Ticks (3D) or steps (2D) until the end.
    pub steps: u64,
    pub sim_time_s: f64,
    pub time_to_goal_s: Option<f64>,
    pub path_length_m: f64,
    /// `counts[a]`: entered cells whose age was `a` sensor updates, the last bin
    /// holding every age ≥ [`AGE_CLIP`](sightline_runner::AGE_CLIP).
    pub age_at_occupancy: Vec<u64>,
    /// Wall-clock: not deterministic, ignored when rows are compared.
    pub wall_time_s: f64,
    pub timings_ms: BTreeMap<String, StageTiming>,
}

/// What identifies an episode in a run: task, method, seed.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Key {
    pub task: String,
    /// The method's name ([`GazeMethod::as_str`]).
    pub method: &'static str,
    pub seed: u64,
}

impl std::fmt::Display for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} / {} / seed {}", self.task, self.method, self.seed)
    }
}

impl Row {
    pub fn key(&self) -> Key {
        Key { task: self.task.clone(), method: self.method.as_str(), seed: self.seed }
    }

    /// The row of a finished episode of `task`; `None` for an interrupted one.
    /// `coverage_bound_percent` is the 2D benchmark's bound on coverage.
    pub fn from_summary(task: &TaskSpec, s: Summary, coverage_bound_percent: Option<f64>) -> Option<Row> {
        (s.outcome != Outcome::Interrupted).then(|| Row {
            task: task.task.clone(),
            scene: task.scene.clone(),
            method: s.method,
            seed: s.seed,
            outcome: s.outcome,
            success: s.success,
            coverage_percent: s.coverage_percent,
            room_coverage_percent: Some(s.room_coverage_percent),
            seen_coverage_percent: Some(s.seen_coverage_percent),
            collision: s.collisions.first().cloned(),
            coverage_bound_percent,
            steps: s.ticks,
            sim_time_s: s.sim_time_s,
            time_to_goal_s: s.time_to_goal_s,
            path_length_m: s.path_length_m,
            age_at_occupancy: s.age_at_occupancy.counts,
            wall_time_s: s.wall_time_s,
            timings_ms: s.timings_ms,
        })
    }

    /// Whether the episode ended in a collision with a moving obstacle.
    pub fn hit_a_mover(&self) -> bool {
        self.outcome == Outcome::Collision && self.collision.as_ref().is_some_and(|c| c.moving)
    }

    /// The row without its wall-clock fields: what a deterministic rerun reproduces.
    pub fn deterministic(&self) -> Row {
        Row { wall_time_s: 0.0, timings_ms: BTreeMap::new(), ..self.clone() }
    }
}

/// `--shard K/N`: the K-th (1-based) of N disjoint slices of the task list,
/// task `i` belonging to slice `i mod N`, so every slice gets a mix of tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 1, count: 1 };

    pub fn contains(&self, position: usize) -> bool {
        position % self.count == self.index - 1
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("shard `{s}`: expected K/N with 1 ≤ K ≤ N, e.g. 2/8");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) =
            (k.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What a run directory holds: the benchmark and everything that decides its
/// rows, and the shard. Two directories can be merged when their benchmark
/// and parameters agree ([`merge`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// `2d`, `3d`, `scenes` or `dynamic`.
    pub benchmark: String,
    pub methods: Vec<GazeMethod>,
    /// The benchmark's own parameters (environment counts, seeds, scene contents, ...).
    pub params: serde_json::Value,
    pub shard: Shard,
}

impl RunConfig {
    /// The same run (shard included) with every method of `existing` and more:
    /// a new method compared against a finished run's rows, not rerunning them.
    fn extends(&self, existing: &RunConfig) -> bool {
        self.benchmark == existing.benchmark
            && self.params == existing.params
            && self.shard == existing.shard
            && existing.methods.iter().all(|m| self.methods.contains(m))
    }

    /// What makes `other` another run than this one, each as "what, this
    /// run's value, not other's", for a refusal to say: the shard, the
    /// methods `other` leaves out, and [`Self::parameter_differences`].
    fn differences(&self, other: &RunConfig) -> Vec<String> {
        let mut found = Vec::new();
        if self.shard != other.shard {
            found.push(format!("shard {}, not {}", self.shard, other.shard));
        }
        let left_out: Vec<&str> =
            self.methods.iter().filter(|m| !other.methods.contains(m)).map(|m| m.as_str()).collect();
        if !left_out.is_empty() {
            found.push(format!("the methods {} as well", left_out.join(", ")));
        }
        found.extend(self.parameter_differences(other));
        if found.is_empty() {
            found.push("another configuration".to_string());
        }
        found
    }

    /// The benchmark and each parameter ([`flat_params`]) that differ, as
    /// "what, this run's value, not other's"; a value too long to read (the
    /// scenes' texts) is only named.
    fn parameter_differences(&self, other: &RunConfig) -> Vec<String> {
        let mut found = Vec::new();
        if self.benchmark != other.benchmark {
            found.push(format!("the benchmark {}, not {}", self.benchmark, other.benchmark));
        }
        let flat = [flat_params(&self.params), flat_params(&other.params)];
        for name in differing_params(&flat) {
            let value = |f: &BTreeMap<String, String>| f.get(name).map_or(ABSENT.to_owned(), String::clone);
            let (mine, theirs) = (value(&flat[0]), value(&flat[1]));
            found.push(if mine.len().max(theirs.len()) <= 40 {
                format!("{name} {mine}, not {theirs}")
            } else {
                format!("other {name}")
            });
        }
        found
    }
}

/// How a parameter that one run has and another has not reads.
pub(crate) const ABSENT: &str = "(absent)";

/// A run's parameters as dotted paths into nested objects (`gaze.period_s`)
/// and their values as JSON text (arrays, such as the scenes, whole).
pub(crate) fn flat_params(params: &serde_json::Value) -> BTreeMap<String, String> {
    fn flatten(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, String>) {
        match value {
            serde_json::Value::Object(fields) => {
                for (name, v) in fields {
                    let path = if prefix.is_empty() { name.clone() } else { format!("{prefix}.{name}") };
                    flatten(&path, v, out);
                }
            }
            other => {
                out.insert(prefix.to_owned(), other.to_string());
            }
        }
    }
    let mut out = BTreeMap::new();
    flatten("", params, &mut out);
    out
}

/// The parameters of [`flat_params`] that are not the same in all of `flat`.
pub(crate) fn differing_params(flat: &[BTreeMap<String, String>]) -> Vec<&String> {
    let names: BTreeSet<&String> = flat.iter().flat_map(|f| f.keys()).collect();
    names.into_iter().filter(|name| flat.iter().any(|f| f.get(*name) != flat[0].get(*name))).collect()
}

/// Reads `DIR/config.json`; `None` when there is none.
pub fn read_config(dir: &Path) -> Result<Option<RunConfig>, BenchError> {
    let path = dir.join(CONFIG_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).map(Some).map_err(|err| {
            BenchError::Invalid(format!("{}: not a run configuration: {err}", path.display()))
        }),
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(err) => Err(BenchError::io(&path, err)),
    }
}

fn write_config(dir: &Path, config: &RunConfig) -> Result<(), BenchError> {
    let path = dir.join(CONFIG_FILE);
    let text = serde_json::to_string_pretty(config).expect("a run configuration serialises");
    std::fs::write(&path, text + "\n").map_err(|err| BenchError::io(&path, err))
}

/// Reads every row of the results file `path` (none if it does not exist). A
/// last line without its newline that does not parse (a crash mid-write) is
/// left out; `truncate_to` then says where the good part ends.
fn read_rows_at(path: &Path) -> Result<(Vec<Row>, Option<u64>), BenchError> {
    match File::open(path) {
        Ok(file) => read_rows_from(path, BufReader::new(file)),
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Ok((Vec::new(), None)),
        Err(err) => Err(BenchError::io(path, err)),
    }
}

/// [`read_rows_at`] of the lines of `reader`, which reads `path`.
fn read_rows_from(path: &Path, mut reader: impl BufRead) -> Result<(Vec<Row>, Option<u64>), BenchError> {
    let mut rows = Vec::new();
    let mut good_end = 0u64;
    let mut line = String::new();
    let mut number = 0;
    loop {
        line.clear();
        let read = reader.read_line(&mut line).map_err(|err| BenchError::io(path, err))?;
        if read == 0 {
            return Ok((rows, None));
        }
        number += 1;
        let complete = line.ends_with('\n');
        if line.trim().is_empty() && complete {
            good_end += read as u64;
            continue;
        }
        if !complete {
            // The last write was cut short (rows are written with their newline).
            return Ok((rows, Some(good_end)));
        }
        let row = serde_json::from_str::<Row>(line.trim_end()).map_err(|err| BenchError::BadRow {
            path: path.to_owned(),
            line: number,
            message: err.to_string(),
        })?;
        rows.push(row);
        good_end += read as u64;
    }
}

/// Every row of a run directory, in file order: of `results.jsonl`, or of
/// the published `results.jsonl.gz` when there is no `results.jsonl`.
pub fn read_rows(dir: &Path) -> Result<Vec<Row>, BenchError> {
    let (plain, packed) = (dir.join(RESULTS_FILE), dir.join(RESULTS_FILE_GZ));
    if !plain.exists() && packed.exists() {
        let file = File::open(&packed).map_err(|err| BenchError::io(&packed, err))?;
        let (rows, cut) = read_rows_from(&packed, BufReader::new(flate2::read::GzDecoder::new(file)))?;
        if cut.is_some() {
            return Err(BenchError::Invalid(format!("{}: its last row is cut short", packed.display())));
        }
        return Ok(rows);
    }
    Ok(read_rows_at(&plain)?.0)
}

/// An open run directory: the rows so far, and the file new rows go to.
#[derive(Debug)]
pub struct ResultStore {
    path: PathBuf,
    file: File,
    done: BTreeSet<Key>,
}

impl ResultStore {
    /// Opens (creating) `dir` for `config`. An existing directory must hold
    /// the same run (the same configuration, shard included), or the same run
    /// with fewer methods (its configuration then takes `config`'s methods);
    /// its rows are kept.
    pub fn open(dir: &Path, config: &RunConfig) -> Result<(Self, Vec<Row>), BenchError> {
        std::fs::create_dir_all(dir).map_err(|err| BenchError::io(dir, err))?;
        match read_config(dir)? {
            Some(existing) if existing == *config => {}
            Some(existing) if config.extends(&existing) => write_config(dir, config)?,
            Some(existing) => {
                return Err(BenchError::Invalid(format!(
                    "{} holds another run ({}); use a new --out directory",
                    dir.display(),
                    existing.differences(config).join("; ")
                )));
            }
            None => write_config(dir, config)?,
        }
        let path = dir.join(RESULTS_FILE);
        let (rows, truncate_to) = read_rows_at(&path)?;
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|err| BenchError::io(&path, err))?;
        if let Some(len) = truncate_to {
            file.set_len(len).map_err(|err| BenchError::io(&path, err))?;
        }
        let done = rows.iter().map(Row::key).collect();
        Ok((Self { path, file, done }, rows))
    }

    pub fn is_done(&self, key: &Key) -> bool {
        self.done.contains(key)
    }

    /// Appends one row and flushes it to the file.
    pub fn append(&mut self, row: &Row) -> Result<(), BenchError> {
        let mut line = serde_json::to_string(row).expect("a row serialises");
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(|err| BenchError::io(&self.path, err))?;
        self.file.flush().map_err(|err| BenchError::io(&self.path, err))?;
        self.done.insert(row.key());
        Ok(())
    }
}

/// Combines the run directories `inputs` into `out` (which must not hold
/// results yet): shards of one run, or runs of the same benchmark and
/// parameters with other methods (a method added later, in a run of its own).
/// Rejects inputs of different benchmarks or parameters, two inputs of a
/// method that are not distinct shards of one split, and any episode present
/// in two inputs (saying whether their results differ). The merged run has
/// every input's methods, or only the methods `only` names (each must be in
/// an input); its rows are written sorted by key; returns how many.
pub fn merge(inputs: &[PathBuf], out: &Path, only: Option<&[GazeMethod]>) -> Result<usize, BenchError> {
    if inputs.is_empty() {
        return Err(BenchError::Invalid("merge needs at least one run directory".into()));
    }
    let mut configs = Vec::new();
    for dir in inputs {
        let mut config = read_config(dir)?.ok_or_else(|| {
            BenchError::Invalid(format!("{}: no {CONFIG_FILE}; not a run directory", dir.display()))
        })?;
        if let Some(only) = only {
            config.methods.retain(|m| only.contains(m));
        }
        configs.push(config);
    }
    for method in only.unwrap_or_default() {
        if !configs.iter().any(|c| c.methods.contains(method)) {
            return Err(BenchError::Invalid(format!("no input directory ran {}", method.as_str())));
        }
    }
    let first = &configs[0];
    for (dir, config) in inputs.iter().zip(&configs) {
        if config.benchmark != first.benchmark || config.params != first.params {
            return Err(BenchError::Invalid(format!(
                "{} and {} hold different runs ({})",
                inputs[0].display(),
                dir.display(),
                first.parameter_differences(config).join("; ")
            )));
        }
    }
    // Two inputs that share a method must be distinct slices of one split.
    for (a, (dir_a, config_a)) in inputs.iter().zip(&configs).enumerate() {
        for (dir_b, config_b) in inputs.iter().zip(&configs).skip(a + 1) {
            if !config_a.methods.iter().any(|m| config_b.methods.contains(m)) {
                continue;
            }
            if config_a.shard.count != config_b.shard.count {
                return Err(BenchError::Invalid(format!(
                    "{} is shard {} but {} is shard {}: shards of different splits overlap",
                    dir_a.display(),
                    config_a.shard,
                    dir_b.display(),
                    config_b.shard
                )));
            }
            if config_a.shard.index == config_b.shard.index {
                return Err(BenchError::Invalid(format!(
                    "{} and {} are both shard {} of a method",
                    dir_a.display(),
                    dir_b.display(),
                    config_a.shard
                )));
            }
        }
    }
    let methods: Vec<GazeMethod> =
        GazeMethod::ALL.into_iter().filter(|m| configs.iter().any(|c| c.methods.contains(m))).collect();
    let mut merged: BTreeMap<Key, (Row, &PathBuf)> = BTreeMap::new();
    for (dir, config) in inputs.iter().zip(&configs) {
        for row in read_rows(dir)?.into_iter().filter(|r| config.methods.contains(&r.method)) {
            let key = row.key();
            if let Some((kept, from)) = merged.get(&key) {
                let how = if kept.deterministic() == row.deterministic() {
                    "with the same result"
                } else {
                    "with different results"
                };
                return Err(BenchError::Invalid(format!(
                    "{key} is in both {} and {} ({how}): overlapping shards",
                    from.display(),
                    dir.display()
                )));
            }
            merged.insert(key, (row, dir));
        }
    }
    if !read_rows(out)?.is_empty() {
        return Err(BenchError::Invalid(format!("{} already holds results", out.display())));
    }
    std::fs::create_dir_all(out).map_err(|err| BenchError::io(out, err))?;
    // The merged directory is the whole run: rerunning it fills in missing shards.
    let config = RunConfig { methods, shard: Shard::WHOLE, ..first.clone() };
    write_config(out, &config)?;
    let path = out.join(RESULTS_FILE);
    let mut text = String::new();
    for (row, _) in merged.values() {
        text.push_str(&serde_json::to_string(row).expect("a row serialises"));
        text.push('\n');
    }
    std::fs::write(&path, text).map_err(|err| BenchError::io(&path, err))?;
    Ok(merged.len())
}

/// A row for tests: a success reaches the goal, a failure is a collision
/// without its record; room and seen coverage are twice and half `coverage`.
#[cfg(test)]
pub(crate) fn test_row(task: &str, method: GazeMethod, success: bool, coverage: f64) -> Row {
    let mut ages = vec![0; sightline_runner::AGE_CLIP as usize + 1];
    ages[if success { 1 } else { 50 }] = 2;
    Row {
        task: task.into(),
        scene: "s".into(),
        method,
        seed: 0,
        outcome: if success { Outcome::Goal } else { Outcome::Collision },
        success,
        coverage_percent: coverage,
        room_coverage_percent: Some(2.0 * coverage),
        seen_coverage_percent: Some(coverage / 2.0),
        collision: None,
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

#[cfg(test)]
mod tests {
    use super::*;

    fn config(methods: &[GazeMethod], tasks: u32) -> RunConfig {
        RunConfig {
            benchmark: "dynamic".into(),
            methods: methods.to_vec(),
            params: serde_json::json!({ "tasks": tasks }),
            shard: Shard::WHOLE,
        }
    }

    #[test]
    fn a_run_reopens_with_more_methods_but_not_with_fewer_or_other_parameters() {
        let dir = tempfile::tempdir().unwrap();
        let paper = config(&GazeMethod::PAPER, 200);
        drop(ResultStore::open(dir.path(), &paper).unwrap());
        drop(ResultStore::open(dir.path(), &paper).unwrap());
        let more = config(&GazeMethod::ALL, 200);
        drop(ResultStore::open(dir.path(), &more).expect("a method added"));
        assert_eq!(read_config(dir.path()).unwrap(), Some(more.clone()));
        let fewer = config(&GazeMethod::PAPER, 200);
        assert!(matches!(ResultStore::open(dir.path(), &fewer), Err(BenchError::Invalid(_))));
        let other = config(&GazeMethod::ALL, 40);
        assert!(matches!(ResultStore::open(dir.path(), &other), Err(BenchError::Invalid(_))));
        let shard = RunConfig { shard: Shard { index: 1, count: 2 }, ..more.clone() };
        assert!(matches!(ResultStore::open(dir.path(), &shard), Err(BenchError::Invalid(_))));
        // The refusal says what differs, not the whole configuration.
        let refusal = |config: &RunConfig| match ResultStore::open(dir.path(), config) {
            Err(BenchError::Invalid(message)) => message,
            other => panic!("not refused: {other:?}"),
        };
        assert!(refusal(&shard).contains("holds another run (shard 1/1, not 1/2)"), "{}", refusal(&shard));
        assert!(refusal(&other).contains("(tasks 200, not 40)"), "{}", refusal(&other));
        assert!(refusal(&fewer).contains("(the methods horizon, "), "{}", refusal(&fewer));
        let scenes = RunConfig {
            benchmark: "3d".into(),
            params: serde_json::json!({ "tasks": 200, "scenes": [{ "name": "free", "ron": "(seed: 1, time_limit_s: 120.0)" }] }),
            ..more
        };
        let message = refusal(&scenes);
        assert!(message.contains("(the benchmark dynamic, not 3d; other scenes)"), "{message}");
    }

    fn write_run(dir: &Path, config: &RunConfig, rows: &[Row]) {
        std::fs::create_dir_all(dir).unwrap();
        write_config(dir, config).unwrap();
        let text: String = rows.iter().map(|r| serde_json::to_string(r).unwrap() + "\n").collect();
        std::fs::write(dir.join(RESULTS_FILE), text).unwrap();
    }

    #[test]
    fn published_rows_are_read_from_the_gzipped_file_when_there_is_no_plain_one() {
        use std::io::Write as _;
        let dir = tempfile::tempdir().unwrap();
        let rows = [
            test_row("t1", GazeMethod::Constant, true, 1.0),
            test_row("t2", GazeMethod::Optimised, false, 2.0),
        ];
        let text: String = rows.iter().map(|r| serde_json::to_string(r).unwrap() + "\n").collect();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(text.as_bytes()).unwrap();
        std::fs::write(dir.path().join(RESULTS_FILE_GZ), gz.finish().unwrap()).unwrap();
        assert_eq!(read_rows(dir.path()).unwrap(), rows);
        // A plain file, when there is one, is the run's.
        std::fs::write(dir.path().join(RESULTS_FILE), &text[..text.find('\n').unwrap() + 1]).unwrap();
        assert_eq!(read_rows(dir.path()).unwrap(), rows[..1]);
        // A cut-short published file is an error, not a silently shorter run.
        std::fs::remove_file(dir.path().join(RESULTS_FILE)).unwrap();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(&text.as_bytes()[..text.len() - 5]).unwrap();
        std::fs::write(dir.path().join(RESULTS_FILE_GZ), gz.finish().unwrap()).unwrap();
        let err = read_rows(dir.path()).unwrap_err().to_string();
        assert!(err.contains("cut short"), "{err}");
    }

    #[test]
    fn rows_read_back_hold_the_very_floats_written() {
        // Coverages of 4 194 304-voxel maps from a published run, each of
        // which serde_json's default float parser read back one ulp off
        // (the rows of merged and resumed runs are parsed and written again).
        let coverages = [19.580626487731934, 13.310718536376953, 19.542551040649414, 9.336376190185547];
        let dir = tempfile::tempdir().unwrap();
        let rows: Vec<Row> = coverages
            .iter()
            .enumerate()
            .map(|(n, &c)| Row {
                coverage_percent: c,
                ..test_row(&format!("t{n}"), GazeMethod::Optimised, true, 1.0)
            })
            .collect();
        let text: String = rows.iter().map(|r| serde_json::to_string(r).unwrap() + "\n").collect();
        std::fs::write(dir.path().join(RESULTS_FILE), text).unwrap();
        let read: Vec<u64> =
            read_rows(dir.path()).unwrap().iter().map(|r| r.coverage_percent.to_bits()).collect();
        assert_eq!(read, coverages.map(f64::to_bits));
    }

    #[test]
    fn runs_of_other_methods_merge_into_one_run_of_every_method() {
        use GazeMethod::*;
        let tmp = tempfile::tempdir().unwrap();
        let dir = |name: &str| tmp.path().join(name);
        let halves = |method| {
            let rows = [test_row("t1", method, true, 1.0), test_row("t2", method, false, 2.0)];
            [1, 2].map(|index| {
                let config = RunConfig { shard: Shard { index, count: 2 }, ..config(&[method], 2) };
                (config, rows[index - 1].clone())
            })
        };
        // Optimised in two shards, Constant whole.
        for (n, (config, row)) in halves(Optimised).into_iter().enumerate() {
            write_run(&dir(&format!("optimised{n}")), &config, &[row]);
        }
        let constant = [test_row("t1", Constant, true, 1.0), test_row("t2", Constant, true, 1.0)];
        write_run(&dir("constant"), &config(&[Constant], 2), &constant);
        let inputs = [dir("optimised1"), dir("constant"), dir("optimised0")];
        assert_eq!(merge(&inputs, &dir("all"), None).unwrap(), 4);
        let merged = read_config(&dir("all")).unwrap().unwrap();
        assert_eq!(merged, config(&[Constant, Optimised], 2), "every method, paper order, whole");
        assert_eq!(read_rows(&dir("all")).unwrap().len(), 4);

        // The same method twice in one shard, and other parameters, are refused.
        // Only some methods: the others' rows and overlaps are left out.
        let only =
            merge(&[dir("constant"), dir("optimised0"), dir("constant")], &dir("only"), Some(&[Optimised]));
        assert_eq!(only.unwrap(), 1);
        assert_eq!(read_config(&dir("only")).unwrap().unwrap(), config(&[Optimised], 2));
        let missing = merge(&[dir("constant")], &dir("missing"), Some(&[Panning])).unwrap_err().to_string();
        assert!(missing.contains("no input directory ran panning"), "{missing}");

        let twice = merge(&[dir("constant"), dir("constant")], &dir("twice"), None).unwrap_err().to_string();
        assert!(twice.contains("both shard 1/1 of a method"), "{twice}");
        write_run(&dir("other"), &config(&[Panning], 3), &[]);
        let other = merge(&[dir("constant"), dir("other")], &dir("bad"), None).unwrap_err().to_string();
        assert!(other.contains("hold different runs (tasks 2, not 3)"), "{other}");
    }
}
