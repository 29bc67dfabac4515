//! The run config: one TOML file with `[train]`, `[service]`, `[sim]`, `[replay]` and
//! `[learner]` sections, every one optional with the documented defaults (the paper's Tables 1
//! and 2 where it gives a value). Unknown keys are refused by name, so a key without its unit
//! (`checkpoint_interval` for `checkpoint_interval_s`) is an error, not a silent default.

use std::path::{Path, PathBuf};
use std::time::Duration;

use lalb_actor::service::ActorServiceConfig;
use lalb_actor::sim::{EnvLayout, SimConfig};
pub use lalb_actor::training::TrainConfig;
use lalb_learner::LearnerConfig;
use lalb_learner::service::LearnerServiceConfig;
use lalb_replay::service::{ReplayServiceConfig, RunEnv};
use lalb_replay::{Pace, ReplayConfig};
use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, FileError, RunError};

/// `[service]`: how the roles run and talk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// Every key expression lives under `lalb/<run_id>/`.
    pub run_id: String,
    /// Actor threads of `lalb train`. 0: fit the machine, the cores left after the learner's
    /// `threads`, at least 1 (1 on a 2-core machine).
    pub actors: usize,
    /// The learner publishes its policy every this many optimiser steps. 50: an episode of up
    /// to 500 env steps sees about ten versions appear, and actors switch between episodes, so
    /// publishing more often only costs the learner (a 256-256 policy is 373 KB).
    pub publish_interval_opt_steps: u64,
    /// Sample queries the learner keeps in flight, so a minibatch is waiting when an update ends.
    pub sample_queries_in_flight: usize,
    /// Seconds a sample query may go unanswered before the learner sends another.
    pub sample_timeout_s: f64,
    /// Seconds an actor waits at start for the learner's current weights.
    pub latest_policy_timeout_s: f64,
    /// Seconds between learner checkpoints (one is always written at shutdown). 30: a kill
    /// loses at most 30 s of optimiser steps. Writing one stops the learner for about 11 ms
    /// (1.7 MiB, the default SAC learner, `lalb bench learner`): 0.04 % of its time.
    pub checkpoint_interval_s: f64,
    /// Seconds between replay snapshots (one is always written at shutdown); 0: only then.
    /// 30, the checkpoints' interval: a kill loses at most 30 s of stored episodes, and the
    /// learner and the buffer resume from about the same moment. A full buffer (1M
    /// transitions) freezes in about 1 ms under the lock and writes in about 72 ms beside it
    /// (32 MiB, `lalb bench replay`): about 1 MiB/s of disk writes.
    pub snapshot_interval_s: f64,
    /// Seconds between progress lines of `lalb train`.
    pub progress_interval_s: f64,
    /// Most targets an actor runs for one evaluation request. 10,000: five times the paper's
    /// largest table; a larger request is refused by name.
    pub eval_max_targets: u32,
    /// Most env steps per target an evaluation request may ask. 2,000: four times the
    /// training episodes' 500.
    pub eval_max_env_steps: u32,
    /// Share of an actor's time that evaluation requests take while training goes on, in
    /// (0, 1]. 0.5 alternates them evenly, so an evaluation neither stops training nor waits
    /// behind it; 1 runs each request to its end before training resumes.
    pub eval_share: f64,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            run_id: "lalb".into(),
            actors: 0,
            publish_interval_opt_steps: 50,
            sample_queries_in_flight: 2,
            sample_timeout_s: 5.0,
            latest_policy_timeout_s: 2.0,
            checkpoint_interval_s: 30.0,
            snapshot_interval_s: 30.0,
            progress_interval_s: 10.0,
            eval_max_targets: 10_000,
            eval_max_env_steps: 2_000,
            eval_share: 0.5,
        }
    }
}

