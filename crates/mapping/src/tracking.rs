//! Moving obstacles tracked from the map alone: clusters of occupied ground
//! cells, followed from update to update under a constant-velocity model.
//!
//! Each update sees the map projected on the ground ([`GroundView`]: per
//! column, whether a voxel of the height band is occupied, and whether the
//! column was observed since the last update). Clusters are the 8-connected
//! groups of occupied, observed cells no wider than `max_extent_m` (walls and
//! furniture runs are wider and never tracked) and of at least `min_cells`
//! (depth-noise speckles are smaller). A cluster that holds a cell which
//! appeared since the previous update starts a track; later clusters join the
//! track whose predicted position is nearest, within `gate_m`.
//!
//! A track moves only when cells of its previous footprint have vanished
//! (seen free again) within `window_s`: an obstacle revealed bit by bit as the
//! robot drives round it appears but never vanishes, so its drifting centroid
//! gives it no velocity. A moving track's velocity is the least-squares slope
//! of its centroids over the last `window_s`. Its confidence grows with the
//! time it has been tracked (full after `full_confidence_s`) and decays with
//! the time since it was last seen (time constant `unseen_decay_s`); a track
//! unseen for `forget_s` is dropped.

use std::collections::VecDeque;

use crate::{GridGeometry, HeightBand};

/// Parameters of [`MotionTracker`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// The heights whose occupied voxels make a column occupied.
    pub band: HeightBand,
    pub min_cells: usize,
    pub max_extent_m: f64,
    pub gate_m: f64,
    pub window_s: f64,
    pub full_confidence_s: f64,
    pub unseen_decay_s: f64,
    pub forget_s: f64,
}

impl Default for TrackerParams {
    /// People and boxes of the benchmarks' sizes (0.3–0.8 m) at walking-robot
    /// speeds (≤ 0.3 m/s) on 5 cm voxels, seen at the gaze's 2 Hz or faster.
    fn default() -> Self {
        Self {
            band: HeightBand::HSR,
            min_cells: 3,
            max_extent_m: 1.0,
            gate_m: 0.3,
            window_s: 2.0,
            full_confidence_s: 1.0,
            unseen_decay_s: 1.5,
            forget_s: 4.0,
        }
    }
}

/// The map on the ground, as one tracker update sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundView {
    pub nx: u32,
    pub ny: u32,
    pub voxel_size: f64,
    /// The world xy of cell (0, 0)'s minimum corner.
    pub origin: [f64; 2],
    /// Per cell (x fastest): a voxel of the band is occupied.
    pub occupied: Vec<bool>,
    /// Per cell: a voxel of the band was observed since the last update.
    pub observed: Vec<bool>,
}

impl GroundView {
    /// An empty view (nothing occupied, nothing observed) of `grid`'s ground.
    pub fn empty(grid: &GridGeometry) -> Self {
        let cells = (grid.nx * grid.ny) as usize;
        Self {
            nx: grid.nx,
            ny: grid.ny,
            voxel_size: grid.voxel_size,
            origin: [grid.origin.x, grid.origin.y],
            occupied: vec![false; cells],
            observed: vec![false; cells],
        }
    }

    /// The view of a map: its log-odds (NaN unknown), the log-odds above
    /// which a voxel is occupied, its "last observed" stamps, and the stamp a
    /// voxel must exceed to count as observed since the last update.
    ///
    /// # Panics
    /// If `log_odds` or `stamps` do not hold one value per voxel.
    pub fn of_map(
        grid: &GridGeometry,
        log_odds: &[f32],
        occupied_above: f32,
        stamps: &[u32],
        observed_after: u32,
        band: HeightBand,
    ) -> Self {
        assert!(log_odds.len() == grid.len() && stamps.len() == grid.len(), "one value per voxel");
        let mut view = Self::empty(grid);
        let nx = grid.nx as usize;
        for k in band.layers(grid) {
            for j in 0..grid.ny {
                let start = grid.row_start(j, k);
                let cells = j as usize * nx..(j as usize + 1) * nx;
                let row = log_odds[start..start + nx].iter().zip(&stamps[start..start + nx]);
                let out = view.occupied[cells.clone()].iter_mut().zip(&mut view.observed[cells]);
                for ((&l, &stamp), (occupied, observed)) in row.zip(out) {
                    *occupied |= l > occupied_above;
                    *observed |= stamp > observed_after;
                }
            }
        }
        view
    }

    fn centre(&self, cell: usize) -> [f64; 2] {
        let (i, j) = (cell % self.nx as usize, cell / self.nx as usize);
        [
            self.origin[0] + (i as f64 + 0.5) * self.voxel_size,
            self.origin[1] + (j as f64 + 0.5) * self.voxel_size,
        ]
    }
}

