//! Training episodes without I/O: which goal an episode aims at, whether the demonstrator
//! drives it or takes over from the policy, random actions, and the memory of failed goals.
//! The actor role and `lalb train --sync` run their episodes through [`EpisodeRunner`], so
//! both accept every `[train]` option and draw from their generator in the same order.

use lalb_proto::{Episode, Goal, Obs, Outcome, Policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::controller::{Controller, Demonstrator};
use crate::episode::{EpisodeMeta, EpisodeRecorder, explore_action};
use crate::failed_goals::{FailedGoals, GoalSource};
use crate::sim::env::NoRoomForTargets;
use crate::sim::{EnvLayout, Sim, SimConfig, SimError, TargetSampler};

/// `[train]`: the budget, the seed of the actors, and how their training episodes are chosen
/// and driven (the run config's section; the actor crate owns it because the actors read it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Episodes to run over all actors (the paper: 40,000).
    pub episodes: u64,
    /// A budget in env steps over all actors, demonstrations included: the run stops once they
    /// have simulated this many (the episodes in progress are dropped). 0: no budget but
    /// `episodes`. `lalb experiment` budgets its runs this way.
    pub env_steps: u64,
    /// Seed of the actors' reset seeds and exploration noise (actor i, resumed at episode e,
    /// draws from a stream of this seed, i and e).
    pub seed: u64,
    /// `--sync` only: the policy the actor runs is refreshed from the learner every this many
    /// optimiser steps (and at every episode start).
    pub policy_refresh_opt_steps: u64,
    /// Share of the actors' training episodes driven by a hand-written demonstrator
    /// (`demonstrator`) toward a target drawn uniformly over the arena, instead of by the
    /// policy: demonstrations in the replay buffer, relabelled like any episode, for an
    /// exploration the paper's random warm-up does not give this robot. 0 (the default) is the
    /// paper's method. Read under its older name, `gait_episodes`, too.
    #[serde(alias = "gait_episodes")]
    pub demonstration_share: f64,
    /// What drives the demonstrations: `"planned"`, the gait along a route planned round the
    /// obstacles (`actor::controller::PlannedGait`, 99.2 % of 1000 random targets;
    /// `configs/demonstrations.toml`), or `"gait"`, the gait steered by a local potential field
    /// (78.4 %), which stalls in front of block 0. `"gait"` is the default, so a run directory
    /// whose config.toml has no such key resumes with the demonstrator it started with.
    pub demonstrator: Demonstrator,
    /// Share of the demonstrations aimed at a target drawn uniformly over the arena; the
    /// others aim at the layout's training target, the paper's single goal. 1 (the default):
    /// all drawn, as in `configs/demonstrations.toml`. Below 1, with
    /// `random_goal_share = 0`, the buffer's original goals are mostly the training target,
    /// as in the paper's runs, where look-back's goals from other episodes are the only variety
    /// besides look-ahead's (docs/results/README.md).
    pub drawn_goal_demonstrations: f64,
    /// Share of the training episodes that are not demonstrations (the random warm-up's
    /// included) aimed at a target drawn uniformly over the arena
    /// (`TargetSampler`, the test sets' distribution) instead of the layout's training target.
    /// 0 (the default) is the paper's single training target, from which HER's relabelling
    /// alone must generalise. Read under its older name, `random_goal_episodes`, too.
    #[serde(alias = "random_goal_episodes")]
    pub random_goal_share: f64,
    /// Each demonstration starts with the policy (the warm-up's random actions before it has
    /// one) driving toward the demonstration's target for a number of env steps drawn uniformly
    /// from 0 to this; the demonstrator then takes over from wherever the policy led, and only
    /// its actions are demonstrations (`Episode::demonstration_from`). The demonstrations then
    /// show how to recover from the states the policy itself reaches, such as pushing against a
    /// block, which demonstrations from the reset rarely visit: DAgger's remedy (Ross et al.
    /// 2011) for a cloned policy's drift, with the demonstrator acting instead of labelling.
    /// 0 (the default): every demonstration from the reset. At most `sim.max_env_steps`.
    pub demonstration_takeover_steps: u32,
    /// Share of the drawn goals (those of the demonstrations and of the `random_goal_share`)
    /// taken within `failed_goal_radius_m` of a goal the actor's policy recently failed to
    /// reach in its own drawn-goal episode, instead of uniformly over the arena, once it holds
    /// one (`actor::failed_goals`). The failures of the greedy policy cluster in one patch
    /// behind block 0 and by the arena's edges (docs/results/README.md), which a uniform draw
    /// visits as often as the open floor it already masters; aimed there, the demonstrations
    /// show the way round and the policy practises it. A goal is forgotten when the policy
    /// reaches it again. 0 (the default): every drawn goal uniform. Read under its older name,
    /// `failed_goal_episodes`, too.
    #[serde(alias = "failed_goal_episodes")]
    pub failed_goal_share: f64,
    /// Failed goals each actor thread holds (the oldest forgotten first). 100: at the late
    /// failure rate of a `configs/demonstrations.toml` run (7 % of its policy episodes), about
    /// the last 3,000 policy episodes'.
    pub failed_goal_memory: usize,
    /// Radius in metres of the disc round a remembered failure from which a goal is drawn
    /// (points the target rules refuse are redrawn). 0.3: twice the success radius, a spread
    /// that keeps the patch's neighbourhood in play without leaving it.
    pub failed_goal_radius_m: f32,
    /// When a policy episode (not the warm-up's random actions) has touched a stone or a block
    /// for this many env steps in a row, the demonstrator takes over for the rest of it, and
    /// its steps from there are demonstrations (`Episode::demonstration_from`), cloned like
    /// any: an intervention where the policy is stuck, after HG-DAgger (Kelly et al. 2019),
    /// the expert stepping in when the novice is in trouble. Most misses of the 2000 test
    /// targets by a policy trained with demonstrations press against stones 1, 3 or 4 for
    /// hundreds of env steps (R6 every step; docs/results/README.md), a state demonstrations
    /// from the reset never visit. 0 (the default): never. At most `sim.max_env_steps`.
    pub collision_takeover_steps: u32,
    /// Share of the env steps the policy drives in training (not the demonstrator's, not an
    /// evaluation's) at which the actor takes an action drawn uniformly from [-1, 1] per leg
    /// instead of the policy's exploring one: DDPG + HER's random actions (Andrychowicz et al.
    /// 2017; 0.3 in Plappert et al. 2018's multi-goal runs), for TD3, whose Gaussian noise
    /// about a deterministic action explores this robot little (docs/results/README.md). It
    /// lives here, not in `[learner.td3]`, because it is the actors' choice and the learner's
    /// config is part of every checkpoint. Applies to SAC too. 0 (the default): the paper's
    /// exploration, every policy step the policy's.
    pub random_action_share: f64,
    /// The environment the actors train in: a built-in layout (`"train"`, the paper's
    /// training environment; `"planks"`) or a layout file. `lalb train --env` and
    /// `lalb actor --env` set it, and a run directory's config.toml keeps it, so a resumed run
    /// goes on where it started (one written before this key resumes in `"train"`).
    /// Evaluations name their own environment (`lalb eval --env`).
    pub env: String,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            episodes: 40_000,
            env_steps: 0,
            seed: 0,
            policy_refresh_opt_steps: 1,
            demonstration_share: 0.0,
            demonstrator: Demonstrator::default(),
            drawn_goal_demonstrations: 1.0,
            random_goal_share: 0.0,
            demonstration_takeover_steps: 0,
            failed_goal_share: 0.0,
            failed_goal_memory: 100,
            failed_goal_radius_m: 0.3,
            collision_takeover_steps: 0,
            random_action_share: 0.0,
            env: "train".to_owned(),
        }
    }
}

