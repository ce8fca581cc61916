//! `sightline-sim`: the ground-truth world, stepped in lockstep at a fixed tick.
//!
//! It owns the rapier3d collision world holding the robot's links and the
//! scene's obstacles (static, or moving exactly along their waypoints), the
//! kinematic holonomic base (body-frame velocity commands under velocity and
//! acceleration limits), the pan/tilt head and the arm (position targets under
//! the URDF's ranges and speeds; the torso follows the arm's lift), the
//! ground-truth contact check between every robot link (base, body, arm, hand,
//! head) and the obstacles, and a ray-cast query that never sees the robot
//! itself.
//! Nothing here reads the wall clock.
//!
//! Every collider is parentless and placed directly each tick; the robot's
//! colliders are rapier sensors (exact intersection tests, ignored by scene
//! queries) whose collision groups only meet obstacles.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rapier3d::prelude::{
    ActiveCollisionTypes, ColliderBuilder, ColliderHandle, Group, InteractionGroups, InteractionTestMode,
    PhysicsWorld, QueryFilter, Ray,
};
use rapier3d::{glamx, math};
use sightline_core::BasePose;
use sightline_core::pose::wrap_angle;
use sightline_core::robot::{ArmJoints, CollisionShape, JointState, RobotModel};
use sightline_core::world::{BaseLimits, Driver, Obstacle, RobotConfig, Shape};

const ROBOT_GROUP: Group = Group::GROUP_1;
const OBSTACLE_GROUP: Group = Group::GROUP_2;

/// A velocity command for the base, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseVelocity {
    /// Forward (m/s).
    pub vx: f64,
    /// Left (m/s).
    pub vy: f64,
    /// Counter-clockwise about z (rad/s).
    pub omega: f64,
}

/// A head command: a pan/tilt target, approached at up to the given speeds
/// (which are further capped by the URDF's joint velocities).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadCommand {
    pub pan: f64,
    pub tilt: f64,
    pub pan_speed: f64,
    pub tilt_speed: f64,
}

/// Everything the world is told for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub base: BaseVelocity,
    /// `None` holds the head where it is.
    pub head: Option<HeadCommand>,
    /// Arm joint targets, each approached at its URDF speed; `None` holds the arm.
    pub arm: Option<ArmJoints>,
}

/// Ground truth: a robot collider touching or intersecting an obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    pub tick: u64,
    pub time_s: f64,
    /// Index into [`World::obstacles`].
    pub obstacle: usize,
    /// Index into the robot model's collisions.
    pub robot_shape: usize,
}

/// A ray hit on an obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Distance along the (unit) ray direction (m).
    pub distance: f64,
    /// Index into [`World::obstacles`].
    pub obstacle: usize,
}

/// The simulated world.
pub struct World {
    physics: PhysicsWorld,
    robot: RobotModel,
    robot_colliders: Vec<ColliderHandle>,
    obstacles: Vec<Obstacle>,
    obstacle_colliders: Vec<ColliderHandle>,
    max_velocity: BaseLimits,
    max_acceleration: BaseLimits,
    dt: f64,
    tick: u64,
    base: BasePose,
    /// The velocity actually applied in the last tick, in the base frame.
    base_velocity: BaseVelocity,
    joints: JointState,
    /// Each arm joint's speed over the last tick (in the order of the arm's joints).
    arm_velocity: [f64; 5],
    contacts: Vec<Contact>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("tick", &self.tick)
            .field("base", &self.base)
            .field("joints", &self.joints)
            .field("obstacles", &self.obstacles.len())
            .finish_non_exhaustive()
    }
}

