//! The task list and its parallel, resumable execution.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use sightline_gaze::GazeMethod;

use crate::results::{BenchError, Key, ResultStore, Row, Shard};

/// One episode to run.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    pub task: String,
    pub scene: String,
    pub method: GazeMethod,
    pub seed: u64,
    /// The environment (2D) or the scene (3D) index in the run's list.
    pub env: usize,
    /// The start/goal pair within the environment (2D; 0 in 3D).
    pub pair: usize,
}

impl TaskSpec {
    pub fn key(&self) -> Key {
        Key { task: self.task.clone(), method: self.method.as_str(), seed: self.seed }
    }
}

/// What [`execute`] did.
#[derive(Debug, Clone)]
pub struct Execution {
    /// Episodes run now.
    pub ran: usize,
    /// Episodes of the shard that were already in the results.
    pub skipped: usize,
    /// Stopped by the interrupt before every episode finished.
    pub interrupted: bool,
    pub wall_time_s: f64,
}

/// Runs the shard's tasks that `store` does not hold yet, `jobs` at a time,
/// appending each row as it finishes. `run` returns `None` when it saw the
/// interrupt; then no row is written and no new task starts. The first error
/// stops the run (finished rows are kept) and is returned.
pub fn execute<F>(
    tasks: &[TaskSpec],
    shard: Shard,
    store: &mut ResultStore,
    jobs: usize,
    interrupt: &AtomicBool,
    show_progress: bool,
    run: F,
) -> Result<Execution, BenchError>
where
    F: Fn(&TaskSpec, &AtomicBool) -> Result<Option<Row>, BenchError> + Sync,
{
    let started = Instant::now();
    let mine: Vec<&TaskSpec> =
        tasks.iter().enumerate().filter(|(i, _)| shard.contains(*i)).map(|(_, t)| t).collect();
    let pending: Vec<&TaskSpec> = mine.iter().copied().filter(|t| !store.is_done(&t.key())).collect();
    let skipped = mine.len() - pending.len();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .map_err(|err| BenchError::Invalid(format!("thread pool: {err}")))?;

    let bar = if show_progress && std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(pending.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} eta {eta} {msg}")
                .expect("a valid progress template")
                .progress_chars("=> "),
        );
        bar.enable_steady_tick(Duration::from_millis(500));
        bar
    } else {
        ProgressBar::hidden()
    };
    let mut tally: BTreeMap<usize, (GazeMethod, usize, usize)> = BTreeMap::new();
    let stop = AtomicBool::new(false);
    let halted = || stop.load(Ordering::Relaxed) || interrupt.load(Ordering::Relaxed);
    let (tx, rx) = mpsc::channel::<Result<Option<Row>, BenchError>>();
    let mut ran = 0;
    let mut failure = None;
    std::thread::scope(|scope| {
        let run = &run;
        let pending = &pending;
        let halted = &halted;
        scope.spawn(move || {
            pool.install(|| {
                pending.par_iter().for_each_with(tx, |tx, task| {
                    if halted() {
                        return;
                    }
                    // The receiver lives until every sender is dropped.
                    let _ = tx.send(run(task, interrupt));
                });
            });
        });
        for result in rx {
            match result.and_then(|row| row.map(|row| store.append(&row).map(|()| row)).transpose()) {
                Ok(Some(row)) => {
                    ran += 1;
                    let order = GazeMethod::ALL.iter().position(|m| *m == row.method).unwrap_or(usize::MAX);
                    let entry = tally.entry(order).or_insert((row.method, 0, 0));
                    entry.1 += row.success as usize;
                    entry.2 += 1;
                    bar.inc(1);
                    bar.set_message(
                        tally
                            .values()
                            .map(|(m, ok, n)| format!("{m} {ok}/{n}"))
                            .collect::<Vec<_>>()
                            .join(" · "),
                    );
                }
                Ok(None) => {}
                Err(err) => {
                    stop.store(true, Ordering::Relaxed);
                    failure.get_or_insert(err);
                }
            }
        }
    });
    bar.finish_and_clear();
    if let Some(err) = failure {
        return Err(err);
    }
    Ok(Execution {
        ran,
        skipped,
        interrupted: ran + skipped < mine.len(),
        wall_time_s: started.elapsed().as_secs_f64(),
    })
}