/// A `[train]` value that cannot be used, named as it is written in a run config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("train.{field} = {value}: {reason}")]
pub struct TrainConfigError {
    pub field: &'static str,
    pub value: String,
    pub reason: String,
}

impl TrainConfig {
    /// Checks every field against itself and the episodes' step limit `max_env_steps`; the
    /// error names the first bad one.
    pub fn validate(&self, max_env_steps: u32) -> Result<(), TrainConfigError> {
        let bad = |field, value: &dyn std::fmt::Display, reason: String| {
            Err(TrainConfigError {
                field,
                value: value.to_string(),
                reason,
            })
        };
        for (field, share) in [
            ("demonstration_share", self.demonstration_share),
            ("drawn_goal_demonstrations", self.drawn_goal_demonstrations),
            ("random_goal_share", self.random_goal_share),
            ("failed_goal_share", self.failed_goal_share),
            ("random_action_share", self.random_action_share),
        ] {
            if !(0.0..=1.0).contains(&share) {
                return bad(field, &share, "must be a share in [0, 1]".into());
            }
        }
        if self.env.trim().is_empty() {
            return bad(
                "env",
                &"\"\"",
                "name a built-in layout (train, planks) or a layout file".into(),
            );
        }
        let stuck = self.collision_takeover_steps;
        if stuck > max_env_steps {
            return bad(
                "collision_takeover_steps",
                &stuck,
                format!(
                    "must be at most sim.max_env_steps = {max_env_steps}, or no episode could \
                     be taken over"
                ),
            );
        }
        if stuck > 0 && self.demonstration_share == 0.0 {
            return bad(
                "collision_takeover_steps",
                &stuck,
                "needs a demonstrator, train.demonstration_share > 0 (its demonstrations are what \
                 the learner clones)"
                    .into(),
            );
        }
        let takeover = self.demonstration_takeover_steps;
        if takeover > max_env_steps {
            return bad(
                "demonstration_takeover_steps",
                &takeover,
                format!(
                    "must be at most sim.max_env_steps = {max_env_steps}, or the demonstrator \
                     would never drive"
                ),
            );
        }
        if self.failed_goal_memory > 1_000_000 {
            return bad(
                "failed_goal_memory",
                &self.failed_goal_memory,
                "must be at most 1000000 goals per actor thread (the memory is reserved at \
                 start)"
                    .into(),
            );
        }
        if self.failed_goal_share > 0.0 {
            if self.random_goal_share == 0.0 {
                return bad(
                    "failed_goal_share",
                    &self.failed_goal_share,
                    "needs train.random_goal_share > 0, the policy episodes whose failures \
                     it remembers"
                        .into(),
                );
            }
            if self.failed_goal_memory == 0 {
                return bad(
                    "failed_goal_memory",
                    &0,
                    format!(
                        "must hold at least 1 goal when train.failed_goal_share = {}",
                        self.failed_goal_share
                    ),
                );
            }
        }
        let radius = self.failed_goal_radius_m;
        if !(radius.is_finite() && radius >= 0.0) {
            return bad(
                "failed_goal_radius_m",
                &radius,
                "must be a distance of 0 m or more".into(),
            );
        }
        if self.policy_refresh_opt_steps == 0 {
            return bad(
                "policy_refresh_opt_steps",
                &0,
                "must be at least 1 optimiser step".into(),
            );
        }
        Ok(())
    }
}

