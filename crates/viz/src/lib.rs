//! `sightline-viz`: everything rerun.
//!
//! It owns the entity layout, the timelines (`tick` as a sequence, `sim_time`
//! as a duration), the default blueprint, and the sinks: an `.rrd` file, a
//! running viewer over gRPC, and rerun's bundled web viewer served from this
//! process (offline: the wasm ships inside the `rerun` crate). Other crates
//! hand it plain data; rerun's own math types (glam 0.30) never leak out —
//! poses cross this boundary as nalgebra isometries and become plain arrays.
//! [`EpisodeRecorder`] is the runner's observer that logs an episode as it runs.
//!
//! Entity layout:
//! - `world`: z up (static `ViewCoordinates`).
//! - `world/robot`: the base's pose each tick; `…/<link>` the link's pose in
//!   the base's frame, logged when it changes (the head, a moving arm);
//!   `…/<link>/<shape>` its collision shapes (static).
//! - `world/obstacles/<name>`: the obstacle's shape (static) and pose (static
//!   for static obstacles, each tick for moving ones).
//! - `world/goal`: the goal pose. `world/contacts`: ground-truth contacts.
//! - `world/camera`: the depth camera's pose and pinhole; `…/depth` its depth image.
//! - `world/map/occupied`: occupied voxels (decimated in time).
//! - `world/plan`: the planned base path; `…/swept` its swept volume.
//! - `world/gaze/candidates`: the optimised controller's candidates by score.
//! - `plots/coverage`, `plots/timings_ms/<stage>`: time series.
//! - `log`: text events (contacts are warnings).

use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::{Isometry3, Vector3};
use rerun::RecordingStream;
use rerun::blueprint::{
    Blueprint, Horizontal, Spatial2DView, Spatial3DView, TextLogView, TimeSeriesView, Vertical,
};
use rerun::sink::{FileSink, GrpcSink, LogSink};
use sightline_core::BasePose;
use sightline_core::camera::{DepthImage, PinholeCamera};
use sightline_core::robot::{CollisionShape, RobotModel};
use sightline_core::world::{Obstacle, Shape};

mod episode;
mod serve;
mod viewer_sink;

pub use episode::EpisodeRecorder;

pub use serve::{
    DEFAULT_SERVER_MEMORY_LIMIT, RecordingError, RecordingFile, ServeWebOptions, ServedRecording, WebServer,
    read_recording, serve_recording,
};

/// The application id every Sightline recording carries.
pub const APP_ID: &str = "sightline";

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("cannot write recording {path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("invalid viewer address `{url}`: {message}")]
    Url { url: String, message: String },
    #[error("cannot serve the web viewer: {0}")]
    Serve(String),
    #[error("recording failed: {0}")]
    Stream(String),
}

/// One gaze candidate for the viewer: a unit direction in the world, its score, and whether it won
/// or was pruned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeArrow {
    pub direction: [f32; 3],
    pub score: f64,
    pub chosen: bool,
    /// Not scored (its bound was below the winner's): drawn short and grey,
    /// outside the colour scale.
    pub pruned: bool,
}

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sinks {
    pub file: Option<PathBuf>,
    /// A running viewer's gRPC URL, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    pub connect: Option<String>,
    pub serve_web: Option<ServeWebOptions>,
}

/// A rerun recording of one episode.
pub struct Recorder {
    stream: RecordingStream,
    web: Option<WebServer>,
    robot_links: Vec<String>,
    obstacle_paths: Vec<String>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("web", &self.web).finish_non_exhaustive()
    }
}

