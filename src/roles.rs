//! `lalb actor`, `lalb replay`, `lalb learner`: one role per process, over Zenoh. Each serves
//! Prometheus metrics and stops cleanly on SIGTERM or Ctrl-C with exit code 0: the actor drops
//! an unfinished episode, the learner checkpoints, the replay server snapshots.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::service::{self as actor, ActorMetrics};
use lalb_actor::sim::EnvLayout;
use lalb_learner::service::{self as learner, LearnerMetrics};
use lalb_proto::PolicyVerifier;
use lalb_replay::service::{self as replay, ReplayMetrics};

use crate::net::{self, ZenohArgs};
use lalb_net::policy_signature::CaVerifier;
use lalb_net::process::{RoleProcess, serve_role};
use lalb_net::security::{self, NetRole};
use lalb_run::RunConfig;
use lalb_run::RunDir;

/// What every role takes.
#[derive(Args, Clone, Debug)]
pub struct CommonArgs {
    /// Run config (the same file as `lalb train --config`; every process of a run should use
    /// the same one).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Serve Prometheus metrics at http://ADDR/metrics (port 0: any free port).
    #[arg(long)]
    metrics: Option<String>,
}

#[derive(Args)]
pub struct ActorArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// This actor's id, unique in the run, or `auto`: the replay server hands out the lowest
    /// free one (for copies of one command line, as `docker compose up --scale actor=N`).
    /// [default: 0, or the id a per-actor credential (`actor-N`) is bound to]
    #[arg(long, value_parser = parse_actor_id)]
    id: Option<ActorId>,
    /// Stop after this many episodes (default: until SIGTERM).
    #[arg(long)]
    episodes: Option<u64>,
    /// Environment: a built-in layout or a layout file (overrides [train] env, whose default
    /// is `train`).
    #[arg(long)]
    env: Option<String>,
}

/// `lalb actor --id`: a number, or one the replay server hands out.
#[derive(Clone, Copy, Debug)]
enum ActorId {
    Fixed(u32),
    Auto,
}

fn parse_actor_id(value: &str) -> Result<ActorId, String> {
    if value == "auto" {
        return Ok(ActorId::Auto);
    }
    value.parse().map(ActorId::Fixed).map_err(|_| {
        format!(
            "{value:?} is neither an actor id (0 to {}) nor auto",
            u32::MAX
        )
    })
}

#[derive(Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Directory for the replay snapshot (replay.snapshot); none: memory only.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Restore the snapshot in --run-dir at start, if there is one.
    #[arg(long, requires = "run_dir")]
    resume: bool,
    /// The environment the run trains in, as its actors' `--env` (overrides [train] env):
    /// episodes of another layout are refused.
    #[arg(long)]
    env: Option<String>,
}

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Directory for checkpoints (checkpoints/learner.ckpt); none: no checkpoints.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Load the checkpoint in --run-dir at start, if there is one.
    #[arg(long, requires = "run_dir")]
    resume: bool,
    /// Stop after this many optimiser steps in all.
    #[arg(long)]
    max_opt_steps: Option<u64>,
}

/// Runs `role` as this process (`lalb_net::process::serve_role`) with the loaded `cfg`.
fn serve<F, Fut, T>(common: &CommonArgs, net_role: NetRole, cfg: RunConfig, role: F) -> Result<()>
where
    F: FnOnce(RoleProcess, RunConfig) -> Fut,
    Fut: std::future::Future<Output = Result<T>>,
    T: std::fmt::Debug,
{
    net::init_logging();
    let (options, run) = (common.zenoh.options(), cfg.service.run_id.clone());
    serve_role(&options, net_role, &run, common.metrics.as_deref(), |p| {
        role(p, cfg)
    })
}

