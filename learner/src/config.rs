//! The learner's configuration: the `[learner]` section of a run config.

use lalb_proto::{ACTION_DIM, Algorithm, NetworkInput, OBS_DIM};
use serde::{Deserialize, Serialize};

/// The burn CPU backend the learner trains on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's flex backend: pure Rust, SIMD and multi-threaded matrix products; the fastest
    /// measured here (DEPENDENCIES.md), so the default.
    Flex,
    /// burn-ndarray, the backend that builds everywhere (cargo feature `ndarray`, on by default).
    #[serde(rename = "ndarray")]
    NdArray,
}

impl Backend {
    /// The backends compiled into this build.
    pub fn compiled() -> Vec<Backend> {
        let mut v = vec![Self::Flex];
        if cfg!(feature = "ndarray") {
            v.push(Self::NdArray);
        }
        v
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Flex => "flex",
            Self::NdArray => "ndarray",
        }
    }
}

/// TD3's own settings (Fujimoto et al. 2018, the standard values).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Std of the Gaussian noise added to the target policy's action (target policy smoothing).
    pub target_noise: f32,
    /// The smoothing noise is clipped to ± this.
    pub target_noise_clip: f32,
    /// The actor and the target networks are updated once every this many optimiser steps.
    pub policy_delay: u32,
    /// Std of the Gaussian noise actors add to the deterministic action while exploring.
    pub exploration_noise: f32,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            target_noise: 0.2,
            target_noise_clip: 0.5,
            policy_delay: 2,
            exploration_noise: 0.1,
        }
    }
}

