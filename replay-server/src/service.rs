//! The replay server role over Zenoh: take every actor's episodes (a query each, answered once
//! stored, a repeat stored once), store them with their look-ahead and look-back relabels,
//! answer minibatch sample queries (or say, from the rate limiter, how many env steps the
//! learner must wait for), hand out actor ids, and snapshot to disk.
//!
//! Three threads share the buffer behind one mutex: ingestion (about 1 ms an episode),
//! sampling (about 40 µs a minibatch) and snapshots (the lock is held only to freeze the
//! chunks; writing happens outside it). Nothing here runs on the async runtime.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lalb_proto::keys::{self, Role};
use lalb_proto::{
    Batch, DecodeError, Episode, RewardParams, SampleRequest, SampleWait, decode, encode,
};
use prometheus::{
    Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::actor_ids::ActorIds;
use crate::buffer::{IngestReport, ReplayBuffer, SampleError};
use crate::config::ReplayConfig;
use crate::limiter::Wait as LimiterWait;
use crate::store::TransitionKind;

/// What the replay server needs besides its Zenoh session.
#[derive(Clone, Debug)]
pub struct ReplayServiceConfig {
    /// Whose episodes the buffer takes: an episode of another run, layout or simulator
    /// settings is refused and counted by reason.
    pub run: RunEnv,
    pub replay: ReplayConfig,
    /// The reward the stored rewards are computed with (the simulator's).
    pub reward: RewardParams,
    /// Where snapshots go; `None` keeps the buffer in memory only.
    pub snapshot_path: Option<PathBuf>,
    /// Seconds between snapshots while running (0: only at shutdown).
    pub snapshot_interval_s: f64,
    /// Restore from `snapshot_path` at start if the file exists.
    pub resume: bool,
    /// Where to tell, in this process, what became of each episode delivered (`lalb train`'s
    /// CSV counts the stored ones; tests watch an actor's).
    pub tap: Option<std::sync::mpsc::Sender<Delivery>>,
}

/// One delivered episode and what the replay server did with it.
#[derive(Clone, Debug)]
pub struct Delivery {
    pub episode: Arc<Episode>,
    pub verdict: Verdict,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Stored,
    /// Stored before: a resend after a lost answer.
    Repeat,
    /// Refused, by the reason label of `lalb_replay_rejected_messages_total`.
    Refused(&'static str),
}

/// The replay server's Prometheus metrics.
pub struct ReplayMetrics {
    pub transitions: IntGauge,
    pub memory_bytes: IntGauge,
    pub episodes_stored: IntCounter,
    /// The same by the actor that ran them.
    pub episodes_stored_by_actor: IntCounterVec,
    pub env_steps_stored: IntCounter,
    pub relabels: IntCounterVec,
    pub look_back_hit_rate: Gauge,
    pub ingest_seconds: Histogram,
    pub sample_seconds: Histogram,
    pub samples: IntCounter,
    pub rate_limiter_waits: IntCounter,
    pub insert_waits: IntCounter,
    pub rejected: IntCounterVec,
    /// Deliveries of an episode stored before (answered as stored, not stored again).
    pub repeats: IntCounter,
    pub snapshots: IntCounter,
}

impl ReplayMetrics {
    pub fn register(registry: &Registry) -> prometheus::Result<Arc<Self>> {
        let seconds = |name: &str, help: &str| {
            Histogram::with_opts(HistogramOpts::new(name, help).buckets(vec![
                1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 5e-2,
            ]))
        };
        let m = Self {
            transitions: IntGauge::new(
                "lalb_replay_transitions",
                "Transitions held (original and relabelled)",
            )?,
            memory_bytes: IntGauge::new("lalb_replay_memory_bytes", "Bytes the buffer holds")?,
            episodes_stored: IntCounter::new(
                "lalb_replay_episodes_stored_total",
                "Episodes stored",
            )?,
            episodes_stored_by_actor: IntCounterVec::new(
                Opts::new(
                    "lalb_replay_actor_episodes_stored_total",
                    "Episodes stored, by the actor that ran them",
                ),
                &["actor"],
            )?,
            env_steps_stored: IntCounter::new(
                "lalb_replay_env_steps_stored_total",
                "Env steps of the stored episodes",
            )?,
            relabels: IntCounterVec::new(
                Opts::new(
                    "lalb_replay_transitions_stored_total",
                    "Transitions stored, by kind (original, look_ahead, look_back)",
                ),
                &["kind"],
            )?,
            look_back_hit_rate: Gauge::new(
                "lalb_replay_look_back_hits_per_step",
                "Look-back relabels per env step stored since the warm-up",
            )?,
            ingest_seconds: seconds(
                "lalb_replay_ingest_seconds",
                "Time to store one episode with its relabels",
            )?,
            sample_seconds: seconds(
                "lalb_replay_sample_seconds",
                "Time to answer a sample query (sampling and encoding)",
            )?,
            samples: IntCounter::new("lalb_replay_samples_total", "Minibatches served")?,
            rate_limiter_waits: IntCounter::new(
                "lalb_replay_rate_limiter_waits_total",
                "Sample queries answered with a wait",
            )?,
            insert_waits: IntCounter::new(
                "lalb_replay_insert_waits_total",
                "Actors told to wait before an episode (they are ahead of the learner)",
            )?,
            rejected: IntCounterVec::new(
                Opts::new(
                    "lalb_replay_rejected_messages_total",
                    "Messages dropped, by reason (version, malformed, invalid, run, env, sim, ...)",
                ),
                &["reason"],
            )?,
            repeats: IntCounter::new(
                "lalb_replay_episodes_repeated_total",
                "Deliveries of an episode stored before (a resend after a lost answer), not stored again",
            )?,
            snapshots: IntCounter::new("lalb_replay_snapshots_total", "Snapshots written")?,
        };
        registry.register(Box::new(m.transitions.clone()))?;
        registry.register(Box::new(m.memory_bytes.clone()))?;
        registry.register(Box::new(m.episodes_stored.clone()))?;
        registry.register(Box::new(m.episodes_stored_by_actor.clone()))?;
        registry.register(Box::new(m.env_steps_stored.clone()))?;
        registry.register(Box::new(m.relabels.clone()))?;
        registry.register(Box::new(m.look_back_hit_rate.clone()))?;
        registry.register(Box::new(m.ingest_seconds.clone()))?;
        registry.register(Box::new(m.sample_seconds.clone()))?;
        registry.register(Box::new(m.samples.clone()))?;
        registry.register(Box::new(m.rate_limiter_waits.clone()))?;
        registry.register(Box::new(m.insert_waits.clone()))?;
        registry.register(Box::new(m.rejected.clone()))?;
        registry.register(Box::new(m.repeats.clone()))?;
        registry.register(Box::new(m.snapshots.clone()))?;
        for kind in TransitionKind::ALL {
            m.relabels.with_label_values(&[kind.name()]);
        }
        for reason in DecodeError::REASONS
            .iter()
            .chain(&RunEnv::REFUSALS)
            .chain(&["sender"])
        {
            m.rejected.with_label_values(&[reason]);
        }
        Ok(Arc::new(m))
    }

    fn stored(&self, episode: &Episode, report: &IngestReport) {
        self.episodes_stored.inc();
        self.episodes_stored_by_actor
            .with_label_values(&[episode.actor_id.to_string()])
            .inc();
        self.env_steps_stored.inc_by(report.env_steps);
        for (kind, n) in [
            (TransitionKind::Original, report.original),
            (TransitionKind::LookAhead, report.look_ahead),
            (TransitionKind::LookBack, report.look_back),
        ] {
            self.relabels.with_label_values(&[kind.name()]).inc_by(n);
        }
    }

    /// The totals of a restored buffer carry on (as the learner's optimiser steps do), so a
    /// dashboard shows no reset at a restart; per-actor counts start at this process.
    fn restored(&self, buffer: &ReplayBuffer) {
        let c = buffer.counters();
        self.episodes_stored.inc_by(c.episodes);
        self.env_steps_stored.inc_by(c.env_steps);
        for (kind, n) in [
            (TransitionKind::Original, c.original),
            (TransitionKind::LookAhead, c.look_ahead),
            (TransitionKind::LookBack, c.look_back),
        ] {
            self.relabels.with_label_values(&[kind.name()]).inc_by(n);
        }
        self.buffer_changed(buffer);
    }

    fn buffer_changed(&self, buffer: &ReplayBuffer) {
        self.transitions.set(buffer.len() as i64);
        self.memory_bytes.set(buffer.memory_bytes() as i64);
        self.look_back_hit_rate
            .set(buffer.counters().look_back_hit_rate());
    }
}

/// What the replay server did, returned when it stops.
#[derive(Clone, Debug, Default)]
pub struct ReplayReport {
    pub episodes: u64,
    pub env_steps: u64,
    /// Transitions held at the end.
    pub transitions: u64,
    /// Transitions stored over the buffer's life (a restored snapshot's included), by kind:
    /// the episodes' own, look-ahead relabels and look-back relabels.
    pub original: u64,
    pub look_ahead: u64,
    pub look_back: u64,
    /// Look-back relabels per env step for which look-back was tried (the hit rate).
    pub look_back_per_env_step: f64,
    pub samples: u64,
    pub snapshot: Option<PathBuf>,
}

/// Logs a rejected message once per sender and reason, counting every one.
struct Rejections {
    logged: HashSet<(String, &'static str)>,
}

impl Rejections {
    fn reject(
        &mut self,
        metrics: &ReplayMetrics,
        sender: &str,
        reason: &'static str,
        detail: &str,
    ) {
        metrics.rejected.with_label_values(&[reason]).inc();
        // Bounded, so a flood of senders with made-up names cannot grow it without limit.
        if self.logged.len() < 4096 && self.logged.insert((sender.to_owned(), reason)) {
            tracing::warn!(
                sender,
                reason,
                "dropped a message on the episodes key: {detail}"
            );
        }
    }
}

/// Whose episodes the buffer takes: the run's, in its layout, under its simulator settings.
#[derive(Clone, Debug)]
pub struct RunEnv {
    pub run_id: String,
    /// The layout the run trains in, by name and fingerprint (`EnvLayout::digest`): an episode
    /// of another is refused (`lalb_replay_rejected_messages_total{reason="env"}`), so one
    /// actor started with another layout, or with an edited copy of the run's, cannot mix its
    /// episodes into the buffer.
    pub env_id: String,
    pub env_digest: String,
    /// The fingerprint of the run's robot, physics and reward settings (`SimConfig::digest`):
    /// an episode run under others is refused (`reason="sim"`), so one actor started with
    /// another config file cannot train the learner on another robot, or have its rewards
    /// relabelled under a reward it did not earn them by.
    pub sim_digest: String,
}

impl RunEnv {
    /// Every reason [`refusal`](Self::refusal) gives.
    pub const REFUSALS: [&'static str; 3] = ["run", "env", "sim"];

    /// Why `episode` is not the run's to store, as the rejection reason (`run`, `env`, `sim`)
    /// and a line naming both sides; `None` when it is.
    pub fn refusal(&self, episode: &Episode) -> Option<(&'static str, String)> {
        if episode.run_id != self.run_id {
            let detail = format!(
                "episode of run {:?}, this is {:?}",
                episode.run_id, self.run_id
            );
            return Some(("run", detail));
        }
        if (&episode.env_id, &episode.env_digest) != (&self.env_id, &self.env_digest) {
            let detail = format!(
                "episode of layout {:?} (fingerprint {}); run {:?} trains in {:?} (fingerprint {})",
                episode.env_id, episode.env_digest, self.run_id, self.env_id, self.env_digest
            );
            return Some(("env", detail));
        }
        if episode.sim_digest != self.sim_digest {
            let detail = format!(
                "episode of simulator settings {} (robot, physics, reward); run {:?} trains under {}: \
                 start every actor with the run's config file",
                episode.sim_digest, self.run_id, self.sim_digest
            );
            return Some(("sim", detail));
        }
        None
    }
}

/// Stores the episode a delivery query carries and answers it: an empty reply once stored or
/// if it was stored before (a repeat after a lost answer: the actor may forget it either way),
/// an error reply naming why it is refused (the actor drops it and does not send it again).
fn ingest_one(
    query: &Query,
    (run, tap): (&RunEnv, Option<&std::sync::mpsc::Sender<Delivery>>),
    buffer: &Mutex<ReplayBuffer>,
    metrics: &ReplayMetrics,
    rejections: &mut Rejections,
) {
    let verdict = store(query, run, buffer, metrics, tap);
    let sent = match verdict {
        Ok(()) => query
            .reply(query.key_expr().clone(), Vec::<u8>::new())
            .wait(),
        Err((reason, detail)) => {
            let key = query.key_expr().as_str();
            let sender = keys::episodes_sender(key).unwrap_or(key);
            rejections.reject(metrics, sender, reason, &detail);
            query.reply_err(keys::refusal(reason, &detail)).wait()
        }
    };
    if let Err(e) = sent {
        tracing::debug!("episode delivery reply not sent: {e}");
    }
}

/// An episode stored (or stored before), or why not, as a reason label and the detail; told
/// to `tap` too where it decoded.
fn store(
    query: &Query,
    run: &RunEnv,
    buffer: &Mutex<ReplayBuffer>,
    metrics: &ReplayMetrics,
    tap: Option<&std::sync::mpsc::Sender<Delivery>>,
) -> Result<(), (&'static str, String)> {
    // No payload reads as an empty one: a truncated message.
    let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    let episode = decode::<Episode>(&bytes).map_err(|e| (e.reason(), e.to_string()))?;
    let key = query.key_expr().as_str();
    let verdict = if let Some(refusal) = sender_refusal(key, &episode) {
        Err(refusal)
    } else if let Some(refusal) = run.refusal(&episode) {
        Err(refusal)
    } else {
        let start = Instant::now();
        let mut b = buffer.lock().unwrap();
        if b.is_repeat(&episode) {
            metrics.repeats.inc();
            tracing::debug!(
                actor = episode.actor_id,
                episode = episode.episode_id,
                "episode delivered again; stored before"
            );
            Ok(Verdict::Repeat)
        } else {
            match b.ingest(&episode) {
                Ok(report) => {
                    metrics
                        .ingest_seconds
                        .observe(start.elapsed().as_secs_f64());
                    metrics.stored(&episode, &report);
                    metrics.buffer_changed(&b);
                    Ok(Verdict::Stored)
                }
                Err(e) => Err(("invalid", e.to_string())),
            }
        }
    };
    if let Some(tap) = tap {
        let verdict = match &verdict {
            Ok(v) => *v,
            Err((reason, _)) => Verdict::Refused(reason),
        };
        let _ = tap.send(Delivery {
            episode: Arc::new(episode),
            verdict,
        });
    }
    verdict.map(|_| ())
}

/// An episode delivered on another actor's key than the one it names: the router lets each
/// per-actor credential deliver on its own key only, so the key is the sender.
fn sender_refusal(key: &str, episode: &Episode) -> Option<(&'static str, String)> {
    let sender = keys::episodes_sender(key)?;
    (sender != episode.actor_id.to_string()).then(|| {
        let detail = format!(
            "episode of actor {} delivered on {key}, actor {sender}'s key",
            episode.actor_id
        );
        ("sender", detail)
    })
}

fn wait_reply(wait: LimiterWait, transitions: u64) -> SampleWait {
    let env_steps_needed = match wait {
        LimiterWait::BelowMinSize { env_steps, needed } => needed.saturating_sub(env_steps),
        LimiterWait::AheadOfRatio {
            env_steps_needed, ..
        } => env_steps_needed,
        LimiterWait::WarmUp { .. } | LimiterWait::InsertsAhead { .. } => 0,
    };
    SampleWait {
        reason: wait.to_string(),
        env_steps_needed,
        transitions,
    }
}

fn answer(query: &Query, buffer: &Mutex<ReplayBuffer>, batch: &mut Batch, metrics: &ReplayMetrics) {
    let start = Instant::now();
    let request = match query
        .payload()
        .map(|p| decode::<SampleRequest>(&p.to_bytes()))
    {
        Some(Ok(r)) => r,
        Some(Err(e)) => {
            metrics.rejected.with_label_values(&[e.reason()]).inc();
            let _ = query.reply_err(format!("bad sample request: {e}")).wait();
            return;
        }
        None => {
            metrics.rejected.with_label_values(&["malformed"]).inc();
            let _ = query
                .reply_err("a sample request needs a SampleRequest payload")
                .wait();
            return;
        }
    };
    let result = {
        let mut b = buffer.lock().unwrap();
        let r = b.try_sample_into(request.batch_size as usize, batch);
        r.map_err(|e| (e, b.len() as u64))
    };
    let sent = match result {
        Ok(()) => {
            metrics.samples.inc();
            let bytes = encode(&*batch);
            metrics
                .sample_seconds
                .observe(start.elapsed().as_secs_f64());
            query.reply(query.key_expr().clone(), bytes).wait()
        }
        Err((SampleError::Wait(w), transitions)) => {
            metrics.rate_limiter_waits.inc();
            query.reply_err(encode(&wait_reply(w, transitions))).wait()
        }
        Err((SampleError::Empty, transitions)) => {
            let wait = SampleWait {
                reason: "the replay buffer is empty".into(),
                env_steps_needed: 0,
                transitions,
            };
            metrics.rate_limiter_waits.inc();
            query.reply_err(encode(&wait)).wait()
        }
        Err((e, _)) => query.reply_err(e.to_string()).wait(),
    };
    if let Err(e) = sent {
        tracing::debug!("sample reply not sent: {e}");
    }
}

/// What the replay-server role can fail at; each message says what it was doing.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    RunId(#[from] keys::KeyError),
    #[error(transparent)]
    Setup(#[from] crate::SetupError),
    #[error("{action} {}: {source}", path.display())]
    Snapshot {
        action: &'static str,
        path: std::path::PathBuf,
        /// Boxed: a snapshot's errors are large, and rare.
        #[source]
        source: Box<crate::SnapshotError>,
    },
    /// A Zenoh declaration failed; `action` says which.
    #[error("{action}: {source}")]
    Zenoh {
        action: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("starting a replay-server thread: {0}")]
    Thread(#[from] std::io::Error),
    /// A blocking task (a snapshot's write, the threads' join) panicked.
    #[error("a replay-server task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

impl ServiceError {
    fn zenoh(action: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let action = action.into();
        move |source| Self::Zenoh { action, source }
    }
}

type Result<T, E = ServiceError> = std::result::Result<T, E>;

/// Checks the settings and makes the buffer to serve: restored from the snapshot where
/// `resume` is set and the file exists, else empty. Writes nothing, so a caller can check
/// every file of a resume before any is changed.
pub fn open(config: &ReplayServiceConfig) -> Result<ReplayBuffer> {
    keys::check_chunk("run id", &config.run.run_id)?;
    Ok(match &config.snapshot_path {
        Some(path) if config.resume && path.exists() => {
            let (b, label) = ReplayBuffer::restore_labelled(
                path,
                config.replay,
                config.reward,
                Some(&config.run.sim_digest),
            )
            .map_err(|source| ServiceError::Snapshot {
                action: "restoring the replay buffer from",
                path: path.clone(),
                source: Box::new(source),
            })?;
            if label.is_none() {
                tracing::warn!(
                    sim_digest = config.run.sim_digest,
                    "the replay snapshot {} does not say under which simulator settings its \
                     episodes ran (an older build wrote it): it is taken as this run's, and \
                     its next write says so",
                    path.display()
                );
            }
            tracing::info!(
                transitions = b.len(),
                episodes = b.counters().episodes,
                "replay buffer restored from {}",
                path.display()
            );
            b
        }
        _ => ReplayBuffer::new(config.replay, config.reward)?,
    })
}

/// Runs the replay server until `shutdown` is cancelled; then stores the episodes already
/// received, writes a final snapshot (if a path is set) and returns.
pub async fn run(
    session: Session,
    config: ReplayServiceConfig,
    metrics: Arc<ReplayMetrics>,
    shutdown: CancellationToken,
) -> Result<ReplayReport> {
    let buffer = open(&config)?;
    serve(session, config, buffer, metrics, shutdown).await
}

/// [`run`] with the buffer [`open`] made.
pub async fn serve(
    session: Session,
    config: ReplayServiceConfig,
    buffer: ReplayBuffer,
    metrics: Arc<ReplayMetrics>,
    shutdown: CancellationToken,
) -> Result<ReplayReport> {
    metrics.restored(&buffer);
    let buffer = Arc::new(Mutex::new(buffer));
    let episodes: zenoh::query::Queryable<FifoChannelHandler<Query>> = session
        .declare_queryable(keys::all_episodes(&config.run.run_id))
        .await
        .map_err(ServiceError::zenoh("declaring the episodes queryable"))?;
    let queries: zenoh::query::Queryable<FifoChannelHandler<Query>> = session
        .declare_queryable(keys::sample(&config.run.run_id))
        .complete(true)
        .await
        .map_err(ServiceError::zenoh("declaring the sample queryable"))?;
    // The insert side of the rate limiter: actors ask before each episode.
    let _admit = {
        let (buffer, metrics) = (buffer.clone(), metrics.clone());
        session
            .declare_queryable(keys::admit(&config.run.run_id))
            .callback(move |query| {
                let verdict = {
                    let b = buffer.lock().unwrap();
                    b.limiter()
                        .check_insert()
                        .map_err(|w| wait_reply(w, b.len() as u64))
                };
                let sent = match verdict {
                    Ok(()) => query
                        .reply(query.key_expr().clone(), Vec::<u8>::new())
                        .wait(),
                    Err(wait) => {
                        metrics.insert_waits.inc();
                        query.reply_err(encode(&wait)).wait()
                    }
                };
                if let Err(e) = sent {
                    tracing::debug!("admit reply not sent: {e}");
                }
            })
            .await
            .map_err(ServiceError::zenoh("declaring the admit queryable"))?
    };
    let (_actor_ids, _actor_tokens) = declare_actor_ids(&session, &config.run.run_id).await?;
    let _token = session
        .liveliness()
        .declare_token(keys::alive(&config.run.run_id, Role::Replay, "0"))
        .await
        .map_err(ServiceError::zenoh("declaring the liveliness token"))?;
    tracing::info!(
        run = config.run.run_id,
        env = config.run.env_id,
        env_digest = config.run.env_digest,
        sim_digest = config.run.sim_digest,
        "replay server started"
    );

    const POLL: Duration = Duration::from_millis(50);
    let ingest = {
        let (buffer, metrics, shutdown) = (buffer.clone(), metrics.clone(), shutdown.clone());
        let (run, tap) = (config.run.clone(), config.tap.clone());
        std::thread::Builder::new()
            .name("replay-ingest".into())
            .spawn(move || {
                let mut rejections = Rejections {
                    logged: HashSet::new(),
                };
                loop {
                    match episodes.recv_timeout(POLL) {
                        Ok(Some(q)) => {
                            ingest_one(&q, (&run, tap.as_ref()), &buffer, &metrics, &mut rejections)
                        }
                        Ok(None) if shutdown.is_cancelled() => break,
                        Ok(None) => {}
                        Err(_) => break,
                    }
                }
                // Store what already arrived before stopping.
                while let Ok(Some(q)) = episodes.try_recv() {
                    ingest_one(&q, (&run, tap.as_ref()), &buffer, &metrics, &mut rejections);
                }
            })?
    };
    let sampler = {
        let (buffer, metrics, shutdown) = (buffer.clone(), metrics.clone(), shutdown.clone());
        std::thread::Builder::new()
            .name("replay-sample".into())
            .spawn(move || {
                let mut batch = Batch::with_capacity(256);
                loop {
                    match queries.recv_timeout(POLL) {
                        Ok(Some(q)) => answer(&q, &buffer, &mut batch, &metrics),
                        Ok(None) if shutdown.is_cancelled() => break,
                        Ok(None) => {}
                        Err(_) => break,
                    }
                }
            })?
    };

    // Periodic snapshots, until shutdown.
    let shutdown_wait = shutdown.clone();
    if config.snapshot_path.is_some() && config.snapshot_interval_s > 0.0 {
        let interval = Duration::from_secs_f64(config.snapshot_interval_s);
        loop {
            tokio::select! {
                _ = shutdown_wait.cancelled() => break,
                _ = tokio::time::sleep(interval) => {
                    let (buffer, path, metrics) =
                        (buffer.clone(), config.snapshot_path.clone().unwrap(), metrics.clone());
                    let sim = config.run.sim_digest.clone();
                    tokio::task::spawn_blocking(move || {
                        write_snapshot(&buffer, &path, &sim, &metrics)
                    })
                    .await??;
                }
            }
        }
    } else {
        shutdown_wait.cancelled().await;
    }
    tokio::task::spawn_blocking(move || {
        ingest.join().ok();
        sampler.join().ok();
    })
    .await?;
    let mut report = {
        let b = buffer.lock().unwrap();
        let c = b.counters();
        ReplayReport {
            episodes: c.episodes,
            env_steps: c.env_steps,
            transitions: b.len() as u64,
            original: c.original,
            look_ahead: c.look_ahead,
            look_back: c.look_back,
            look_back_per_env_step: c.look_back_hit_rate(),
            samples: c.sampled,
            snapshot: None,
        }
    };
    if let Some(path) = config.snapshot_path.clone() {
        let (m, sim) = (metrics.clone(), config.run.sim_digest.clone());
        tokio::task::spawn_blocking(move || write_snapshot(&buffer, &path, &sim, &m)).await??;
        report.snapshot = config.snapshot_path;
    }
    tracing::info!(
        episodes = report.episodes,
        transitions = report.transitions,
        "replay server stopped"
    );
    Ok(report)
}

/// The actor-id queryable (`lalb actor --id auto`) and the liveliness subscriber that tells it
/// which ids live actors hold. Both run as callbacks: each answer is a map look-up.
async fn declare_actor_ids(
    session: &Session,
    run: &str,
) -> Result<(zenoh::query::Queryable<()>, zenoh::pubsub::Subscriber<()>)> {
    let ids = Arc::new(Mutex::new(ActorIds::default()));
    let tokens = {
        let ids = ids.clone();
        let key = keys::all_alive(run, Role::Actor);
        session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                let Some(id) = keys::alive_id(sample.key_expr().as_str(), Role::Actor)
                    .and_then(|id| id.parse::<u32>().ok())
                else {
                    return;
                };
                let mut ids = ids.lock().unwrap();
                match sample.kind() {
                    SampleKind::Put => ids.token_put(id),
                    SampleKind::Delete => ids.token_deleted(id, Instant::now()),
                }
            })
            .await
            .map_err(ServiceError::zenoh(format!(
                "declaring the liveliness subscriber on {key}"
            )))?
    };
    let key = keys::actor_ids(run);
    let queryable = session
        .declare_queryable(&key)
        .callback(move |query| {
            let asker = query
                .payload()
                .map(|p| p.try_to_string().map(|s| s.into_owned()));
            let sent = match asker {
                Some(Ok(asker)) if !asker.is_empty() && asker.len() <= 64 => {
                    let id = ids.lock().unwrap().claim(&asker, Instant::now());
                    tracing::info!(asker, id, "actor id handed out");
                    query.reply(query.key_expr().clone(), id.to_string()).wait()
                }
                _ => query
                    .reply_err("an actor-id query carries the asker's Zenoh session id as text")
                    .wait(),
            };
            if let Err(e) = sent {
                tracing::debug!("actor-id reply not sent: {e}");
            }
        })
        .await
        .map_err(ServiceError::zenoh(format!(
            "declaring the queryable {key}"
        )))?;
    Ok((queryable, tokens))
}

/// Freezes the buffer under the lock and writes it outside it, labelled with the run's
/// simulator settings (`sim`, their fingerprint), which a resume checks.
fn write_snapshot(
    buffer: &Mutex<ReplayBuffer>,
    path: &std::path::Path,
    sim: &str,
    metrics: &ReplayMetrics,
) -> Result<()> {
    let snapshot = buffer.lock().unwrap().snapshot().with_sim_digest(sim);
    let info = snapshot
        .write(path)
        .map_err(|source| ServiceError::Snapshot {
            action: "writing the replay snapshot",
            path: path.to_owned(),
            source: Box::new(source),
        })?;
    metrics.snapshots.inc();
    tracing::info!(
        transitions = info.transitions,
        bytes = info.bytes,
        "replay snapshot written"
    );
    Ok(())
}
