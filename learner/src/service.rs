//! The learner role over Zenoh: keep several sample queries in flight to the replay server,
//! take one optimiser step per minibatch, publish the policy weights every N optimiser steps
//! with their policy version (the optimiser step they were exported at) and the learner's
//! incarnation (which start of the learner it is), answer a late-joining actor's query for the
//! newest weights, and checkpoint.
//!
//! The updates run on their own thread (with the learner's own rayon pool); the async side only
//! declares the Zenoh entities and waits.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lalb_proto::keys::{self, Role};
use lalb_proto::{Batch, PolicySigner, PolicyWeights, SampleRequest, SampleWait, decode, encode};
use prometheus::{
    Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::qos::CongestionControl;
use zenoh::query::Reply;

use crate::{Learner, LearnerConfig, UpdateStats};

/// An encoded policy message and its signature (`None`: unsigned).
struct SignedPolicy {
    message: Vec<u8>,
    signature: Option<Vec<u8>>,
}

impl SignedPolicy {
    fn new(message: Vec<u8>, signer: Option<&dyn PolicySigner>) -> Self {
        let signature = signer.map(|s| s.sign(&message));
        Self { message, signature }
    }
}

/// What the learner needs besides its Zenoh session.
#[derive(Clone, Debug)]
pub struct LearnerServiceConfig {
    pub run_id: String,
    pub learner: LearnerConfig,
    /// Publish the policy weights every this many optimiser steps.
    pub publish_interval_opt_steps: u64,
    /// Sample queries kept in flight to the replay server.
    pub sample_queries_in_flight: usize,
    /// How long one sample query may go unanswered.
    pub sample_timeout: Duration,
    /// Where checkpoints go; `None` keeps none.
    pub checkpoint_path: Option<PathBuf>,
    /// Seconds between checkpoints while running (0: only at the end).
    pub checkpoint_interval_s: f64,
    /// Load `checkpoint_path` at start if the file exists.
    pub resume: bool,
    /// Stop after this many optimiser steps in all (a resumed run counts its earlier ones).
    pub max_opt_steps: Option<u64>,
    /// Signs every policy message (a session with a credential); `None`: sent unsigned.
    pub policy_signer: Option<Arc<dyn PolicySigner>>,
}

/// The learner's Prometheus metrics.
pub struct LearnerMetrics {
    pub updates: IntCounter,
    pub critic_loss: Gauge,
    pub actor_loss: Gauge,
    pub alpha: Gauge,
    pub entropy: Gauge,
    pub mean_q: Gauge,
    pub policy_version: IntGauge,
    pub incarnation: IntGauge,
    pub publications: IntCounter,
    pub busy_ratio: Gauge,
    pub update_seconds: Histogram,
    pub sample_latency_seconds: Histogram,
    pub sample_waits: IntCounter,
    pub batches_rejected: IntCounterVec,
    pub checkpoints: IntCounter,
    /// Seconds spent inside updates, and when the first minibatch arrived: the busy ratio is
    /// the first over the wall time since the second.
    busy: Mutex<(f64, Option<Instant>)>,
}

impl LearnerMetrics {
    pub fn register(registry: &Registry) -> prometheus::Result<Arc<Self>> {
        let hist = |name: &str, help: &str, buckets: Vec<f64>| {
            Histogram::with_opts(HistogramOpts::new(name, help).buckets(buckets))
        };
        let m = Self {
            updates: IntCounter::new(
                "lalb_learner_updates_total",
                "Optimiser steps of the run (a resumed learner starts at its checkpoint's)",
            )?,
            critic_loss: Gauge::new("lalb_learner_critic_loss", "Twin critics' loss, last step")?,
            actor_loss: Gauge::new("lalb_learner_actor_loss", "Actor's loss, last actor step")?,
            alpha: Gauge::new("lalb_learner_alpha", "SAC's temperature")?,
            entropy: Gauge::new("lalb_learner_entropy", "SAC's policy entropy estimate")?,
            mean_q: Gauge::new("lalb_learner_mean_q", "Mean Q1 of the last minibatch")?,
            policy_version: IntGauge::new(
                "lalb_learner_policy_version",
                "Version of the last published policy (its optimiser step)",
            )?,
            incarnation: IntGauge::new(
                "lalb_learner_incarnation",
                "Which start of the learner publishes (larger at every restart; see \
                 lalb_actor_policy_incarnation)",
            )?,
            publications: IntCounter::new(
                "lalb_learner_policy_publications_total",
                "Policy weights published",
            )?,
            busy_ratio: Gauge::new(
                "lalb_learner_busy_ratio",
                "Time inside updates over wall time since the first minibatch",
            )?,
            update_seconds: hist(
                "lalb_learner_update_seconds",
                "Time of one optimiser step",
                vec![1e-3, 2e-3, 4e-3, 6e-3, 8e-3, 1e-2, 2e-2, 5e-2, 1e-1],
            )?,
            sample_latency_seconds: hist(
                "lalb_learner_sample_latency_seconds",
                "Time from sending a sample query to its minibatch arriving",
                vec![1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1],
            )?,
            sample_waits: IntCounter::new(
                "lalb_learner_sample_waits_total",
                "Sample queries the replay server's rate limiter answered with a wait",
            )?,
            batches_rejected: IntCounterVec::new(
                Opts::new(
                    "lalb_learner_batches_rejected_total",
                    "Replies dropped, by reason",
                ),
                &["reason"],
            )?,
            checkpoints: IntCounter::new("lalb_learner_checkpoints_total", "Checkpoints written")?,
            busy: Mutex::new((0.0, None)),
        };
        registry.register(Box::new(m.updates.clone()))?;
        registry.register(Box::new(m.critic_loss.clone()))?;
        registry.register(Box::new(m.actor_loss.clone()))?;
        registry.register(Box::new(m.alpha.clone()))?;
        registry.register(Box::new(m.entropy.clone()))?;
        registry.register(Box::new(m.mean_q.clone()))?;
        registry.register(Box::new(m.policy_version.clone()))?;
        registry.register(Box::new(m.incarnation.clone()))?;
        registry.register(Box::new(m.publications.clone()))?;
        registry.register(Box::new(m.busy_ratio.clone()))?;
        registry.register(Box::new(m.update_seconds.clone()))?;
        registry.register(Box::new(m.sample_latency_seconds.clone()))?;
        registry.register(Box::new(m.sample_waits.clone()))?;
        registry.register(Box::new(m.batches_rejected.clone()))?;
        registry.register(Box::new(m.checkpoints.clone()))?;
        for reason in lalb_proto::DecodeError::REASONS {
            m.batches_rejected.with_label_values(&[reason]);
        }
        Ok(Arc::new(m))
    }

    fn updated(&self, stats: &UpdateStats, seconds: f64) {
        self.updates.inc();
        self.update_seconds.observe(seconds);
        self.critic_loss.set(f64::from(stats.critic_loss));
        if let Some(l) = stats.actor_loss {
            self.actor_loss.set(f64::from(l));
        }
        if let Some(a) = stats.alpha {
            self.alpha.set(f64::from(a));
        }
        if let Some(h) = stats.entropy {
            self.entropy.set(f64::from(h));
        }
        self.mean_q.set(f64::from(stats.mean_q));
        let mut busy = self.busy.lock().unwrap();
        let since = *busy
            .1
            .get_or_insert_with(|| Instant::now() - Duration::from_secs_f64(seconds));
        busy.0 += seconds;
        self.busy_ratio
            .set(busy.0 / since.elapsed().as_secs_f64().max(1e-9));
    }

    /// Seconds inside updates and wall seconds, both since the first minibatch.
    pub fn busy(&self) -> (f64, f64) {
        let busy = self.busy.lock().unwrap();
        (busy.0, busy.1.map_or(0.0, |t| t.elapsed().as_secs_f64()))
    }
}

/// What the learner role can fail at; each message says what it was doing.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    RunId(#[from] keys::KeyError),
    /// A setting the role cannot run with.
    #[error("{0}")]
    Setting(&'static str),
    #[error(transparent)]
    Setup(#[from] crate::SetupError),
    #[error(transparent)]
    Update(#[from] crate::UpdateError),
    #[error("{action} {}: {source}", path.display())]
    Checkpoint {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: crate::CheckpointError,
    },
    #[error("{action} {}: {source}", path.display())]
    File {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {text:?} is not a learner incarnation (a whole number)", path.display())]
    Incarnation { path: PathBuf, text: String },
    /// A Zenoh declaration, publication or query failed; `action` says which.
    #[error("{action}: {source}")]
    Zenoh {
        action: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("starting the learner thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the learner thread panicked")]
    Panicked,
}

impl ServiceError {
    fn zenoh(action: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let action = action.into();
        move |source| Self::Zenoh { action, source }
    }
}

type Result<T, E = ServiceError> = std::result::Result<T, E>;

/// What the learner did, returned when it stops.
#[derive(Clone, Debug, Default)]
pub struct LearnerReport {
    pub opt_steps: u64,
    pub updates_this_run: u64,
    pub busy_seconds: f64,
    pub wall_seconds: f64,
    pub checkpoint: Option<PathBuf>,
}

fn save(learner: &Learner, path: &Option<PathBuf>, metrics: &LearnerMetrics) -> Result<()> {
    if let Some(path) = path {
        let info = learner
            .save_checkpoint(path)
            .map_err(|source| ServiceError::Checkpoint {
                action: "writing the checkpoint",
                path: path.clone(),
                source,
            })?;
        metrics.checkpoints.inc();
        tracing::info!(
            opt_steps = info.opt_steps,
            bytes = info.bytes,
            "checkpoint written"
        );
    }
    Ok(())
}

/// Where a learner records its incarnations: beside its checkpoint.
pub fn incarnation_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("incarnation")
}

/// Picks this start's incarnation and records it beside the checkpoint: the wall clock in
/// milliseconds since the Unix epoch, or one above the last recorded start where the clock
/// reads less (set back, or moved to a host whose clock is behind). Without a checkpoint the
/// clock alone orders the starts.
fn next_incarnation(checkpoint: Option<&Path>) -> Result<u64> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_millis() as u64);
    let Some(checkpoint) = checkpoint else {
        return Ok(now);
    };
    let path = incarnation_path(checkpoint);
    let last = match std::fs::read_to_string(&path) {
        Ok(text) => text
            .trim()
            .parse::<u64>()
            .map_err(|_| ServiceError::Incarnation {
                path: path.clone(),
                text: text.trim().to_owned(),
            })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(source) => {
            return Err(ServiceError::File {
                action: "reading",
                path,
                source,
            });
        }
    };
    let incarnation = now.max(last.saturating_add(1));
    let tmp = path.with_extension("incarnation.tmp");
    let write = || -> std::io::Result<()> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let mut f = std::fs::File::create(&tmp)?;
        std::io::Write::write_all(&mut f, format!("{incarnation}\n").as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
    };
    write().map_err(|source| ServiceError::File {
        action: "writing",
        path: path.clone(),
        source,
    })?;
    Ok(incarnation)
}

/// Checks the settings and makes the learner to serve: resumed from its checkpoint where
/// `resume` is set and the file exists, else new. Writes nothing, so a caller can check every
/// file of a resume before any is changed.
pub fn open(config: &LearnerServiceConfig) -> Result<Learner> {
    keys::check_chunk("run id", &config.run_id)?;
    if config.publish_interval_opt_steps == 0 {
        return Err(ServiceError::Setting(
            "publish_interval_opt_steps = 0: must be at least 1 optimiser step",
        ));
    }
    if config.sample_queries_in_flight == 0 {
        return Err(ServiceError::Setting(
            "sample_queries_in_flight = 0: must be at least 1",
        ));
    }
    match &config.checkpoint_path {
        Some(path) if config.resume && path.exists() => {
            let l = Learner::load_checkpoint(path).map_err(|source| ServiceError::Checkpoint {
                action: "resuming from the checkpoint",
                path: path.clone(),
                source,
            })?;
            tracing::info!(
                opt_steps = l.opt_steps(),
                "learner resumed from {}",
                path.display()
            );
            Ok(l)
        }
        _ => Ok(Learner::new(config.learner.clone())?),
    }
}

/// Runs the learner until `shutdown` is cancelled or `max_opt_steps` are taken; writes a final
/// checkpoint (if a path is set) and returns.
pub async fn run(
    session: Session,
    config: LearnerServiceConfig,
    metrics: Arc<LearnerMetrics>,
    shutdown: CancellationToken,
) -> Result<LearnerReport> {
    let learner = open(&config)?;
    serve(session, config, learner, metrics, shutdown).await
}

/// [`run`] with the learner [`open`] made.
pub async fn serve(
    session: Session,
    config: LearnerServiceConfig,
    learner: Learner,
    metrics: Arc<LearnerMetrics>,
    shutdown: CancellationToken,
) -> Result<LearnerReport> {
    let incarnation = next_incarnation(config.checkpoint_path.as_deref())?;
    metrics.incarnation.set(incarnation as i64);
    // The counter is the run's optimiser steps: a resumed learner starts at its checkpoint's.
    metrics.updates.inc_by(learner.opt_steps());
    let run_id = config.run_id.clone();
    // The newest policy message and its signature, for actors that join between publications.
    let latest: Arc<Mutex<Option<Arc<SignedPolicy>>>> = Arc::default();
    let _latest_queryable = {
        let latest = latest.clone();
        session
            .declare_queryable(keys::latest_policy(&run_id))
            .callback(move |query| {
                let held = latest.lock().unwrap().clone();
                if let Some(policy) = held {
                    let _ = query
                        .reply(query.key_expr().clone(), policy.message.clone())
                        .attachment(policy.signature.clone())
                        .wait();
                }
            })
            .await
            .map_err(ServiceError::zenoh("declaring the latest-policy queryable"))?
    };
    let publisher = session
        .declare_publisher(keys::policy(&run_id))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(ServiceError::zenoh("declaring the policy publisher"))?;
    let _token = session
        .liveliness()
        .declare_token(keys::alive(&run_id, Role::Learner, "0"))
        .await
        .map_err(ServiceError::zenoh("declaring the liveliness token"))?;
    tracing::info!(
        run = run_id,
        opt_steps = learner.opt_steps(),
        incarnation,
        "learner started"
    );

    let thread = std::thread::Builder::new()
        .name("learner".into())
        .spawn(move || -> Result<LearnerReport> {
            let mut learner = learner;
            let publish = |learner: &Learner| -> Result<()> {
                let version = learner.opt_steps();
                let weights = PolicyWeights {
                    learner_incarnation: incarnation,
                    ..learner.export_policy(&run_id, version)
                };
                let policy = Arc::new(SignedPolicy::new(
                    encode(&weights),
                    config.policy_signer.as_deref(),
                ));
                *latest.lock().unwrap() = Some(policy.clone());
                publisher
                    .put(policy.message.clone())
                    .attachment(policy.signature.clone())
                    .wait()
                    .map_err(ServiceError::zenoh(format!(
                        "publishing policy version {version}"
                    )))?;
                metrics.publications.inc();
                metrics.policy_version.set(version as i64);
                Ok(())
            };
            // A resumed learner's policy is better than random actions: publish it at once.
            if learner.opt_steps() > 0 {
                publish(&learner)?;
            }
            let request = encode(&SampleRequest {
                batch_size: learner.config().batch_size as u32,
            });
            let issue = || -> Result<(Instant, FifoChannelHandler<Reply>)> {
                let replies = session
                    .get(keys::sample(&run_id))
                    .payload(request.clone())
                    .timeout(config.sample_timeout)
                    .wait()
                    .map_err(ServiceError::zenoh("sending a sample query"))?;
                Ok((Instant::now(), replies))
            };
            let mut pending = VecDeque::new();
            for _ in 0..config.sample_queries_in_flight {
                pending.push_back(issue()?);
            }
            let (mut last_checkpoint, mut updates_this_run) = (Instant::now(), 0u64);
            let mut told_no_replay = false;
            let mut last_wait_logged = Instant::now() - Duration::from_secs(60);
            let checkpoint_every = Duration::from_secs_f64(config.checkpoint_interval_s.max(0.0));
            while !shutdown.is_cancelled()
                && config.max_opt_steps.is_none_or(|n| learner.opt_steps() < n)
            {
                let (sent, replies) = pending.pop_front().expect("queries are in flight");
                let reply = loop {
                    match replies.recv_timeout(Duration::from_millis(50)) {
                        Ok(Some(r)) => break Some(r),
                        Ok(None) if shutdown.is_cancelled() => break None,
                        Ok(None) => {}
                        Err(_) => break None, // no reply before the timeout, or no replay server
                    }
                };
                match reply.as_ref().map(Reply::result) {
                    Some(Ok(sample)) => match decode::<Batch>(&sample.payload().to_bytes()) {
                        Ok(batch) => {
                            metrics
                                .sample_latency_seconds
                                .observe(sent.elapsed().as_secs_f64());
                            told_no_replay = false;
                            let start = Instant::now();
                            let stats = learner.update(&batch)?;
                            metrics.updated(&stats, start.elapsed().as_secs_f64());
                            updates_this_run += 1;
                            if learner
                                .opt_steps()
                                .is_multiple_of(config.publish_interval_opt_steps)
                            {
                                publish(&learner)?;
                            }
                            if config.checkpoint_interval_s > 0.0
                                && last_checkpoint.elapsed() >= checkpoint_every
                            {
                                save(&learner, &config.checkpoint_path, &metrics)?;
                                last_checkpoint = Instant::now();
                            }
                        }
                        Err(e) => {
                            metrics
                                .batches_rejected
                                .with_label_values(&[e.reason()])
                                .inc();
                            tracing::warn!("dropped a minibatch: {e}");
                        }
                    },
                    Some(Err(err)) => {
                        metrics.sample_waits.inc();
                        match decode::<SampleWait>(&err.payload().to_bytes()) {
                            Ok(w) if last_wait_logged.elapsed() > Duration::from_secs(10) => {
                                tracing::info!(
                                    env_steps_needed = w.env_steps_needed,
                                    transitions = w.transitions,
                                    "sampling waits: {}",
                                    w.reason
                                );
                                last_wait_logged = Instant::now();
                            }
                            Ok(_) => {}
                            Err(_) => tracing::warn!(
                                "sample query refused: {}",
                                String::from_utf8_lossy(&err.payload().to_bytes())
                            ),
                        }
                        // The limiter opens as actors store env steps: a few ms each.
                        std::thread::sleep(Duration::from_millis(2));
                    }
                    None if shutdown.is_cancelled() => break,
                    None => {
                        if !told_no_replay {
                            tracing::warn!("no replay server answered a sample query; retrying");
                            told_no_replay = true;
                        }
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
                pending.push_back(issue()?);
            }
            if !learner
                .opt_steps()
                .is_multiple_of(config.publish_interval_opt_steps)
            {
                publish(&learner)?;
            }
            save(&learner, &config.checkpoint_path, &metrics)?;
            let (busy_seconds, wall_seconds) = metrics.busy();
            Ok(LearnerReport {
                opt_steps: learner.opt_steps(),
                updates_this_run,
                busy_seconds,
                wall_seconds,
                checkpoint: config.checkpoint_path.clone(),
            })
        })
        .map_err(ServiceError::Thread)?;
    let report = tokio::task::spawn_blocking(move || thread.join())
        .await
        .map_err(|_| ServiceError::Panicked)?
        .map_err(|_| ServiceError::Panicked)??;
    tracing::info!(opt_steps = report.opt_steps, "learner stopped");
    Ok(report)
}