impl Recorder {
    /// Opens the sinks. An unwritable file is an error; an unreachable viewer is not
    /// (the gRPC sink keeps retrying in the background and the run goes on).
    pub fn new(recording_name: &str, sinks: &Sinks) -> Result<Self, VizError> {
        let mut log_sinks: Vec<Box<dyn LogSink>> = Vec::new();
        if let Some(path) = &sinks.file {
            let sink = FileSink::new(path.clone())
                .map_err(|err| VizError::File { path: path.clone(), message: err.to_string() })?;
            log_sinks.push(Box::new(sink));
        }
        if let Some(url) = &sinks.connect {
            let uri: rerun::external::re_uri::ProxyUri =
                url.parse().map_err(|err: rerun::external::re_uri::Error| VizError::Url {
                    url: url.clone(),
                    message: err.to_string(),
                })?;
            log_sinks.push(Box::new(viewer_sink::ViewerSink::new(GrpcSink::new(uri), url.clone())));
        }
        let mut web = None;
        if let Some(options) = &sinks.serve_web {
            let (sink, server) = serve::serve_web(options)?;
            log_sinks.push(Box::new(sink));
            web = Some(server);
        }
        let stream = rerun::RecordingStreamBuilder::new(APP_ID)
            .recording_name(recording_name)
            .set_sinks(log_sinks)
            .map_err(|err| VizError::Stream(err.to_string()))?;
        Ok(Self::with_stream(stream, web))
    }

    fn with_stream(stream: RecordingStream, web: Option<WebServer>) -> Self {
        Self { stream, web, robot_links: Vec::new(), obstacle_paths: Vec::new() }
    }

    pub fn web_server(&self) -> Option<&WebServer> {
        self.web.as_ref()
    }

    /// Takes the web server out so it can outlive the recording (keep serving after the run).
    pub fn take_web_server(&mut self) -> Option<WebServer> {
        self.web.take()
    }

    /// Everything that does not change during the episode: frames, the blueprint,
    /// robot and obstacle shapes, static obstacle poses and the goal.
    pub fn log_setup(
        &mut self,
        robot: &RobotModel,
        obstacles: &[Obstacle],
        goal: &BasePose,
    ) -> Result<(), VizError> {
        let rec = &self.stream;
        default_blueprint()
            .send(rec, rerun::blueprint::BlueprintActivation::default())
            .map_err(stream_err)?;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()).map_err(stream_err)?;

        self.robot_links = robot.link_names().iter().map(|name| format!("world/robot/{name}")).collect();
        for collision in robot.collisions() {
            let path = format!("{}/{}", self.robot_links[collision.link], collision.name);
            rec.log_static(path.as_str(), &transform(&collision.link_from_shape)).map_err(stream_err)?;
            log_robot_shape(rec, &path, &collision.shape)?;
        }

        self.obstacle_paths = obstacles.iter().map(|o| format!("world/obstacles/{}", o.name)).collect();
        for (obstacle, path) in obstacles.iter().zip(&self.obstacle_paths) {
            let color =
                if obstacle.name.starts_with("wall") { [150, 150, 160, 255] } else { [220, 140, 60, 255] };
            match obstacle.shape {
                Shape::Box { half_extents } => rec.log_static(
                    path.as_str(),
                    &rerun::Boxes3D::from_half_sizes([to_f32(half_extents)])
                        .with_colors([color])
                        .with_fill_mode(rerun::FillMode::Solid),
                ),
                Shape::Cylinder { radius, half_height } => rec.log_static(
                    path.as_str(),
                    &rerun::Cylinders3D::from_lengths_and_radii([2.0 * half_height as f32], [radius as f32])
                        .with_colors([color])
                        .with_fill_mode(rerun::FillMode::Solid),
                ),
            }
            .map_err(stream_err)?;
            if obstacle.is_static() {
                let (centre, yaw) = obstacle.pose_at(0.0);
                rec.log_static(path.as_str(), &transform(&pose_from_centre_yaw(&centre, yaw)))
                    .map_err(stream_err)?;
            }
        }

