//! The paper's Algorithm 1 step by step on one thread, from the same core pieces as the service
//! (the actors' episode runner, the replay buffer, the learner): env step, one optimiser step per
//! env step once the buffer allows it, relabelling after each episode. Every `[train]` option the
//! actors take applies. Deterministic for a seed.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use lalb_actor::sim::EnvLayout;
use lalb_actor::training::{EpisodeIdentity, EpisodeRunner, FinishedEpisode};
use lalb_learner::Learner;
use lalb_proto::{Batch, Outcome, Policy};
use lalb_replay::ReplayBuffer;
use lalb_replay::config::RateLimiterConfig;
use lalb_run::{EpisodeRow, RunConfig, RunDir};

use crate::TrainError;

/// One finished episode of a synchronous run, as its caller shows it.
#[derive(Clone, Copy, Debug)]
pub struct SyncEpisode {
    pub episode: u64,
    pub episode_return: f64,
    pub steps: usize,
    pub outcome: Outcome,
    /// Env steps and optimiser steps so far.
    pub env_steps: u64,
    pub opt_steps: u64,
    /// Share of the last `recent` episodes that reached their goal.
    pub success_rate: f64,
    pub recent: usize,
    pub env_steps_per_s: f64,
}

/// Runs `cfg.train.episodes` episodes of Algorithm 1 on `layout` (fewer if `cfg.train.env_steps`
/// runs out first: the episode in progress then is dropped, as the actors drop theirs), writing
/// the run directory `out` if given and telling `on_episode` of each episode.
pub fn run(
    cfg: &RunConfig,
    layout: &EnvLayout,
    out: Option<&Path>,
    on_episode: &mut dyn FnMut(&SyncEpisode),
) -> Result<(), TrainError> {
    if cfg.replay.rate_limiter != RateLimiterConfig::default() {
        return Err(TrainError::Sync(format!(
            "replay.rate_limiter = {:?}: --sync takes one optimiser step per env step once warmed up (Algorithm 1), so the service's rate limiter does not apply; leave [replay.rate_limiter] out",
            cfg.replay.rate_limiter
        )));
    }
    if cfg.train.episodes == 0 {
        return Err(TrainError::Sync(
            "--episodes 0 (train.episodes): nothing to run; nothing was written".into(),
        ));
    }
    let mut run_dir = out
        .map(|dir| RunDir::open(dir, cfg, layout, false))
        .transpose()?;
    let mut runner = EpisodeRunner::new(
        cfg.train.clone(),
        cfg.sim.clone(),
        layout.clone(),
        cfg.learner.td3.exploration_noise,
        cfg.train.seed,
        EpisodeIdentity {
            run_id: "sync".into(),
            actor_id: 0,
            incarnation: 0,
        },
    )?;
    let mut replay = ReplayBuffer::new(cfg.replay_config(), cfg.sim.reward)?;
    let mut learner = Learner::new(cfg.learner.clone())?;
    let batch_size = cfg.learner.batch_size;
    let mut batch = Batch::with_capacity(batch_size);
    let mut policy: Option<Policy> = None;
    let mut policy_version = 0;
    let mut refreshed_at = 0;
    let (mut env_steps, mut successes) = (0u64, VecDeque::new());
    let budget = cfg.train.env_steps;
    let start = Instant::now();

    'episodes: for episode_id in 0..cfg.train.episodes {
        let warm_up = episode_id < cfg.replay.warmup_episodes;
        let version = if warm_up { 0 } else { policy_version };
        let mut ep = runner.begin(episode_id, version, policy.is_some() && !warm_up)?;
        loop {
            if budget > 0 && env_steps >= budget {
                break 'episodes;
            }
            // Algorithm 1, line 7: random actions during the warm-up, then the policy.
            let acting = policy.as_mut().filter(|_| !warm_up);
            let over = runner.step(&mut ep, acting)?.over;
            env_steps += 1;
            // Lines 12–15: one optimiser step per env step once sampling is allowed.
            if !warm_up && replay.len() > batch_size {
                replay.sample_into(batch_size, &mut batch)?;
                learner.update(&batch)?;
                if learner.opt_steps() - refreshed_at >= cfg.train.policy_refresh_opt_steps {
                    policy_version = learner.opt_steps();
                    policy = Some(Policy::new(learner.export_policy("sync", policy_version))?);
                    refreshed_at = learner.opt_steps();
                }
            }
            if over {
                break;
            }
        }
        // Lines 18–41: store the episode with its look-ahead and look-back relabels.
        let FinishedEpisode {
            episode: e,
            episode_return,
            ..
        } = runner.finish(ep);
        replay.ingest(&e)?;
        if policy.is_none() && !warm_up {
            policy_version = learner.opt_steps();
            policy = Some(Policy::new(learner.export_policy("sync", policy_version))?);
        }
        successes.push_back(e.outcome == Outcome::Reached);
        if successes.len() > 100 {
            successes.pop_front();
        }
        if let Some(dir) = &mut run_dir {
            dir.write_row(&EpisodeRow {
                episode: episode_id,
                actor: 0,
                env_steps,
                episode_return,
                length: e.steps(),
                outcome: e.outcome.name(),
                policy_version: e.policy_version,
                opt_steps: learner.opt_steps(),
                replay_transitions: replay.len() as u64,
                wall_s: start.elapsed().as_secs_f64(),
                demonstration: e.demonstration,
            })?;
        }
        on_episode(&SyncEpisode {
            episode: episode_id,
            episode_return,
            steps: e.steps(),
            outcome: e.outcome,
            env_steps,
            opt_steps: learner.opt_steps(),
            success_rate: successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64,
            recent: successes.len(),
            env_steps_per_s: env_steps as f64 / start.elapsed().as_secs_f64(),
        });
    }
    if let Some(dir) = &run_dir {
        learner.save_checkpoint(&RunDir::checkpoint_path(&dir.dir))?;
    }
    Ok(())
}
