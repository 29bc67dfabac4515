//! The robot: a spherical body with 12 telescopic legs along the icosahedron's vertex
//! directions. Each leg is two chained prismatic joints on the leg axis: the inner, motor-driven
//! segment slides out of the body, the outer, belt-driven segment slides out of the inner one by
//! the same extension (the belt joint gets the motor joint's target). The default dimensions are
//! the reference robot of `shared/paper/ROBOT.md`, on which our speed anchors were measured.

use lalb_proto::LEGS;
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

/// Physical parameters of the robot. Defaults: ROBOT.md's reference robot unless said otherwise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Body sphere radius, m (ROBOT.md: 0.15).
    pub body_radius_m: f32,
    /// Body mass, kg (ROBOT.md: 2.0).
    pub body_mass_kg: f32,
    /// Length of each leg segment's cylinder, m (ROBOT.md: 0.12).
    pub segment_length_m: f32,
    /// Where a retracted segment's cylinder starts along the leg axis, from the body centre, m
    /// (ROBOT.md: segments span 0.03–0.15 m retracted).
    pub segment_offset_m: f32,
    /// Capsule radius of the inner, motor-driven segment, m (ROBOT.md: 0.020).
    pub inner_radius_m: f32,
    /// Capsule radius of the outer, belt-driven segment, m (ROBOT.md: 0.015).
    pub outer_radius_m: f32,
    /// Mass of each segment, kg (ROBOT.md: 0.05).
    pub segment_mass_kg: f32,
    /// Travel of each joint, m: a leg tip reaches 0.165 m retracted and 0.365 m fully extended
    /// (ROBOT.md: 0.10).
    pub travel_m: f32,
    /// Force limit of every joint, N (paper, Table 2: 30).
    pub max_force_n: f32,
    /// Position-servo stiffness, N/m. 30 N saturates at 3 cm of error, so a commanded stroke is
    /// driven at full force most of the way; stiffer gains made the light segments chatter in
    /// the MuJoCo reference (ROBOT.md: kp 1000 cured it there).
    pub stiffness_n_per_m: f32,
    /// Position-servo damping, N·s/m. 100 (not the MuJoCo reference's 20): a free stroke then
    /// moves at most about stiffness × travel / damping = 1 m/s, a plausible speed for a
    /// belt-driven telescopic leg, and the light segments cannot chatter — with 20 they reached
    /// 4–5 m/s, overran their limits by 1.5 cm and the resting body bobbed.
    pub damping_n_s_per_m: f32,
    /// Sliding friction coefficient of every surface (paper, Table 2: sliding friction;
    /// ROBOT.md: 1.0).
    pub friction: f32,
    /// Joint extension at reset, m: the extension an all-zero action holds (mid-travel), so the
    /// robot starts standing on three legs with its body clear of the ground.
    pub start_extension_m: f32,
    /// Gap between the lowest leg tip and the ground at reset, m: the robot drops this far.
    pub start_drop_m: f32,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            body_radius_m: 0.15,
            body_mass_kg: 2.0,
            segment_length_m: 0.12,
            segment_offset_m: 0.03,
            inner_radius_m: 0.020,
            outer_radius_m: 0.015,
            segment_mass_kg: 0.05,
            travel_m: 0.10,
            max_force_n: 30.0,
            stiffness_n_per_m: 1000.0,
            damping_n_s_per_m: 100.0,
            friction: 1.0,
            start_extension_m: 0.05,
            start_drop_m: 0.005,
        }
    }
}

