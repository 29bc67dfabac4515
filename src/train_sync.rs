//! `lalb train --sync`: the paper's Algorithm 1 step by step on one thread, from the same core
//! pieces as the service (simulator, replay buffer, learner): env step, one optimiser step per
//! env step once the buffer allows it, relabelling after each episode. Deterministic for a seed.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
use lalb_learner::{Learner, LearnerConfig};
use lalb_proto::{ACTION_DIM, Batch, Episode, Outcome, Policy};
use lalb_replay::{ReplayBuffer, ReplayConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Args)]
pub struct TrainArgs {
    /// Run Algorithm 1 synchronously on one thread (the only mode built so far).
    #[arg(long)]
    sync: bool,
    /// Run config (TOML with optional [train], [sim], [replay] and [learner] sections; the
    /// documented defaults are configs/*.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Episodes to run (overrides [train] episodes).
    #[arg(long)]
    episodes: Option<u64>,
    /// Run directory: the resolved config and a metrics CSV with one row per episode.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Environment: a built-in layout or a layout file.
    #[arg(long, default_value = "train")]
    env: String,
}

/// `[train]`: the loop's own settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Episodes to run (the paper: 40,000).
    pub episodes: u64,
    /// Seed of the actor's exploration noise and of the reset seeds.
    pub seed: u64,
    /// The policy the actor runs is refreshed from the learner every this many optimiser steps
    /// (and at every episode start).
    pub policy_refresh_opt_steps: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            episodes: 40_000,
            seed: 0,
            policy_refresh_opt_steps: 1,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub train: TrainConfig,
    pub sim: SimConfig,
    pub replay: ReplayConfig,
    pub learner: LearnerConfig,
}

fn load(path: Option<&Path>) -> Result<RunConfig> {
    let Some(path) = path else {
        return Ok(RunConfig::default());
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading config {}", path.display()))?;
    let cfg: RunConfig =
        toml::from_str(&text).with_context(|| format!("config {}", path.display()))?;
    cfg.sim.validate()?;
    cfg.replay.validate()?;
    cfg.learner.validate()?;
    if cfg.train.policy_refresh_opt_steps == 0 {
        bail!("train.policy_refresh_opt_steps = 0: must be at least 1 optimiser step");
    }
    Ok(cfg)
}

/// One CSV row per episode: the learning curve (Figure 8) and what produced it.
const CSV_HEADER: &str =
    "episode,env_steps,return,length,outcome,policy_version,opt_steps,replay_transitions";

pub fn run(args: TrainArgs) -> Result<()> {
    if !args.sync {
        bail!(
            "lalb train without --sync (the Zenoh service in one process) is not built yet; \
             run lalb train --sync"
        );
    }
    let mut cfg = load(args.config.as_deref())?;
    if let Some(n) = args.episodes {
        cfg.train.episodes = n;
    }
    let layout = EnvLayout::load(&args.env)?;
    let mut csv = match &args.out {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating run directory {}", dir.display()))?;
            std::fs::write(dir.join("config.toml"), toml::to_string(&cfg)?)?;
            let mut f = std::fs::File::create(dir.join("metrics.csv"))?;
            writeln!(f, "{CSV_HEADER}")?;
            Some(f)
        }
        None => None,
    };

    let mut sim = Sim::new(cfg.sim.clone(), layout.clone())?;
    let mut replay = ReplayBuffer::new(cfg.replay, cfg.sim.reward)?;
    let mut learner = Learner::new(cfg.learner.clone())?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.train.seed);
    let batch_size = cfg.learner.batch_size;
    let td3_noise = cfg.learner.td3.exploration_noise;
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
        let mut e = Episode {
            run_id: "sync".into(),
            actor_id: 0,
            episode_id,
            policy_version: if warm_up { 0 } else { policy_version },
            env_id: layout.name.clone(),
            goal,
            obs: obs.to_vec(),
            actions: Vec::new(),
            goal_free_rewards: Vec::new(),
            flags: Vec::new(),
            outcome: Outcome::Truncated,
        };
        let mut episode_return = 0.0;
        loop {
            // Algorithm 1, line 7: random actions during the warm-up, then the policy.
            let action: [f32; ACTION_DIM] = match (&mut policy, warm_up) {
                (Some(p), false) => {
                    let mut noise = [0.0; ACTION_DIM];
                    lalb_learner::fill_standard_normals(&mut rng, &mut noise);
                    p.explore(&obs, &noise, td3_noise)
                }
                _ => std::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
            };
            let s = sim.step(&action)?;
            env_steps += 1;
            episode_return += s.reward;
            e.actions.extend_from_slice(&action);
            e.goal_free_rewards.push(s.goal_free_reward);
            e.flags.push(s.flags);
            e.obs.extend_from_slice(&s.obs);
            obs = s.obs;
            // Lines 12–15: one optimiser step per env step once sampling is allowed.
            if !warm_up && replay.len() > batch_size {
                replay.sample_into(batch_size, &mut batch)?;
                learner.update(&batch)?;
                if learner.opt_steps() - refreshed_at >= cfg.train.policy_refresh_opt_steps {
                    policy_version += 1;
                    policy = Some(Policy::new(learner.export_policy("sync", policy_version))?);
                    refreshed_at = learner.opt_steps();
                }
            }
            if s.terminal || s.truncated {
                e.outcome = if s.reached {
                    Outcome::Reached
                } else if s.flags.out_of_bounds {
                    Outcome::OutOfBounds
                } else {
                    Outcome::Truncated
                };
                break;
            }
        }
        // Lines 18–41: store the episode with its look-ahead and look-back relabels.
        let length = e.steps();
        let outcome = e.outcome;
        replay.ingest(&e)?;
        if policy.is_none() && !warm_up {
            policy_version += 1;
            policy = Some(Policy::new(learner.export_policy("sync", policy_version))?);
        }
        successes.push_back(outcome == Outcome::Reached);
        if successes.len() > 100 {
            successes.pop_front();
        }
        let name = match outcome {
            Outcome::Reached => "reached",
            Outcome::OutOfBounds => "out_of_bounds",
            Outcome::Truncated => "truncated",
        };
        if let Some(f) = &mut csv {
            writeln!(
                f,
                "{episode_id},{env_steps},{episode_return},{length},{name},{},{},{}",
                e.policy_version,
                learner.opt_steps(),
                replay.len()
            )?;
        }
        let rate = successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64;
        eprintln!(
            "episode {episode_id}: return {episode_return:.0}, {length} steps, {name}; \
             {env_steps} env steps, {} optimiser steps, success {:.0} % over the last {}, {:.0} env steps/s",
            learner.opt_steps(),
            rate * 100.0,
            successes.len(),
            env_steps as f64 / start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