/// Why a training episode could not go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("drawing a training target: {0}")]
    Target(#[from] NoRoomForTargets),
}

/// What every episode of one runner is labelled with (the rest of [`EpisodeMeta`]).
#[derive(Clone, Debug)]
pub struct EpisodeIdentity {
    pub run_id: String,
    pub actor_id: u32,
    /// Which start of the actor process (`Episode::incarnation`).
    pub incarnation: u64,
}

/// Runs training episodes one env step at a time on its own simulator: no network, no
/// clock, no metrics. The caller chooses the policy at each env step and does what it wants
/// between them (the actor role checks for shutdown; `--sync` takes an optimiser step).
pub struct EpisodeRunner {
    train: TrainConfig,
    td3_noise_std: f32,
    identity: EpisodeIdentity,
    env_digest: String,
    sim_digest: String,
    sim: Sim,
    rng: ChaCha8Rng,
    sampler: TargetSampler,
    target: Goal,
    demonstrator: Controller,
    failed_goals: FailedGoals,
}

/// An episode in progress, from [`EpisodeRunner::begin`] to [`EpisodeRunner::finish`].
pub struct TrainingEpisode {
    recorder: EpisodeRecorder,
    obs: Obs,
    goal: Goal,
    source: GoalSource,
    /// The demonstrator drives from env step `takeover` on.
    demo: bool,
    takeover: usize,
    /// A policy episode toward a drawn goal (whose failures are remembered).
    random_goal: bool,
    /// A policy was there at the start (not the warm-up's random actions).
    had_policy: bool,
    /// The policy's env steps in a row touching an obstacle, and whether the demonstrator has
    /// taken over for that (`train.collision_takeover_steps`).
    colliding: u32,
    rescued: bool,
}