        let goal_pose = goal.world_from_base();
        rec.log_static(
            "world/goal",
            &rerun::Arrows3D::from_vectors([to_f32(goal_pose * Vector3::x() * 0.4)])
                .with_origins([[goal.x as f32, goal.y as f32, 0.01]])
                .with_colors([[60, 200, 90, 255]])
                .with_labels(["goal"]),
        )
        .map_err(stream_err)?;
        Ok(())
    }

    /// Sets the timelines for everything logged next.
    pub fn set_time(&self, tick: u64, time_s: f64) {
        self.stream.set_time_sequence("tick", tick as i64);
        self.stream.set_duration_secs("sim_time", time_s);
    }

    /// The base's pose in the world, and the pose in the base's frame of each
    /// link given (by its index among the model's link names): the links not
    /// given keep the pose they were last logged with.
    pub fn log_robot<'a>(
        &self,
        world_from_base: &Isometry3<f64>,
        base_from_links: impl IntoIterator<Item = (usize, &'a Isometry3<f64>)>,
    ) -> Result<(), VizError> {
        self.stream.log("world/robot", &transform(world_from_base)).map_err(stream_err)?;
        for (link, pose) in base_from_links {
            self.stream.log(self.robot_links[link].as_str(), &transform(pose)).map_err(stream_err)?;
        }
        Ok(())
    }

    /// Poses of the moving obstacles (indexed like the obstacles given to [`Self::log_setup`]).
    pub fn log_moving_obstacles(
        &self,
        obstacles: &[Obstacle],
        poses: &[(Vector3<f64>, f64)],
    ) -> Result<(), VizError> {
        for ((obstacle, path), (centre, yaw)) in obstacles.iter().zip(&self.obstacle_paths).zip(poses) {
            if !obstacle.is_static() {
                self.stream
                    .log(path.as_str(), &transform(&pose_from_centre_yaw(centre, *yaw)))
                    .map_err(stream_err)?;
            }
        }
        Ok(())
    }

    /// A ground-truth contact: a marker where the robot is and a warning in the log.
    pub fn log_contact(&self, base: &BasePose, obstacle: &str, time_s: f64) -> Result<(), VizError> {
        self.stream
            .log(
                "world/contacts",
                &rerun::Points3D::new([[base.x as f32, base.y as f32, 0.05]])
                    .with_radii([0.12])
                    .with_colors([[230, 40, 40, 255]])
                    .with_labels([format!("contact: {obstacle}")]),
            )
            .map_err(stream_err)?;
        self.log_text(rerun::TextLogLevel::WARN, &format!("t = {time_s:.2} s: contact with `{obstacle}`"))
    }

    /// A line in the recording's log at the given level (`rerun::TextLogLevel::INFO`, ...).
    pub fn log_text(&self, level: &str, text: &str) -> Result<(), VizError> {
        self.stream.log("log", &rerun::TextLog::new(text).with_level(level)).map_err(stream_err)
    }

    /// The camera's pose, its pinhole when given (it keeps the one last
    /// logged otherwise) and, when given, its depth image in metres (no
    /// return, NaN in Sightline's images, is logged as 0, rerun's "no depth").
    pub fn log_camera(
        &self,
        world_from_camera: &Isometry3<f64>,
        camera: Option<&PinholeCamera>,
        depth: Option<&DepthImage>,
    ) -> Result<(), VizError> {
        let rec = &self.stream;
        rec.log("world/camera", &transform(world_from_camera)).map_err(stream_err)?;
        if let Some(camera) = camera {
            rec.log(
                "world/camera",
                &rerun::Pinhole::from_focal_length_and_resolution(
                    [camera.fx as f32, camera.fy as f32],
                    [camera.width as f32, camera.height as f32],
                )
                .with_principal_point([camera.cx as f32, camera.cy as f32])
                .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
                .with_image_plane_distance(0.3),
            )
            .map_err(stream_err)?;
        }
        if let Some(depth) = depth {
            let bytes: Vec<u8> =
                depth.depth.iter().flat_map(|d| if d.is_finite() { *d } else { 0.0 }.to_le_bytes()).collect();
            let image = rerun::DepthImage::from_data_type_and_bytes(
                bytes,
                [depth.width, depth.height],
                rerun::ChannelDatatype::F32,
            )
            .with_meter(1.0)
            .with_colormap(rerun::components::Colormap::Turbo);
            rec.log("world/camera/depth", &image).map_err(stream_err)?;
        }
        Ok(())
    }

    /// Occupied voxel centres of the map, drawn as small boxes.
    pub fn log_occupied_voxels(&self, centres: &[[f32; 3]], voxel_size: f64) -> Result<(), VizError> {
        let half = (voxel_size / 2.0) as f32;
        self.stream
            .log(
                "world/map/occupied",
                &rerun::Boxes3D::from_centers_and_half_sizes(centres.iter().copied(), [[half; 3]])
                    .with_colors([[90, 120, 220, 255]])
                    .with_fill_mode(rerun::FillMode::Solid),
            )
            .map_err(stream_err)
    }

    /// The planned base path, slightly above the floor.
    pub fn log_plan(&self, poses: &[BasePose]) -> Result<(), VizError> {
        let strip: Vec<[f32; 3]> = poses.iter().map(|p| [p.x as f32, p.y as f32, 0.02]).collect();
        self.stream
            .log(
                "world/plan",
                &rerun::LineStrips3D::new([strip]).with_colors([[60, 200, 90, 255]]).with_radii([0.015]),
            )
            .map_err(stream_err)
    }

    /// A whole-body plan's hand: where its support states put the palm.
    pub fn log_plan_hand(&self, points: &[[f64; 3]]) -> Result<(), VizError> {
        let strip: Vec<[f32; 3]> = points.iter().map(|p| p.map(|v| v as f32)).collect();
        self.stream
            .log(
                "world/plan/hand",
                &rerun::LineStrips3D::new([strip]).with_colors([[240, 160, 40, 255]]).with_radii([0.01]),
            )
            .map_err(stream_err)
    }

    /// The planner's guide: the grid route to the goal it optimised from, on the floor.
    pub fn log_guide(&self, points: &[[f64; 2]]) -> Result<(), VizError> {
        let strip: Vec<[f32; 3]> = points.iter().map(|p| [p[0] as f32, p[1] as f32, 0.01]).collect();
        self.stream
            .log(
                "world/guide",
                &rerun::LineStrips3D::new([strip]).with_colors([[90, 140, 255, 255]]).with_radii([0.008]),
            )
            .map_err(stream_err)
    }

    /// The swept volume: voxel centres coloured from near (red) to far (yellow) along the plan.
    pub fn log_swept_volume(
        &self,
        centres: &[[f32; 3]],
        time_indices: &[u16],
        voxel_size: f64,
    ) -> Result<(), VizError> {
        let last = time_indices.iter().copied().max().unwrap_or(1).max(1) as f32;
        let colors: Vec<[u8; 4]> = time_indices
            .iter()
            .map(|&t| {
                let s = t as f32 / last;
                [230, (60.0 + 180.0 * s) as u8, 60, 90]
            })
            .collect();
        self.stream
            .log(
                "world/plan/swept",
                &rerun::Points3D::new(centres.iter().copied())
                    .with_colors(colors)
                    .with_radii([(voxel_size * 0.35) as f32]),
            )
            .map_err(stream_err)
    }

    /// Gaze candidates as arrows from the camera: length and colour by score
    /// (blue low, red high; out-of-range candidates are not drawn), the winner
    /// in green, candidates pruned unscored short and grey.
    pub fn log_gaze_candidates(&self, origin: [f32; 3], candidates: &[GazeArrow]) -> Result<(), VizError> {
        let finite: Vec<&GazeArrow> = candidates.iter().filter(|c| c.score.is_finite()).collect();
        let (lo, hi) = finite
            .iter()
            .filter(|c| !c.pruned)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| (lo.min(c.score), hi.max(c.score)));
        let span = (hi - lo).max(f64::MIN_POSITIVE);
        let mut vectors = Vec::new();
        let mut colors = Vec::new();
        for c in &finite {
            let s = if c.pruned { 0.0 } else { ((c.score - lo) / span) as f32 };
            let length = 0.3 + 0.5 * s;
            vectors.push(c.direction.map(|d| d * length));
            colors.push(if c.chosen {
                [40, 230, 60, 255]
            } else if c.pruned {
                [120, 120, 120, 120]
            } else {
                [(60.0 + 195.0 * s) as u8, 60, (255.0 - 195.0 * s) as u8, 200]
            });
        }
        self.stream
            .log(
                "world/gaze/candidates",
                &rerun::Arrows3D::from_vectors(vectors)
                    .with_origins([origin])
                    .with_colors(colors)
                    .with_radii([0.006]),
            )
            .map_err(stream_err)
    }

    /// A value on a time-series plot, e.g. `plots/coverage` or `plots/timings_ms/gaze`.
    pub fn log_scalar(&self, path: &str, value: f64) -> Result<(), VizError> {
        self.stream.log(path, &rerun::Scalars::single(value)).map_err(stream_err)
    }

    /// Flushes every sink, waiting at most `timeout` (a viewer that went away must not hang the exit).
    pub fn flush(&self, timeout: Duration) -> Result<(), VizError> {
        self.stream.flush_with_timeout(timeout).map_err(|err| VizError::Stream(err.to_string()))
    }

    /// The underlying stream, for crates that log their own entities.
    pub fn stream(&self) -> &RecordingStream {
        &self.stream
    }
}

