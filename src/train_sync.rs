//! `lalb train --sync`: the paper's Algorithm 1 step by step on one thread, from the same core
//! pieces as the service (simulator, replay buffer, learner): env step, one optimiser step per
//! env step once the buffer allows it, relabelling after each episode. Deterministic for a seed.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use lalb_actor::episode::{EpisodeMeta, EpisodeRecorder, explore_action};
use lalb_actor::sim::{EnvLayout, Sim};
use lalb_learner::Learner;
use lalb_proto::{Batch, Outcome, Policy};
use lalb_replay::ReplayBuffer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::RunConfig;
use crate::run_dir::{EpisodeRow, RunDir};

/// Runs `cfg.train.episodes` episodes of Algorithm 1 on `layout`, writing the run directory
/// `out` if given.
pub fn run(cfg: &RunConfig, layout: &EnvLayout, out: Option<&Path>) -> Result<()> {
    if cfg.train.env_steps > 0 {
        anyhow::bail!(
            "train.env_steps = {}: --sync runs a budget of episodes only (--episodes)",
            cfg.train.env_steps
        );
    }
    if cfg.train.gait_episodes > 0.0 {
        anyhow::bail!(
            "train.gait_episodes = {}: demonstrations run in the actors of lalb train, not in --sync",
            cfg.train.gait_episodes
        );
    }
    if cfg.train.random_goal_episodes > 0.0 {
        anyhow::bail!(
            "train.random_goal_episodes = {}: random training goals are drawn by the actors of lalb train, not in --sync",
            cfg.train.random_goal_episodes
        );
    }
    if cfg.replay.rate_limiter != lalb_replay::config::RateLimiterConfig::default() {
        anyhow::bail!(
            "replay.rate_limiter = {:?}: --sync takes one optimiser step per env step once warmed up (Algorithm 1), so the service's rate limiter does not apply; leave [replay.rate_limiter] out",
            cfg.replay.rate_limiter
        );
    }
    if cfg.train.episodes == 0 {
        anyhow::bail!("--episodes 0 (train.episodes): nothing to run; nothing was written");
    }
    let mut run_dir = out
        .map(|dir| RunDir::open(dir, cfg, layout, false))
        .transpose()?;
    let mut sim = Sim::new(cfg.sim.clone(), layout.clone())?;
    let mut replay = ReplayBuffer::new(cfg.replay, cfg.sim.reward)?;
    let mut learner = Learner::new(cfg.learner.clone())?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.train.seed);
    let batch_size = cfg.learner.batch_size;
    let td3_noise = cfg.learner.td3.exploration_noise;
    let random_action_share = cfg.train.random_action_share;
    let mut batch = Batch::with_capacity(batch_size);
    let mut policy: Option<Policy> = None;
    let mut policy_version = 0;
    let mut refreshed_at = 0;
    let (mut env_steps, mut successes) = (0u64, std::collections::VecDeque::new());
    let start = Instant::now();

    for episode_id in 0..cfg.train.episodes {
        let warm_up = episode_id < cfg.replay.warmup_episodes;
        let goal = layout.target;
        let mut obs = sim.reset(goal, rng.random())?;
        let meta = EpisodeMeta {
            run_id: "sync".into(),
            actor_id: 0,
            incarnation: 0,
            episode_id,
            policy_version: if warm_up { 0 } else { policy_version },
            demonstration: false,
            env_id: layout.name.clone(),
            env_digest: layout.digest(),
            sim_digest: cfg.sim.digest(),
        };
        let mut recorder = EpisodeRecorder::new(meta, goal, &obs);
        loop {
            // Algorithm 1, line 7: random actions during the warm-up, then the policy.
            let acting = policy.as_mut().filter(|_| !warm_up);
            let action =
                explore_action(acting, &obs, &mut rng, td3_noise, random_action_share).action;
            let s = sim.step(&action)?;
            env_steps += 1;
            obs = s.obs;
            let over = recorder.record(&action, &s);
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
        let episode_return = recorder.episode_return();
        let e = recorder.finish();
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
                demonstration: false,
            })?;
        }
        let rate = successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64;
        eprintln!(
            "episode {episode_id}: return {episode_return:.0}, {} steps, {}; \
             {env_steps} env steps, {} optimiser steps, success {:.0} % over the last {}, {:.0} env steps/s",
            e.steps(),
            e.outcome.name(),
            learner.opt_steps(),
            rate * 100.0,
            successes.len(),
            env_steps as f64 / start.elapsed().as_secs_f64()
        );
    }
    if let Some(dir) = &run_dir {
        learner.save_checkpoint(&RunDir::checkpoint_path(&dir.dir))?;
    }
    Ok(())
}