/// One tracked obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub id: u32,
    /// Its centroid when last seen (world xy, m).
    pub position: [f64; 2],
    /// m/s; zero unless the track moves.
    pub velocity: [f64; 2],
    /// The farthest cell centre from the centroid plus half a cell (m).
    pub radius: f64,
    pub first_seen_s: f64,
    pub last_seen_s: f64,
    /// Whether cells of its footprint had vanished within the window when it was last seen.
    pub moving: bool,
    history: VecDeque<(f64, [f64; 2])>,
    cells: Vec<usize>,
    vanished_s: Option<f64>,
}

impl Track {
    /// Where the constant-velocity model puts it at `time`.
    pub fn position_at(&self, time: f64) -> [f64; 2] {
        let dt = time - self.last_seen_s;
        [self.position[0] + self.velocity[0] * dt, self.position[1] + self.velocity[1] * dt]
    }

    /// In [0, 1]: grows with the time tracked, decays with the time unseen.
    pub fn confidence(&self, time: f64, params: &TrackerParams) -> f64 {
        let tracked = ((self.last_seen_s - self.first_seen_s) / params.full_confidence_s).clamp(0.0, 1.0);
        let unseen = (time - self.last_seen_s).max(0.0);
        tracked * (-unseen / params.unseen_decay_s).exp()
    }

    pub fn speed(&self) -> f64 {
        self.velocity[0].hypot(self.velocity[1])
    }
}

/// A cluster of one update.
#[derive(Debug)]
struct Cluster {
    centroid: [f64; 2],
    radius: f64,
    cells: Vec<usize>,
    appeared: bool,
}

/// Tracks moving obstacles across [`GroundView`]s (see the module's doc).
#[derive(Debug, Clone)]
pub struct MotionTracker {
    params: TrackerParams,
    previous: Option<GroundView>,
    tracks: Vec<Track>,
    next_id: u32,
}