/// The first view a person sees: the 3D scene beside the depth image, the
/// time series (coverage, stage timings) and the event log.
pub fn default_blueprint() -> Blueprint {
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("scene").with_origin("world").into(),
            Vertical::new([
                Spatial2DView::new("depth camera").with_origin("world/camera").into(),
                TimeSeriesView::new("coverage (%)").with_origin("plots/coverage").into(),
                TimeSeriesView::new("stage timings (ms)").with_origin("plots/timings_ms").into(),
                TextLogView::new("events").with_origin("log").into(),
            ])
            .into(),
        ])
        .with_column_shares([2.0, 1.0]),
    )
    .with_auto_views(false)
}

/// Whether `path` can be created or overwritten (checked before a run starts).
pub fn check_writable(path: &Path) -> Result<(), std::io::Error> {
    let existed = path.exists();
    std::fs::OpenOptions::new().append(true).create(true).open(path)?;
    if !existed {
        std::fs::remove_file(path)?;
    }
    Ok(())
}

fn log_robot_shape(rec: &RecordingStream, path: &str, shape: &CollisionShape) -> Result<(), VizError> {
    let color = [230, 230, 235, 255];
    match *shape {
        CollisionShape::Box { half_extents } => rec.log_static(
            path,
            &rerun::Boxes3D::from_half_sizes([to_f32(half_extents)])
                .with_colors([color])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
        CollisionShape::Cylinder { radius, half_height } => rec.log_static(
            path,
            &rerun::Cylinders3D::from_lengths_and_radii([2.0 * half_height as f32], [radius as f32])
                .with_colors([color])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
        CollisionShape::Capsule { radius, half_height } => rec.log_static(
            path,
            &rerun::Capsules3D::from_lengths_and_radii([2.0 * half_height as f32], [radius as f32])
                .with_translations([[0.0, 0.0, -half_height as f32]])
                .with_colors([color]),
        ),
        CollisionShape::Sphere { radius } => rec.log_static(
            path,
            &rerun::Ellipsoids3D::from_radii([radius as f32])
                .with_colors([color])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
    }
    .map_err(stream_err)
}

fn pose_from_centre_yaw(centre: &Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    Isometry3::new(*centre, Vector3::z() * yaw)
}

/// A rerun transform from a nalgebra isometry, through plain arrays.
pub fn transform(pose: &Isometry3<f64>) -> rerun::Transform3D {
    let q = pose.rotation.quaternion();
    rerun::Transform3D::from_translation_rotation(
        to_f32(pose.translation.vector),
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

fn to_f32(v: impl Into<[f64; 3]>) -> [f32; 3] {
    let [x, y, z] = v.into();
    [x as f32, y as f32, z as f32]
}

fn stream_err(err: rerun::RecordingStreamError) -> VizError {
    VizError::Stream(err.to_string())
}