pub fn run_actor(args: ActorArgs) -> Result<()> {
    if args.episodes == Some(0) {
        bail!("--episodes 0: nothing to run (leave it out to run until SIGTERM)");
    }
    let mut cfg = RunConfig::load(args.common.config.as_deref())?;
    if let Some(env) = &args.env {
        cfg.train.env = env.clone();
    }
    let layout = EnvLayout::load(&cfg.train.env)?;
    // A per-actor credential is the id: the router lets it deliver as that id only.
    let bound = match &args.common.zenoh.credentials {
        Some(dir) => {
            security::Credential::load(dir, NetRole::Actor)?
                .info
                .actor_id
        }
        None => None,
    };
    if let (Some(ActorId::Fixed(id)), Some(bound)) = (args.id, bound)
        && id != bound
    {
        bail!(
            "--id {id}: the credential actor-{bound} may act as actor {bound} only; give --id {bound} or --id auto"
        );
    }
    serve(&args.common, NetRole::Actor, cfg, |p, cfg| async move {
        let metrics = ActorMetrics::register(&p.registry)?;
        let policy_verifier = match p.exposure.credential() {
            Some(c) => Some(Arc::new(CaVerifier::load(c)?) as Arc<dyn PolicyVerifier>),
            None => None,
        };
        let id = match (args.id.unwrap_or(ActorId::Fixed(0)), bound) {
            (_, Some(bound)) => bound,
            (ActorId::Fixed(id), None) => id,
            (ActorId::Auto, None) => {
                let patience = args.common.zenoh.connect_timeout_s.unwrap_or(10.0);
                let run = &cfg.service.run_id;
                let id = actor::claim_actor_id(
                    &p.session,
                    run,
                    Duration::from_secs_f64(patience),
                    &p.shutdown,
                )
                .await?;
                tracing::info!(id, "actor id from the replay server");
                id
            }
        };
        // Each start of an actor process draws a fresh stream: it cannot know where an
        // earlier process of the same id stopped.
        let seed = cfg.train.seed ^ (u64::from(id) << 32) ^ u64::from(std::process::id());
        let config = actor::ActorServiceConfig {
            policy_verifier,
            ..cfg.actor_service(id, &layout, seed, 0, args.episodes)
        };
        Ok(actor::run(p.session, config, metrics, p.shutdown).await?)
    })
}

pub fn run_replay(args: ReplayArgs) -> Result<()> {
    if let Some(dir) = &args.run_dir {
        RunDir::check_role_dir(
            dir,
            &RunDir::snapshot_path(dir),
            "replay snapshot",
            args.resume,
        )?;
    }
    let mut cfg = RunConfig::load(args.common.config.as_deref())?;
    if let Some(env) = &args.env {
        cfg.train.env = env.clone();
    }
    let layout = EnvLayout::load(&cfg.train.env)?;
    serve(&args.common, NetRole::Replay, cfg, |p, cfg| async move {
        let metrics = ReplayMetrics::register(&p.registry)?;
        if let Some(dir) = &args.run_dir {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("--run-dir {}: creating it", dir.display()))?;
        }
        let snapshot = args.run_dir.as_deref().map(RunDir::snapshot_path);
        let config = cfg.replay_service(&layout, snapshot, args.resume);
        Ok(replay::run(p.session, config, metrics, p.shutdown).await?)
    })
}

pub fn run_learner(args: LearnerArgs) -> Result<()> {
    if args.max_opt_steps == Some(0) {
        bail!("--max-opt-steps 0: nothing to run (leave it out to run until SIGTERM)");
    }
    let cfg = RunConfig::load(args.common.config.as_deref())?;
    if let Some(dir) = &args.run_dir {
        RunDir::check_role_dir(
            dir,
            &RunDir::checkpoint_path(dir),
            "learner checkpoint",
            args.resume,
        )?;
        if args.resume {
            // The checkpoint's networks must be the config's, as for `lalb train --resume`.
            let config = match &args.common.config {
                Some(path) => path.display().to_string(),
                None => "the default config".to_owned(),
            };
            let overridden = RunDir::check_resumed_learner(dir, &cfg.learner, &config)?;
            if !overridden.is_empty() {
                eprintln!(
                    "lalb learner: the resumed learner keeps its checkpoint's settings: {overridden}"
                );
            }
        }
    }
    serve(&args.common, NetRole::Learner, cfg, |p, cfg| async move {
        let metrics = LearnerMetrics::register(&p.registry)?;
        if let Some(dir) = &args.run_dir {
            let checkpoints = dir.join("checkpoints");
            std::fs::create_dir_all(&checkpoints)
                .with_context(|| format!("--run-dir {}: creating it", checkpoints.display()))?;
        }
        let checkpoint = args.run_dir.as_deref().map(RunDir::checkpoint_path);
        let config = learner::LearnerServiceConfig {
            policy_signer: lalb_net::policy_signature::signer(&p.exposure)?,
            ..cfg.learner_service(checkpoint, args.resume, args.max_opt_steps)
        };
        Ok(learner::run(p.session, config, metrics, p.shutdown).await?)
    })
}