impl MotionTracker {
    pub fn new(params: TrackerParams) -> Self {
        Self { params, previous: None, tracks: Vec::new(), next_id: 0 }
    }

    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// One update at `time` (s, increasing): clusters, association, velocities.
    pub fn update(&mut self, time: f64, view: GroundView) {
        let previous = self.previous.take().filter(|p| (p.nx, p.ny) == (view.nx, view.ny));
        let clusters = self.clusters(&view, previous.as_ref());
        // Cells seen free again where they were occupied.
        let vanished = |cell: usize| {
            previous.as_ref().is_some_and(|p| p.occupied[cell]) && view.observed[cell] && !view.occupied[cell]
        };

        // Nearest pairs first, then the older track, then the earlier cluster.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (t, track) in self.tracks.iter().enumerate() {
            let predicted = track.position_at(time);
            for (c, cluster) in clusters.iter().enumerate() {
                let d = (cluster.centroid[0] - predicted[0]).hypot(cluster.centroid[1] - predicted[1]);
                if d <= self.params.gate_m {
                    pairs.push((d, t, c));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_taken = vec![false; self.tracks.len()];
        let mut cluster_taken = vec![false; clusters.len()];
        for &(_, t, c) in &pairs {
            if track_taken[t] || cluster_taken[c] {
                continue;
            }
            track_taken[t] = true;
            cluster_taken[c] = true;
            let track = &mut self.tracks[t];
            if track.cells.iter().any(|&cell| vanished(cell)) {
                track.vanished_s = Some(time);
            }
            let cluster = &clusters[c];
            track.position = cluster.centroid;
            track.radius = cluster.radius;
            track.cells = cluster.cells.clone();
            track.last_seen_s = time;
            track.history.push_back((time, cluster.centroid));
            while track.history.front().is_some_and(|&(t0, _)| t0 < time - self.params.window_s) {
                track.history.pop_front();
            }
            // An unseen track keeps the velocity it was last seen with.
            track.moving = track.vanished_s.is_some_and(|v| time - v <= self.params.window_s);
            track.velocity = if track.moving { slope(&track.history) } else { [0.0; 2] };
        }
        for (c, cluster) in clusters.into_iter().enumerate() {
            if !cluster_taken[c] && cluster.appeared {
                self.tracks.push(Track {
                    id: self.next_id,
                    position: cluster.centroid,
                    velocity: [0.0; 2],
                    radius: cluster.radius,
                    first_seen_s: time,
                    last_seen_s: time,
                    moving: false,
                    history: VecDeque::from([(time, cluster.centroid)]),
                    cells: cluster.cells,
                    vanished_s: None,
                });
                self.next_id += 1;
            }
        }
        let forget_s = self.params.forget_s;
        self.tracks.retain(|t| time - t.last_seen_s <= forget_s);
        self.previous = Some(view);
    }

    /// The clusters of `view`'s occupied, observed cells (8-connected), in
    /// the order of their first cell.
    fn clusters(&self, view: &GroundView, previous: Option<&GroundView>) -> Vec<Cluster> {
        let (nx, ny) = (view.nx as usize, view.ny as usize);
        let live = |cell: usize| view.occupied[cell] && view.observed[cell];
        let mut seen = vec![false; nx * ny];
        let mut clusters = Vec::new();
        let mut stack = Vec::new();
        for start in 0..nx * ny {
            if seen[start] || !live(start) {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let mut cells = Vec::new();
            while let Some(cell) = stack.pop() {
                cells.push(cell);
                let (i, j) = ((cell % nx) as isize, (cell / nx) as isize);
                for (di, dj) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                    let (a, b) = (i + di, j + dj);
                    if a < 0 || b < 0 || a >= nx as isize || b >= ny as isize {
                        continue;
                    }
                    let next = b as usize * nx + a as usize;
                    if !seen[next] && live(next) {
                        seen[next] = true;
                        stack.push(next);
                    }
                }
            }
            cells.sort_unstable();
            let (imin, imax) =
                cells.iter().fold((usize::MAX, 0), |(lo, hi), &c| (lo.min(c % nx), hi.max(c % nx)));
            let (jmin, jmax) = (cells[0] / nx, cells[cells.len() - 1] / nx);
            let extent = ((imax - imin).max(jmax - jmin) + 1) as f64 * view.voxel_size;
            if cells.len() < self.params.min_cells || extent > self.params.max_extent_m {
                continue;
            }
            let n = cells.len() as f64;
            let sum = cells.iter().fold([0.0, 0.0], |s, &c| {
                let p = view.centre(c);
                [s[0] + p[0], s[1] + p[1]]
            });
            let centroid = [sum[0] / n, sum[1] / n];
            let radius = cells
                .iter()
                .map(|&c| {
                    let p = view.centre(c);
                    (p[0] - centroid[0]).hypot(p[1] - centroid[1])
                })
                .fold(0.0, f64::max)
                + 0.5 * view.voxel_size;
            let appeared = cells.iter().any(|&c| !previous.is_some_and(|p| p.occupied[c]));
            clusters.push(Cluster { centroid, radius, cells, appeared });
        }
        clusters
    }
}

/// The least-squares slope of positions against time (zero with fewer than
/// two distinct times).
fn slope(history: &VecDeque<(f64, [f64; 2])>) -> [f64; 2] {
    let n = history.len() as f64;
    if history.len() < 2 {
        return [0.0; 2];
    }
    let mean_t = history.iter().map(|h| h.0).sum::<f64>() / n;
    let var: f64 = history.iter().map(|h| (h.0 - mean_t).powi(2)).sum();
    if var <= 0.0 {
        return [0.0; 2];
    }
    [0, 1].map(|a| {
        let mean = history.iter().map(|h| h.1[a]).sum::<f64>() / n;
        history.iter().map(|h| (h.0 - mean_t) * (h.1[a] - mean)).sum::<f64>() / var
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_core::world::Workspace;

    fn grid() -> GridGeometry {
        GridGeometry::new(&Workspace {
            nx: 120,
            ny: 80,
            nz: 20,
            voxel_size: 0.05,
            origin: Some([-3.0, -2.0, 0.0]),
        })
    }

    /// The ground view of a box centred at `(x, y)` with half sides `half`
    /// (cells whose centre lies inside), everything within `seen` of the
    /// point `eye` observed, and a wall along y = 1.5 m.
    fn view(x: f64, y: f64, half: [f64; 2], eye: [f64; 2], seen: f64) -> GroundView {
        let mut view = GroundView::empty(&grid());
        for cell in 0..view.occupied.len() {
            let p = view.centre(cell);
            view.observed[cell] = (p[0] - eye[0]).hypot(p[1] - eye[1]) <= seen;
            let in_box = (p[0] - x).abs() <= half[0] && (p[1] - y).abs() <= half[1];
            let in_wall = (p[1] - 1.5).abs() < 0.08;
            view.occupied[cell] = in_box || in_wall;
        }
        view
    }

    fn track_after(frames: usize, rate_hz: f64, velocity: [f64; 2]) -> Vec<Track> {
        let mut tracker = MotionTracker::new(TrackerParams::default());
        for n in 0..frames {
            let t = n as f64 / rate_hz;
            let view = view(-1.0 + velocity[0] * t, 0.2 + velocity[1] * t, [0.2, 0.15], [0.0, 0.0], 5.0);
            tracker.update(t, view);
        }
        tracker.tracks().to_vec()
    }

    #[test]
    fn a_box_moving_at_a_tenth_of_a_metre_a_second_is_tracked_within_five_centimetres_a_second_after_one_second()
     {
        // 1 s of observation: frames at 0, ..., 1 s, at 10 Hz and at the gaze's 2 Hz.
        for (frames, rate) in [(11, 10.0), (3, 2.0), (6, 5.0)] {
            for velocity in [[0.1, 0.0], [0.0, -0.1], [0.0707, 0.0707]] {
                let tracks = track_after(frames, rate, velocity);
                assert_eq!(tracks.len(), 1, "{rate} Hz {velocity:?}: the box alone (the wall is too long)");
                let v = tracks[0].velocity;
                let error = (v[0] - velocity[0]).hypot(v[1] - velocity[1]);
                assert!(tracks[0].moving && error <= 0.05, "{rate} Hz {velocity:?}: estimated {v:?}");
            }
        }
    }

    #[test]
    fn a_static_box_gets_no_velocity_even_revealed_bit_by_bit() {
        let mut tracker = MotionTracker::new(TrackerParams::default());
        // The robot drives past: the seen region grows over the box, whose
        // visible part (and centroid) shifts from update to update.
        for n in 0..20 {
            let t = n as f64 * 0.5;
            tracker.update(t, view(-1.0, 0.2, [0.3, 0.3], [-2.2 + 0.05 * n as f64, 0.2], 1.0));
        }
        let tracks = tracker.tracks();
        assert!(!tracks.is_empty(), "the box is tracked");
        for track in tracks {
            assert_eq!(track.velocity, [0.0, 0.0], "{track:?}");
            assert!(!track.moving);
        }
    }

    #[test]
    fn an_unseen_track_coasts_and_loses_confidence_then_is_forgotten() {
        let params = TrackerParams::default();
        let mut tracker = MotionTracker::new(params);
        for n in 0..11 {
            let t = n as f64 * 0.1;
            tracker.update(t, view(-1.0 + 0.1 * t, 0.2, [0.2, 0.15], [0.0, 0.0], 5.0));
        }
        // Then the camera looks away: nothing observed.
        let blind = |tracker: &mut MotionTracker, t: f64| {
            tracker.update(t, view(0.0, 0.0, [0.0, 0.0], [50.0, 50.0], 0.1))
        };
        blind(&mut tracker, 2.0);
        let track = tracker.tracks()[0].clone();
        let seen = track.confidence(1.0, &params);
        let later = track.confidence(2.0, &params);
        assert!(seen > 0.9 && later < seen * 0.6, "{seen} then {later}");
        // Last seen at about −0.9 m at 1 s; the velocity is kept while unseen.
        blind(&mut tracker, 3.5);
        let coast = tracker.tracks()[0].position_at(3.0);
        assert!(
            (coast[0] - (-0.7)).abs() < 0.03 && (coast[1] - 0.2).abs() < 0.03,
            "coasting at 0.1 m/s: {coast:?}"
        );
        blind(&mut tracker, 6.0);
        assert!(tracker.tracks().is_empty(), "unseen for 5 s");
    }

    #[test]
    fn the_view_of_a_map_reads_the_band_only() {
        let grid = grid();
        let mut log_odds = vec![f32::NAN; grid.len()];
        let mut stamps = vec![0u32; grid.len()];
        // An occupied voxel on the floor layer (below the band) and one at 1 m.
        let floor = grid.index(10, 10, 0);
        let body = grid.index(20, 30, 19); // centre 0.975 m
        log_odds[floor] = 2.0;
        log_odds[body] = 2.0;
        stamps[body] = 5;
        let view = GroundView::of_map(&grid, &log_odds, 0.0, &stamps, 4, HeightBand::HSR);
        let cell = |i: usize, j: usize| j * grid.nx as usize + i;
        assert!(!view.occupied[cell(10, 10)], "the floor layer is below the band");
        assert!(view.occupied[cell(20, 30)] && view.observed[cell(20, 30)]);
        let stale = GroundView::of_map(&grid, &log_odds, 0.0, &stamps, 5, HeightBand::HSR);
        assert!(stale.occupied[cell(20, 30)] && !stale.observed[cell(20, 30)], "observed at 5, not after");
    }
}
