//! `lalb train`: every role in one process over one Zenoh session, no router, no set-up — the
//! README's main job. `--sync` runs the paper's Algorithm 1 on one thread instead
//! (`train_sync.rs`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::service::{self as actor, ActorMetrics};
use lalb_actor::sim::EnvLayout;
use lalb_learner::service::{self as learner, LearnerMetrics};
use lalb_proto::keys::{self, Role};
use lalb_proto::{Outcome, Shutdown};
use lalb_replay::service::{self as replay, Delivery, ReplayMetrics, ReplayServiceConfig, Verdict};
use prometheus::Registry;

use crate::net;
use lalb_run::RunConfig;
use lalb_run::{EpisodeRow, Progress, RunDir};

/// How long the embedded replay server and learner may take to declare themselves.
const ROLE_START_TIMEOUT: Duration = Duration::from_secs(30);

#[derive(Args)]
pub struct TrainArgs {
    /// Run the paper's Algorithm 1 synchronously on one thread (deterministic for a seed):
    /// no actor threads, metrics endpoint or Zenoh, so those flags are refused with it.
    #[arg(long, conflicts_with_all = ["resume", "actors", "metrics", "listen", "credentials", "insecure"])]
    sync: bool,
    /// Run config (TOML with optional [train], [service], [sim], [replay] and [learner]
    /// sections; the documented defaults are configs/*.toml).
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Episodes to run in all (overrides [train] episodes; with --resume, the new total).
    #[arg(long)]
    episodes: Option<u64>,
    /// Env steps to run in all (overrides [train] env_steps; with --resume, the new total).
    #[arg(long)]
    env_steps: Option<u64>,
    /// One seed for the actors, the learner and the replay server (overrides [train] seed,
    /// [learner] seed and [replay] seed; a resumed run keeps its own).
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Run directory: resolved config, metrics CSV, checkpoint, replay snapshot, report, the
    /// layout's fingerprint (env-digest).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the stopped run in this directory, with its config.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Environment: a built-in layout or a layout file (overrides [train] env, whose default
    /// is `train`; a resumed run keeps its own, and a different one is refused).
    #[arg(long)]
    env: Option<String>,
    /// Actor threads (overrides [service] actors).
    #[arg(long)]
    actors: Option<usize>,
    /// Serve Prometheus metrics at http://ADDR/metrics, e.g. 127.0.0.1:9464.
    #[arg(long)]
    metrics: Option<String>,
    /// Also accept Zenoh peers and clients on this endpoint, e.g. tcp/127.0.0.1:7447, so that
    /// `lalb eval --cluster --connect` reaches the run's actors (repeatable; default: none, the
    /// roles talk through local routing only).
    #[arg(long)]
    listen: Vec<String>,
    /// With --listen: the replay credential made by `lalb certs` (e.g. certs/replay); the run
    /// is then the router of mutual-TLS clients under the run's access control.
    #[arg(long, requires = "listen")]
    credentials: Option<PathBuf>,
    /// With --listen: accept anyone who reaches the endpoint, without credentials.
    #[arg(long, requires = "listen", conflicts_with = "credentials")]
    insecure: bool,
}