impl World {
    /// Builds the world at tick 0: the robot model at the configured start,
    /// joints and base limits (as validated by [`RobotConfig::validate`]), and
    /// the obstacles (their indices are the ids of contacts and ray hits),
    /// stepped every `dt` seconds.
    pub fn new(robot: &RobotModel, config: &RobotConfig, obstacles: Vec<Obstacle>, dt: f64) -> Self {
        let mut physics = PhysicsWorld::new();
        let robot_groups = InteractionGroups::new(ROBOT_GROUP, OBSTACLE_GROUP, InteractionTestMode::And);
        let obstacle_groups = InteractionGroups::new(OBSTACLE_GROUP, ROBOT_GROUP, InteractionTestMode::And);

        let robot_colliders = robot
            .collisions()
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let builder = robot_shape_builder(&c.shape)
                    .sensor(true)
                    .active_collision_types(ActiveCollisionTypes::all())
                    .collision_groups(robot_groups)
                    .user_data(i as u128);
                physics.colliders.insert(builder)
            })
            .collect();

        let obstacle_colliders = obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let builder = obstacle_shape_builder(&o.shape)
                    .active_collision_types(ActiveCollisionTypes::all())
                    .collision_groups(obstacle_groups)
                    .user_data(i as u128);
                physics.colliders.insert(builder)
            })
            .collect();

        let mut world = Self {
            physics,
            robot: robot.clone(),
            robot_colliders,
            obstacles,
            obstacle_colliders,
            max_velocity: config.max_velocity,
            max_acceleration: config.max_acceleration,
            dt,
            tick: 0,
            base: config.start,
            base_velocity: BaseVelocity::default(),
            joints: robot.clamp_joints(&config.initial_joints()),
            arm_velocity: [0.0; 5],
            contacts: Vec::new(),
        };
        world.place_colliders();
        world
    }

    /// Advances one tick: applies the command under the limits, moves the
    /// obstacles to their scripted poses, and checks for contacts.
    pub fn step(&mut self, command: &Command) -> &[Contact] {
        let dt = self.dt;
        let v = self.limit_base_velocity(&command.base);
        // Integrate the body-frame velocity with the mid-step heading (exact for straight lines and turns alike to second order).
        let heading = self.base.theta + 0.5 * v.omega * dt;
        let (s, c) = heading.sin_cos();
        self.base.x += (c * v.vx - s * v.vy) * dt;
        self.base.y += (s * v.vx + c * v.vy) * dt;
        self.base.theta = wrap_angle(self.base.theta + v.omega * dt);
        self.base_velocity = v;

        if let Some(head) = command.head {
            let pan = self.robot.head_pan_limits();
            let tilt = self.robot.head_tilt_limits();
            self.joints.head_pan =
                approach(self.joints.head_pan, pan.clamp(head.pan), head.pan_speed.min(pan.velocity) * dt);
            self.joints.head_tilt = approach(
                self.joints.head_tilt,
                tilt.clamp(head.tilt),
                head.tilt_speed.min(tilt.velocity) * dt,
            );
        }
        let before = self.joints.arm.to_array();
        if let Some(target) = command.arm {
            let target = target.to_array();
            let limits = self.robot.arm_limits();
            self.joints.arm = ArmJoints::from_array(std::array::from_fn(|k| {
                let wanted = if target[k].is_finite() { limits[k].clamp(target[k]) } else { before[k] };
                approach(before[k], wanted, limits[k].velocity * dt)
            }));
        }
        let after = self.joints.arm.to_array();
        self.arm_velocity = std::array::from_fn(|k| (after[k] - before[k]) / dt);

        self.tick += 1;
        self.place_colliders();
        &self.contacts
    }

    fn limit_base_velocity(&self, command: &BaseVelocity) -> BaseVelocity {
        let step = |current: f64, wanted: f64, max_v: f64, max_a: f64| {
            let wanted = if wanted.is_finite() { wanted.clamp(-max_v, max_v) } else { 0.0 };
            approach(current, wanted, max_a * self.dt)
        };
        let (v, a, now) = (&self.max_velocity, &self.max_acceleration, &self.base_velocity);
        BaseVelocity {
            vx: step(now.vx, command.vx, v.x, a.x),
            vy: step(now.vy, command.vy, v.y, a.y),
            omega: step(now.omega, command.omega, v.theta, a.theta),
        }
    }

    fn place_colliders(&mut self) {
        let world_from_base = self.base.world_from_base();
        let base_from_shapes = self.robot.base_from_collisions(&self.joints);
        for ((handle, collision), base_from_shape) in
            self.robot_colliders.iter().zip(self.robot.collisions()).zip(base_from_shapes)
        {
            let pose = world_from_base * base_from_shape * shape_correction(&collision.shape);
            self.physics.colliders[*handle].set_position(to_rapier(&pose));
        }
        let time = self.time_s();
        for (handle, obstacle) in self.obstacle_colliders.iter().zip(&self.obstacles) {
            let (centre, yaw) = obstacle.pose_at(time);
            let pose = Isometry3::from_parts(
                centre.into(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ) * obstacle_correction(&obstacle.shape);
            self.physics.colliders[*handle].set_position(to_rapier(&pose));
        }
        // Refreshes the broad phase (and so the scene queries) and the narrow phase's intersections.
        self.physics.detect_collisions(&(), &());

        self.contacts.clear();
        for (h1, c1, h2, c2, intersecting) in self.physics.intersection_pairs() {
            if !intersecting {
                continue;
            }
            let (robot, obstacle) = match (c1.is_sensor(), c2.is_sensor()) {
                (true, false) => (c1, c2),
                (false, true) => (c2, c1),
                _ => continue,
            };
            debug_assert!(self.robot_colliders.contains(if c1.is_sensor() { &h1 } else { &h2 }));
            self.contacts.push(Contact {
                tick: self.tick,
                time_s: time,
                obstacle: obstacle.user_data as usize,
                robot_shape: robot.user_data as usize,
            });
        }
        // rapier's pair order depends on its internal storage: sort for deterministic output.
        self.contacts.sort_by_key(|c| (c.obstacle, c.robot_shape));
    }

    /// The first obstacle along a ray from `origin_in_world` in direction `dir_in_world`
    /// (normalised here), up to `max_distance`; the robot's own body is never hit.
    pub fn cast_ray(
        &self,
        origin_in_world: &Point3<f64>,
        dir_in_world: &Vector3<f64>,
        max_distance: f64,
    ) -> Option<RayHit> {
        let dir = dir_in_world.normalize();
        let ray = Ray::new(to_glam(&origin_in_world.coords), to_glam(&dir));
        self.query_pipeline().cast_ray(&ray, max_distance as f32, true).map(|(handle, toi)| RayHit {
            distance: toi as f64,
            obstacle: self.physics.colliders[handle].user_data as usize,
        })
    }

    /// rapier's scene-query pipeline over the obstacles only, for callers that
    /// cast many rays (it is `Sync`, so one per thread is cheap).
    pub fn query_pipeline(&self) -> rapier3d::prelude::QueryPipeline<'_> {
        self.physics.query_pipeline_with_filter(QueryFilter::default().exclude_sensors())
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn time_s(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn base_pose(&self) -> BasePose {
        self.base
    }

    /// The base velocity applied during the last tick (base frame).
    pub fn base_velocity(&self) -> BaseVelocity {
        self.base_velocity
    }

    pub fn joints(&self) -> JointState {
        self.joints
    }

    /// Each arm joint's speed over the last tick (m/s for the lift, rad/s).
    pub fn arm_velocity(&self) -> [f64; 5] {
        self.arm_velocity
    }

    pub fn robot(&self) -> &RobotModel {
        &self.robot
    }

    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Centre and yaw of every obstacle now.
    pub fn obstacle_poses(&self) -> Vec<(Vector3<f64>, f64)> {
        let t = self.time_s();
        self.obstacles.iter().map(|o| o.pose_at(t)).collect()
    }

    /// Contacts found at the current tick.
    pub fn contacts(&self) -> &[Contact] {
        &self.contacts
    }

    pub fn world_from_camera(&self) -> Isometry3<f64> {
        self.robot.world_from_camera(&self.base, &self.joints)
    }
}

/// A proportional driver that heads straight for the goal: used before and
/// beside the planner, e.g. in tests. Holonomic: it translates along the line
/// to the goal while turning to the goal heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StraightLineDriver {
    pub speed: f64,
    pub max_omega: f64,
}

