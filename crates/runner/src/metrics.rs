//! The episode's measurements: stage timings and the paper's age at occupancy.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sightline_core::BasePose;
use sightline_core::robot::{JointState, RobotModel};
use sightline_core::world::Workspace;
use sightline_mapping::{MappingError, SweptVolume, VoxelMap};

/// Ages at occupancy are clipped here (sensor updates), as in the paper's Fig. 7.
pub const AGE_CLIP: u32 = 100;

/// Median and 95th percentile of one stage's time per call, and the total
/// over the episode, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageTiming {
    pub median: f64,
    pub p95: f64,
    pub calls: usize,
    /// All calls together: what the stage cost the episode's wall time (rare
    /// slow calls hide beyond the p95). Absent (0) in results written before it.
    #[serde(default)]
    pub total: f64,
}

impl StageTiming {
    /// Median, p95, count and sum of the samples (ms); `None` when there are none.
    pub fn of(samples: &mut [f64]) -> Option<Self> {
        if samples.is_empty() {
            return None;
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        let total = samples.iter().sum();
        Some(Self { median: at(0.5), p95: at(0.95), calls: samples.len(), total })
    }
}

/// Wall-clock durations per stage of the loop (the only thing in an episode
/// that reads the clock).
#[derive(Debug, Default)]
pub struct Timings {
    samples: BTreeMap<&'static str, Vec<f64>>,
}

impl Timings {
    /// Runs `f`, adding its duration to `stage`.
    pub fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.add(stage, start.elapsed());
        out
    }

    /// Adds one measured duration to `stage`.
    pub fn add(&mut self, stage: &'static str, duration: std::time::Duration) {
        self.samples.entry(stage).or_default().push(duration.as_secs_f64() * 1e3);
    }

    /// The latest sample of each stage (ms).
    pub fn latest(&self) -> impl Iterator<Item = (&'static str, f64)> + '_ {
        self.samples.iter().filter_map(|(stage, samples)| samples.last().map(|v| (*stage, *v)))
    }

    /// Median and p95 per stage.
    pub fn summarise(mut self) -> BTreeMap<String, StageTiming> {
        self.samples
            .iter_mut()
            .filter_map(|(stage, samples)| StageTiming::of(samples).map(|t| (stage.to_string(), t)))
            .collect()
    }
}

/// How old (in sensor updates since last inside the FOV frustum) each voxel was
/// when the robot's body entered it: `counts[a]` voxels had age `a`, the last
/// bin holding every age ≥ [`AGE_CLIP`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgeHistogram {
    pub counts: Vec<u64>,
}

impl Default for AgeHistogram {
    fn default() -> Self {
        Self { counts: vec![0; AGE_CLIP as usize + 1] }
    }
}

impl AgeHistogram {
    pub fn record(&mut self, age: u32) {
        self.counts[age.min(AGE_CLIP) as usize] += 1;
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Share of entered voxels whose age was at least `age`.
    pub fn share_at_least(&self, age: u32) -> f64 {
        let total = self.total();
        if total == 0 {
            return 0.0;
        }
        self.counts[age.min(AGE_CLIP) as usize..].iter().sum::<u64>() as f64 / total as f64
    }
}

/// The voxels the robot's body occupies, to find the ones it newly enters.
#[derive(Debug)]
pub(crate) struct BodyVoxels {
    volume: SweptVolume,
    inside: Vec<usize>,
}

impl BodyVoxels {
    pub(crate) fn new(workspace: &Workspace) -> Self {
        Self { volume: SweptVolume::new(workspace), inside: Vec::new() }
    }

    /// Moves the body to its current state and records the age of every voxel it entered.
    pub(crate) fn update(
        &mut self,
        robot: &RobotModel,
        base: &BasePose,
        joints: &JointState,
        map: &VoxelMap,
        ages: &mut AgeHistogram,
    ) -> Result<(), MappingError> {
        self.volume.compute(robot, &[(*base, *joints)], 1, None)?;
        let grid = *self.volume.grid();
        let bounds = self.volume.bounds();
        let mut inside = Vec::new();
        for k in bounds.min[2]..bounds.end[2] {
            for j in bounds.min[1]..bounds.end[1] {
                for i in bounds.min[0]..bounds.end[0] {
                    let index = grid.index(i, j, k);
                    if self.volume.time_index(index) != 0 {
                        inside.push(index);
                    }
                }
            }
        }
        // Both lists are in index order (k, j, i nested): entered = inside \ previous.
        let mut previous = self.inside.iter().peekable();
        for &index in &inside {
            while previous.next_if(|&&p| p < index).is_some() {}
            if previous.peek() != Some(&&index) {
                ages.record(map.age(index));
            }
        }
        self.inside = inside;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_clips_and_shares() {
        let mut h = AgeHistogram::default();
        for age in [0, 5, 100, 250] {
            h.record(age);
        }
        assert_eq!(h.total(), 4);
        assert_eq!(h.counts[100], 2);
        assert_eq!(h.share_at_least(100), 0.5);
        assert_eq!(h.share_at_least(1), 0.75);
    }

    #[test]
    fn body_voxels_count_each_entered_voxel_once() {
        let workspace = Workspace { nx: 64, ny: 64, nz: 32, voxel_size: 0.05, origin: None };
        let robot = RobotModel::builtin_hsr();
        let map = VoxelMap::new(&workspace);
        let mut body = BodyVoxels::new(&workspace);
        let mut ages = AgeHistogram::default();
        let joints = JointState::default();
        body.update(&robot, &BasePose::new(0.0, 0.0, 0.0), &joints, &map, &mut ages).unwrap();
        let first = ages.total();
        assert!(first > 500, "the body fills many voxels: {first}");
        body.update(&robot, &BasePose::new(0.0, 0.0, 0.0), &joints, &map, &mut ages).unwrap();
        assert_eq!(ages.total(), first, "standing still enters nothing");
        body.update(&robot, &BasePose::new(0.05, 0.0, 0.0), &joints, &map, &mut ages).unwrap();
        let entered = ages.total() - first;
        assert!(entered > 0 && entered < first / 4, "one voxel forward enters a thin slice: {entered}");
    }
}