/// Where `lalb train` is on the network: `--listen` and its credential.
pub struct Listen {
    endpoints: Vec<String>,
    credentials: Option<PathBuf>,
    insecure: bool,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let (mut cfg, out, resume) = match &args.resume {
        Some(dir) => (
            RunDir::load_config(dir).context("--resume")?,
            Some(dir.clone()),
            true,
        ),
        None => {
            if let Some(dir) = &args.out {
                RunDir::refuse_existing_run(dir)?;
            }
            (
                RunConfig::load(args.config.as_deref())?,
                args.out.clone(),
                false,
            )
        }
    };
    // A run directory written before `[train] env` does not know where it trained: --env
    // says it, as it did then.
    let recorded = match &args.resume {
        Some(dir) => RunDir::records_env(dir)?,
        None => true,
    };
    match (&args.env, &args.resume) {
        (Some(env), Some(dir)) if recorded && *env != cfg.train.env => bail!(
            "--env {env}: the run in {} trains in `{}` (its config.toml's [train] env); a \
             resumed run keeps its environment",
            dir.display(),
            cfg.train.env
        ),
        (Some(env), _) => cfg.train.env = env.clone(),
        (None, Some(dir)) if !recorded => eprintln!(
            "lalb train: {} records no [train] env (written before the key): resuming in \
             `train`; give --env NAME if the run trained elsewhere",
            RunDir::config_path(dir).display()
        ),
        (None, _) => {}
    }
    if let Some(n) = args.episodes {
        cfg.train.episodes = n;
    }
    if let Some(n) = args.env_steps {
        cfg.train.env_steps = n;
    }
    if let Some(seed) = args.seed {
        cfg.set_seed(seed);
    }
    if let Some(n) = args.actors {
        cfg.service.actors = n;
        cfg.service.validate()?;
    }
    if let Some(dir) = &args.resume {
        crate::roles::check_resumed_learner(dir, &cfg.learner, "config.toml", "lalb train")?;
    }
    let warmup = cfg.replay.warmup_episodes;
    if warmup >= cfg.train.episodes {
        eprintln!(
            "lalb train: replay.warmup_episodes = {warmup} is not below the run's {} episodes: the run ends in the warm-up, with random actions and no optimiser step",
            cfg.train.episodes
        );
    }
    let layout = EnvLayout::load(&cfg.train.env).with_context(|| match &args.env {
        Some(env) => format!("--env {env}"),
        None => format!("train.env = {:?}", cfg.train.env),
    })?;
    if let Some(dir) = &args.resume {
        RunDir::check_env_digest(dir, &layout, &cfg.train.env)?;
    }
    if args.sync {
        return crate::train_sync::run(&cfg, &layout, out.as_deref());
    }
    net::init_logging();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(embedded(
        cfg,
        layout,
        out,
        resume,
        args.metrics,
        Listen {
            endpoints: args.listen,
            credentials: args.credentials,
            insecure: args.insecure,
        },
    ))
}

/// A seed for actor `actor` starting at episode `first_episode`: distinct streams for each
/// actor and each resumption, all from the run's seed (SplitMix64 finaliser).
fn actor_seed(seed: u64, actor: u32, first_episode: u64) -> u64 {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    mix(seed ^ mix(u64::from(actor) + 1) ^ mix(first_episode.wrapping_add(0x9e37_79b9)))
}

