//! The paper's three heuristic baselines (Sec. IV).

use nalgebra::Point3;
use sightline_core::field::{self, FieldError};

use crate::view::{CameraPlacement, aim_at, tilt_for_elevation};
use crate::{
    GazeConfig, GazeContext, GazeController, GazeDecision, GazeError, GazeMethod, HeadTarget,
    PANNING_FLOOR_ANGLE, Rig,
};

/// The head stays fixed relative to the base.
#[derive(Debug, Clone)]
pub struct Constant {
    head: HeadTarget,
}

impl Constant {
    pub fn new(head: HeadTarget) -> Self {
        Self { head }
    }
}

impl GazeController for Constant {
    fn decide(&mut self, _ctx: &GazeContext) -> GazeDecision {
        GazeDecision::target(self.head)
    }

    fn method(&self) -> GazeMethod {
        GazeMethod::Constant
    }
}

/// Pans back and forth at a constant rate between two pan limits, at a fixed tilt.
///
/// Each decision advances the pan target by `rate · period_s` (the reference
/// code: 1.1 rad/s in 0.5 s steps, one decision per step); a step that would
/// pass a limit stops on it and the next one goes back. The first decision
/// starts from the measured pan (clamped into the range), moving towards the
/// upper limit.
#[derive(Debug, Clone)]
pub struct Panning {
    rate: f64,
    period_s: f64,
    range: [f64; 2],
    tilt: f64,
    /// The last target pan and the direction (+1 / −1) of the next step.
    state: Option<(f64, f64)>,
}

impl Panning {
    /// Errors name the scene's fields (`panning_rate`, `period_s`, `panning_range`).
    pub fn new(rate: f64, period_s: f64, range: [f64; 2], tilt: f64) -> Result<Self, GazeError> {
        field::positive("panning_rate", rate)?;
        field::positive("period_s", period_s)?;
        field::interval("panning_range", range, true)?;
        field::finite("tilt", tilt)?;
        Ok(Self { rate, period_s, range, tilt, state: None })
    }

    /// The configuration's rate, period and range, with the tilt at which the
    /// robot's optical axis meets the floor at 30° (for the HSR, whose optical
    /// axis is parallel to the tilt link, −π/6; the reference code used −π/4).
    /// A planar camera (the 2D benchmark's) only pans: its tilt stays level.
    pub fn from_config(config: &GazeConfig, rig: &Rig) -> Result<Self, GazeError> {
        let tilt = match rig.placement {
            CameraPlacement::Robot => {
                tilt_for_elevation(&rig.placement, rig.robot, &rig.initial, -PANNING_FLOOR_ANGLE)
            }
            CameraPlacement::Planar { .. } => 0.0,
        };
        Self::new(config.panning_rate, config.period_s, config.panning_range, tilt)
    }

    pub fn tilt(&self) -> f64 {
        self.tilt
    }
}

impl GazeController for Panning {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision {
        let [lo, hi] = self.range;
        let (pan, direction) = self.state.unwrap_or((ctx.joints.head_pan.clamp(lo, hi), 1.0));
        let next = pan + direction * self.rate * self.period_s;
        let (next, direction) = if next >= hi {
            (hi, -1.0)
        } else if next <= lo {
            (lo, 1.0)
        } else {
            (next, direction)
        };
        self.state = Some((next, direction));
        GazeDecision::target(HeadTarget { pan: next, tilt: self.tilt })
    }

    fn method(&self) -> GazeMethod {
        GazeMethod::Panning
    }
}

/// Looks at the planned base position a fixed time ahead, on the floor: plan
/// index `min(current + ⌈look_ahead_s / step_dt⌉, N − 1)` (reference code), aimed
/// at from the measured base pose and torso lift. A point within the robot's
/// footprint keeps the pan and tilts to the lower limit.
#[derive(Debug, Clone)]
pub struct LookAhead {
    look_ahead_s: f64,
    placement: CameraPlacement,
}

impl LookAhead {
    pub fn new(look_ahead_s: f64, placement: CameraPlacement) -> Result<Self, GazeError> {
        Self::check(look_ahead_s)?;
        Ok(Self { look_ahead_s, placement })
    }

    /// The look-ahead time is finite and ≥ 0.
    pub(crate) fn check(look_ahead_s: f64) -> Result<(), FieldError> {
        field::non_negative("look_ahead_s", look_ahead_s)
    }

    /// The plan index looked at, `None` for an empty plan.
    pub fn target_index(&self, ctx: &GazeContext) -> Option<usize> {
        let last = ctx.plan.len().checked_sub(1)?;
        let ahead = (self.look_ahead_s / ctx.step_dt).ceil();
        let ahead = if ahead.is_finite() && ahead >= 0.0 { ahead.min(last as f64) as usize } else { last };
        Some(ctx.current_index.saturating_add(ahead).min(last))
    }
}

impl GazeController for LookAhead {
    fn decide(&mut self, ctx: &GazeContext) -> GazeDecision {
        let Some(index) = self.target_index(ctx) else { return GazeDecision::hold(&ctx.joints) };
        let pose = ctx.plan[index];
        if pose.distance_to(&ctx.base) <= ctx.robot.footprint_radius(&ctx.joints) {
            // A point under the robot's own body: no aim reaches it (the camera
            // swings past it as the head tilts down); look as low as the head can.
            let tilt = ctx.robot.head_tilt_limits().lower;
            return GazeDecision::target(HeadTarget { pan: ctx.joints.head_pan, tilt });
        }
        let aimed =
            aim_at(&self.placement, ctx.robot, &ctx.base, &ctx.joints, &Point3::new(pose.x, pose.y, 0.0));
        GazeDecision::target(HeadTarget { pan: aimed.head_pan, tilt: aimed.head_tilt })
    }

    fn method(&self) -> GazeMethod {
        GazeMethod::LookAhead
    }
}