impl StraightLineDriver {
    /// Distance (m) over which the driver slows down before the goal.
    const SLOWDOWN: f64 = 0.3;

    /// The scene's straight-line driver, or one at the planner's speed limit
    /// (`planner_speed`) when the scene uses the planner; it turns at up to the
    /// base's limit `max_omega`.
    pub fn new(driver: &Driver, planner_speed: f64, max_omega: f64) -> Self {
        let speed = match *driver {
            Driver::StraightLine { speed } => speed,
            Driver::Planner => planner_speed,
        };
        Self { speed, max_omega }
    }

    pub fn command(&self, base: &BasePose, goal: &BasePose) -> BaseVelocity {
        let (dx, dy) = (goal.x - base.x, goal.y - base.y);
        let distance = dx.hypot(dy);
        let speed = self.speed * (distance / Self::SLOWDOWN).min(1.0);
        let (vx_world, vy_world) =
            if distance > 1e-9 { (dx / distance * speed, dy / distance * speed) } else { (0.0, 0.0) };
        let (s, c) = base.theta.sin_cos();
        let omega = (2.0 * wrap_angle(goal.theta - base.theta)).clamp(-self.max_omega, self.max_omega);
        BaseVelocity { vx: c * vx_world + s * vy_world, vy: -s * vx_world + c * vy_world, omega }
    }
}

