//! The swept volume of a planned trajectory (the paper's Eq. 1): for each voxel
//! the earliest time index at which the robot's body occupies it.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use sightline_core::world::Workspace;
use sightline_core::{BasePose, CollisionShape, JointState, RobotModel};

use crate::MappingError;
use crate::grid::{GridGeometry, VoxelBox};

/// A voxel grid of time indices: `states[n]` of a trajectory has time index
/// `n + 1`; each voxel holds the smallest time index (from the sweep's first
/// index on) at which its centre lies inside one of the robot's collision
/// shapes, or 0 if none does (or if it lies inside the robot's current volume,
/// when that is given).
#[derive(Debug, Clone)]
pub struct SweptVolume {
    grid: GridGeometry,
    times: Vec<u16>,
    /// Contains every non-zero voxel; what the next computation clears.
    bounds: VoxelBox,
    swept: usize,
}

/// One collision shape placed in the world.
#[derive(Debug, Clone, Copy)]
struct PlacedShape {
    shape: CollisionShape,
    shape_from_world: Matrix3<f64>,
    centre: Point3<f64>,
    radius_sq: f64,
    /// Voxels whose centres may lie inside.
    bounds: VoxelBox,
}

impl PlacedShape {
    fn all(
        model: &RobotModel,
        grid: &GridGeometry,
        base: &BasePose,
        joints: &JointState,
    ) -> Vec<PlacedShape> {
        let world_from_base = base.world_from_base();
        model
            .collisions()
            .iter()
            .zip(model.base_from_collisions(joints))
            .map(|(collision, base_from_shape)| {
                let world_from_shape = world_from_base * base_from_shape;
                let rotation = *world_from_shape.rotation.to_rotation_matrix().matrix();
                let centre = Point3::from(world_from_shape.translation.vector);
                let extent = world_extent(&collision.shape, &rotation);
                let ranges =
                    [0, 1, 2].map(|a| grid.centre_range(a, centre[a] - extent[a], centre[a] + extent[a]));
                let radius = collision.shape.bounding_radius();
                PlacedShape {
                    shape: collision.shape,
                    shape_from_world: rotation.transpose(),
                    centre,
                    radius_sq: radius * radius,
                    bounds: VoxelBox { min: ranges.clone().map(|r| r.start), end: ranges.map(|r| r.end) },
                }
            })
            .collect()
    }

    /// Whether a world point lies inside the shape.
    #[inline]
    fn contains(&self, p: &Point3<f64>) -> bool {
        let local = Point3::from(self.shape_from_world * (p - self.centre));
        self.shape.contains_local_point(&local)
    }

    /// A conservative range of `i` on row `(j, k)` that holds every inside centre.
    #[inline]
    fn row_candidates(&self, grid: &GridGeometry, j: u32, k: u32) -> std::ops::Range<u32> {
        let dy = grid.centre_y(j) - self.centre.y;
        let dz = grid.centre_z(k) - self.centre.z;
        let q = self.radius_sq - dy * dy - dz * dz;
        let slack = 1e-9 * (self.radius_sq + 1.0);
        if q < -slack {
            return 0..0;
        }
        let half = (q.max(0.0) + slack).sqrt();
        let ball = grid.centre_range(0, self.centre.x - half, self.centre.x + half);
        ball.start.max(self.bounds.min[0])..ball.end.min(self.bounds.end[0])
    }
}

/// Half-extents of a shape's axis-aligned bounding box in the world.
fn world_extent(shape: &CollisionShape, rotation: &Matrix3<f64>) -> Vector3<f64> {
    let axis = rotation.column(2);
    match *shape {
        CollisionShape::Box { half_extents } => rotation.abs() * half_extents,
        CollisionShape::Cylinder { radius, half_height } => {
            axis.map(|a| radius * (1.0 - a * a).max(0.0).sqrt() + half_height * a.abs())
        }
        CollisionShape::Capsule { radius, half_height } => axis.map(|a| radius + half_height * a.abs()),
        CollisionShape::Sphere { radius } => Vector3::repeat(radius),
    }
}