impl RobotConfig {
    /// Checks every field; returns the first bad one as (field, value, reason).
    pub fn validate(&self) -> Result<(), (&'static str, f32, &'static str)> {
        // Upper bounds a robot of this task stays far inside (the reference: a 0.15 m body,
        // 2 kg, 30 N joints): beyond them a typo gives a robot the arena cannot hold or a
        // simulation with joint speeds of 10^9 m/s, reported as if it were a robot.
        let at_most = [
            (
                "body_radius_m",
                self.body_radius_m,
                1.0,
                "must be at most 1 m",
            ),
            (
                "segment_length_m",
                self.segment_length_m,
                1.0,
                "must be at most 1 m",
            ),
            (
                "segment_offset_m",
                self.segment_offset_m,
                1.0,
                "must be at most 1 m",
            ),
            (
                "inner_radius_m",
                self.inner_radius_m,
                0.5,
                "must be at most 0.5 m",
            ),
            (
                "outer_radius_m",
                self.outer_radius_m,
                0.5,
                "must be at most 0.5 m",
            ),
            ("travel_m", self.travel_m, 1.0, "must be at most 1 m"),
            (
                "start_drop_m",
                self.start_drop_m,
                1.0,
                "must be at most 1 m",
            ),
            (
                "body_mass_kg",
                self.body_mass_kg,
                1000.0,
                "must be at most 1000 kg",
            ),
            (
                "segment_mass_kg",
                self.segment_mass_kg,
                100.0,
                "must be at most 100 kg",
            ),
            (
                "max_force_n",
                self.max_force_n,
                1e5,
                "must be at most 100000 N",
            ),
            (
                "stiffness_n_per_m",
                self.stiffness_n_per_m,
                1e7,
                "must be at most 1e7 N/m",
            ),
            (
                "damping_n_s_per_m",
                self.damping_n_s_per_m,
                1e6,
                "must be at most 1e6 N·s/m",
            ),
            ("friction", self.friction, 10.0, "must be at most 10"),
        ];
        for (field, value, max, reason) in at_most {
            if value > max {
                return Err((field, value, reason));
            }
        }
        let positive = [
            ("body_radius_m", self.body_radius_m),
            ("body_mass_kg", self.body_mass_kg),
            ("segment_length_m", self.segment_length_m),
            ("inner_radius_m", self.inner_radius_m),
            ("outer_radius_m", self.outer_radius_m),
            ("segment_mass_kg", self.segment_mass_kg),
            ("travel_m", self.travel_m),
            ("max_force_n", self.max_force_n),
            ("stiffness_n_per_m", self.stiffness_n_per_m),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err((field, value, "must be a positive number"));
            }
        }
        let non_negative = [
            ("segment_offset_m", self.segment_offset_m),
            ("damping_n_s_per_m", self.damping_n_s_per_m),
            ("friction", self.friction),
            ("start_drop_m", self.start_drop_m),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err((field, value, "must be a non-negative number"));
            }
        }
        if !(0.0..=self.travel_m).contains(&self.start_extension_m) {
            return Err((
                "start_extension_m",
                self.start_extension_m,
                "must be within [0, travel_m]",
            ));
        }
        Ok(())
    }

    /// Distance from the body centre to a leg's tip along its axis, for a joint extension `e`
    /// (both joints at `e`), including the outer capsule's rounded end.
    pub fn tip_distance(&self, e: f32) -> f32 {
        self.segment_offset_m + self.segment_length_m + 2.0 * e + self.outer_radius_m
    }

    /// Centre of a retracted segment along the leg axis, from the body centre.
    fn segment_centre(&self) -> f32 {
        self.segment_offset_m + self.segment_length_m / 2.0
    }
}

pub use lalb_proto::layout::leg_directions;

/// The body orientation that puts the face spanned by legs 9, 10, 11 (directions near
/// (−1, −1, −1)) flat at the bottom, then turns the robot by `yaw` about the vertical.
pub fn standing_rotation(yaw: f32) -> Rotation {
    let face_down = Rotation::from_rotation_arc(
        Vector::new(-1.0, -1.0, -1.0).normalize(),
        Vector::new(0.0, 0.0, -1.0),
    );
    Rotation::from_rotation_z(yaw) * face_down
}

/// What a collider is, for reading contacts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    Body,
    /// A segment of leg `i`.
    Leg(u8),
    Ground,
    Plank,
    /// Threatening obstacle `i`, in observation order.
    Obstacle(u8),
}

/// Handles of the robot's parts, aligned by index with the robot description.
#[derive(Clone, Debug)]
pub struct RobotHandles {
    pub body: RigidBodyHandle,
    pub body_collider: ColliderHandle,
    /// Per leg: the inner (motor-driven) and outer (belt-driven) segment bodies.
    pub inner: [RigidBodyHandle; LEGS],
    pub outer: [RigidBodyHandle; LEGS],
    pub inner_colliders: [ColliderHandle; LEGS],
    pub outer_colliders: [ColliderHandle; LEGS],
    /// Per leg: the body→inner (motor) and inner→outer (belt) prismatic joints.
    pub motor_joints: [ImpulseJointHandle; LEGS],
    pub belt_joints: [ImpulseJointHandle; LEGS],
    /// Leg axes in the body frame.
    pub axes: [Vector; LEGS],
}

/// Collision groups: the robot's parts never collide with each other, only with the world.
pub const ROBOT_GROUP: Group = Group::GROUP_1;
pub const WORLD_GROUP: Group = Group::GROUP_2;

