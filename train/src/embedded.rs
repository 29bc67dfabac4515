//! Every role in one process over one Zenoh session, no router, no set-up: the README's main
//! job. The replay server and the learner start first; the actors follow once both have
//! declared their liveliness tokens; a recorder writes every stored episode into the metrics
//! CSV. The run stops at its budget, on the caller's signal, or when a role fails, and then
//! stops the rest in order: actors, learner (checkpoint), replay server (snapshot).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use lalb_actor::service::{self as actor, ActorMetrics};
use lalb_actor::sim::EnvLayout;
use lalb_learner::service::{self as learner, LearnerMetrics};
use lalb_proto::Outcome;
use lalb_proto::keys::{self, Role};
use lalb_replay::service::{self as replay, Delivery, ReplayMetrics, ReplayServiceConfig, Verdict};
use lalb_run::{EpisodeRow, Progress, RunConfig, RunDir, RunReport};
use prometheus::Registry;
use tokio_util::sync::CancellationToken;

use crate::TrainError;

/// How long the embedded replay server and learner may take to declare themselves.
const ROLE_START_TIMEOUT: Duration = Duration::from_secs(30);

/// How often [`Observer::tick`] is called.
pub const TICK: Duration = Duration::from_secs(1);

/// Where the run is on the network besides its own process: Zenoh endpoints to listen on, so
/// that `lalb eval --cluster` or more actors reach it, and the credential they must present.
#[derive(Clone, Debug, Default)]
pub struct Listen {
    pub endpoints: Vec<String>,
    /// The replay credential made by `lalb certs`: the run is then the router of mutual-TLS
    /// clients under the run's access control.
    pub credentials: Option<PathBuf>,
    /// Accept anyone who reaches the endpoints, without credentials.
    pub insecure: bool,
}

/// An embedded run: its config and layout, checked by the caller, and where it lives.
pub struct Embedded {
    pub cfg: RunConfig,
    pub layout: EnvLayout,
    /// The run directory, if any.
    pub out: Option<PathBuf>,
    /// Continue the run in `out`: its checkpoint, snapshot and CSV are read, checked and kept.
    pub resume: bool,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    pub metrics: Option<String>,
    pub listen: Listen,
}

/// What the run has done so far, once every [`TICK`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Tick {
    pub elapsed_s: f64,
    /// Counted in this process, from its start.
    pub episodes: u64,
    pub env_steps: u64,
    pub updates: u64,
    /// Over the last 100 episodes.
    pub success_rate: f64,
    /// The learner's share of time inside updates.
    pub learner_busy: f64,
    pub transitions: u64,
}

/// How the run starts: what it counts toward and what a resumed run had done before.
#[derive(Clone, Debug)]
pub struct Started {
    pub actors: usize,
    /// Episodes left to run (`None`: no episode limit).
    pub episodes_left: Option<u64>,
    /// The run's budgets in all (0: none) and what it had done before this process.
    pub episodes_budget: u64,
    pub env_steps_budget: u64,
    pub done: Progress,
}

/// What the caller hears while the run goes. Called from the run's tasks, so it must be shared.
pub trait Observer: Send + Sync {
    /// A one-off message worth a line: a file a resume did not find, the metrics address, why
    /// nothing is run.
    fn notice(&self, text: &str);
    /// The actors are about to start.
    fn started(&self, start: &Started);
    /// Every [`TICK`] until the run stops.
    fn tick(&self, tick: &Tick);
    /// The run has stopped, its roles with it.
    fn stopped(&self) {}
}

/// The run's report, as written to `report.json`.
#[derive(Debug)]
pub struct Trained {
    pub report: RunReport,
    pub json: String,
}

/// A seed for actor `actor` starting at episode `first_episode`: distinct streams for each
/// actor and each resumption, all from the run's seed (SplitMix64 finaliser).
pub fn actor_seed(seed: u64, actor: u32, first_episode: u64) -> u64 {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    mix(seed ^ mix(u64::from(actor) + 1) ^ mix(first_episode.wrapping_add(0x9e37_79b9)))
}

