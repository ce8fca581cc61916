//! An episode's events into a recording: the runner's [`Observer`] for rerun.

use nalgebra::Isometry3;
use sightline_core::camera::PinholeCamera;
use sightline_core::robot::JointState;
use sightline_mapping::VoxelMap;
use sightline_runner::observer::{Contact, End, Frame, Gaze, Plan, Poses, Setup};
use sightline_runner::{Observer, ObserverError};

use crate::{GazeArrow, Recorder, VizError};

/// Records an episode as it runs: the robot's base and moving obstacles every
/// tick (and each link whose pose on the base changed), each camera frame (the
/// depth image every `image_every`-th), plans, gaze decisions with the swept
/// volume they scored, contacts, and once a second the stage timings and the
/// occupied voxels.
#[derive(Debug)]
pub struct EpisodeRecorder<'r> {
    rec: &'r mut Recorder,
    image_every: u32,
    ticks_per_second: u64,
    /// Each link's pose on the base as last logged (empty before the first tick).
    logged_links: Vec<Isometry3<f64>>,
    /// The camera model as last logged.
    logged_camera: Option<PinholeCamera>,
}

impl<'r> EpisodeRecorder<'r> {
    /// `image_every` ≥ 1 (the scene's `sensor.record_every`); `tick_hz` the loop's rate.
    pub fn new(rec: &'r mut Recorder, image_every: u32, tick_hz: f64) -> Self {
        Self {
            rec,
            image_every: image_every.max(1),
            ticks_per_second: (tick_hz.round() as u64).max(1),
            logged_links: Vec::new(),
            logged_camera: None,
        }
    }

    fn occupied(&self, map: &VoxelMap) -> Result<(), VizError> {
        self.rec.log_occupied_voxels(&map.occupied_centres(), map.grid().voxel_size)
    }
}

impl Observer for EpisodeRecorder<'_> {
    fn setup(&mut self, setup: &Setup) -> Result<(), ObserverError> {
        self.rec.set_time(0, 0.0);
        self.rec.log_setup(setup.robot, setup.obstacles, &setup.goal)?;
        let text =
            format!("{}: {} head, seed {}, goal {:?}", setup.scene, setup.method, setup.seed, setup.goal);
        Ok(self.rec.log_text("INFO", &text)?)
    }

    fn poses(&mut self, poses: &Poses) -> Result<(), ObserverError> {
        let rec = &*self.rec;
        rec.set_time(poses.tick, poses.time_s);
        let base_from_links = poses.robot.base_from_links(&poses.joints);
        // Most links ride on the base: logged once, they move with its pose.
        let changed = base_from_links
            .iter()
            .enumerate()
            .filter(|&(link, pose)| self.logged_links.get(link) != Some(pose));
        rec.log_robot(&poses.base.world_from_base(), changed)?;
        self.logged_links = base_from_links;
        rec.log_moving_obstacles(poses.obstacles, poses.obstacle_poses)?;
        if poses.tick > 0 && poses.tick.is_multiple_of(self.ticks_per_second) {
            for (stage, ms) in poses.timings.latest() {
                rec.log_scalar(&format!("plots/timings_ms/{stage}"), ms)?;
            }
            self.occupied(poses.map)?;
        }
        Ok(())
    }

    fn frame(&mut self, frame: &Frame) -> Result<(), ObserverError> {
        let rec = &*self.rec;
        rec.set_time(frame.tick, frame.time_s);
        let with_image = self.image_every == 1 || frame.map.update_count() % self.image_every == 1;
        let image = with_image.then_some(&frame.frame.image);
        let camera = (self.logged_camera != Some(frame.frame.camera)).then_some(&frame.frame.camera);
        rec.log_camera(&frame.frame.world_from_camera, camera, image)?;
        self.logged_camera = Some(frame.frame.camera);
        Ok(rec.log_scalar("plots/coverage", frame.map.coverage_percent())?)
    }

    fn plan(&mut self, plan: &Plan) -> Result<(), ObserverError> {
        match *plan {
            Plan::Replanned { reason, iterations, poses, guide, hand } => {
                self.rec.log_text("DEBUG", &format!("replanned ({reason:?}) in {iterations} iterations"))?;
                self.rec.log_plan(poses)?;
                self.rec.log_guide(guide)?;
                if !hand.is_empty() {
                    self.rec.log_plan_hand(hand)?;
                }
            }
            Plan::Failed { reason, error, first: true } => {
                let text = format!("planning failed ({reason:?}): {error}; stopping to wait");
                self.rec.log_text("WARN", &text)?;
            }
            Plan::Failed { first: false, .. } => {}
        }
        Ok(())
    }

    /// The candidates as arrows from the camera pose they were scored at, and
    /// the swept volume the controller scored them with (every other voxel).
    fn gaze(&mut self, gaze: &Gaze) -> Result<(), ObserverError> {
        let decision = gaze.decision;
        if decision.candidates.is_empty() || gaze.plan.is_empty() {
            return Ok(());
        }
        let last = gaze.plan.len() - 1;
        let view = gaze.plan[decision.view_index.unwrap_or(gaze.current_index).min(last)];
        let origin = gaze.robot.world_from_camera(&view, &gaze.joints).translation.vector;
        let arrows: Vec<GazeArrow> = decision
            .candidates
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let head = JointState { head_pan: c.pan, head_tilt: c.tilt, ..gaze.joints };
                let axis = gaze.robot.world_from_camera(&view, &head) * nalgebra::Vector3::z();
                GazeArrow {
                    direction: [axis.x as f32, axis.y as f32, axis.z as f32],
                    score: c.score,
                    chosen: decision.chosen == Some(i),
                    pruned: c.pruned,
                }
            })
            .collect();
        self.rec.log_gaze_candidates([origin.x as f32, origin.y as f32, origin.z as f32], &arrows)?;

        let Some(swept) = gaze.swept else { return Ok(()) };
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
        Ok(self.rec.log_swept_volume(&centres, &times, grid.voxel_size)?)
    }

    fn contact(&mut self, contact: &Contact) -> Result<(), ObserverError> {
        Ok(self.rec.log_contact(&contact.base, contact.obstacle, contact.time_s)?)
    }

    fn end(&mut self, end: &End) -> Result<(), ObserverError> {
        self.occupied(end.map)?;
        let text = format!(
            "outcome: {:?} at t = {:.2} s, coverage {:.2} %",
            end.outcome,
            end.time_s,
            end.map.coverage_percent()
        );
        Ok(self.rec.log_text("INFO", &text)?)
    }
}