/// SAC's own settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Temperature alpha at the start; learned from there (eq. 11).
    pub initial_alpha: f32,
    /// Target entropy H*; absent: −(action dimension) = −12 (NOTES.md).
    pub target_entropy: Option<f32>,
    /// Learning rate of log alpha.
    pub alpha_lr: f64,
    /// The actor's log-std output is clamped to [min, max].
    pub log_std_min: f32,
    pub log_std_max: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            initial_alpha: 1.0,
            target_entropy: None,
            alpha_lr: 1e-4,
            log_std_min: -20.0,
            log_std_max: 2.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    pub algorithm: Algorithm,
    pub backend: Backend,
    /// Widths of the hidden layers of the actor and of each critic (the paper gives none:
    /// 256-256 is the usual choice, NOTES.md).
    pub hidden: Vec<usize>,
    /// Adam learning rate of the actor and the critics (Table 2: 1e-4).
    pub lr: f64,
    /// Optimiser step from which the learning rate falls linearly from `lr` to `lr_end` over
    /// `lr_decay_opt_steps` optimiser steps, then stays at `lr_end`. The paper keeps `lr`
    /// throughout (the default). At a constant rate, checkpoints of one run 10 minutes apart
    /// differ by up to 3.8 points of success on 1000 targets (docs/results/README.md), so a run
    /// that must end on a good policy lowers it at the end.
    pub lr_decay_start_opt_step: u64,
    /// Length of that decay, in optimiser steps; 0 keeps `lr` throughout.
    pub lr_decay_opt_steps: u64,
    /// The learning rate after the decay (used only with `lr_decay_opt_steps` > 0).
    pub lr_end: f64,
    /// Polyak rate of an average of the actor's weights, θ̄ ← (1 − β)·θ̄ + β·θ after each
    /// actor step (a plain mean over the first 1/β steps). Above 0, the policy the learner
    /// publishes and a checkpoint evaluates is this average (`lalb eval --online-actor` runs
    /// the actor as trained). 0 (the default, the paper's method) keeps no average.
    pub policy_average: f32,
    /// Discount (Table 2: 0.99).
    pub gamma: f32,
    /// Soft target update rate (Table 2: 0.005).
    pub tau: f32,
    /// Transitions per minibatch (Table 2: 256).
    pub batch_size: usize,
    /// Every reward is multiplied by this in the critics' targets (the stored rewards, returns
    /// and reports keep the paper's Table 1 values). Default 1: the paper's scale.
    pub reward_scale: f32,
    /// Weight of the behaviour-cloning term added to the actor's loss on the minibatch's
    /// demonstration transitions (Nair et al. 2018, "Overcoming exploration in RL with
    /// demonstrations", with their Q filter: a demonstrated action is imitated only where the
    /// critics rate it above the policy's). 0 (the default) adds nothing: the paper's method.
    pub bc_weight: f32,
    /// With a learning-rate decay, the behaviour-cloning weight falls linearly from
    /// `bc_weight` to this over the same optimiser steps, then stays there; absent (the
    /// default), it keeps `bc_weight`. A cloned Gaussian mean averages the demonstrator's
    /// choices where they part (left or right round a stone), which points straight at the
    /// stone: most misses of the policies trained with demonstrations press against one
    /// (docs/results/README.md). Lowering the cloning late hands those states to the critics,
    /// which rate the push as the worst action.
    pub bc_weight_end: Option<f32>,
    /// Whether the behaviour-cloning term keeps Nair et al.'s Q filter (true, the default).
    /// Without it every demonstration transition is imitated, whatever the critics think of
    /// the policy's own action there.
    pub bc_q_filter: bool,
    /// What the actor and the critics read (`lalb_proto::features`): `"features"` (the
    /// default), 82 values computed from each observation — the orientation as a rotation
    /// matrix instead of Euler angles, which jump by 2π as the robot rolls, and each leg's world
    /// axis, down and along the goal's direction — or `"observation"`, the 49 values as they
    /// are. The paper does not say how its state is fed to the networks.
    pub network_input: NetworkInput,
    /// Observation and action sizes: the robot's 49 and 12; other values train other tasks
    /// (the learning tests' pendulum and point mass, with `network_input = "observation"`).
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Seed of the network initialisation and of every noise draw in the updates.
    pub seed: u64,
    /// Threads of the pool one optimiser step runs in. The step runs the critics' update and
    /// the actor's side by side, and Q1 and Q2 side by side within the critics', so 2 threads
    /// use both cores of this machine: flex SAC 224 updates/s on 2 against 124 on 1
    /// (`lalb bench learner`). Splitting single matrix products instead gained nothing.
    pub threads: usize,
    pub sac: SacConfig,
    pub td3: Td3Config,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Sac,
            backend: Backend::Flex,
            hidden: vec![256, 256],
            lr: 1e-4,
            lr_decay_start_opt_step: 0,
            lr_decay_opt_steps: 0,
            lr_end: 1e-5,
            policy_average: 0.0,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            reward_scale: 1.0,
            bc_weight: 0.0,
            bc_weight_end: None,
            bc_q_filter: true,
            network_input: NetworkInput::Features,
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            seed: 0,
            threads: 2,
            sac: SacConfig::default(),
            td3: Td3Config::default(),
        }
    }
}

/// A config value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("learner.{field} = {value}: {reason}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: String,
    pub reason: &'static str,
}

impl LearnerConfig {
    /// How far the decay window (`lr_decay_*`) is at the optimiser step after `opt_steps`: 0
    /// before it and without one, 1 after it.
    fn decay_fraction(&self, opt_steps: u64) -> f64 {
        if self.lr_decay_opt_steps == 0 || opt_steps <= self.lr_decay_start_opt_step {
            return 0.0;
        }
        let done = (opt_steps - self.lr_decay_start_opt_step) as f64;
        (done / self.lr_decay_opt_steps as f64).min(1.0)
    }

    /// The learning rate of the actor and the critics at the optimiser step after `opt_steps`.
    pub fn lr_at(&self, opt_steps: u64) -> f64 {
        self.lr + (self.lr_end - self.lr) * self.decay_fraction(opt_steps)
    }

    /// The behaviour-cloning weight at the optimiser step after `opt_steps` (`bc_weight_end`).
    pub fn bc_weight_at(&self, opt_steps: u64) -> f32 {
        self.bc_weight_end.map_or(self.bc_weight, |end| {
            self.bc_weight + (end - self.bc_weight) * self.decay_fraction(opt_steps) as f32
        })
    }