impl TrainingEpisode {
    /// The goal was drawn near a goal the policy recently failed to reach.
    pub fn near_failure(&self) -> bool {
        matches!(self.source, GoalSource::Failure(_))
    }
}

/// What one env step did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepReport {
    /// The episode ended with this env step.
    pub over: bool,
    /// A uniformly random action replaced the policy's (`train.random_action_share`).
    pub random_action: bool,
    /// The demonstrator took over from the policy, stuck against an obstacle.
    pub rescued: bool,
}

/// A finished training episode.
pub struct FinishedEpisode {
    pub episode: Episode,
    pub episode_return: f64,
}

impl EpisodeRunner {
    /// A runner of `train`'s episodes on `layout`, drawing everything from `seed`.
    pub fn new(
        train: TrainConfig,
        sim: SimConfig,
        layout: EnvLayout,
        td3_noise_std: f32,
        seed: u64,
        identity: EpisodeIdentity,
    ) -> Result<Self, TrainingError> {
        let sim_digest = sim.digest();
        let env_digest = layout.digest();
        let sampler = TargetSampler::new(&layout);
        let target = layout.target;
        let demonstrator = train.demonstrator.controller();
        let failed_goals = FailedGoals::new(train.failed_goal_memory, train.failed_goal_radius_m);
        Ok(Self {
            td3_noise_std,
            identity,
            env_digest,
            sim_digest,
            sim: Sim::new(sim, layout)?,
            rng: ChaCha8Rng::seed_from_u64(seed),
            sampler,
            target,
            demonstrator,
            failed_goals,
            train,
        })
    }

    /// Failed goals held now (`train.failed_goal_memory` at most).
    pub fn failed_goals_held(&self) -> usize {
        self.failed_goals.len()
    }