fn approach(current: f64, target: f64, max_step: f64) -> f64 {
    current + (target - current).clamp(-max_step, max_step)
}

fn robot_shape_builder(shape: &CollisionShape) -> ColliderBuilder {
    match *shape {
        CollisionShape::Box { half_extents } => {
            ColliderBuilder::cuboid(half_extents.x as f32, half_extents.y as f32, half_extents.z as f32)
        }
        CollisionShape::Cylinder { radius, half_height } => {
            ColliderBuilder::cylinder(half_height as f32, radius as f32)
        }
        CollisionShape::Capsule { radius, half_height } => {
            ColliderBuilder::capsule_z(half_height as f32, radius as f32)
        }
        CollisionShape::Sphere { radius } => ColliderBuilder::ball(radius as f32),
    }
}

fn obstacle_shape_builder(shape: &Shape) -> ColliderBuilder {
    match *shape {
        Shape::Box { half_extents: [x, y, z] } => ColliderBuilder::cuboid(x as f32, y as f32, z as f32),
        Shape::Cylinder { radius, half_height } => {
            ColliderBuilder::cylinder(half_height as f32, radius as f32)
        }
    }
}

/// rapier's cylinders run along y; URDF's and the scene's along z.
fn y_to_z() -> Isometry3<f64> {
    Isometry3::rotation(Vector3::x() * std::f64::consts::FRAC_PI_2)
}

fn shape_correction(shape: &CollisionShape) -> Isometry3<f64> {
    match shape {
        CollisionShape::Cylinder { .. } => y_to_z(),
        _ => Isometry3::identity(),
    }
}

fn obstacle_correction(shape: &Shape) -> Isometry3<f64> {
    match shape {
        Shape::Cylinder { .. } => y_to_z(),
        Shape::Box { .. } => Isometry3::identity(),
    }
}

