//! The global guide: a shortest-path search over the ground distance field
//! from the robot to the goal. GPMP2 is a local optimiser: started from a
//! straight line that crosses a wall it settles in front of the wall. Started
//! from the guide, which already goes round, it only has to smooth it.
//!
//! The search is A* on a square grid of cell centres, 8-connected without
//! cutting corners. A cell is passable when the field at its centre is at
//! least the body's footprint radius (so every body sphere is clear there,
//! whatever the heading); within the planner's margin ε beyond that a step
//! costs more, so the guide keeps the clearance GPMP2's hinge wants where
//! the room allows it. The path is then pulled taut (each vertex joined to
//! the farthest later one it sees without coming closer to an obstacle).
//! Unknown space is free, as the field reports it.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::field::DistanceQuery;

/// Most cells of one search grid: a larger area is searched on coarser cells.
pub const MAX_GUIDE_CELLS: usize = 1 << 20;

/// A step onto a cell at the footprint radius costs `1 + BAND_WEIGHT` times its
/// length, falling quadratically to 1× at the radius plus ε: a path that hugs
/// a wall is taken only where the way round is several times longer.
const BAND_WEIGHT: f64 = 4.0;

/// Where and how to search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuideSearch {
    /// The searched area's corners in the xy plane (m).
    pub min: [f64; 2],
    pub max: [f64; 2],
    /// The grid's cell edge (m); coarsened to keep within [`MAX_GUIDE_CELLS`].
    pub cell: f64,
    /// The base centre's clearance below which the body may touch an obstacle (m).
    pub radius: f64,
    /// The band beyond `radius` that costs extra (m, the planner's ε).
    pub band: f64,
}

/// A collision-free polyline from a start to the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Guide {
    points: Vec<[f64; 2]>,
    /// Arc length at each point.
    along: Vec<f64>,
}

impl Guide {
    /// The polyline through `points` (at least one).
    pub fn through(points: Vec<[f64; 2]>) -> Self {
        let mut along = Vec::with_capacity(points.len());
        let mut s = 0.0;
        for (k, p) in points.iter().enumerate() {
            if k > 0 {
                s += distance(&points[k - 1], p);
            }
            along.push(s);
        }
        Self { points, along }
    }

    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    pub fn length(&self) -> f64 {
        self.along.last().copied().unwrap_or(0.0)
    }

    /// The arc length of the guide's point nearest to `p` (the first of equals).
    pub fn project(&self, p: [f64; 2]) -> f64 {
        let mut best = (f64::INFINITY, 0.0);
        for k in 1..self.points.len() {
            let (a, b) = (self.points[k - 1], self.points[k]);
            let (q, t) = nearest_on_segment(p, a, b);
            let d = distance(&p, &q);
            if d < best.0 {
                best = (d, self.along[k - 1] + t * distance(&a, &b));
            }
        }
        best.1
    }

    /// How far the guide strays from the segment `a`–`b`: the largest
    /// distance of one of its vertices from it (the polyline's farthest point
    /// is a vertex, as the distance to a segment is convex along a line).
    pub fn max_offset(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        self.points.iter().map(|&p| distance(&p, &nearest_on_segment(p, a, b).0)).fold(0.0, f64::max)
    }

    /// The guide's length left from the point nearest to `p`.
    pub fn remaining(&self, p: [f64; 2]) -> f64 {
        self.length() - self.project(p)
    }

    /// The point at arc length `s` (clamped to the guide).
    pub fn point_at(&self, s: f64) -> [f64; 2] {
        if self.points.len() < 2 {
            return self.points[0];
        }
        let s = s.clamp(0.0, self.length());
        let k = self.along.partition_point(|&a| a < s).clamp(1, self.points.len() - 1);
        let (a, b) = (self.points[k - 1], self.points[k]);
        let span = self.along[k] - self.along[k - 1];
        let t = if span > 0.0 { (s - self.along[k - 1]) / span } else { 0.0 };
        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
    }