impl Embedded {
    /// Runs until the budget, `signal`, or a role's failure. `None`: the run had its budget
    /// already, and nothing was run or written.
    pub async fn run(
        self,
        signal: CancellationToken,
        observer: Arc<dyn Observer>,
    ) -> Result<Option<Trained>, TrainError> {
        let Embedded {
            cfg,
            layout,
            out,
            resume,
            metrics,
            listen,
        } = self;
        // The metrics address and the Zenoh endpoints first: a bad one is refused before the run
        // directory is touched.
        let registry = Registry::new();
        let actor_metrics = ActorMetrics::register(&registry)?;
        let learner_metrics = LearnerMetrics::register(&registry)?;
        let replay_metrics = ReplayMetrics::register(&registry)?;
        lalb_net::security::register(&registry)?;
        // The metrics server stops with the run, or earlier on the signal.
        let metrics_stop = signal.child_token();
        let _metrics_stop_on_return = metrics_stop.clone().drop_guard();
        if let Some(addr) = &metrics {
            let bound =
                lalb_net::process::serve_metrics(addr, registry.clone(), metrics_stop.clone())
                    .await?;
            observer.notice(&format!("metrics at http://{bound}/metrics"));
        }
        let (session, exposure) = lalb_net::open_local_session(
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
            policy_signer: lalb_net::policy_signature::signer(&exposure)?,
            ..cfg.learner_service(dir_of(RunDir::checkpoint_path), resume, None)
        };
        // Every file a resume reads is read whole and checked before any in the directory is
        // written: a refused resume leaves the run as it was.
        let buffer = replay::open(&replay_config).map_err(TrainError::Replay)?;
        let learner = learner::open(&learner_config).map_err(TrainError::Learner)?;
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
                        observer.notice(&format!(
                            "no {what} in {} ({} is missing): {then}",
                            dir.display(),
                            path.display()
                        ));
                    }
                }
                let restored = buffer.counters().episodes;
                let moved = RunDir::set_aside_unrestored(dir, restored)?;
                if moved > 0 {
                    observer.notice(&format!(
                        "the replay snapshot holds {restored} episodes; the {moved} recorded after it (a run stopped between snapshots) were lost with their transitions, so their rows are moved to {} and they run again",
                        RunDir::unrestored_path(dir).display()
                    ));
                }
                Progress::read(dir)?
            }
            _ => Progress::default(),
        };
        let remaining = cfg.train.episodes.saturating_sub(done.episodes);
        let budget = cfg.train.env_steps;
        if remaining == 0 || (budget > 0 && done.env_steps >= budget) {
            observer.notice(&format!(
                "the run has {} of its {} episodes and {} env steps (budget {}) already; nothing to do (raise --episodes or --env-steps to go on)",
                done.episodes,
                cfg.train.episodes,
                done.env_steps,
                if budget == 0 {
                    "none".to_owned()
                } else {
                    budget.to_string()
                }
            ));
            return Ok(None);
        }
        let mut run_dir = out
            .as_deref()
            .map(|dir| RunDir::open(dir, &cfg, &layout, resume))
            .transpose()?;
        let n_actors = cfg.service.actor_threads(cfg.learner.threads);
        // The signal stops the actors first; the rest follows in order below. A return on an
        // error stops every role.
        let actors_tx = signal.child_token();
        let actors_rx = actors_tx.clone();
        let learner_tx = CancellationToken::new();
        let learner_rx = learner_tx.clone();
        let replay_tx = CancellationToken::new();
        let replay_rx = replay_tx.clone();
        let _stop_on_return = [&actors_tx, &learner_tx, &replay_tx].map(|t| t.clone().drop_guard());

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
                    .map_err(|source| TrainError::Liveliness {
                        key: key.to_string(),
                        source,
                    })?;
                if replies.recv_async().await.is_ok() {
                    break;
                }
                if replay_task.is_finished() || learner_task.is_finished() {
                    break;
                }
                if Instant::now() >= deadline {
                    return Err(TrainError::NotAlive {
                        role: role.as_str(),
                        key: key.to_string(),
                        seconds: ROLE_START_TIMEOUT.as_secs(),
                    });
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
                    stop_all.cancel();
                }
                result
            }));
        }
        // `lalb experiment` runs to an env-step budget with `--episodes u64::MAX`.
        let unlimited = cfg.train.episodes == u64::MAX;
        observer.started(&Started {
            actors: n_actors,
            episodes_left: (!unlimited).then_some(remaining),
            episodes_budget: if unlimited { 0 } else { cfg.train.episodes },
            env_steps_budget: budget,
            done: done.clone(),
        });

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
                move || -> Result<(Option<RunDir>, VecDeque<bool>), TrainError> {
                    let mut recent = VecDeque::new();
                    loop {
                        let e = match episodes_rx.recv_timeout(Duration::from_millis(100)) {
                            Ok(d) if d.verdict == Verdict::Stored => d.episode,
                            Ok(_) => continue,
                            Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Acquire) => {
                                continue;
                            }
                            Err(_) => break,
                        };
                        env_steps += e.steps() as u64;
                        // The env-step budget stops the actors as the episode budget does, counted
                        // on stored episodes, so a stopped run has its budget on record and a
                        // resumed one always makes progress; the episodes in progress are dropped.
                        if budget > 0 && env_steps >= budget {
                            stop_actors.cancel();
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

        let ticks = {
            let (am, lm, rm) = (
                actor_metrics.clone(),
                learner_metrics.clone(),
                replay_metrics.clone(),
            );
            let observer = observer.clone();
            tokio::spawn(async move {
                loop {
                    tokio::time::sleep(TICK).await;
                    let (busy, wall) = lm.busy();
                    observer.tick(&Tick {
                        elapsed_s: start.elapsed().as_secs_f64(),
                        episodes: Outcome::ALL
                            .iter()
                            .map(|o| am.episodes.with_label_values(&[o.name()]).get())
                            .sum(),
                        env_steps: am.env_steps.get(),
                        updates: lm.updates.get(),
                        success_rate: am.success_rate.get(),
                        learner_busy: busy / wall.max(1e-9),
                        transitions: rm.transitions.get() as u64,
                    });
                }
            })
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
                actors_tx.cancel();
                (&mut actors_joined).await?
            }
            r = &mut replay_task => {
                replay_done = Some(r?);
                actors_tx.cancel();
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
        let stopped_by = if signal.is_cancelled() {
            "signal"
        } else if learner_done.is_some() || replay_done.is_some() || actor_error.is_some() {
            "error"
        } else {
            "budget"
        };
        learner_tx.cancel();
        let learner_report = match learner_done {
            Some(r) => r,
            None => learner_task.await?,
        };
        replay_tx.cancel();
        let replay_report = match replay_done {
            Some(r) => r,
            None => replay_task.await?,
        };
        ticks.abort();
        observer.stopped();
        session.close().await.map_err(TrainError::Close)?;
        stop_recorder.store(true, Ordering::Release);
        let (_, recent) = recorder
            .join()
            .map_err(|_| TrainError::RecorderPanicked)??;
        metrics_stop.cancel();
        if let Some(e) = actor_error {
            return Err(TrainError::Actor(e));
        }
        let learner_report = learner_report.map_err(TrainError::Learner)?;
        let replay_report = replay_report.map_err(TrainError::Replay)?;
        let wall_s = start.elapsed().as_secs_f64();
        let env_steps: u64 = reports.iter().map(|r| r.env_steps).sum();
        let report = RunReport {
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
        let json = report.write(out.as_deref())?;
        Ok(Some(Trained { report, json }))
    }
}