    /// Chooses episode `episode_id`'s goal and driver and resets the simulator.
    /// `policy_version` is what the episode records if a policy drives it; `has_policy` says
    /// whether one will (otherwise the warm-up's random actions do).
    pub fn begin(
        &mut self,
        episode_id: u64,
        policy_version: u64,
        has_policy: bool,
    ) -> Result<TrainingEpisode, TrainingError> {
        let t = &self.train;
        let rng = &mut self.rng;
        // A demonstration: the demonstrator toward a target anywhere in the arena, or toward
        // the training target for a share of them. (No draw at a share of 1, nor at shares of
        // 0 below: a run without the option keeps its random stream.)
        let demo = t.demonstration_share > 0.0 && rng.random::<f64>() < t.demonstration_share;
        let drawn_demo = demo
            && (t.drawn_goal_demonstrations >= 1.0
                || rng.random::<f64>() < t.drawn_goal_demonstrations);
        // A share of the other episodes (warm-up included) toward a target anywhere.
        let random_goal =
            !demo && t.random_goal_share > 0.0 && rng.random::<f64>() < t.random_goal_share;
        // Near a remembered failure for a share of the drawn goals.
        let near_failure = (drawn_demo || random_goal)
            && t.failed_goal_share > 0.0
            && rng.random::<f64>() < t.failed_goal_share;
        let (goal, source) = match near_failure
            .then(|| self.failed_goals.draw(&self.sampler, rng))
            .flatten()
        {
            Some((goal, failed)) => (goal, GoalSource::Failure(failed)),
            None if drawn_demo || random_goal => (self.sampler.sample(rng)?, GoalSource::Uniform),
            None => (self.target, GoalSource::Uniform),
        };
        // The env step at which the demonstrator takes over from the policy (0: it drives
        // from the reset).
        let takeover = if demo && t.demonstration_takeover_steps > 0 {
            rng.random_range(0..=t.demonstration_takeover_steps) as usize
        } else {
            0
        };
        let obs = self.sim.reset(goal, rng.random())?;
        let from_reset = demo && takeover == 0;
        let meta = EpisodeMeta {
            run_id: self.identity.run_id.clone(),
            actor_id: self.identity.actor_id,
            incarnation: self.identity.incarnation,
            episode_id,
            // 0: the actions were not the policy's (warm-up or demonstration).
            policy_version: if from_reset { 0 } else { policy_version },
            demonstration: from_reset,
            env_id: self.sim.layout().name.clone(),
            env_digest: self.env_digest.clone(),
            sim_digest: self.sim_digest.clone(),
        };
        Ok(TrainingEpisode {
            recorder: EpisodeRecorder::new(meta, goal, &obs),
            obs,
            goal,
            source,
            demo,
            takeover,
            random_goal,
            had_policy: has_policy,
            colliding: 0,
            rescued: false,
        })
    }

    /// One env step of `ep`: the demonstrator's action where it drives, otherwise `policy`'s
    /// exploring action (uniform without one).
    pub fn step(
        &mut self,
        ep: &mut TrainingEpisode,
        policy: Option<&mut Policy>,
    ) -> Result<StepReport, TrainingError> {
        let steps = ep.recorder.steps();
        let demonstrating = (ep.demo && steps >= ep.takeover) || ep.rescued;
        if demonstrating && ep.takeover > 0 && steps == ep.takeover {
            self.demonstrator.take_over();
            ep.recorder.demonstrate_from_here();
        }
        let with_policy = policy.is_some();
        let (action, random_action) = if demonstrating {
            // The goal of this episode: the simulator's since the reset.
            (self.demonstrator.act(&self.sim), false)
        } else {
            let explored = explore_action(
                policy,
                &ep.obs,
                &mut self.rng,
                self.td3_noise_std,
                self.train.random_action_share,
            );
            (explored.action, explored.replaced_policy)
        };
        let step = self.sim.step(&action)?;
        ep.obs = step.obs;
        let collision = step.flags.collision;
        let mut report = StepReport {
            over: ep.recorder.record(&action, &step),
            random_action,
            rescued: false,
        };
        let watch = self.train.collision_takeover_steps;
        if !report.over && !ep.demo && !ep.rescued && with_policy && watch > 0 {
            ep.colliding = if collision { ep.colliding + 1 } else { 0 };
            if ep.colliding >= watch {
                // Stuck against a stone or a block: the demonstrator drives from here, and
                // only its steps are demonstrations.
                ep.rescued = true;
                self.demonstrator.take_over();
                ep.recorder.demonstrate_from_here();
                report.rescued = true;
            }
        }
        Ok(report)
    }

    /// The finished episode; the policy's own drawn-goal episodes (not the warm-up's random
    /// actions, not the demonstrator's) tell where it fails.
    pub fn finish(&mut self, ep: TrainingEpisode) -> FinishedEpisode {
        let episode_return = ep.recorder.episode_return();
        let episode = ep.recorder.finish();
        if ep.random_goal && ep.had_policy && self.train.failed_goal_share > 0.0 {
            // Reached by the demonstrator after a takeover is not the policy's.
            let reached = episode.outcome == Outcome::Reached && !ep.rescued;
            self.failed_goals.record(ep.source, ep.goal, reached);
        }
        FinishedEpisode {
            episode,
            episode_return,
        }
    }
}