    /// The guide from `p`: `p`, then the guide's vertices after the point nearest to it.
    pub fn from(&self, p: [f64; 2]) -> Vec<[f64; 2]> {
        let s = self.project(p);
        std::iter::once(p)
            .chain(self.points.iter().zip(&self.along).filter(|(_, a)| **a > s).map(|(q, _)| *q))
            .collect()
    }

    /// Whether the guide from the point nearest to `start` on is still
    /// passable on `field` (sampled every half cell).
    pub fn is_clear(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        search: &GuideSearch,
        start: [f64; 2],
    ) -> bool {
        let limits = Limits::new(field, search, start, *self.points.last().expect("a guide has points"));
        let path = self.from(start);
        path.windows(2).all(|w| limits.segment_clear(field, &w[0], &w[1], None))
    }
}

/// The point of segment `a`–`b` nearest to `p`, and its parameter in [0, 1].
fn nearest_on_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> ([f64; 2], f64) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ([a[0] + t * dx, a[1] + t * dy], t)
}

fn distance(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// `distance(a, b) <= near`, with the square root only inside the square of
/// side `2 near` around `b`: a hypotenuse (rounded faithfully, as glibc's is)
/// is never below either side, so outside the square the answer is no. Every
/// cell of a guide's grid asks this twice, and hardly any lies that near.
fn within(a: &[f64; 2], b: &[f64; 2], near: f64) -> bool {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx.abs() <= near && dy.abs() <= near && dx.hypot(dy) <= near
}

fn field_at(field: &(impl DistanceQuery + ?Sized), p: &[f64; 2]) -> f64 {
    field.footprint_distance(*p)
}

/// The passability rule of one search: the footprint radius, relaxed next to
/// the start and the goal so that a robot (or goal) already nearer a wall
/// than the radius can still leave (or reach) it without coming closer.
struct Limits {
    start: [f64; 2],
    goal: [f64; 2],
    start_limit: f64,
    goal_limit: f64,
    radius: f64,
    band: f64,
    cell: f64,
}

impl Limits {
    fn new(
        field: &(impl DistanceQuery + ?Sized),
        search: &GuideSearch,
        start: [f64; 2],
        goal: [f64; 2],
    ) -> Self {
        let relaxed = |d: f64| search.radius.min((d - search.cell).max(0.0));
        Self {
            start,
            goal,
            start_limit: relaxed(field_at(field, &start)),
            goal_limit: relaxed(field_at(field, &goal)),
            radius: search.radius,
            band: search.band,
            cell: search.cell,
        }
    }

    /// The least field value at which `p` is passable.
    fn limit(&self, p: &[f64; 2]) -> f64 {
        let near = self.radius + self.cell;
        let mut limit = self.radius;
        if within(p, &self.start, near) {
            limit = limit.min(self.start_limit);
        }
        if within(p, &self.goal, near) {
            limit = limit.min(self.goal_limit);
        }
        limit
    }

    fn passable(&self, p: &[f64; 2], d: f64) -> bool {
        d >= self.limit(p)
    }

    /// The extra cost factor of the ε band at field value `d`, in [0, 1].
    fn penalty(&self, d: f64) -> f64 {
        if self.band <= 0.0 {
            return 0.0;
        }
        let h = ((self.radius + self.band - d) / self.band).clamp(0.0, 1.0);
        h * h
    }

    /// Whether the segment `a`–`b` is passable at every half-cell sample, to
    /// within one cell (the grid decides at cell centres only, and a 1-Lipschitz
    /// field changes by less than that between two neighbouring centres) and,
    /// with `worst_penalty`, never deeper in the ε band than that.
    fn segment_clear(
        &self,
        field: &(impl DistanceQuery + ?Sized),
        a: &[f64; 2],
        b: &[f64; 2],
        worst_penalty: Option<f64>,
    ) -> bool {
        let samples = ((distance(a, b) / (0.5 * self.cell)).ceil() as usize).max(1);
        (0..=samples).all(|k| {
            let t = k as f64 / samples as f64;
            let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            let d = field_at(field, &p);
            self.passable(&p, d + self.cell) && worst_penalty.is_none_or(|w| self.penalty(d) <= w + 1e-12)
        })
    }
}

/// The search grid: cell centres, and their field values and passability,
/// each read from the field the first time the search asks (A* touches a
/// fraction of up to [`MAX_GUIDE_CELLS`] cells).
struct Grid<'a, F: DistanceQuery + ?Sized> {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    field: &'a F,
    limits: &'a Limits,
    distance: Vec<f64>,
    /// Per cell: [`UNREAD`], [`PASSABLE`] or [`BLOCKED`].
    state: Vec<u8>,
}

