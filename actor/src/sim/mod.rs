//! The simulator: the robot in an environment layout, stepped by rapier3d, giving the paper's
//! observation (eqs. 12–19), reward terms R1..R6 (section 4) and terminal flags.
//!
//! One env step holds an action for `physics.substeps` physics steps of `physics.dt_s` each
//! (default 12 × 1/72 s = 1/6 s; see `PhysicsConfig::substeps`).

pub mod env;
pub mod robot;

use lalb_proto::layout::{S1, S3, S4, S5, S6, S7, action_to_extension};
use lalb_proto::{
    ACTION_DIM, Goal, GoalFreeTerms, LEGS, OBS_DIM, Obs, Outcome, RewardParams, StepFlags, relabel,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::EulerRot;
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

pub use env::{EnvLayout, LayoutError, TargetSampler};
pub use robot::{Part, RobotConfig, RobotHandles};

/// How the physics is stepped.
///
/// Chosen for speed without failing the stability checks (rest steady to 1 cm, joints within
/// 5 mm of their travel under random commands), measured with `lalb bench sim` and the sweep in
/// ARCHITECTURE.md: impulse joints (multibody joints were 8x slower in the prototype), 1/72 s
/// physics steps, 6 solver iterations of 2 PGS sweeps each (`solver_iterations`: 5 were enough at
/// the speed anchors' 1/24 s env step), joints warm-started. With 4 iterations
/// of 1 sweep (rapier's default) the 40:1 mass ratio of body to leg segment left the joint limits
/// 1–1.5 cm soft and the resting body bobbing by 1 cm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Physics time step, s (default 1/72).
    pub dt_s: f32,
    /// Physics steps per env step; the control interval is `dt_s × substeps`. Default 12: an
    /// env step of 1/6 s. The reference robot's 1/24 s (3 here, ROBOT.md) is the interval of
    /// the speed anchors, kept in `configs/bench-reference.toml`. At 1/24 s a servo (about 1 m/s
    /// free) covers only 4 cm of its 10 cm travel before the next command, and the gait needs
    /// 100–220 env steps to the training target, twice the paper's step counts (Table 4:
    /// 40–46 on average, at most 76–101); at 1/6 s a stroke completes within one env step and
    /// the gait needs 31–92 (seeds 1–6), in the paper's range. A longer interval also makes each step's
    /// progress reward (R4) large beside the per-step penalties (R2, R6), and puts the 0.99
    /// discount's horizon of 100 env steps at 17 s instead of 4 s.
    pub substeps: u32,
    /// Constraint-solver iterations per physics step (rapier's `num_solver_iterations`). Default
    /// 6: with 1/6 s env steps random commands complete full strokes into the joint limits, and
    /// 5 iterations let one go 6.6 mm past its travel in 60,000 physics steps on `planks`
    /// (`lalb bench sim --env planks`: 4.8 mm; 6 iterations: 2.7 mm, 14 % slower).
    pub solver_iterations: usize,
    /// Inner PGS sweeps per solver iteration (rapier's `num_internal_pgs_iterations`): a second
    /// sweep is cheaper than a second iteration and stiffens the leg chains as much.
    pub pgs_iterations: usize,
    /// Position-correction iterations per solver iteration (rapier's
    /// `num_internal_stabilization_iterations`).
    pub stabilization_iterations: usize,
    /// Warm-start the joint constraints with the previous step's impulses (rapier's
    /// `warmstart_joints`): better convergence of the stiff leg chains at no cost.
    pub warmstart_joints: bool,
    /// Gravity, m/s², pointing down −z.
    pub gravity_m_per_s2: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_s: 1.0 / 72.0,
            substeps: 12,
            solver_iterations: 6,
            pgs_iterations: 2,
            stabilization_iterations: 1,
            warmstart_joints: true,
            gravity_m_per_s2: 9.81,
        }
    }
}

/// Everything the simulator needs besides the environment layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub robot: RobotConfig,
    pub physics: PhysicsConfig,
    pub reward: RewardParams,
    /// Step limit of an episode, in env steps (paper, Table 2: 500); reaching it truncates.
    pub max_env_steps: u32,
    /// The start heading is the layout's plus a uniform draw in ± this, degrees, from the reset
    /// seed. 180: any heading, so the policy does not learn one leg numbering by heart.
    pub start_yaw_jitter_deg: f32,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            robot: RobotConfig::default(),
            physics: PhysicsConfig::default(),
            reward: RewardParams::default(),
            max_env_steps: 500,
            start_yaw_jitter_deg: 180.0,
        }
    }
}