fn to_glam(v: &Vector3<f64>) -> math::Vector {
    math::Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_rapier(pose: &Isometry3<f64>) -> math::Pose {
    let q = pose.rotation.quaternion();
    math::Pose::from_parts(
        to_glam(&pose.translation.vector),
        glamx::Rot3::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_core::world::{Motion, Waypoint};

    /// The built-in robot at the origin, with the scene defaults, among `obstacles`, at 30 Hz.
    fn world(obstacles: Vec<Obstacle>) -> World {
        let config = RobotConfig {
            urdf: None,
            start: BasePose::new(0.0, 0.0, 0.0),
            goal: BasePose::new(3.0, 0.0, 0.0),
            head_pan: 0.0,
            head_tilt: 0.0,
            arm: Default::default(),
            goal_arm: None,
            max_velocity: BaseLimits { x: 0.2, y: 0.2, theta: 1.0 },
            max_acceleration: BaseLimits { x: 0.5, y: 0.5, theta: 1.5 },
        };
        World::new(&RobotModel::builtin_hsr(), &config, obstacles, 1.0 / 30.0)
    }

    fn obstacle(name: &str, shape: Shape, centre: [f64; 3], waypoint: Option<(f64, [f64; 3])>) -> Obstacle {
        let motion = waypoint.map(|(t, centre)| Motion {
            waypoints: vec![Waypoint { t, centre, yaw: 0.0 }],
            looping: false,
            delay_s: 0.0,
        });
        Obstacle { name: name.into(), shape, centre, yaw: 0.0, motion }
    }

    fn wall() -> Obstacle {
        obstacle("wall", Shape::Box { half_extents: [0.05, 2.0, 1.0] }, [2.0, 0.0, 1.0], None)
    }

    #[test]
    fn driving_into_a_wall_is_detected() {
        let mut world = world(vec![wall()]);
        assert!(world.contacts().is_empty());
        let command = Command { base: BaseVelocity { vx: 0.2, ..Default::default() }, ..Default::default() };
        let mut first = None;
        for _ in 0..600 {
            if let Some(contact) = world.step(&command).first() {
                first = Some(contact.clone());
                break;
            }
        }
        let contact = first.expect("the drive into the wall is detected");
        assert_eq!(world.obstacles()[contact.obstacle].name, "wall");
        // The base cylinder (r 0.225) meets the wall's face at x = 1.95 when the base is at ≈ 1.725.
        let x = world.base_pose().x;
        assert!((1.70..1.76).contains(&x), "contact at x = {x}");
        assert_eq!(contact.tick, world.tick());
    }

    #[test]
    fn a_moving_box_hitting_a_standing_robot_is_detected() {
        let mover = Shape::Box { half_extents: [0.2, 0.2, 0.3] };
        let mut world = world(vec![obstacle("mover", mover, [1.5, 0.0, 0.3], Some((5.0, [0.0, 0.0, 0.3])))]);
        let hit = (0..200).find_map(|_| world.step(&Command::default()).first().cloned());
        let hit = hit.expect("the box reaches the robot");
        // The box's near face reaches the base's front (x = 0.225) when its centre is at 0.425: t ≈ 3.58 s.
        assert!((3.4..3.7).contains(&hit.time_s), "hit at {}", hit.time_s);
    }

    #[test]
    fn velocity_and_acceleration_limits_hold() {
        let mut world = world(Vec::new());
        let command = Command { base: BaseVelocity { vx: 5.0, vy: 0.0, omega: 10.0 }, ..Default::default() };
        world.step(&command);
        let v = world.base_velocity();
        assert!((v.vx - 0.5 / 30.0).abs() < 1e-12, "acceleration-limited: {v:?}");
        for _ in 0..100 {
            world.step(&command);
        }
        let v = world.base_velocity();
        assert_eq!((v.vx, v.omega), (0.2, 1.0));
    }

    #[test]
    fn head_follows_targets_within_limits_and_speed() {
        let mut world = world(Vec::new());
        let head = HeadCommand { pan: 5.0, tilt: -3.0, pan_speed: 10.0, tilt_speed: 0.5 };
        world.step(&Command { head: Some(head), ..Default::default() });
        let joints = world.joints();
        assert!((joints.head_pan - 1.0 / 30.0).abs() < 1e-12, "capped by the URDF's 1 rad/s");
        assert!((joints.head_tilt + 0.5 / 30.0).abs() < 1e-12, "capped by the commanded speed");
        for _ in 0..300 {
            world.step(&Command { head: Some(head), ..Default::default() });
        }
        assert_eq!(world.joints().head_pan, world.robot().head_pan_limits().upper);
        assert_eq!(world.joints().head_tilt, world.robot().head_tilt_limits().lower);
    }

    #[test]
    fn the_arm_moves_at_its_joint_speeds_and_the_torso_follows_the_lift() {
        let mut world = world(Vec::new());
        let target = ArmJoints { lift: 5.0, flex: -1.0, roll: 0.0, wrist_flex: f64::NAN, wrist_roll: 0.0 };
        world.step(&Command { arm: Some(target), ..Default::default() });
        let arm = world.joints().arm;
        assert!((arm.lift - 0.2 / 30.0).abs() < 1e-12, "lift at 0.2 m/s: {arm:?}");
        assert!((arm.flex + 1.2 / 30.0).abs() < 1e-12, "flex at 1.2 rad/s: {arm:?}");
        assert!((arm.roll - (-1.57 + 2.0 / 30.0)).abs() < 1e-12, "roll at 2 rad/s: {arm:?}");
        let speed = world.arm_velocity();
        assert!(
            (speed[0] - 0.2).abs() < 1e-9 && (speed[1] + 1.2).abs() < 1e-9 && speed[3] == 0.0,
            "{speed:?}"
        );
        assert_eq!(arm.wrist_flex, ArmJoints::GO.wrist_flex, "a NaN target holds the joint");
        for _ in 0..150 {
            world.step(&Command { arm: Some(target), ..Default::default() });
        }
        let arm = world.joints().arm;
        assert_eq!((arm.lift, arm.flex, arm.roll), (0.69, -1.0, 0.0), "clamped to the URDF range, then held");
        assert!((world.robot().torso_lift(&world.joints()) - 0.345).abs() < 1e-12);
        // The camera rose with the torso.
        assert!((world.world_from_camera().translation.z - (0.9672 + 0.345)).abs() < 1e-9);
        world.step(&Command::default());
        assert_eq!(world.joints().arm, arm, "no arm command holds the arm");
    }

    #[test]
    fn the_arm_touching_a_table_top_is_a_contact_and_never_seen_by_rays() {
        // A table top at z 0.72–0.76 from x 0.25: clear of the base (r 0.225), of the stowed arm
        // (x ≤ 0.206) and of the hand swinging forward at the shoulder's height (z ≤ 0.703).
        let table = obstacle("table", Shape::Box { half_extents: [0.3, 0.5, 0.02] }, [0.55, 0.0, 0.74], None);
        let mut world = world(vec![table]);
        for _ in 0..30 {
            world.step(&Command::default());
        }
        assert!(world.contacts().is_empty(), "stowed, the arm clears the table");
        // Hand forward (neutral), then the lift brings it up into the top.
        let raise = ArmJoints { lift: 0.1, ..ArmJoints::NEUTRAL };
        let contact = (0..300)
            .find_map(|_| world.step(&Command { arm: Some(raise), ..Default::default() }).first().cloned());
        let contact = contact.expect("the raised hand meets the table top");
        let shape = &world.robot().collisions()[contact.robot_shape];
        assert_eq!(shape.name, "hand");
        assert_eq!(world.obstacles()[contact.obstacle].name, "table");
        // At the target, a ray from inside the hand towards the table's underside sees the table, not the hand.
        for _ in 0..60 {
            world.step(&Command { arm: Some(raise), ..Default::default() });
        }
        assert_eq!(world.joints().arm, raise);
        let hand =
            world.robot().base_from_collisions(&world.joints())[contact.robot_shape].translation.vector;
        let hit =
            world.cast_ray(&Point3::from(hand - Vector3::new(0.0, 0.0, 0.1)), &Vector3::z(), 1.0).unwrap();
        assert_eq!(world.obstacles()[hit.obstacle].name, "table");
    }

    #[test]
    fn rays_hit_obstacles_but_never_the_robot() {
        let world = world(vec![wall()]);
        // From inside the robot's base, looking forward: the wall, not the base.
        let hit = world.cast_ray(&Point3::new(0.0, 0.0, 0.1), &Vector3::x(), 10.0).unwrap();
        assert!((hit.distance - 1.95).abs() < 1e-4, "{hit:?}");
        assert_eq!(world.obstacles()[hit.obstacle].name, "wall");
        assert!(world.cast_ray(&Point3::new(0.0, 0.0, 0.1), &-Vector3::x(), 10.0).is_none());
        // Straight down through the robot: nothing (there is no floor collider).
        assert!(world.cast_ray(&Point3::new(0.0, 0.0, 1.5), &-Vector3::z(), 10.0).is_none());
    }

    #[test]
    fn rays_see_moving_obstacles_where_they_are_now() {
        let mover = Shape::Box { half_extents: [0.1, 0.1, 0.5] };
        let mut world = world(vec![obstacle("mover", mover, [2.0, 0.0, 0.5], Some((1.0, [3.0, 0.0, 0.5])))]);
        let origin = Point3::new(0.0, 0.0, 0.5);
        assert!((world.cast_ray(&origin, &Vector3::x(), 10.0).unwrap().distance - 1.9).abs() < 1e-4);
        for _ in 0..30 {
            world.step(&Command::default());
        }
        assert!((world.cast_ray(&origin, &Vector3::x(), 10.0).unwrap().distance - 2.9).abs() < 1e-4);
    }

    #[test]
    fn cylinder_obstacles_stand_upright() {
        let post = Shape::Cylinder { radius: 0.1, half_height: 0.25 };
        let world = world(vec![obstacle("post", post, [1.0, 0.0, 0.25], None)]);
        assert!(world.cast_ray(&Point3::new(0.0, 0.0, 0.45), &Vector3::x(), 10.0).is_some());
        assert!(world.cast_ray(&Point3::new(0.0, 0.0, 0.55), &Vector3::x(), 10.0).is_none());
    }

    #[test]
    fn straight_line_driver_reaches_the_goal() {
        let mut world = world(Vec::new());
        let goal = BasePose::new(1.0, 0.5, 1.0);
        let driver = StraightLineDriver { speed: 0.15, max_omega: 0.5 };
        for _ in 0..(30 * 30) {
            let base = driver.command(&world.base_pose(), &goal);
            world.step(&Command { base, ..Default::default() });
        }
        let pose = world.base_pose();
        assert!(pose.distance_to(&goal) < 0.01 && (pose.theta - 1.0).abs() < 0.01, "{pose:?}");
    }
}