const UNREAD: u8 = 0;
const PASSABLE: u8 = 1;
const BLOCKED: u8 = 2;

impl<'a, F: DistanceQuery + ?Sized> Grid<'a, F> {
    fn new(field: &'a F, search: &GuideSearch, limits: &'a Limits) -> Option<Self> {
        let (w, h) = (search.max[0] - search.min[0], search.max[1] - search.min[1]);
        if !(w > 0.0 && h > 0.0 && search.cell > 0.0) {
            return None;
        }
        let mut cell = search.cell;
        let cells = |cell: f64| ((w / cell).ceil() as usize).max(1) * ((h / cell).ceil() as usize).max(1);
        while cells(cell) > MAX_GUIDE_CELLS {
            cell *= 1.25;
        }
        let (nx, ny) = (((w / cell).ceil() as usize).max(1), ((h / cell).ceil() as usize).max(1));
        // Zeroed buffers come from the allocator already zeroed, page by page as touched.
        let (distance, state) = (vec![0.0; nx * ny], vec![UNREAD; nx * ny]);
        Some(Self { origin: search.min, cell, nx, ny, field, limits, distance, state })
    }

    fn len(&self) -> usize {
        self.state.len()
    }

    /// Reads cell `c` from the field unless it has been.
    fn read(&mut self, c: usize) {
        if self.state[c] == UNREAD {
            let p = self.centre(c);
            let d = field_at(self.field, &p);
            self.distance[c] = d;
            self.state[c] = if self.limits.passable(&p, d) { PASSABLE } else { BLOCKED };
        }
    }

    /// The field value at cell `c`'s centre.
    fn distance(&mut self, c: usize) -> f64 {
        self.read(c);
        self.distance[c]
    }

    fn passable(&mut self, c: usize) -> bool {
        self.read(c);
        self.state[c] == PASSABLE
    }

    fn centre(&self, c: usize) -> [f64; 2] {
        let (i, j) = (c % self.nx, c / self.nx);
        [self.origin[0] + (i as f64 + 0.5) * self.cell, self.origin[1] + (j as f64 + 0.5) * self.cell]
    }

    fn cell_of(&self, p: &[f64; 2]) -> Option<usize> {
        let u = ((p[0] - self.origin[0]) / self.cell).floor();
        let v = ((p[1] - self.origin[1]) / self.cell).floor();
        (u >= 0.0 && v >= 0.0 && (u as usize) < self.nx && (v as usize) < self.ny)
            .then(|| u as usize + self.nx * v as usize)
    }