impl SweptVolume {
    /// An empty swept volume over the workspace.
    pub fn new(workspace: &Workspace) -> Self {
        let grid = GridGeometry::new(workspace);
        Self { grid, times: vec![0; grid.len()], bounds: VoxelBox { min: [0; 3], end: [0; 3] }, swept: 0 }
    }

    pub fn grid(&self) -> &GridGeometry {
        &self.grid
    }

    /// Per-voxel earliest time index (0 = not swept).
    pub fn times(&self) -> &[u16] {
        &self.times
    }

    pub fn time_index(&self, index: usize) -> u16 {
        self.times[index]
    }

    /// A box containing every swept voxel (empty when nothing is swept).
    pub fn bounds(&self) -> VoxelBox {
        self.bounds
    }

    /// Number of swept (non-zero) voxels.
    pub fn swept_count(&self) -> usize {
        self.swept
    }

    fn check(states: &[(BasePose, JointState)]) -> Result<(), MappingError> {
        if states.len() > u16::MAX as usize {
            return Err(MappingError::TrajectoryTooLong(states.len()));
        }
        Ok(())
    }

    /// Recomputes the volume swept by `states[first_index − 1..]` (time indices
    /// `first_index..=states.len()`; the reference implementation starts two
    /// steps ahead of the current one). If `current` is given, the voxels inside
    /// the robot's volume in that state are left unswept.
    pub fn compute(
        &mut self,
        model: &RobotModel,
        states: &[(BasePose, JointState)],
        first_index: usize,
        current: Option<&(BasePose, JointState)>,
    ) -> Result<(), MappingError> {
        Self::check(states)?;
        let grid = self.grid;
        let layer_len = grid.layer_len();
        let nx = grid.nx as usize;

        // Clear the previous sweep's box only.
        let old = self.bounds;
        if !old.is_empty() {
            for k in old.min[2]..old.end[2] {
                for j in old.min[1]..old.end[1] {
                    let start = grid.row_start(j, k);
                    self.times[start + old.min[0] as usize..start + old.end[0] as usize].fill(0);
                }
            }
        }

        let first = first_index.max(1);
        let placed: Vec<(u16, PlacedShape)> = states
            .iter()
            .enumerate()
            .skip(first - 1)
            .flat_map(|(n, (base, joints))| {
                PlacedShape::all(model, &grid, base, joints).into_iter().map(move |s| ((n + 1) as u16, s))
            })
            .filter(|(_, s)| !s.bounds.is_empty())
            .collect();
        let excluded =
            current.map(|(base, joints)| PlacedShape::all(model, &grid, base, joints)).unwrap_or_default();
        let bounds =
            placed.iter().fold(VoxelBox { min: [0; 3], end: [0; 3] }, |b, (_, s)| b.union(&s.bounds));

        // Each layer is independent; within a layer, states are taken in time
        // order so the first one to claim a voxel is the earliest.
        let swept: usize = self
            .times
            .par_chunks_mut(layer_len)
            .enumerate()
            .filter(|(k, _)| (bounds.min[2] as usize..bounds.end[2] as usize).contains(k))
            .map(|(k, layer)| {
                let k = k as u32;
                let mut claimed = 0usize;
                for (t, shape) in &placed {
                    if !(shape.bounds.min[2]..shape.bounds.end[2]).contains(&k) {
                        continue;
                    }
                    for j in shape.bounds.min[1]..shape.bounds.end[1] {
                        let row = j as usize * nx;
                        for i in shape.row_candidates(&grid, j, k) {
                            let slot = &mut layer[row + i as usize];
                            if *slot == 0 && shape.contains(&grid.centre(i, j, k)) {
                                *slot = *t;
                                claimed += 1;
                            }
                        }
                    }
                }
                for shape in &excluded {
                    if !(shape.bounds.min[2]..shape.bounds.end[2]).contains(&k) {
                        continue;
                    }
                    for j in shape.bounds.min[1]..shape.bounds.end[1] {
                        let row = j as usize * nx;
                        for i in shape.row_candidates(&grid, j, k) {
                            let slot = &mut layer[row + i as usize];
                            if *slot != 0 && shape.contains(&grid.centre(i, j, k)) {
                                *slot = 0;
                                claimed -= 1;
                            }
                        }
                    }
                }
                claimed
            })
            .sum();
        self.bounds = bounds;
        self.swept = swept;
        Ok(())
    }

