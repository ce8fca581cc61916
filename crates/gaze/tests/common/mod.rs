//! Shared helpers of the integration tests.
#![allow(dead_code, unreachable_pub)]

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sightline_core::world::Workspace;
use sightline_core::{BasePose, JointState, RobotModel};
use sightline_gaze::{GazeContext, GazeDecision, Observations};
use sightline_mapping::{GridGeometry, SweptVolume};

/// A camera at `eye` whose optical axis has heading `yaw` and elevation
/// `pitch` (positive up), rolled by `roll` about the axis.
pub fn camera_pose(eye: Point3<f64>, yaw: f64, pitch: f64, roll: f64) -> Isometry3<f64> {
    let body_from_optical = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
        * UnitQuaternion::from_rotation_matrix(&body_from_optical);
    Isometry3::from_parts(Translation3::from(eye.coords), rotation)
}

/// 6.4 m × 6.4 m × 2.0 m at 10 cm around the origin.
pub fn room_workspace() -> Workspace {
    Workspace { nx: 64, ny: 64, nz: 20, voxel_size: 0.1, origin: Some([-3.2, -3.2, 0.0]) }
}

/// `states` poses from `start`, `step` metres apart along heading `direction`,
/// the base keeping heading `theta`.
pub fn straight_plan(start: [f64; 2], direction: f64, step: f64, states: usize, theta: f64) -> Vec<BasePose> {
    (0..states)
        .map(|n| {
            let s = n as f64 * step;
            BasePose::new(start[0] + s * direction.cos(), start[1] + s * direction.sin(), theta)
        })
        .collect()
}

pub fn context<'a>(
    observations: Observations<'a>,
    robot: &'a RobotModel,
    plan: &'a [BasePose],
    current_index: usize,
    joints: JointState,
) -> GazeContext<'a> {
    GazeContext {
        observations,
        robot,
        plan,
        current_index,
        step_dt: 0.5,
        base: plan.get(current_index).copied().unwrap_or_default(),
        joints,
        plan_arm: &[],
        time: current_index as f64 * 0.5,
    }
}

/// The sweep the optimised controller computes for a context (same convention:
/// `plan[s..]` with time index 1 at `plan[s]`, the current volume excluded).
pub fn sweep_like_the_controller(ctx: &GazeContext, grid: &GridGeometry, s: usize) -> SweptVolume {
    let ws = Workspace {
        nx: grid.nx,
        ny: grid.ny,
        nz: grid.nz,
        voxel_size: grid.voxel_size,
        origin: Some([grid.origin.x, grid.origin.y, grid.origin.z]),
    };
    let mut swept = SweptVolume::new(&ws);
    let states: Vec<_> = (s..ctx.plan.len()).map(|i| (ctx.plan[i], ctx.joints_at(i))).collect();
    swept.compute(ctx.robot, &states, 1, Some(&(ctx.base, ctx.joints))).unwrap();
    swept
}

/// A decision against its reference's: the same winner, target and view,
/// and every candidate's score the same, or for one pruned unscored a bound
/// at least its score and below the winner's.
pub fn assert_matches_reference(got: &GazeDecision, reference: &GazeDecision) {
    assert_eq!(
        (got.chosen, got.target, got.view_index),
        (reference.chosen, reference.target, reference.view_index)
    );
    assert_eq!(got.candidates.len(), reference.candidates.len());
    let winner = reference.chosen.map_or(f64::NEG_INFINITY, |n| reference.candidates[n].score);
    for (g, r) in got.candidates.iter().zip(&reference.candidates) {
        assert_eq!((g.pan, g.tilt), (r.pan, r.tilt));
        assert!(!r.pruned, "the reference scores every candidate");
        if g.pruned {
            assert!(
                g.score >= r.score && g.score < winner,
                "bound {} of {} against the winner's {}",
                g.score,
                r.score,
                winner
            );
        } else {
            assert_eq!(g.score.to_bits(), r.score.to_bits(), "{} against {}", g.score, r.score);
        }
    }
}
