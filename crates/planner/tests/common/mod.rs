//! Scenes and exact geometry checks shared by the planner's integration tests.

#![allow(dead_code, unreachable_pub)]

use sightline_core::BasePose;
use sightline_planner::PlannerConfig;
use sightline_planner::{BoxField, BoxFootprint, Trajectory};

/// The reference's room interior (FACTS.md): x −3.46…4.78, y −3.94…4.29, walls 0.055 m thick.
pub fn room_walls() -> Vec<BoxFootprint> {
    let (x0, x1, y0, y1, t) = (-3.46, 4.78, -3.94, 4.29, 0.055);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hx, hy) = ((x1 - x0) / 2.0 + t, (y1 - y0) / 2.0 + t);
    vec![
        BoxFootprint::axis_aligned([cx, y0 - t / 2.0], [hx, t / 2.0]),
        BoxFootprint::axis_aligned([cx, y1 + t / 2.0], [hx, t / 2.0]),
        BoxFootprint::axis_aligned([x0 - t / 2.0, cy], [t / 2.0, hy]),
        BoxFootprint::axis_aligned([x1 + t / 2.0, cy], [t / 2.0, hy]),
    ]
}

/// The room with a few boxes near the straight line from (−2, 0) to (2.5, 0).
pub fn cluttered_room() -> BoxField {
    let mut boxes = room_walls();
    boxes.push(BoxFootprint::axis_aligned([0.0, 0.12], [0.2, 0.2]));
    boxes.push(BoxFootprint { centre: [1.6, -1.1], half_extents: [0.3, 0.2], yaw: 0.5 });
    boxes.push(BoxFootprint { centre: [-1.0, 1.3], half_extents: [0.25, 0.4], yaw: -0.3 });
    BoxField::new(boxes)
}

/// Whether a disc of `radius` at `(x, y)` overlaps the box: the point against
/// the box inflated by the radius (rounded corners), computed independently
/// of the distance field.
pub fn disc_overlaps_box(x: f64, y: f64, radius: f64, b: &BoxFootprint) -> bool {
    let (s, c) = b.yaw.sin_cos();
    let (dx, dy) = (x - b.centre[0], y - b.centre[1]);
    let (lx, ly) = ((c * dx + s * dy).abs(), (-s * dx + c * dy).abs());
    let [hx, hy] = b.half_extents;
    if lx <= hx {
        return ly <= hy + radius;
    }
    if ly <= hy {
        return lx <= hx + radius;
    }
    (lx - hx).powi(2) + (ly - hy).powi(2) <= radius * radius
}

/// Samples the trajectory so that no body sphere centre moves more than 1 cm
/// between samples, and returns the first sample at which a sphere overlaps a box.
pub fn first_collision(
    traj: &Trajectory,
    boxes: &[BoxFootprint],
    config: &PlannerConfig,
) -> Option<(f64, usize)> {
    let dt = 0.005;
    let samples = (traj.duration() / dt).ceil() as usize;
    let centres = |pose: &BasePose| -> Vec<[f64; 2]> {
        let (s, c) = pose.theta.sin_cos();
        config
            .body_spheres
            .iter()
            .map(|sp| {
                [pose.x + c * sp.centre[0] - s * sp.centre[1], pose.y + s * sp.centre[0] + c * sp.centre[1]]
            })
            .collect()
    };
    let mut previous: Option<Vec<[f64; 2]>> = None;
    for k in 0..=samples {
        let t = (traj.start_time() + k as f64 * dt).min(traj.end_time());
        let now = centres(&traj.pose_at(t));
        if let Some(prev) = &previous {
            for (a, b) in prev.iter().zip(&now) {
                assert!((a[0] - b[0]).hypot(a[1] - b[1]) <= 0.01, "samples more than 1 cm apart at t = {t}");
            }
        }
        for (i, (centre, sphere)) in now.iter().zip(&config.body_spheres).enumerate() {
            if boxes.iter().any(|b| disc_overlaps_box(centre[0], centre[1], sphere.radius, b)) {
                return Some((t, i));
            }
        }
        previous = Some(now);
    }
    None
}

/// The largest base-frame speed along the trajectory, per axis, sampled densely.
pub fn max_body_speeds(traj: &Trajectory) -> [f64; 3] {
    let mut max = [0.0f64; 3];
    let samples = (traj.duration() / 0.01).ceil() as usize;
    for k in 0..=samples {
        let v = traj.state_at(traj.start_time() + k as f64 * 0.01).velocity_in_base();
        for axis in 0..3 {
            max[axis] = max[axis].max(v[axis].abs());
        }
    }
    max
}