impl ServiceConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        lalb_proto::keys::check_chunk("service.run_id", &self.run_id)?;
        if !(1..=1_000_000).contains(&self.publish_interval_opt_steps) {
            return Err(ConfigError::value(
                "service.publish_interval_opt_steps",
                self.publish_interval_opt_steps,
                "must be in 1 ..= 1000000 optimiser steps, or actors would run one policy (or \
                 random actions) for the whole run",
            ));
        }
        if !(1..=64).contains(&self.sample_queries_in_flight) {
            return Err(ConfigError::value(
                "service.sample_queries_in_flight",
                self.sample_queries_in_flight,
                "must be in 1 ..= 64",
            ));
        }
        if self.actors > 256 {
            return Err(ConfigError::value(
                "service.actors",
                self.actors,
                "must be at most 256",
            ));
        }
        let (most_targets, most_steps) = (
            lalb_proto::eval::MAX_EVAL_TARGETS,
            lalb_proto::episode::MAX_EPISODE_STEPS,
        );
        if !(1..=most_targets).contains(&(self.eval_max_targets as usize)) {
            return Err(ConfigError::value(
                "service.eval_max_targets",
                self.eval_max_targets,
                format!("must be in 1 ..= {most_targets}, the most a request carries"),
            ));
        }
        if !(1..=most_steps).contains(&(self.eval_max_env_steps as usize)) {
            return Err(ConfigError::value(
                "service.eval_max_env_steps",
                self.eval_max_env_steps,
                format!("must be in 1 ..= {most_steps}, the longest episode"),
            ));
        }
        if !(self.eval_share > 0.0 && self.eval_share <= 1.0) {
            return Err(ConfigError::value(
                "service.eval_share",
                self.eval_share,
                "must be a share in (0, 1] of the actors' time",
            ));
        }
        for (field, value, zero_ok) in [
            ("service.sample_timeout_s", self.sample_timeout_s, false),
            (
                "service.latest_policy_timeout_s",
                self.latest_policy_timeout_s,
                true,
            ),
            (
                "service.checkpoint_interval_s",
                self.checkpoint_interval_s,
                false,
            ),
            (
                "service.snapshot_interval_s",
                self.snapshot_interval_s,
                true,
            ),
            (
                "service.progress_interval_s",
                self.progress_interval_s,
                false,
            ),
        ] {
            if !value.is_finite() || value < 0.0 || (value == 0.0 && !zero_ok) || value > 1e7 {
                return Err(ConfigError::value(
                    field,
                    value,
                    format!(
                        "must be a {} number of seconds, at most 1e7",
                        if zero_ok { "non-negative" } else { "positive" }
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Actor threads for `lalb train` on this machine.
    pub fn actor_threads(&self, learner_threads: usize) -> usize {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.actor_threads_on(cores, learner_threads)
    }

    /// Actor threads for `lalb train` given `cores` (all of a machine's, or a share of them).
    pub fn actor_threads_on(&self, cores: usize, learner_threads: usize) -> usize {
        if self.actors > 0 {
            return self.actors;
        }
        cores.saturating_sub(learner_threads).max(1)
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub train: TrainConfig,
    pub service: ServiceConfig,
    pub sim: SimConfig,
    pub replay: ReplayConfig,
    pub learner: LearnerConfig,
}

impl RunConfig {
    /// The replay server's settings; snapshots at `snapshot_path` if given.
    pub fn replay_service(
        &self,
        layout: &EnvLayout,
        snapshot_path: Option<PathBuf>,
        resume: bool,
    ) -> ReplayServiceConfig {
        ReplayServiceConfig {
            run: RunEnv {
                run_id: self.service.run_id.clone(),
                env_id: layout.name.clone(),
                env_digest: layout.digest(),
                sim_digest: self.sim.digest(),
            },
            replay: self.replay_config(),
            reward: self.sim.reward,
            snapshot_path,
            snapshot_interval_s: self.service.snapshot_interval_s,
            resume,
            tap: None,
        }
    }

    /// The replay buffer's settings, with the rate limiter's counts paced by this run's
    /// minibatch size and episode length.
    pub fn replay_config(&self) -> ReplayConfig {
        ReplayConfig {
            pace: Pace {
                batch_size: self.learner.batch_size,
                episode_steps: self.sim.max_env_steps,
            },
            ..self.replay
        }
    }

    /// The learner's settings; checkpoints at `checkpoint_path` if given.
    pub fn learner_service(
        &self,
        checkpoint_path: Option<PathBuf>,
        resume: bool,
        max_opt_steps: Option<u64>,
    ) -> LearnerServiceConfig {
        LearnerServiceConfig {
            run_id: self.service.run_id.clone(),
            learner: self.learner.clone(),
            publish_interval_opt_steps: self.service.publish_interval_opt_steps,
            sample_queries_in_flight: self.service.sample_queries_in_flight,
            sample_timeout: Duration::from_secs_f64(self.service.sample_timeout_s),
            checkpoint_path,
            checkpoint_interval_s: self.service.checkpoint_interval_s,
            resume,
            max_opt_steps,
            policy_signer: None,
        }
    }

    /// Actor `actor_id`'s settings, starting at `first_episode_id` with its own `seed`.
    pub fn actor_service(
        &self,
        actor_id: u32,
        layout: &EnvLayout,
        seed: u64,
        first_episode_id: u64,
        max_episodes: Option<u64>,
    ) -> ActorServiceConfig {
        ActorServiceConfig {
            run_id: self.service.run_id.clone(),
            actor_id,
            sim: self.sim.clone(),
            layout: layout.clone(),
            seed,
            td3_noise_std: self.learner.td3.exploration_noise,
            train: self.train.clone(),
            first_episode_id,
            max_episodes,
            latest_policy_timeout: Duration::from_secs_f64(self.service.latest_policy_timeout_s),
            eval: lalb_actor::eval_serving::EvalLimits {
                max_targets: self.service.eval_max_targets,
                max_env_steps: self.service.eval_max_env_steps,
                share: self.service.eval_share,
            },
            policy_verifier: None,
        }
    }

    /// One seed for every random choice of a run: the actors' (`train.seed`), the learner's
    /// (`learner.seed`) and the replay server's (`replay.seed`).
    pub fn set_seed(&mut self, seed: u64) {
        self.train.seed = seed;
        self.learner.seed = seed;
        self.replay.seed = seed;
    }

    /// Reads and checks a run config; `None` gives the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, RunError> {
        let Some(path) = path else {
            return Ok(Self::default());
        };
        let text =
            std::fs::read_to_string(path).map_err(FileError::with("reading config", path))?;
        let cfg: RunConfig = toml::from_str(&text).map_err(|e| RunError::Syntax {
            path: path.to_owned(),
            message: lalb_proto::text::clip_long_lines(&e.to_string()),
        })?;
        cfg.validate().map_err(|source| RunError::Config {
            path: path.to_owned(),
            source,
        })?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        // Its episodes go to the replay server, which stores at most this many env steps.
        let longest = lalb_proto::episode::MAX_EPISODE_STEPS;
        if self.sim.max_env_steps as usize > longest {
            return Err(ConfigError::value(
                "sim.max_env_steps",
                self.sim.max_env_steps,
                format!("at most {longest}, the longest episode the replay server stores"),
            ));
        }
        // A run config's [sim] keys are named as they are written there, sim.*.
        self.sim.validate().map_err(|e| match e {
            lalb_actor::sim::SimError::Config {
                field,
                value,
                reason,
            } => ConfigError::value(format!("sim.{field}"), value, reason),
            e => ConfigError::Sim(e),
        })?;
        self.replay.validate()?;
        self.learner.validate()?;
        self.service.validate()?;
        self.train.validate(self.sim.max_env_steps)?;
        let l = &self.learner;
        if l.lr_decay_opt_steps > 0 && l.lr_end > l.lr {
            return Err(ConfigError::value(
                "learner.lr_end",
                l.lr_end,
                format!(
                    "above learner.lr = {}; the decay falls from lr to lr_end",
                    l.lr
                ),
            ));
        }
        // The learner's sizes are free for its own tests' tasks; a run trains this robot.
        let (obs, act) = (lalb_proto::layout::OBS_DIM, lalb_proto::layout::ACTION_DIM);
        if (self.learner.obs_dim, self.learner.action_dim) != (obs, act) {
            return Err(ConfigError::RobotSize {
                obs_dim: self.learner.obs_dim,
                action_dim: self.learner.action_dim,
                robot_obs: obs,
                robot_action: act,
            });
        }
        if self.replay.warmup_episodes > 0 && self.replay.capacity < self.learner.batch_size {
            return Err(ConfigError::CapacityBelowBatch {
                capacity: self.replay.capacity,
                batch_size: self.learner.batch_size,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lalb_actor::controller::Demonstrator;

    #[test]
    fn the_documented_defaults_are_the_code_defaults() {
        let text = include_str!("../../configs/service.toml");
        let cfg: RunConfig = toml::from_str(text).unwrap();
        assert_eq!(cfg, RunConfig::default());
        cfg.validate().unwrap();
    }

    #[test]
    fn the_shipped_run_configs_load() {
        let load = |name: &str| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs")
                .join(name);
            RunConfig::load(Some(&path)).unwrap_or_else(|e| panic!("{name}: {e}"))
        };
        load("throughput.toml");
        let cfg = load("demonstrations.toml");
        assert!(cfg.train.demonstration_share > 0.0 && cfg.learner.bc_weight > 0.0);
        // The long schedule is demonstrations.toml with the decay and the budget doubled.
        let mut long = load("demonstrations-long.toml");
        assert_eq!(
            (
                long.learner.lr_decay_start_opt_step,
                long.learner.lr_decay_opt_steps
            ),
            (
                2 * cfg.learner.lr_decay_start_opt_step,
                2 * cfg.learner.lr_decay_opt_steps
            )
        );
        assert_eq!(
            (long.train.env_steps, cfg.train.env_steps),
            (430_000, 215_000)
        );
        long.learner.lr_decay_start_opt_step = cfg.learner.lr_decay_start_opt_step;
        long.learner.lr_decay_opt_steps = cfg.learner.lr_decay_opt_steps;
        long.train.env_steps = cfg.train.env_steps;
        assert_eq!(
            long, cfg,
            "demonstrations-long.toml differs in more than the schedule"
        );
        // The ablation's base without demonstrations is the paper's method with only what its
        // comment says changed.
        let mut expected = RunConfig::default();
        expected.train.env_steps = 200_000;
        expected.train.random_goal_share = 1.0;
        expected.train.random_action_share = 0.3;
        expected.sim.max_env_steps = 200;
        expected.learner.threads = 1;
        expected.learner.td3.exploration_noise = 0.3;
        assert_eq!(load("no-demonstrations.toml"), expected);
    }

    #[test]
    fn bad_service_values_and_keys_without_units_are_named() {
        let refused = |text: &str| {
            let r: Result<RunConfig, _> = toml::from_str(text);
            match r {
                Err(e) => e.to_string(),
                Ok(cfg) => cfg.validate().unwrap_err().to_string(),
            }
        };
        assert!(refused("[service]\ncheckpoint_interval = 5\n").contains("checkpoint_interval"));
        assert!(refused("[service]\nsample_timeout_s = -1.0\n").contains("sample_timeout_s"));
        assert!(refused("[service]\nrun_id = \"a/b\"\n").contains("a/b"));
        assert!(
            refused("[service]\npublish_interval_opt_steps = 0\n")
                .contains("publish_interval_opt_steps")
        );
        assert!(refused("[service]\nsample_queries_in_flight = 0\n").contains("in_flight"));
        // Counts no run reaches, each refused by name.
        for (text, says) in [
            (
                "[service]\npublish_interval_opt_steps = 18446744073709551615\n",
                "publish_interval_opt_steps = 18446744073709551615: must be in 1 ..= 1000000",
            ),
            (
                "[train]\nfailed_goal_memory = 18446744073709551615\n",
                "failed_goal_memory = 18446744073709551615: must be at most 1000000",
            ),
            (
                "[service]\neval_max_targets = 0\n",
                "eval_max_targets = 0: must be in 1 ..=",
            ),
            (
                "[service]\neval_max_env_steps = 10001\n",
                "eval_max_env_steps = 10001",
            ),
            (
                "[service]\neval_share = 0\n",
                "eval_share = 0: must be a share in (0, 1]",
            ),
        ] {
            assert!(refused(text).contains(says), "{text}: {}", refused(text));
        }
        assert!(
            refused("[train]\ndemonstration_share = 1.5\n").contains("demonstration_share = 1.5")
        );
        assert!(
            refused("[train]\ndrawn_goal_demonstrations = 2\n")
                .contains("drawn_goal_demonstrations = 2")
        );
        assert!(
            refused("[train]\nrandom_goal_share = -0.1\n").contains("random_goal_share = -0.1")
        );
        assert!(
            refused("[train]\nrandom_action_share = 1.5\n").contains("random_action_share = 1.5")
        );
        assert!(refused("[train]\nrandom_action_share = nan\n").contains("share in [0, 1]"));
        assert!(
            refused("[train]\ndemonstration_takeover_steps = 201\n[sim]\nmax_env_steps = 200\n")
                .contains("demonstration_takeover_steps = 201")
        );
        assert!(
            refused("[train]\nfailed_goal_share = 0.5\n")
                .contains("failed_goal_share = 0.5: needs train.random_goal_share")
        );
        assert!(
            refused("[train]\nrandom_goal_share = 1.0\nfailed_goal_share = 1.2\n")
                .contains("failed_goal_share = 1.2")
        );
        assert!(
            refused(
                "[train]\nrandom_goal_share = 1.0\nfailed_goal_share = 0.5\n\
                 failed_goal_memory = 0\n"
            )
            .contains("failed_goal_memory = 0")
        );
        assert!(
            refused("[train]\nfailed_goal_radius_m = -0.1\n")
                .contains("failed_goal_radius_m = -0.1")
        );
        assert!(
            refused("[train]\ndemonstration_share = 0.5\ncollision_takeover_steps = 201\n[sim]\nmax_env_steps = 200\n")
                .contains("collision_takeover_steps = 201")
        );
        assert!(
            refused("[train]\ncollision_takeover_steps = 10\n")
                .contains("collision_takeover_steps = 10: needs a demonstrator")
        );
        // A config written before the shares had their names reads as it did.
        let older: RunConfig = toml::from_str(
            "[train]\ngait_episodes = 0.25\nrandom_goal_episodes = 0.5\nfailed_goal_episodes = 0.1\n",
        )
        .unwrap();
        assert_eq!(
            (
                older.train.demonstration_share,
                older.train.random_goal_share,
                older.train.failed_goal_share
            ),
            (0.25, 0.5, 0.1)
        );
        let parsed = |text: &str| {
            toml::from_str::<RunConfig>(text)
                .unwrap()
                .train
                .demonstrator
        };
        assert_eq!(parsed(""), Demonstrator::Gait);
        assert_eq!(
            parsed("[train]\ndemonstrator = \"planned\"\n"),
            Demonstrator::Planned
        );
        let e = refused("[train]\ndemonstrator = \"random\"\n");
        assert!(e.contains("random") && e.contains("planned"), "{e}");
        assert!(refused("[learner]\nnetwork_input = \"euler\"\n").contains("euler"));
        assert!(refused("[learner]\nreward_scale = 0\n").contains("reward_scale"));
    }
}