async fn embedded(
    cfg: RunConfig,
    layout: EnvLayout,
    out: Option<PathBuf>,
    resume: bool,
    metrics_addr: Option<String>,
    listen: Listen,
) -> Result<()> {
    // The metrics address and the Zenoh endpoints first: a bad one is refused before the run
    // directory is touched.
    let registry = Registry::new();
    let actor_metrics = ActorMetrics::register(&registry)?;
    let learner_metrics = LearnerMetrics::register(&registry)?;
    let replay_metrics = ReplayMetrics::register(&registry)?;
    lalb_net::security::register(&registry)?;
    let (signal_tx, signal_rx) = net::shutdown_on_signals();
    if let Some(addr) = &metrics_addr {
        let bound = net::serve_metrics(addr, registry.clone(), signal_rx.clone()).await?;
        eprintln!("metrics at http://{bound}/metrics");
    }
    let (session, exposure) = net::open_local_session(
        &listen.endpoints,
        listen.credentials.as_deref(),
        listen.insecure,
        &cfg.service.run_id,
    )
    .await?;
    // The recorder: every episode the replay server stores, into the CSV. Only those: with
    // --listen an actor of another config may deliver on the run's key, and its refused
    // episodes must not spend the budget.
    let (episodes_tx, episodes_rx) = std::sync::mpsc::channel::<Delivery>();
    let dir_of = |f: fn(&Path) -> PathBuf| out.as_deref().map(f);
    let replay_config = ReplayServiceConfig {
        tap: Some(episodes_tx),
        ..cfg.replay_service(&layout, dir_of(RunDir::snapshot_path), resume)
    };
    // Actors that connect from elsewhere take only policies the run's credential signed.
    let learner_config = learner::LearnerServiceConfig {
        policy_signer: crate::roles::signer(&exposure)?,
        ..cfg.learner_service(dir_of(RunDir::checkpoint_path), resume, None)
    };
    // Every file a resume reads is read whole and checked before any in the directory is
    // written: a refused resume leaves the run as it was.
    let buffer = replay::open(&replay_config)?;
    let learner = learner::open(&learner_config)?;
    let done = match (&out, resume) {
        (Some(dir), true) => {
            for (what, path, then) in [
                (
                    "learner checkpoint",
                    RunDir::checkpoint_path(dir),
                    "the learner starts afresh",
                ),
                (
                    "replay snapshot",
                    RunDir::snapshot_path(dir),
                    "the replay buffer starts empty",
                ),
            ] {
                if !path.exists() {
                    eprintln!(
                        "lalb train: no {what} in {} ({} is missing): {then}",
                        dir.display(),
                        path.display()
                    );
                }
            }
            let restored = buffer.counters().episodes;
            let moved = RunDir::set_aside_unrestored(dir, restored)?;
            if moved > 0 {
                eprintln!(
                    "lalb train: the replay snapshot holds {restored} episodes; the {moved} recorded after it (a run stopped between snapshots) were lost with their transitions, so their rows are moved to {} and they run again",
                    RunDir::unrestored_path(dir).display()
                );
            }
            Progress::read(dir)?
        }
        _ => Progress::default(),
    };
    let remaining = cfg.train.episodes.saturating_sub(done.episodes);
    let budget = cfg.train.env_steps;
    if remaining == 0 || (budget > 0 && done.env_steps >= budget) {
        eprintln!(
            "the run has {} of its {} episodes and {} env steps (budget {}) already; nothing to do (raise --episodes or --env-steps to go on)",
            done.episodes,
            cfg.train.episodes,
            done.env_steps,
            if budget == 0 {
                "none".to_owned()
            } else {
                budget.to_string()
            }
        );
        return Ok(());
    }
    let mut run_dir = out
        .as_deref()
        .map(|dir| RunDir::open(dir, &cfg, &layout, resume))
        .transpose()?;
    let n_actors = cfg.service.actor_threads(cfg.learner.threads);
    let (actors_tx, actors_rx) = Shutdown::new();
    let (learner_tx, learner_rx) = Shutdown::new();
    let (replay_tx, replay_rx) = Shutdown::new();

    let replay_task = tokio::spawn(replay::serve(
        session.clone(),
        replay_config,
        buffer,
        replay_metrics.clone(),
        replay_rx,
    ));
    let learner_task = tokio::spawn(learner::serve(
        session.clone(),
        learner_config,
        learner,
        learner_metrics.clone(),
        learner_rx,
    ));
    // The actors start once the replay server and the learner have declared their liveliness
    // tokens (after their queryables), so the first episodes and the late-joiner query find
    // them. A role that fails to start ends its task instead: the wait stops, and the error
    // comes out below.
    for role in [Role::Replay, Role::Learner] {
        let key = keys::all_alive(&cfg.service.run_id, role);
        let deadline = Instant::now() + ROLE_START_TIMEOUT;
        loop {
            let replies = session
                .liveliness()
                .get(&key)
                .timeout(Duration::from_millis(500))
                .await
                .map_err(|e| anyhow::anyhow!("liveliness query {key}: {}", net::zenoh_error(e)))?;
            if replies.recv_async().await.is_ok() {
                break;
            }
            if replay_task.is_finished() || learner_task.is_finished() {
                break;
            }
            if Instant::now() >= deadline {
                bail!(
                    "the {} role declared no liveliness token ({key}) within {} s of starting",
                    role.as_str(),
                    ROLE_START_TIMEOUT.as_secs()
                );
            }
        }
    }
    let mut actor_tasks = Vec::new();
    for i in 0..n_actors as u32 {
        let share =
            remaining / n_actors as u64 + u64::from((i as u64) < remaining % n_actors as u64);
        let first = done.per_actor.get(&i).copied().unwrap_or(0);
        // An actor that fails stops the others, so the run ends instead of going on short.
        let stop_all = actors_tx.clone();
        let actor_run = actor::run(
            session.clone(),
            cfg.actor_service(
                i,
                &layout,
                actor_seed(cfg.train.seed, i, first),
                first,
                Some(share),
            ),
            actor_metrics.clone(),
            actors_rx.clone(),
        );
        actor_tasks.push(tokio::spawn(async move {
            let result = actor_run.await;
            if result.is_err() {
                let _ = stop_all.send(true);
            }
            result
        }));
    }
    // `lalb experiment` runs to an env-step budget with `--episodes u64::MAX`.
    let unlimited = cfg.train.episodes == u64::MAX;
    let limits = match (unlimited, cfg.train.env_steps) {
        (true, 0) => "no episode or env-step limit".to_string(),
        (true, steps) => format!("until {steps} env steps in all"),
        (false, 0) => format!("{remaining} episodes to run"),
        (false, steps) => format!("{remaining} episodes to run or {steps} env steps in all"),
    };
    eprintln!(
        "lalb train: {n_actors} actor thread(s), {limits}{}",
        out.as_ref()
            .map(|d| format!(", run directory {}", d.display()))
            .unwrap_or_default()
    );

    // Signals stop the actors first; the rest follows in order below.
    let mut signal_wait = signal_rx.clone();
    let forward = {
        let actors_tx = actors_tx.clone();
        tokio::spawn(async move {
            signal_wait.wait().await;
            let _ = actors_tx.send(true);
        })
    };

    let start = Instant::now();
    let wall_before = done.wall_s;
    let reward = cfg.sim.reward;
    let stop_recorder = Arc::new(AtomicBool::new(false));
    let recorder = {
        let (lm, rm) = (learner_metrics.clone(), replay_metrics.clone());
        let mut episodes = done.episodes;
        let mut env_steps = done.env_steps;
        let stop = stop_recorder.clone();
        let stop_actors = actors_tx.clone();
        std::thread::spawn(
            move || -> Result<(Option<RunDir>, std::collections::VecDeque<bool>)> {
                let mut recent = std::collections::VecDeque::new();
                loop {
                    let e = match episodes_rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(d) if d.verdict == Verdict::Stored => d.episode,
                        Ok(_) => continue,
                        Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Acquire) => continue,
                        Err(_) => break,
                    };
                    env_steps += e.steps() as u64;
                    // The env-step budget stops the actors as the episode budget does, counted
                    // on stored episodes, so a stopped run has its budget on record and a
                    // resumed one always makes progress; the episodes in progress are dropped.
                    if budget > 0 && env_steps >= budget {
                        let _ = stop_actors.send(true);
                    }
                    if !e.demonstration {
                        if recent.len() == 100 {
                            recent.pop_front();
                        }
                        recent.push_back(e.outcome == Outcome::Reached);
                    }
                    if let Some(dir) = &mut run_dir {
                        dir.write_row(&EpisodeRow {
                            episode: episodes,
                            actor: e.actor_id,
                            env_steps,
                            episode_return: e.episode_return(&reward),
                            length: e.steps(),
                            outcome: e.outcome.name(),
                            policy_version: e.policy_version,
                            opt_steps: lm.updates.get(),
                            replay_transitions: rm.transitions.get() as u64,
                            wall_s: wall_before + start.elapsed().as_secs_f64(),
                            demonstration: e.demonstration,
                        })?;
                    }
                    episodes += 1;
                }
                Ok((run_dir.take(), recent))
            },
        )
    };

    let progress = {
        let (am, lm, rm) = (
            actor_metrics.clone(),
            learner_metrics.clone(),
            replay_metrics.clone(),
        );
        let every = Duration::from_secs_f64(cfg.service.progress_interval_s);
        // On a terminal a bar toward the budget, with its rate and time left; elsewhere (a
        // log file, a container) a line every `progress_interval_s`.
        let bar = if budget > 0 {
            crate::progress::bar(budget, done.env_steps, "env steps")
        } else if !unlimited {
            crate::progress::bar(cfg.train.episodes, done.episodes, "episodes")
        } else {
            indicatif::ProgressBar::hidden()
        };
        let (base_steps, base_episodes) = (done.env_steps, done.episodes);
        let shown = bar.clone();
        let task = tokio::spawn(async move {
            let (mut last_t, mut last_steps, mut last_updates) =
                (Instant::now(), am.env_steps.get(), lm.updates.get());
            loop {
                let drawn = !bar.is_hidden();
                tokio::time::sleep(if drawn { Duration::from_secs(1) } else { every }).await;
                let (steps, updates) = (am.env_steps.get(), lm.updates.get());
                let episodes = Outcome::ALL
                    .iter()
                    .map(|o| am.episodes.with_label_values(&[o.name()]).get())
                    .sum::<u64>();
                let (busy, wall) = lm.busy();
                let busy = 100.0 * busy / wall.max(1e-9);
                let success = am.success_rate.get() * 100.0;
                if drawn {
                    bar.set_position(if budget > 0 {
                        base_steps + steps
                    } else {
                        base_episodes + episodes
                    });
                    bar.set_message(format!(
                        "success {success:.0} % (last 100), {updates} updates, learner busy {busy:.0} %"
                    ));
                    continue;
                }
                let dt = last_t.elapsed().as_secs_f64();
                eprintln!(
                    "[{:>6.0} s] {episodes} episodes, {steps} env steps ({:.0}/s), success {success:.0} % (last 100), \
                     {updates} updates ({:.0}/s, learner busy {busy:.0} %), {} transitions",
                    start.elapsed().as_secs_f64(),
                    (steps - last_steps) as f64 / dt,
                    (updates - last_updates) as f64 / dt,
                    rm.transitions.get()
                );
                (last_t, last_steps, last_updates) = (Instant::now(), steps, updates);
            }
        });
        (task, shown)
    };

    // Wait for the actors' budget, a signal, or the learner or the replay server stopping
    // early (an error): then stop the rest in order.
    let mut actors_joined = tokio::spawn(async move {
        let mut results = Vec::new();
        for t in actor_tasks {
            results.push(t.await);
        }
        results
    });
    let (mut learner_task, mut replay_task) = (learner_task, replay_task);
    let (mut learner_done, mut replay_done) = (None, None);
    let joined = tokio::select! {
        joined = &mut actors_joined => joined?,
        l = &mut learner_task => {
            learner_done = Some(l?);
            let _ = actors_tx.send(true);
            (&mut actors_joined).await?
        }
        r = &mut replay_task => {
            replay_done = Some(r?);
            let _ = actors_tx.send(true);
            (&mut actors_joined).await?
        }
    };
    let mut actor_error = None;
    let mut reports = Vec::new();
    for result in joined {
        match result? {
            Ok(r) => reports.push(r),
            Err(e) => {
                actor_error.get_or_insert(e);
            }
        }
    }
    let stopped_by = if signal_rx.is_set() {
        "signal"
    } else if learner_done.is_some() || replay_done.is_some() || actor_error.is_some() {
        "error"
    } else {
        "budget"
    };
    forward.abort();
    let _ = learner_tx.send(true);
    let learner_report = match learner_done {
        Some(r) => r,
        None => learner_task.await?,
    };
    let _ = replay_tx.send(true);
    let replay_report = match replay_done {
        Some(r) => r,
        None => replay_task.await?,
    };
    progress.0.abort();
    progress.1.abandon();
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the session: {}", crate::net::zenoh_error(e)))?;
    stop_recorder.store(true, Ordering::Release);
    let (_, recent) = recorder
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder panicked"))??;
    let _ = signal_tx.send(true);
    if let Some(e) = actor_error {
        return Err(anyhow::Error::new(e).context("an actor failed"));
    }
    let learner_report = learner_report.context("the learner failed")?;
    let replay_report = replay_report.context("the replay server failed")?;
    let wall_s = start.elapsed().as_secs_f64();
    let env_steps: u64 = reports.iter().map(|r| r.env_steps).sum();
    let report = lalb_run::RunReport {
        stopped_by,
        episodes_budget: if unlimited { 0 } else { cfg.train.episodes },
        env_steps_budget: cfg.train.env_steps,
        actors: n_actors,
        episodes: done.episodes + reports.iter().map(|r| r.episodes).sum::<u64>(),
        env_steps: done.env_steps + env_steps,
        opt_steps: learner_report.opt_steps,
        wall_s: done.wall_s + wall_s,
        env_steps_per_s: env_steps as f64 / wall_s,
        updates_per_s: learner_report.updates_this_run as f64 / wall_s,
        learner_busy_ratio: learner_report.busy_seconds / learner_report.wall_seconds.max(1e-9),
        success_rate_last_100: recent.iter().filter(|&&r| r).count() as f64
            / recent.len().max(1) as f64,
        replay_transitions: replay_report.transitions,
        stored_original: replay_report.original,
        stored_look_ahead: replay_report.look_ahead,
        stored_look_back: replay_report.look_back,
        look_back_per_env_step: replay_report.look_back_per_env_step,
        failed_goal_episodes: reports.iter().map(|r| r.failed_goal_episodes).sum(),
        collision_takeovers: reports.iter().map(|r| r.collision_takeovers).sum(),
        random_actions: reports.iter().map(|r| r.random_actions).sum(),
        checkpoint: learner_report.checkpoint,
        replay_snapshot: replay_report.snapshot,
    };
    println!("{}", report.write(out.as_deref())?);
    Ok(())
}