    /// Reference for [`Self::compute`]: every voxel centre of the map tested
    /// against every shape of every state.
    pub fn compute_reference(
        &mut self,
        model: &RobotModel,
        states: &[(BasePose, JointState)],
        first_index: usize,
        current: Option<&(BasePose, JointState)>,
    ) -> Result<(), MappingError> {
        Self::check(states)?;
        let grid = self.grid;
        let first = first_index.max(1);
        let per_state: Vec<Vec<PlacedShape>> =
            states.iter().map(|(base, joints)| PlacedShape::all(model, &grid, base, joints)).collect();
        let excluded =
            current.map(|(base, joints)| PlacedShape::all(model, &grid, base, joints)).unwrap_or_default();
        let mut bounds = VoxelBox { min: [0; 3], end: [0; 3] };
        self.swept = 0;
        for index in 0..grid.len() {
            let centre = grid.centre_of_index(index);
            let earliest =
                (first..=states.len()).find(|&t| per_state[t - 1].iter().any(|s| s.contains(&centre)));
            let value = match earliest {
                Some(t) if !excluded.iter().any(|s| s.contains(&centre)) => t as u16,
                _ => 0,
            };
            self.times[index] = value;
            if value != 0 {
                self.swept += 1;
                let c = grid.coords(index);
                bounds = bounds.union(&VoxelBox::of_voxel(c));
            }
        }
        self.bounds = bounds;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn small_workspace(voxel_size: f64) -> Workspace {
        // 2.4 m × 2.4 m × 1.6 m around the origin.
        let n = |m: f64| (m / voxel_size).round() as u32;
        Workspace { nx: n(2.4), ny: n(2.4), nz: n(1.6), voxel_size, origin: Some([-1.2, -1.2, 0.0]) }
    }

    /// The arm stowed, lifted so that the torso rises by `torso_lift`.
    fn state(x: f64, y: f64, theta: f64, pan: f64, tilt: f64, torso_lift: f64) -> (BasePose, JointState) {
        let arm = sightline_core::ArmJoints { lift: 2.0 * torso_lift, ..sightline_core::ArmJoints::GO };
        (BasePose::new(x, y, theta), JointState { arm, head_pan: pan, head_tilt: tilt })
    }

    #[test]
    fn a_straight_trajectory_sweeps_earliest_first_and_skips_the_current_volume() {
        let model = RobotModel::builtin_hsr();
        let mut swept = SweptVolume::new(&small_workspace(0.05));
        let states: Vec<_> = (0..8).map(|n| state(-0.6 + 0.15 * n as f64, 0.0, 0.0, 0.0, 0.0, 0.0)).collect();
        swept.compute(&model, &states, 3, Some(&states[0])).unwrap();
        let grid = *swept.grid();
        let at = |swept: &SweptVolume, x: f64, y: f64, z: f64| {
            swept.time_index(grid.index_of(&Point3::new(x, y, z)).unwrap())
        };
        // States 1 and 2 are before the sweep's start; state 3's base is centred at x = −0.3.
        // Queries at voxel centres (5 cm grid from −1.2 m).
        assert_eq!(at(&swept, -0.325, 0.025, 0.075), 3, "rear of the base at its first swept state");
        assert_eq!(
            at(&swept, -0.475, 0.025, 0.075),
            0,
            "inside the current volume, though state 3 sweeps it"
        );
        assert_eq!(at(&swept, 0.625, 0.025, 0.075), 8, "front of the base at the last state");
        assert_eq!(at(&swept, 0.025, 0.025, 0.075), 4, "state 3's base ends at x = −0.075");
        assert_eq!(at(&swept, 0.025, 0.525, 0.075), 0, "beside the path");
        assert_eq!(at(&swept, 0.025, 0.025, 1.525), 0, "above the robot");
        assert!(swept.swept_count() > 1000);

        // A shorter recomputation clears what the previous one swept.
        swept.compute(&model, &states[..4], 3, None).unwrap();
        assert_eq!(at(&swept, 0.625, 0.025, 0.075), 0);
        assert_eq!(at(&swept, -0.625, 0.025, 0.075), 0, "state 1 is before the sweep");
        assert_eq!(at(&swept, -0.475, 0.025, 0.075), 3, "no current volume this time");
        let mut reference = SweptVolume::new(&small_workspace(0.05));
        reference.compute_reference(&model, &states[..4], 3, None).unwrap();
        assert_eq!(swept.times(), reference.times());
    }

    fn trajectory() -> impl Strategy<Value = Vec<(BasePose, JointState)>> {
        // Half the states stowed, half with the arm anywhere in its URDF ranges.
        let arm = prop_oneof![
            Just(None),
            (0.0f64..0.69, -2.62f64..0.0, -2.09f64..3.84, -1.92f64..1.22, -1.92f64..3.67).prop_map(
                |(lift, flex, roll, wrist_flex, wrist_roll)| Some(sightline_core::ArmJoints {
                    lift,
                    flex,
                    roll,
                    wrist_flex,
                    wrist_roll
                })
            ),
        ];
        let s = (-1.0f64..1.0, -1.0f64..1.0, -3.2f64..3.2, -3.0f64..1.7, -1.2f64..0.5, 0.0f64..0.345, arm)
            .prop_map(|(x, y, theta, pan, tilt, lift, arm)| {
                let (pose, joints) = state(x, y, theta, pan, tilt, lift);
                (pose, JointState { arm: arm.unwrap_or(joints.arm), ..joints })
            });
        prop::collection::vec(s, 0..6)
    }

    #[test]
    fn the_arm_held_out_sweeps_where_it_reaches_and_stowed_it_does_not() {
        let model = RobotModel::builtin_hsr();
        let workspace = small_workspace(0.05);
        let sweep = |arm: sightline_core::ArmJoints| {
            let states: Vec<_> = (0..4)
                .map(|n| {
                    let (pose, joints) = state(-0.6 + 0.1 * n as f64, 0.0, 0.0, 0.0, 0.0, 0.0);
                    (pose, JointState { arm, ..joints })
                })
                .collect();
            let mut swept = SweptVolume::new(&workspace);
            swept.compute(&model, &states, 1, None).unwrap();
            swept
        };
        let (stowed, forward) =
            (sweep(sightline_core::ArmJoints::GO), sweep(sightline_core::ArmJoints::NEUTRAL));
        let grid = *stowed.grid();
        // Ahead of the last base (x = −0.3) by the neutral hand's reach (0.29–0.34 m), at its height (0.67 m).
        let hand = grid.index_of(&Point3::new(0.025, 0.075, 0.675)).unwrap();
        assert_eq!(stowed.time_index(hand), 0, "stowed, the arm never reaches there");
        assert_eq!(forward.time_index(hand), 4, "held forward, the hand sweeps it at the last state");
        assert!(forward.swept_count() > stowed.swept_count());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn fast_sweep_equals_the_per_voxel_reference(
            first in trajectory(),
            second in trajectory(),
            first_index in 0usize..4,
            current in prop::option::of(-0.5f64..0.5),
            voxel_size in 0.08f64..0.2,
        ) {
            let model = RobotModel::builtin_hsr();
            let ws = small_workspace(voxel_size);
            let current = current.map(|x| state(x, 0.0, 0.3, 0.0, 0.0, 0.0));
            let mut fast = SweptVolume::new(&ws);
            let mut reference = SweptVolume::new(&ws);
            // Two computations in a row: the second must not see the first.
            for states in [&first, &second] {
                fast.compute(&model, states, first_index, current.as_ref()).unwrap();
                reference.compute_reference(&model, states, first_index, current.as_ref()).unwrap();
                prop_assert_eq!(fast.times(), reference.times());
                prop_assert_eq!(fast.swept_count(), reference.swept_count());
                let b = reference.bounds();
                prop_assert!(b.is_empty() || (fast.bounds().union(&b) == fast.bounds()), "bounds contain the swept voxels");
            }
        }
    }
}
