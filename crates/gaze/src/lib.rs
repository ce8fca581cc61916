//! `sightline-gaze`: gaze controllers behind one trait (Constant, Panning, Look Ahead, Optimised).