/// Builds the robot standing at `position` (body centre) with orientation `rotation`, every joint
/// at `extension` and its servo holding there.
pub fn build_robot(
    cfg: &RobotConfig,
    bodies: &mut RigidBodySet,
    colliders: &mut ColliderSet,
    joints: &mut ImpulseJointSet,
    position: Vector,
    rotation: Rotation,
    extension: f32,
) -> RobotHandles {
    let groups = InteractionGroups::new(ROBOT_GROUP, WORLD_GROUP, InteractionTestMode::And);
    let body_pose = Pose::from_parts(position, rotation);
    let body = bodies.insert(RigidBodyBuilder::dynamic().pose(body_pose).can_sleep(false));
    let body_collider = colliders.insert_with_parent(
        ColliderBuilder::ball(cfg.body_radius_m)
            .mass(cfg.body_mass_kg)
            .friction(cfg.friction)
            .collision_groups(groups),
        body,
        bodies,
    );
    let axes = leg_directions().map(|d| Vector::new(d[0], d[1], d[2]));
    let centre = cfg.segment_centre();
    let half = cfg.segment_length_m / 2.0;
    let segment = |bodies: &mut RigidBodySet,
                   colliders: &mut ColliderSet,
                   axis: Vector,
                   along: f32,
                   radius: f32| {
        let pose = Pose::from_parts(position + rotation * (axis * along), rotation);
        let handle = bodies.insert(RigidBodyBuilder::dynamic().pose(pose).can_sleep(false));
        let collider = colliders.insert_with_parent(
            ColliderBuilder::capsule_from_endpoints(axis * -half, axis * half, radius)
                .mass(cfg.segment_mass_kg)
                .friction(cfg.friction)
                .collision_groups(groups),
            handle,
            bodies,
        );
        (handle, collider)
    };
    let prismatic = |axis: Vector, anchor1: Vector| {
        PrismaticJointBuilder::new(axis)
            .local_anchor1(anchor1)
            .local_anchor2(Vector::ZERO)
            .limits([0.0, cfg.travel_m])
            .motor_model(MotorModel::ForceBased)
            .motor_position(extension, cfg.stiffness_n_per_m, cfg.damping_n_s_per_m)
            .motor_max_force(cfg.max_force_n)
            .contacts_enabled(false)
    };
    let mut inner = [body; LEGS];
    let mut outer = [body; LEGS];
    let mut inner_colliders = [body_collider; LEGS];
    let mut outer_colliders = [body_collider; LEGS];
    let mut motor_joints = Vec::with_capacity(LEGS);
    let mut belt_joints = Vec::with_capacity(LEGS);
    for (i, &axis) in axes.iter().enumerate() {
        let (ih, ic) = segment(
            bodies,
            colliders,
            axis,
            centre + extension,
            cfg.inner_radius_m,
        );
        let (oh, oc) = segment(
            bodies,
            colliders,
            axis,
            centre + 2.0 * extension,
            cfg.outer_radius_m,
        );
        motor_joints.push(joints.insert(body, ih, prismatic(axis, axis * centre), true));
        belt_joints.push(joints.insert(ih, oh, prismatic(axis, Vector::ZERO), true));
        (inner[i], outer[i], inner_colliders[i], outer_colliders[i]) = (ih, oh, ic, oc);
    }
    RobotHandles {
        body,
        body_collider,
        inner,
        outer,
        inner_colliders,
        outer_colliders,
        motor_joints: motor_joints.try_into().expect("LEGS joints"),
        belt_joints: belt_joints.try_into().expect("LEGS joints"),
        axes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legs_point_at_the_icosahedron_vertices() {
        let dirs = leg_directions();
        for d in dirs {
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!((n - 1.0).abs() < 1e-6);
        }
        // Every vertex of an icosahedron has exactly 5 nearest neighbours, 63.43° away.
        for (i, a) in dirs.iter().enumerate() {
            let near = dirs
                .iter()
                .enumerate()
                .filter(|(j, b)| {
                    *j != i
                        && (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] - 1.0 / 5f32.sqrt()).abs()
                            < 1e-5
                })
                .count();
            assert_eq!(near, 5, "leg {i}");
        }
    }

    #[test]
    fn standing_rotation_puts_three_legs_down() {
        let q = standing_rotation(0.3);
        let down: Vec<usize> = leg_directions()
            .iter()
            .enumerate()
            .filter(|(_, d)| (q * Vector::new(d[0], d[1], d[2])).z < -0.7)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(down.len(), 3, "{down:?}");
    }
}