    /// H*: the configured target entropy or −(action dimension).
    pub fn target_entropy(&self) -> f32 {
        self.sac.target_entropy.unwrap_or(-(self.action_dim as f32))
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, value: &dyn std::fmt::Display, reason| {
            Err(ConfigError {
                field,
                value: value.to_string(),
                reason,
            })
        };
        if self.hidden.is_empty() || self.hidden.len() > lalb_proto::policy::MAX_HIDDEN_LAYERS {
            return bad(
                "hidden",
                &format!("{:?}", self.hidden),
                "needs 1 to 4 layers",
            );
        }
        if let Some(w) = self
            .hidden
            .iter()
            .find(|&&w| w == 0 || w > lalb_proto::policy::MAX_WIDTH)
        {
            return bad("hidden", w, "each width must be in [1, 1024]");
        }
        for (field, v) in [
            ("lr", self.lr),
            ("lr_end", self.lr_end),
            ("sac.alpha_lr", self.sac.alpha_lr),
        ] {
            // Adam's steps are about lr in size: above 1 the weights leave any useful range
            // within a few optimiser steps, and the run fails later as a NaN action.
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return bad(field, &v, "must be a learning rate in (0, 1]");
            }
        }
        if !(self.policy_average >= 0.0 && self.policy_average < 1.0) {
            return bad(
                "policy_average",
                &self.policy_average,
                "must be in [0, 1): 0 keeps no average",
            );
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0 && self.reward_scale <= 1e3) {
            return bad(
                "reward_scale",
                &self.reward_scale,
                "must be in (0, 1000]: beyond it the critics' targets overflow",
            );
        }
        if !(self.bc_weight.is_finite() && self.bc_weight >= 0.0) {
            return bad(
                "bc_weight",
                &self.bc_weight,
                "must be 0 or a positive number",
            );
        }
        if let Some(end) = self.bc_weight_end {
            if !(end.is_finite() && end >= 0.0) {
                return bad("bc_weight_end", &end, "must be 0 or a positive number");
            }
            if self.lr_decay_opt_steps == 0 {
                return bad(
                    "bc_weight_end",
                    &end,
                    "falls over the learning-rate decay: needs lr_decay_opt_steps > 0",
                );
            }
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return bad("gamma", &self.gamma, "must be in (0, 1)");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", &self.tau, "must be in (0, 1]");
        }
        if self.batch_size == 0 || self.batch_size > lalb_proto::batch::MAX_BATCH_TRANSITIONS {
            return bad("batch_size", &self.batch_size, "must be in [1, 65536]");
        }
        if self.threads == 0 || self.threads > 256 {
            return bad("threads", &self.threads, "must be in [1, 256]");
        }
        if self.obs_dim == 0 || self.action_dim == 0 {
            return bad(
                "obs_dim",
                &self.obs_dim,
                "observation and action sizes must be positive",
            );
        }
        if self.network_input == NetworkInput::Features && self.obs_dim != OBS_DIM {
            return bad(
                "network_input",
                &format!("features with obs_dim = {}", self.obs_dim),
                "needs the robot's 49-value observations (set learner.obs_dim = 49 or network_input = \"observation\")",
            );
        }
        if !(self.sac.initial_alpha.is_finite()
            && self.sac.initial_alpha > 0.0
            && self.sac.initial_alpha <= 1e3)
        {
            return bad(
                "sac.initial_alpha",
                &self.sac.initial_alpha,
                "must be in (0, 1000]",
            );
        }
        if !(self.sac.log_std_min.is_finite()
            && self.sac.log_std_max.is_finite()
            && self.sac.log_std_min < self.sac.log_std_max)
        {
            return bad(
                "sac.log_std_min",
                &self.sac.log_std_min,
                "must be below sac.log_std_max",
            );
        }
        if self.sac.target_entropy.is_some_and(|h| !h.is_finite()) {
            return bad(
                "sac.target_entropy",
                &format!("{:?}", self.sac.target_entropy),
                "must be finite",
            );
        }
        let t = &self.td3;
        for (field, v) in [
            ("td3.target_noise", t.target_noise),
            ("td3.target_noise_clip", t.target_noise_clip),
            ("td3.exploration_noise", t.exploration_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, &v, "must be a finite std, at least 0");
            }
        }
        if t.policy_delay == 0 {
            return bad(
                "td3.policy_delay",
                &t.policy_delay,
                "must be at least 1 optimiser step",
            );
        }
        Ok(())
    }
}