/// Why the simulator refused a call.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("action has {found} values, expected {ACTION_DIM}")]
    ActionLength { found: usize },
    #[error("action[{index}] = {value}: must be a finite number in [-1, 1]")]
    ActionValue { index: usize, value: f32 },
    #[error("goal ({x}, {y}) is not finite")]
    Goal { x: f32, y: f32 },
    #[error("step called before reset")]
    NotReset,
    #[error("step called after the episode ended ({0}); reset first")]
    EpisodeOver(&'static str),
    #[error("config {origin}: {message}")]
    File { origin: String, message: String },
    #[error("reading config {}: {source}", path.display())]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("config {field} = {value}: {reason}")]
    Config {
        field: String,
        value: String,
        reason: String,
    },
}

impl SimConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, value: String, reason: &str| SimError::Config {
            field: field.into(),
            value,
            reason: reason.into(),
        };
        self.robot
            .validate()
            .map_err(|(f, v, r)| bad(&format!("robot.{f}"), v.to_string(), r))?;
        self.reward.validate().map_err(|e| {
            bad(
                &format!("reward.{}", e.field),
                e.value.to_string(),
                e.reason,
            )
        })?;
        let p = &self.physics;
        if !(p.dt_s.is_finite() && p.dt_s > 0.0 && p.dt_s <= 0.05) {
            return Err(bad(
                "physics.dt_s",
                p.dt_s.to_string(),
                "must be in (0, 0.05] s",
            ));
        }
        // Counts of work per env step: an upper bound keeps a typo from an env step that
        // never ends (4e9 substeps ran on without a word). 1000 substeps is an env step of
        // 1000 x dt_s; 100 iterations are 16-50 times the defaults.
        let counts = [
            ("physics.substeps", p.substeps as usize, 1, 1000),
            ("physics.solver_iterations", p.solver_iterations, 1, 100),
            ("physics.pgs_iterations", p.pgs_iterations, 1, 100),
            (
                "physics.stabilization_iterations",
                p.stabilization_iterations,
                0,
                100,
            ),
        ];
        for (field, value, min, max) in counts {
            if !(min..=max).contains(&value) {
                return Err(bad(
                    field,
                    value.to_string(),
                    &format!("must be in [{min}, {max}]"),
                ));
            }
        }
        if !(p.gravity_m_per_s2.is_finite() && (0.0..=100.0).contains(&p.gravity_m_per_s2)) {
            return Err(bad(
                "physics.gravity_m_per_s2",
                p.gravity_m_per_s2.to_string(),
                "must be in [0, 100] m/s²",
            ));
        }
        // The upper bound of a training episode, the replay server's, is the run config's.
        if self.max_env_steps == 0 {
            return Err(bad("max_env_steps", "0".into(), "must be at least 1"));
        }
        if !(0.0..=180.0).contains(&self.start_yaw_jitter_deg) {
            return Err(bad(
                "start_yaw_jitter_deg",
                self.start_yaw_jitter_deg.to_string(),
                "must be in [0, 180]",
            ));
        }
        Ok(())
    }

    /// Fingerprint of the robot, physics and reward settings (`Episode::sim_digest`): what an
    /// env step does and what it earns, which every actor of a run and its replay server must
    /// share. The step limit and the start heading's jitter are not in it: they shape which
    /// episodes are run, not what their transitions mean, and actors may differ in them.
    pub fn digest(&self) -> String {
        lalb_proto::digest::fingerprint(&(self.robot, self.physics, self.reward))
    }

    /// What an evaluation of a target set runs under besides the layout and the step limit:
    /// the fingerprint, and the start heading's jitter (which draws each target's start).
    pub fn eval_settings(&self) -> lalb_proto::EvalSettings {
        lalb_proto::EvalSettings {
            sim_digest: self.digest(),
            start_yaw_jitter_deg: self.start_yaw_jitter_deg,
        }
    }

    /// Reads the config file at `path` ([`SimConfig::from_toml`]); a bad value is named with
    /// the file.
    pub fn load(path: &std::path::Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Read {
            path: path.to_owned(),
            source,
        })?;
        let origin = path.display().to_string();
        Self::from_toml(&text, &origin).map_err(|e| match e {
            SimError::Config {
                field,
                value,
                reason,
            } => SimError::File {
                origin,
                message: format!("{field} = {value}: {reason}"),
            },
            e => e,
        })
    }

    /// Reads a config file (TOML, the layout of `configs/sim.toml`; absent fields keep their
    /// defaults) and validates it.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, SimError> {
        let cfg: Self = toml::from_str(text).map_err(|e| {
            let message = lalb_proto::text::clip_long_lines(&e.to_string());
            // A run config's sections: the simulator's settings are its [sim] part.
            let run_config = ["train", "service", "sim", "replay", "learner"]
                .iter()
                .any(|section| message.contains(&format!("unknown field `{section}`")));
            SimError::File {
                origin: origin.into(),
                message: if run_config {
                    format!(
                        "{}\nthis is a run config; a simulator config (configs/sim.toml) holds only what a run config's [sim] section does",
                        message.trim_end()
                    )
                } else {
                    message
                },
            }
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Simulated seconds per env step.
    pub fn env_step_s(&self) -> f32 {
        self.physics.dt_s * self.physics.substeps as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_config_file_is_the_default() {
        let text = include_str!("../../../configs/sim.toml");
        let cfg = SimConfig::from_toml(text, "configs/sim.toml").unwrap();
        assert_eq!(cfg, SimConfig::default());
    }

    #[test]
    fn the_digest_tells_robots_physics_and_rewards_apart_not_step_limits() {
        let base = SimConfig::default();
        let mut robot = base.clone();
        robot.robot.friction += 0.1;
        let mut physics = base.clone();
        physics.physics.substeps += 1;
        let mut reward = base.clone();
        reward.reward.goal_gain_per_m = 400.0;
        for other in [&robot, &physics, &reward] {
            assert_ne!(other.digest(), base.digest(), "{other:?}");
        }
        let episodes = SimConfig {
            max_env_steps: 40,
            start_yaw_jitter_deg: 0.0,
            ..base.clone()
        };
        assert_eq!(episodes.digest(), base.digest());
        // Pinned: the fingerprint crosses the wire, so two builds of one wire format must
        // compute it alike; a new default or field changes it on purpose, here.
        assert_eq!(base.digest(), "f690cf607740f321");
    }

    #[test]
    fn a_config_file_with_an_unknown_or_bad_field_is_refused() {
        let e = SimConfig::from_toml("[robot]\nleg_count = 12\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `leg_count`"), "{e}");
        let e = SimConfig::from_toml("[physics]\ndt_s = 0.5\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("physics.dt_s = 0.5"), "{e}");
        // Values past the bounds are refused by name: an env step that would never end, a
        // robot the arena cannot hold, episodes the replay server would refuse.
        for (text, wants) in [
            (
                "[physics]\nsubsteps = 4000000000\n",
                "physics.substeps = 4000000000: must be in [1, 1000]",
            ),
            (
                "[physics]\nsolver_iterations = 100000000\n",
                "physics.solver_iterations = 100000000: must be in [1, 100]",
            ),
            (
                "[physics]\nstabilization_iterations = 101\n",
                "physics.stabilization_iterations = 101: must be in [0, 100]",
            ),
            (
                "[physics]\ngravity_m_per_s2 = 1e30\n",
                "physics.gravity_m_per_s2 = 1000000000000000000000000000000",
            ),
            (
                "[robot]\nsegment_length_m = 1e6\n",
                "robot.segment_length_m = 1000000: must be at most 1 m",
            ),
            (
                "[robot]\nbody_mass_kg = 1e30\n",
                "robot.body_mass_kg = 1000000000000000000000000000000: must be at most 1000 kg",
            ),
        ] {
            let e = SimConfig::from_toml(text, "f.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(wants), "{text}: {e}");
        }
        // The defaults and the bench reference are well inside them.
        let reference = include_str!("../../../configs/bench-reference.toml");
        SimConfig::from_toml(reference, "configs/bench-reference.toml").unwrap();
    }
}

/// The six reward terms of one env step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RewardTerms {
    pub r1: f32,
    pub r2: f32,
    pub r3: f32,
    pub r4: f32,
    pub r5: f32,
    pub r6: f32,
}

/// What one env step gives.
#[derive(Clone, Debug)]
pub struct StepResult {
    /// The observation after the step, made for the episode's goal.
    pub obs: Obs,
    /// R1 + … + R6, exactly as `relabel` computes it.
    pub reward: f32,
    pub terms: RewardTerms,
    /// R1 + R2 + R3 + R6, what an episode stores.
    pub goal_free_reward: f32,
    pub flags: StepFlags,
    /// The goal was reached inside the arena (`Outcome::of_terminal`: a step that also
    /// leaves the arena is out of bounds, though its reward carries R5).
    pub reached: bool,
    /// A true terminal: the goal reached, or a foot tip out of bounds.
    pub terminal: bool,
    /// The step limit was reached without a terminal; not a terminal state.
    pub truncated: bool,
    /// Diagnostics not in the observation.
    pub info: StepInfo,
}

/// Diagnostics of one env step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepInfo {
    /// Largest distance of any of the 24 joints beyond its travel [0, travel], m.
    pub max_joint_overrun_m: f32,
    /// Largest joint speed, m/s.
    pub max_joint_speed_m_per_s: f32,
    /// Lowest point of the body sphere above the ground, m (negative: sunk into it).
    pub body_clearance_m: f32,
    /// Every number the step produced was finite.
    pub finite: bool,
}

/// Extensions (m) and speeds (m/s) of the 24 joints: motor joints 0..12, then belt joints.
pub type JointStates = ([f32; 2 * LEGS], [f32; 2 * LEGS]);

/// The rapier state of one world; cloned from a template at every reset, so an episode does not
/// depend on the episodes before it.
#[derive(Clone)]
struct World {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd_solver: CCDSolver,
}

impl World {
    fn empty() -> Self {
        Self {
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd_solver: CCDSolver::new(),
        }
    }
}

/// The robot in an environment.
pub struct Sim {
    cfg: SimConfig,
    layout: EnvLayout,
    obstacle_centroids: Vec<[f32; 3]>,
    footprints: Vec<env::Footprint>,
    params: IntegrationParameters,
    gravity: Vector,
    pipeline: PhysicsPipeline,
    template: World,
    world: World,
    robot: Option<RobotHandles>,
    /// What each collider is, indexed by the collider handle's index.
    parts: Vec<Option<Part>>,
    ground: ColliderHandle,
    planks: Vec<ColliderHandle>,
    obstacles: Vec<ColliderHandle>,
    goal: Goal,
    obs: Obs,
    env_steps: u32,
    ended: Option<&'static str>,
}

impl Sim {
    /// A simulator for `layout`; call [`Sim::reset`] before stepping.
    pub fn new(cfg: SimConfig, layout: EnvLayout) -> Result<Self, SimError> {
        cfg.validate()?;
        let mut template = World::empty();
        let groups = InteractionGroups::new(
            robot::WORLD_GROUP,
            robot::ROBOT_GROUP,
            InteractionTestMode::And,
        );
        let friction = cfg.robot.friction;
        let fixed = |world: &mut World, pose: Pose, collider: ColliderBuilder| {
            let body = world.bodies.insert(RigidBodyBuilder::fixed().pose(pose));
            world.colliders.insert_with_parent(
                collider.friction(friction).collision_groups(groups),
                body,
                &mut world.bodies,
            )
        };
        let ground = fixed(
            &mut template,
            Pose::IDENTITY,
            ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z)),
        );
        let slab = |b: &env::Slab| {
            let pose = Pose::from_parts(
                Vector::new(b.centre[0], b.centre[1], b.size[2] / 2.0),
                Rotation::from_rotation_z(b.yaw_deg.to_radians()),
            );
            (
                pose,
                ColliderBuilder::cuboid(b.size[0] / 2.0, b.size[1] / 2.0, b.size[2] / 2.0),
            )
        };
        let mut obstacles = Vec::new();
        for s in &layout.stones {
            let points: Vec<Vector> = s
                .hull_points()
                .iter()
                .map(|p| Vector::new(p[0], p[1], p[2]))
                .collect();
            let hull = ColliderBuilder::convex_hull(&points).ok_or_else(|| SimError::Config {
                field: format!("stone at {:?}", s.centre),
                value: format!("{:?}", s.semi_axes),
                reason: "its points have no convex hull".into(),
            })?;
            obstacles.push(fixed(&mut template, Pose::IDENTITY, hull));
        }
        for b in &layout.blocks {
            let (pose, collider) = slab(b);
            obstacles.push(fixed(&mut template, pose, collider));
        }
        let planks = layout
            .planks
            .iter()
            .map(|b| {
                let (pose, collider) = slab(b);
                fixed(&mut template, pose, collider)
            })
            .collect();
        let params = IntegrationParameters {
            dt: cfg.physics.dt_s,
            num_solver_iterations: cfg.physics.solver_iterations,
            num_internal_pgs_iterations: cfg.physics.pgs_iterations,
            num_internal_stabilization_iterations: cfg.physics.stabilization_iterations,
            warmstart_joints: cfg.physics.warmstart_joints,
            ..IntegrationParameters::default()
        };
        let gravity = Vector::new(0.0, 0.0, -cfg.physics.gravity_m_per_s2);
        Ok(Self {
            obstacle_centroids: layout.obstacle_centroids(),
            footprints: layout.footprints(),
            world: template.clone(),
            template,
            params,
            gravity,
            pipeline: PhysicsPipeline::new(),
            robot: None,
            parts: Vec::new(),
            ground,
            planks,
            obstacles,
            goal: layout.target,
            obs: [0.0; OBS_DIM],
            env_steps: 0,
            ended: Some("not started"),
            cfg,
            layout,
        })
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }
    pub fn layout(&self) -> &EnvLayout {
        &self.layout
    }
    pub fn goal(&self) -> Goal {
        self.goal
    }
    /// The x–y footprints of the threatening obstacles, in observation order (computed once).
    pub fn footprints(&self) -> &[env::Footprint] {
        &self.footprints
    }
    /// The latest observation.
    pub fn obs(&self) -> &Obs {
        &self.obs
    }
    /// Env steps since the last reset.
    pub fn env_steps(&self) -> u32 {
        self.env_steps
    }

    /// Starts an episode for `goal`; `seed` draws the start heading.
    pub fn reset(&mut self, goal: Goal, seed: u64) -> Result<Obs, SimError> {
        if !(goal[0].is_finite() && goal[1].is_finite()) {
            return Err(SimError::Goal {
                x: goal[0],
                y: goal[1],
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let jitter = self.cfg.start_yaw_jitter_deg.to_radians();
        let yaw = self.layout.start.yaw_deg.to_radians()
            + if jitter > 0.0 {
                rng.random_range(-jitter..=jitter)
            } else {
                0.0
            };
        let rotation = robot::standing_rotation(yaw);
        let r = &self.cfg.robot;
        let e = r.start_extension_m;
        // Lift the body until the lowest part of any leg clears the ground by start_drop_m.
        let lowest = robot::leg_directions()
            .iter()
            .map(|d| (rotation * Vector::new(d[0], d[1], d[2])).z)
            .map(|down| {
                (down * r.tip_distance(e))
                    .min(down * (r.segment_offset_m + r.segment_length_m + e) - r.inner_radius_m)
            })
            .fold(-r.body_radius_m, f32::min);
        let position = Vector::new(
            self.layout.start.xy[0],
            self.layout.start.xy[1],
            r.start_drop_m - lowest,
        );
        self.world = self.template.clone();
        let w = &mut self.world;
        let handles = robot::build_robot(
            r,
            &mut w.bodies,
            &mut w.colliders,
            &mut w.impulse_joints,
            position,
            rotation,
            e,
        );
        self.parts = vec![None; w.colliders.len() + 1];
        let mut tag = |c: ColliderHandle, part: Part| {
            let i = c.into_raw_parts().0 as usize;
            if i >= self.parts.len() {
                self.parts.resize(i + 1, None);
            }
            self.parts[i] = Some(part);
        };
        tag(self.ground, Part::Ground);
        for &p in &self.planks {
            tag(p, Part::Plank);
        }
        for (i, &o) in self.obstacles.iter().enumerate() {
            tag(o, Part::Obstacle(i as u8));
        }
        tag(handles.body_collider, Part::Body);
        for leg in 0..LEGS {
            tag(handles.inner_colliders[leg], Part::Leg(leg as u8));
            tag(handles.outer_colliders[leg], Part::Leg(leg as u8));
        }
        self.robot = Some(handles);
        self.goal = goal;
        self.env_steps = 0;
        self.ended = None;
        let (raw, _) = self.raw_obs();
        let made = relabel(
            &self.cfg.reward,
            &raw,
            &raw,
            0.0,
            StepFlags::default(),
            goal,
        );
        self.obs = made.obs;
        Ok(self.obs)
    }

    /// Holds `action` for one env step.
    pub fn step(&mut self, action: &[f32]) -> Result<StepResult, SimError> {
        if action.len() != ACTION_DIM {
            return Err(SimError::ActionLength {
                found: action.len(),
            });
        }
        if let Some((index, &value)) = action
            .iter()
            .enumerate()
            .find(|(_, a)| !(a.is_finite() && a.abs() <= 1.0))
        {
            return Err(SimError::ActionValue { index, value });
        }
        if let Some(why) = self.ended {
            return Err(if why == "not started" {
                SimError::NotReset
            } else {
                SimError::EpisodeOver(why)
            });
        }
        let robot = self.robot.as_ref().ok_or(SimError::NotReset)?;
        let r = &self.cfg.robot;
        for (leg, &a) in action.iter().enumerate() {
            let target = action_to_extension(a, r.travel_m);
            for h in [robot.motor_joints[leg], robot.belt_joints[leg]] {
                if let Some(j) = self.world.impulse_joints.get_mut(h, false) {
                    j.data.set_motor_position(
                        JointAxis::LinX,
                        target,
                        r.stiffness_n_per_m,
                        r.damping_n_s_per_m,
                    );
                }
            }
        }
        let before = self.obs;
        let mut collision = false;
        for _ in 0..self.cfg.physics.substeps {
            let w = &mut self.world;
            self.pipeline.step(
                self.gravity,
                &self.params,
                &mut w.islands,
                &mut w.broad_phase,
                &mut w.narrow_phase,
                &mut w.bodies,
                &mut w.colliders,
                &mut w.impulse_joints,
                &mut w.multibody_joints,
                &mut w.soft_bodies,
                &mut w.ccd_solver,
                &(),
                &(),
            );
            collision |= self.touching_obstacle();
        }
        self.env_steps += 1;
        let (raw, joints) = self.raw_obs();
        let flags = StepFlags {
            out_of_bounds: self.tip_out_of_bounds(),
            collision,
            legs_on_ground: self.legs_on_ground(),
        };
        let from = lalb_proto::layout::body_position(&before);
        let to = lalb_proto::layout::body_position(&raw);
        let free =
            GoalFreeTerms::compute(&self.cfg.reward, flags, from, to, &self.obstacle_centroids);
        let goal_free_reward = free.sum();
        let made = relabel(
            &self.cfg.reward,
            &before,
            &raw,
            goal_free_reward,
            flags,
            self.goal,
        );
        self.obs = made.next_obs;
        let terminal = made.mask == 0.0;
        let truncated = !terminal && self.env_steps >= self.cfg.max_env_steps;
        let outcome = Outcome::of_terminal(made.terms.reached, flags.out_of_bounds);
        if let Some(outcome) = outcome {
            self.ended = Some(match outcome {
                Outcome::Reached => "goal reached",
                _ => "out of bounds",
            });
        } else if truncated {
            self.ended = Some("step limit");
        }
        let info = self.info(&made.next_obs, made.reward, &joints);
        Ok(StepResult {
            obs: made.next_obs,
            reward: made.reward,
            terms: RewardTerms {
                r1: free.r1,
                r2: free.r2,
                r3: free.r3,
                r4: made.terms.r4,
                r5: made.terms.r5,
                r6: free.r6,
            },
            goal_free_reward,
            flags,
            reached: outcome == Some(Outcome::Reached),
            terminal,
            truncated,
            info,
        })
    }

    fn robot(&self) -> &RobotHandles {
        self.robot.as_ref().expect("reset builds the robot")
    }

    fn body(&self) -> &RigidBody {
        &self.world.bodies[self.robot().body]
    }

    /// Body centre position, m.
    pub fn body_position(&self) -> [f32; 3] {
        self.body().translation().to_array()
    }

    /// Body orientation.
    pub fn body_rotation(&self) -> Rotation {
        *self.body().rotation()
    }

    /// Leg axes in the world frame.
    pub fn leg_axes_world(&self) -> [[f32; 3]; LEGS] {
        let q = self.body_rotation();
        self.robot().axes.map(|a| (q * a).to_array())
    }

    /// Extensions and speeds of the 24 joints: motor joints 0..12 then belt joints 12..24.
    pub fn joint_states(&self) -> JointStates {
        let robot = self.robot();
        let b = &self.world.bodies;
        let centre = self.cfg.robot.segment_offset_m + self.cfg.robot.segment_length_m / 2.0;
        let mut ext = [0.0; 2 * LEGS];
        let mut vel = [0.0; 2 * LEGS];
        for leg in 0..LEGS {
            let axis = robot.axes[leg];
            let pairs = [
                (robot.body, robot.inner[leg], centre),
                (robot.inner[leg], robot.outer[leg], 0.0),
            ];
            for (k, (parent, child, anchor)) in pairs.into_iter().enumerate() {
                let (p, c) = (&b[parent], &b[child]);
                let a = p.rotation() * axis;
                let rel = c.translation() - p.translation();
                ext[k * LEGS + leg] = rel.dot(a) - anchor;
                // d/dt of (rel · a − anchor), with da/dt = ω × a.
                vel[k * LEGS + leg] = (c.linvel() - p.linvel() - p.angvel().cross(rel)).dot(a);
            }
        }
        (ext, vel)
    }

    /// World positions of the 12 leg tips (the outer capsules' rounded ends).
    pub fn tip_positions(&self) -> [[f32; 3]; LEGS] {
        let robot = self.robot();
        let reach = self.cfg.robot.segment_length_m / 2.0 + self.cfg.robot.outer_radius_m;
        std::array::from_fn(|leg| {
            let o = &self.world.bodies[robot.outer[leg]];
            (o.translation() + o.rotation() * (robot.axes[leg] * reach)).to_array()
        })
    }

    /// The observation before a goal is put in, and the 24 joints' extensions and speeds it read.
    fn raw_obs(&self) -> (Obs, JointStates) {
        let mut obs = [0.0; OBS_DIM];
        let body = self.body();
        let p = body.translation();
        for (i, c) in self.obstacle_centroids.iter().enumerate() {
            obs[S1.start + 2 * i] = c[0] - p.x;
            obs[S1.start + 2 * i + 1] = c[1] - p.y;
        }
        let (ext, vel) = self.joint_states();
        obs[S3].copy_from_slice(&ext[..LEGS]);
        obs[S4].copy_from_slice(&vel[..LEGS]);
        obs[S5].copy_from_slice(&p.to_array());
        let (yaw, pitch, roll) = body.rotation().to_euler(EulerRot::ZYX);
        obs[S6].copy_from_slice(&[yaw, pitch, roll]);
        obs[S7].copy_from_slice(&body.linvel().to_array());
        (obs, (ext, vel))
    }

    fn other_part(&self, pair: &ContactPair, me: ColliderHandle) -> Option<Part> {
        let other = if pair.collider1 == me {
            pair.collider2
        } else {
            pair.collider1
        };
        self.parts
            .get(other.into_raw_parts().0 as usize)
            .copied()
            .flatten()
    }

    fn touching_obstacle(&self) -> bool {
        self.obstacles.iter().any(|&o| {
            self.world.narrow_phase.contact_pairs_with(o).any(|pair| {
                pair.has_any_active_contact()
                    && matches!(self.other_part(pair, o), Some(Part::Body | Part::Leg(_)))
            })
        })
    }

    fn legs_on_ground(&self) -> u8 {
        let mut down = [false; LEGS];
        for &terrain in std::iter::once(&self.ground).chain(&self.planks) {
            for pair in self.world.narrow_phase.contact_pairs_with(terrain) {
                if let (true, Some(Part::Leg(leg))) = (
                    pair.has_any_active_contact(),
                    self.other_part(pair, terrain),
                ) {
                    down[leg as usize] = true;
                }
            }
        }
        down.iter().filter(|d| **d).count() as u8
    }

    fn tip_out_of_bounds(&self) -> bool {
        self.tip_positions()
            .iter()
            .any(|t| !self.layout.arena.contains(t[0], t[1]))
    }

    fn info(&self, obs: &Obs, reward: f32, (ext, vel): &JointStates) -> StepInfo {
        let travel = self.cfg.robot.travel_m;
        let overrun = ext
            .iter()
            .map(|&e| (-e).max(e - travel).max(0.0))
            .fold(0.0, f32::max);
        let speed = vel.iter().map(|v| v.abs()).fold(0.0, f32::max);
        let clearance = self.body_position()[2] - self.cfg.robot.body_radius_m;
        let finite = reward.is_finite()
            && obs.iter().all(|v| v.is_finite())
            && ext.iter().chain(vel).all(|v| v.is_finite());
        StepInfo {
            max_joint_overrun_m: overrun,
            max_joint_speed_m_per_s: speed,
            body_clearance_m: clearance,
            finite,
        }
    }
}