    /// The passable neighbours of `c` and the step lengths; a diagonal step
    /// needs both cells it passes between.
    fn neighbours(&mut self, c: usize, mut visit: impl FnMut(usize, f64)) {
        let (i, j) = ((c % self.nx) as isize, (c / self.nx) as isize);
        let step = self.cell;
        let mut at = |di: isize, dj: isize| {
            let (a, b) = (i + di, j + dj);
            (a >= 0 && b >= 0 && (a as usize) < self.nx && (b as usize) < self.ny)
                .then(|| a as usize + self.nx * b as usize)
                .filter(|&n| self.passable(n))
        };
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            if let Some(n) = at(di, dj) {
                visit(n, step);
            }
        }
        for (di, dj) in [(1, 1), (-1, 1), (1, -1), (-1, -1)] {
            if let (Some(n), Some(_), Some(_)) = (at(di, dj), at(di, 0), at(0, dj)) {
                visit(n, step * std::f64::consts::SQRT_2);
            }
        }
    }

    /// The octile distance between two cells: a lower bound on any path's cost.
    fn octile(&self, a: usize, b: usize) -> f64 {
        let dx = (a % self.nx).abs_diff(b % self.nx) as f64;
        let dy = (a / self.nx).abs_diff(b / self.nx) as f64;
        let (lo, hi) = (dx.min(dy), dx.max(dy));
        self.cell * (hi - lo + std::f64::consts::SQRT_2 * lo)
    }
}

