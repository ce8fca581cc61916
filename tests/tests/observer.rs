//! What an episode tells its observer matches what it did: one `poses` per
//! tick (tick 0 included), one `frame` per sensor update, one `gaze` per
//! decision carrying the swept volume the optimised controller actually
//! scored, the plans it made, and the end.

use std::sync::atomic::AtomicBool;

use sightline_gaze::{GazeDecision, GazeMethod};
use sightline_runner::observer::{End, Frame, Gaze, Plan, Poses, Setup};
use sightline_runner::{Observer, ObserverError, Outcome, RunOptions, run_episode};
use sightline_scene::Scene;
use sightline_tests::scene_path;

#[derive(Debug, Default)]
struct Counts {
    setups: usize,
    poses: Vec<u64>,
    frames: usize,
    last_update_count: u32,
    replans: usize,
    gazes: usize,
    /// Gaze events whose swept volume was present and non-empty.
    swept: usize,
    /// The first decision, to check against the controller's own.
    first: Option<GazeDecision>,
    end: Option<Outcome>,
}

impl Observer for Counts {
    fn setup(&mut self, setup: &Setup) -> Result<(), ObserverError> {
        assert!(setup.obstacles.iter().any(|o| o.name.starts_with("wall")));
        self.setups += 1;
        Ok(())
    }
    fn poses(&mut self, poses: &Poses) -> Result<(), ObserverError> {
        assert_eq!(poses.obstacle_poses.len(), poses.obstacles.len());
        self.poses.push(poses.tick);
        Ok(())
    }
    fn frame(&mut self, frame: &Frame) -> Result<(), ObserverError> {
        self.frames += 1;
        self.last_update_count = frame.map.update_count();
        Ok(())
    }
    fn plan(&mut self, plan: &Plan) -> Result<(), ObserverError> {
        if let Plan::Replanned { poses, .. } = plan {
            assert!(!poses.is_empty());
            self.replans += 1;
        }
        Ok(())
    }
    fn gaze(&mut self, gaze: &Gaze) -> Result<(), ObserverError> {
        self.gazes += 1;
        if let Some(swept) = gaze.swept {
            self.swept += (swept.swept_count() > 0) as usize;
        }
        self.first.get_or_insert_with(|| gaze.decision.clone());
        Ok(())
    }
    fn end(&mut self, end: &End) -> Result<(), ObserverError> {
        self.end = Some(end.outcome);
        Ok(())
    }
}

#[test]
fn the_observer_sees_every_tick_frame_plan_and_decision() {
    let loaded = Scene::load(&scene_path("free.ron")).unwrap();
    let mut counts = Counts::default();
    let options = RunOptions { method: Some(GazeMethod::Optimised), seed: None };
    let summary = run_episode(&loaded, &options, &mut counts, &AtomicBool::new(false), &mut |_| {}).unwrap();
    assert!(summary.success, "{}", summary.human());
    assert_eq!(counts.setups, 1);
    assert_eq!(
        counts.poses,
        (0..=summary.ticks).collect::<Vec<_>>(),
        "one pose event per tick, tick 0 included"
    );
    assert_eq!(counts.frames as u32, summary.sensor_updates);
    assert_eq!(counts.last_update_count, summary.sensor_updates);
    assert_eq!(counts.replans as u64, summary.planner.replans);
    assert_eq!(counts.gazes as u64, summary.gaze_decisions);
    assert_eq!(counts.swept, counts.gazes, "every optimised decision hands over the volume it scored");
    assert_eq!(counts.end, Some(Outcome::Goal));
    let first = counts.first.unwrap();
    assert_eq!(first.candidates.len(), 144, "the reference code's 16 × 9 primitives");
    assert!(first.chosen.is_some());
}

/// An observer's error ends the run with that error as its source.
#[test]
fn an_observer_error_stops_the_episode() {
    #[derive(Debug)]
    struct FailsAtTick(u64);
    impl Observer for FailsAtTick {
        fn poses(&mut self, poses: &Poses) -> Result<(), ObserverError> {
            if poses.tick == self.0 { Err("the disk is full".into()) } else { Ok(()) }
        }
    }
    let loaded = Scene::load(&scene_path("free.ron")).unwrap();
    let err = run_episode(
        &loaded,
        &RunOptions::default(),
        &mut FailsAtTick(5),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap_err();
    let source = std::error::Error::source(&err).map(|e| e.to_string());
    assert_eq!(source.as_deref(), Some("the disk is full"), "{err}");
}
