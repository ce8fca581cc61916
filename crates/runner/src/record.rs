//! What the episode logs beyond the recorder's basics: plain data handed to `viz`.

use sightline_core::BasePose;
use sightline_core::robot::{JointState, RobotModel};
use sightline_gaze::GazeDecision;
use sightline_mapping::{Occupancy, SweptVolume, VoxelMap};
use sightline_scene::Scene;
use sightline_sim::World;
use sightline_viz::{GazeArrow, Recorder, VizError};

use crate::metrics::Timings;

/// The robot's links and the moving obstacles, at the world's current tick.
pub(crate) fn robot(rec: &Recorder, world: &World) -> Result<(), VizError> {
    rec.set_time(world.tick(), world.time_s());
    let world_from_base = world.base_pose().world_from_base();
    let world_from_links: Vec<_> = world
        .robot()
        .base_from_links(&world.joints())
        .into_iter()
        .map(|pose| world_from_base * pose)
        .collect();
    rec.log_robot(&world_from_links)?;
    rec.log_moving_obstacles(world.obstacles(), &world.obstacle_poses())
}

/// Every occupied voxel of the map.
pub(crate) fn occupied(rec: &Recorder, map: &VoxelMap) -> Result<(), VizError> {
    let grid = map.grid();
    let centres: Vec<[f32; 3]> = (0..grid.len())
        .filter(|&index| map.occupancy(index) == Occupancy::Occupied)
        .map(|index| {
            let c = grid.centre_of_index(index);
            [c.x as f32, c.y as f32, c.z as f32]
        })
        .collect();
    rec.log_occupied_voxels(&centres, grid.voxel_size)
}

/// The latest time of each stage on the timing plots.
pub(crate) fn timings(rec: &Recorder, timings: &Timings) -> Result<(), VizError> {
    for (stage, ms) in timings.latest() {
        rec.log_scalar(&format!("plots/timings_ms/{stage}"), ms)?;
    }
    Ok(())
}

/// A gaze decision: the candidates as arrows from the scored camera pose, and
/// the swept volume the optimised controller rewards (from the sweep start on).
pub(crate) fn gaze(
    rec: &Recorder,
    robot: &RobotModel,
    scene: &Scene,
    plan: &[BasePose],
    current_index: usize,
    joints: &JointState,
    decision: &GazeDecision,
) -> Result<(), VizError> {
    let sweep_start = (current_index + scene.gaze.sweep_offset as usize).min(plan.len() - 1);
    if !decision.candidates.is_empty() {
        let view = plan[decision.view_index.unwrap_or(sweep_start).min(plan.len() - 1)];
        let origin = robot.world_from_camera(&view, joints).translation.vector;
        let arrows: Vec<GazeArrow> = decision
            .candidates
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let head = JointState { head_pan: c.pan, head_tilt: c.tilt, ..*joints };
                let axis = robot.world_from_camera(&view, &head) * nalgebra::Vector3::z();
                GazeArrow {
                    direction: [axis.x as f32, axis.y as f32, axis.z as f32],
                    score: c.score,
                    chosen: decision.chosen == Some(i),
                }
            })
            .collect();
        rec.log_gaze_candidates([origin.x as f32, origin.y as f32, origin.z as f32], &arrows)?;

        let states: Vec<(BasePose, JointState)> = plan[sweep_start..].iter().map(|p| (*p, *joints)).collect();
        let mut swept = SweptVolume::new(&scene.workspace);
        if swept.compute(robot, &states, 1, None).is_ok() {
            let grid = *swept.grid();
            let bounds = swept.bounds();
            let mut centres = Vec::new();
            let mut times = Vec::new();
            for k in bounds.min[2]..bounds.end[2] {
                for j in bounds.min[1]..bounds.end[1] {
                    for i in bounds.min[0]..bounds.end[0] {
                        let t = swept.time_index(grid.index(i, j, k));
                        // Every other voxel is enough to show the volume.
                        if t != 0 && (i + j + k) % 2 == 0 {
                            let c = grid.centre(i, j, k);
                            centres.push([c.x as f32, c.y as f32, c.z as f32]);
                            times.push(t);
                        }
                    }
                }
            }
            rec.log_swept_volume(&centres, &times, grid.voxel_size)?;
        }
    }
    Ok(())
}