/// An open node: f = g + h, ties broken by the cell index so the search is deterministic.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    cell: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        // BinaryHeap is a max-heap: the smallest f first.
        other.f.total_cmp(&self.f).then_with(|| other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The least-cost cell path from `start` to `goal` and its cost; A* with the
/// octile heuristic when `heuristic`, Dijkstra (the reference) otherwise.
fn cheapest<F: DistanceQuery + ?Sized>(
    grid: &mut Grid<'_, F>,
    start: usize,
    goal: usize,
    heuristic: bool,
) -> Option<(Vec<usize>, f64)> {
    let n = grid.len();
    let mut cost = vec![f64::INFINITY; n];
    let mut from = vec![usize::MAX; n];
    let mut closed = vec![false; n];
    let mut open = BinaryHeap::new();
    let h = |grid: &Grid<'_, F>, c: usize| if heuristic { grid.octile(c, goal) } else { 0.0 };
    cost[start] = 0.0;
    open.push(Open { f: h(grid, start), cell: start });
    while let Some(Open { cell, .. }) = open.pop() {
        if closed[cell] {
            continue;
        }
        if cell == goal {
            let mut path = vec![goal];
            while let Some(&last) = path.last() {
                if from[last] == usize::MAX {
                    break;
                }
                path.push(from[last]);
            }
            path.reverse();
            return Some((path, cost[goal]));
        }
        closed[cell] = true;
        let (mut steps, mut count) = ([(0, 0.0); 8], 0);
        grid.neighbours(cell, |next, length| {
            steps[count] = (next, length);
            count += 1;
        });
        for &(next, length) in &steps[..count] {
            let g = cost[cell] + length * (1.0 + BAND_WEIGHT * grid.limits.penalty(grid.distance(next)));
            if g < cost[next] {
                cost[next] = g;
                from[next] = cell;
                open.push(Open { f: g + h(grid, next), cell: next });
            }
        }
    }
    None
}

/// The guide from `start` to `goal` on `field`, or `None` when the known map
/// walls the goal off (or it lies outside the searched area or in an obstacle).
pub fn find_guide(
    field: &(impl DistanceQuery + ?Sized),
    search: &GuideSearch,
    start: [f64; 2],
    goal: [f64; 2],
) -> Option<Guide> {
    let limits = Limits::new(field, search, start, goal);
    let d_goal = field_at(field, &goal);
    if d_goal.is_nan() || d_goal < 0.0 {
        return None;
    }
    let mut grid = Grid::new(field, search, &limits)?;
    let (from, to) = (grid.cell_of(&start)?, grid.cell_of(&goal)?);
    if !grid.passable(to) {
        return None;
    }
    let (cells, _) = cheapest(&mut grid, from, to, true)?;
    // The exact start and goal replace their cells' centres.
    let mut points = Vec::with_capacity(cells.len() + 1);
    points.push(start);
    points.extend(cells.iter().skip(1).take(cells.len().saturating_sub(2)).map(|&c| grid.centre(c)));
    points.push(goal);
    Some(Guide::through(pull_taut(field, &limits, &points)))
}

/// Joins each kept vertex to the farthest later vertex reachable in a straight
/// line that stays passable and no deeper in the ε band than the path it replaces.
fn pull_taut(field: &(impl DistanceQuery + ?Sized), limits: &Limits, points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let penalty = |p: &[f64; 2]| limits.penalty(field_at(field, p));
    let mut kept = vec![points[0]];
    let mut i = 0;
    while i + 1 < points.len() {
        let mut j = i + 1;
        // The deepest penalty of the path's points `i..=j + 1`, kept as `j`
        // grows rather than taken again over the whole run each time.
        let mut worst = penalty(&points[i]).max(0.0).max(penalty(&points[j]));
        while j + 1 < points.len() {
            worst = worst.max(penalty(&points[j + 1]));
            if !limits.segment_clear(field, &points[i], &points[j + 1], Some(worst)) {
                break;
            }
            j += 1;
        }
        kept.push(points[j]);
        i = j;
    }
    kept
}

/// Reference for [`pull_taut`]: each candidate segment's penalty bound taken
/// again over the whole run of points it replaces.
#[cfg(test)]
fn pull_taut_reference(
    field: &(impl DistanceQuery + ?Sized),
    limits: &Limits,
    points: &[[f64; 2]],
) -> Vec<[f64; 2]> {
    let worst = |a: usize, b: usize| {
        points[a..=b].iter().map(|p| limits.penalty(field_at(field, p))).fold(0.0, f64::max)
    };
    let mut kept = vec![points[0]];
    let mut i = 0;
    while i + 1 < points.len() {
        let mut j = i + 1;
        while j + 1 < points.len()
            && limits.segment_clear(field, &points[i], &points[j + 1], Some(worst(i, j + 1)))
        {
            j += 1;
        }
        kept.push(points[j]);
        i = j;
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::{BoxField, BoxFootprint};
    use proptest::prelude::*;

    fn search(radius: f64, band: f64) -> GuideSearch {
        GuideSearch { min: [-3.0, -3.0], max: [3.0, 3.0], cell: 0.1, radius, band }
    }

    proptest! {
        /// The boxed test against the plain distance, also on the square's
        /// edge and at points whose distance is `near` to rounding.
        #[test]
        fn within_is_the_distance_test(
            b in prop::array::uniform2(-5.0f64..5.0),
            near in 0.0f64..2.0,
            angle in 0.0f64..std::f64::consts::TAU,
            scale in prop_oneof![0.0f64..3.0, Just(1.0), 0.999_999_9f64..1.000_000_1],
            on_axis in any::<bool>(),
        ) {
            let r = near * scale;
            let a = if on_axis { [b[0] + r, b[1]] } else { [b[0] + r * angle.cos(), b[1] + r * angle.sin()] };
            prop_assert_eq!(within(&a, &b, near), distance(&a, &b) <= near);
        }
    }

    #[test]
    fn an_empty_field_gives_the_straight_line() {
        let guide = find_guide(&BoxField::default(), &search(0.3, 0.5), [-2.0, 0.1], [2.0, -0.3]).unwrap();
        assert_eq!(guide.points(), &[[-2.0, 0.1], [2.0, -0.3]]);
        assert!((guide.length() - 4.0f64.hypot(0.4)).abs() < 1e-12);
    }

    #[test]
    fn max_offset_is_the_farthest_vertex_from_the_segment() {
        let guide = Guide::through(vec![[0.0, 0.0], [1.0, 2.0], [3.0, -0.5], [4.0, 0.0]]);
        assert_eq!(guide.max_offset([0.0, 0.0], [4.0, 0.0]), 2.0);
        // Beyond the segment's ends the distance is to the end point.
        let guide = Guide::through(vec![[0.0, 0.0], [-3.0, 4.0], [4.0, 0.0]]);
        assert_eq!(guide.max_offset([0.0, 0.0], [4.0, 0.0]), 5.0);
        assert_eq!(Guide::through(vec![[1.0, 1.0]]).max_offset([1.0, 1.0], [1.0, 1.0]), 0.0);
    }

    #[test]
    fn a_wall_across_the_line_is_gone_round_with_clearance() {
        let wall = BoxField::new(vec![BoxFootprint::axis_aligned([0.0, 0.0], [0.1, 1.5])]);
        let s = search(0.3, 0.5);
        let guide = find_guide(&wall, &s, [-2.0, 0.0], [2.0, 0.0]).unwrap();
        assert!(guide.length() > 4.0 && guide.length() < 7.0, "length {}", guide.length());
        for k in 0..=200 {
            let p = guide.point_at(guide.length() * k as f64 / 200.0);
            assert!(field_at(&wall, &p) >= 0.3 - 1e-9, "{p:?} is too near the wall");
        }
        assert!(guide.is_clear(&wall, &s, [-2.0, 0.0]));
        // The same guide is blocked once a second wall closes the way it took.
        let side = if guide.points().iter().any(|p| p[1] > 1.5) { 1.0 } else { -1.0 };
        let closed = BoxField::new(vec![
            BoxFootprint::axis_aligned([0.0, 0.0], [0.1, 1.5]),
            BoxFootprint::axis_aligned([0.0, side * 2.3], [0.1, 0.8]),
        ]);
        assert!(!guide.is_clear(&closed, &s, [-2.0, 0.0]));
    }

    #[test]
    fn a_walled_off_goal_has_no_guide() {
        let ring = BoxField::new(vec![
            BoxFootprint::axis_aligned([1.0, 1.2], [1.2, 0.1]),
            BoxFootprint::axis_aligned([1.0, -1.2], [1.2, 0.1]),
            BoxFootprint::axis_aligned([-0.1, 0.0], [0.1, 1.2]),
            BoxFootprint::axis_aligned([2.1, 0.0], [0.1, 1.2]),
        ]);
        assert_eq!(find_guide(&ring, &search(0.3, 0.5), [-2.0, 0.0], [1.0, 0.0]), None);
        // A goal inside an obstacle, or outside the area, has none either.
        assert_eq!(find_guide(&ring, &search(0.3, 0.5), [-2.0, 0.0], [1.0, 1.2]), None);
        assert_eq!(find_guide(&BoxField::default(), &search(0.3, 0.5), [-2.0, 0.0], [9.0, 0.0]), None);
    }

    #[test]
    fn a_start_nearer_a_wall_than_the_radius_can_leave_it() {
        let wall = BoxField::new(vec![BoxFootprint::axis_aligned([0.0, -1.0], [3.0, 0.1])]);
        let guide = find_guide(&wall, &search(0.3, 0.5), [-2.0, -0.75], [2.0, 1.0]);
        assert!(guide.is_some());
    }

    #[test]
    fn the_guide_follows_the_remaining_path() {
        let guide = Guide::through(vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]);
        assert_eq!(guide.length(), 4.0);
        assert!((guide.project([1.0, 0.3]) - 1.0).abs() < 1e-12);
        assert!((guide.remaining([2.2, 1.0]) - 1.0).abs() < 1e-12);
        assert_eq!(guide.point_at(3.0), [2.0, 1.0]);
        assert_eq!(guide.from([1.0, 0.3]), vec![[1.0, 0.3], [2.0, 0.0], [2.0, 2.0]]);
    }

    fn boxes() -> impl Strategy<Value = Vec<BoxFootprint>> {
        prop::collection::vec(
            (-2.5..2.5f64, -2.5..2.5f64, 0.05..0.8f64, 0.05..0.8f64, -1.5..1.5f64)
                .prop_map(|(x, y, hx, hy, yaw)| BoxFootprint { centre: [x, y], half_extents: [hx, hy], yaw }),
            0..8,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// A* finds a path exactly when Dijkstra (the reference) does, at the same cost.
        #[test]
        fn a_star_agrees_with_dijkstra(boxes in boxes(), sx in -2.8..2.8f64, sy in -2.8..2.8f64,
                                       gx in -2.8..2.8f64, gy in -2.8..2.8f64) {
            let field = BoxField::new(boxes);
            let s = search(0.25, 0.4);
            let limits = Limits::new(&field, &s, [sx, sy], [gx, gy]);
            let mut grid = Grid::new(&field, &s, &limits).unwrap();
            let (from, to) = (grid.cell_of(&[sx, sy]).unwrap(), grid.cell_of(&[gx, gy]).unwrap());
            let fast = cheapest(&mut grid, from, to, true);
            let reference = cheapest(&mut grid, from, to, false);
            prop_assert_eq!(fast.is_some(), reference.is_some());
            // Cells read on demand hold what reading them all first gives.
            for c in 0..grid.len() {
                if grid.state[c] != UNREAD {
                    let p = grid.centre(c);
                    let d = field_at(&field, &p);
                    prop_assert_eq!(grid.distance[c].to_bits(), d.to_bits());
                    prop_assert_eq!(grid.state[c] == PASSABLE, limits.passable(&p, d));
                }
            }
            if let (Some((path, a)), Some((_, b))) = (fast, reference) {
                prop_assert!((a - b).abs() <= 1e-9 * b.max(1.0), "A* {} against Dijkstra {}", a, b);
                prop_assert!(path.iter().skip(1).all(|&c| grid.passable(c)));
            }
        }

        /// The taut path is the reference's, point for point, on A*'s paths
        /// and on paths of random points.
        #[test]
        fn pull_taut_equals_its_reference(boxes in boxes(), sx in -2.8..2.8f64, sy in -2.8..2.8f64,
                                          gx in -2.8..2.8f64, gy in -2.8..2.8f64,
                                          wander in prop::collection::vec((-2.8..2.8f64, -2.8..2.8f64), 1..40)) {
            let field = BoxField::new(boxes);
            let s = search(0.25, 0.4);
            let limits = Limits::new(&field, &s, [sx, sy], [gx, gy]);
            let mut grid = Grid::new(&field, &s, &limits).unwrap();
            let (from, to) = (grid.cell_of(&[sx, sy]).unwrap(), grid.cell_of(&[gx, gy]).unwrap());
            let mut paths: Vec<Vec<[f64; 2]>> = vec![wander.iter().map(|&(x, y)| [x, y]).collect()];
            if let Some((cells, _)) = cheapest(&mut grid, from, to, true) {
                paths.push(cells.iter().map(|&c| grid.centre(c)).collect());
            }
            for points in &paths {
                prop_assert_eq!(pull_taut(&field, &limits, points), pull_taut_reference(&field, &limits, points));
            }
        }

        /// Every point of a found guide is passable to within a cell and a
        /// quarter: the guide's segments are checked to within a cell at
        /// samples half a cell apart, and between two samples the (1-Lipschitz)
        /// field can dip by a quarter cell more. And it counts as clear.
        #[test]
        fn a_guide_keeps_the_footprint_clear(boxes in boxes(), gx in 1.0..2.8f64, gy in -2.8..2.8f64) {
            let field = BoxField::new(boxes);
            let s = search(0.25, 0.4);
            let start = [-2.8, 0.0];
            prop_assume!(field_at(&field, &start) > 0.35);
            if let Some(guide) = find_guide(&field, &s, start, [gx, gy]) {
                let limits = Limits::new(&field, &s, start, [gx, gy]);
                for k in 0..=400 {
                    let p = guide.point_at(guide.length() * k as f64 / 400.0);
                    let d = field_at(&field, &p);
                    prop_assert!(limits.passable(&p, d + 1.25 * s.cell), "{:?} at {}", p, d);
                }
                // A fresh guide is clear: it is not recomputed at the next check.
                prop_assert!(guide.is_clear(&field, &s, start));
            }
        }
    }
}
