//! The actor role over Zenoh: run episodes with the newest policy weights the learner has
//! published (random actions until the first arrive: the paper's warm-up), and deliver each
//! finished episode to the replay server on `lalb/<run>/episodes/<actor>`.
//!
//! Physics runs on its own thread; the async side only declares the Zenoh entities and waits.
//! An episode cut short by shutdown is dropped, never delivered.
//!
//! Delivery is a query the replay server answers once it has stored the episode, so an actor
//! knows what arrived. Finished episodes wait in an outbox (at most [`OUTBOX_EPISODES`]) until
//! answered, in order, and are sent again while unanswered; the replay server stores a repeat
//! once (`Episode::incarnation`). While the replay server does not answer, the actor runs no
//! new episode: it cannot ask the rate limiter, and its episodes could not be delivered.
//!
//! Each actor also answers evaluation requests (`lalb eval --cluster`) on
//! `lalb/<run>/eval/<actor>` (`crate::eval_serving`): between training episodes, for a share
//! of its time, and while the rate limiter holds the next one back, it runs the requested
//! targets greedily with its newest policy and replies once per target. Evaluation episodes are
//! not delivered and do not count as env steps of training.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lalb_proto::keys::{self, Role};
use lalb_proto::{
    Episode, Outcome, Policy, PolicyId, PolicyVerifier, PolicyWeights, SampleWait, SignatureError,
    decode, encode,
};
use prometheus::{
    Counter, Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::sample::SampleKind;

pub use crate::eval_serving::EvalLimits;
use crate::eval_serving::{
    ABANDON_REASONS, Askers, Evaluations, PendingEval, REFUSE_REASONS, accept_eval,
};
use crate::sim::{EnvLayout, SimConfig, SimError};
use crate::training::{
    EpisodeIdentity, EpisodeRunner, FinishedEpisode, TrainConfig, TrainingError,
};

/// What one actor needs besides its Zenoh session.
#[derive(Clone, Debug)]
pub struct ActorServiceConfig {
    pub run_id: String,
    pub actor_id: u32,
    pub sim: SimConfig,
    pub layout: EnvLayout,
    /// Seed of this actor's reset seeds and exploration noise. Callers derive it from the run's
    /// seed, the actor id and the episode to start at, so actors and resumed runs differ.
    pub seed: u64,
    /// Standard deviation of TD3's Gaussian exploration noise (SAC samples its own policy).
    pub td3_noise_std: f32,
    /// How training episodes are chosen and driven (the run config's `[train]`; its budget,
    /// seed and `env` are the caller's, applied through `seed`, `layout` and `max_episodes`).
    pub train: TrainConfig,
    /// Id of the first episode (a resumed run continues its numbering).
    pub first_episode_id: u64,
    /// Stop after this many episodes; `None` runs until shutdown.
    pub max_episodes: Option<u64>,
    /// How long to wait at start for the learner's current weights.
    pub latest_policy_timeout: Duration,
    /// What an evaluation request may ask, and the share of time evaluation takes.
    pub eval: EvalLimits,
    /// Checks each policy message's signature (a session with a credential); `None`: policy
    /// messages are taken unsigned.
    pub policy_verifier: Option<Arc<dyn PolicyVerifier>>,
}

/// The actor's Prometheus metrics. One set serves every actor thread of a process.
pub struct ActorMetrics {
    pub env_steps: IntCounter,
    pub episodes: IntCounterVec,
    pub episode_return: Histogram,
    pub episode_length: Histogram,
    pub success_rate: Gauge,
    pub policy_version: IntGauge,
    pub policy_incarnation: IntGauge,
    pub policy_lag: IntGauge,
    /// By reason: `unfinished` (cut short by shutdown), `outbox_full` (the oldest waiting
    /// episode, when another finished with the outbox full), `refused` (the replay server said
    /// why), `undelivered` (still waiting at shutdown).
    pub episodes_dropped: IntCounterVec,
    pub episodes_delivered: IntCounter,
    pub outbox: IntGauge,
    pub insert_waits: IntCounter,
    pub policies_rejected: IntCounterVec,
    pub eval_targets: IntCounterVec,
    pub eval_requests_refused: IntCounterVec,
    pub eval_requests_abandoned: IntCounterVec,
    pub eval_seconds: Counter,
    pub demonstrations: IntCounter,
    pub failed_goal_episodes: IntCounter,
    pub failed_goals_held: IntGauge,
    pub collision_takeovers: IntCounter,
    pub random_actions: IntCounter,
    recent: Mutex<VecDeque<bool>>,
}

/// Episodes the success-rate gauge averages over.
pub const SUCCESS_WINDOW: usize = 100;

impl ActorMetrics {
    pub fn register(registry: &Registry) -> prometheus::Result<Arc<Self>> {
        let m = Self {
            env_steps: IntCounter::new("lalb_actor_env_steps_total", "Env steps simulated")?,
            episodes: IntCounterVec::new(
                Opts::new("lalb_actor_episodes_total", "Episodes finished, by outcome"),
                &["outcome"],
            )?,
            episode_return: Histogram::with_opts(
                HistogramOpts::new("lalb_actor_episode_return", "Return of finished episodes")
                    .buckets(vec![
                        -20000.0, -10000.0, -5000.0, -2000.0, -1000.0, -500.0, -200.0, 0.0, 200.0,
                        500.0, 1000.0, 2000.0,
                    ]),
            )?,
            episode_length: Histogram::with_opts(
                HistogramOpts::new("lalb_actor_episode_length_steps", "Env steps per episode")
                    .buckets(vec![10.0, 25.0, 50.0, 100.0, 200.0, 300.0, 400.0, 500.0]),
            )?,
            success_rate: Gauge::new(
                "lalb_actor_success_ratio",
                "Share of the last 100 episodes that reached their goal",
            )?,
            policy_version: IntGauge::new(
                "lalb_actor_policy_version",
                "Policy version of the last episode (0: random warm-up actions)",
            )?,
            policy_incarnation: IntGauge::new(
                "lalb_actor_policy_incarnation",
                "Learner start whose policy the last episode ran (lalb_learner_incarnation)",
            )?,
            policy_lag: IntGauge::new(
                "lalb_actor_policy_lag_versions",
                "Newest policy version received minus the one the last episode ran (at least \
                 1 when the newest is a later learner start's)",
            )?,
            episodes_dropped: IntCounterVec::new(
                Opts::new(
                    "lalb_actor_episodes_dropped_total",
                    "Episodes not delivered, by reason (unfinished at shutdown, outbox_full, \
                     refused by the replay server, undelivered at shutdown)",
                ),
                &["reason"],
            )?,
            episodes_delivered: IntCounter::new(
                "lalb_actor_episodes_delivered_total",
                "Episodes the replay server answered as stored",
            )?,
            outbox: IntGauge::new(
                "lalb_actor_outbox_episodes",
                "Finished episodes waiting for the replay server's answer",
            )?,
            insert_waits: IntCounter::new(
                "lalb_actor_insert_waits_total",
                "Times the replay server said to wait before an episode",
            )?,
            policies_rejected: IntCounterVec::new(
                Opts::new(
                    "lalb_actor_policies_rejected_total",
                    "Policy messages dropped, by reason",
                ),
                &["reason"],
            )?,
            eval_targets: IntCounterVec::new(
                Opts::new(
                    "lalb_actor_eval_targets_total",
                    "Evaluation targets run for lalb eval --cluster, by outcome",
                ),
                &["outcome"],
            )?,
            eval_requests_refused: IntCounterVec::new(
                Opts::new(
                    "lalb_actor_eval_requests_refused_total",
                    "Evaluation requests refused, by reason (malformed; run, env or sim: \
                     another run, layout or simulator settings; over_limit: service.eval_max_*; \
                     no_policy: still in the warm-up)",
                ),
                &["reason"],
            )?,
            eval_requests_abandoned: IntCounterVec::new(
                Opts::new(
                    "lalb_actor_eval_requests_abandoned_total",
                    "Evaluation requests dropped unfinished because their asker stopped waiting, \
                     by reason (asker_gone: its liveliness token went; asker_unseen: none \
                     seen within 5 s; timeout)",
                ),
                &["reason"],
            )?,
            eval_seconds: Counter::new(
                "lalb_actor_eval_seconds_total",
                "Seconds spent running evaluation targets (service.eval_share of the time \
                 while training goes on)",
            )?,
            demonstrations: IntCounter::new(
                "lalb_actor_demonstrations_total",
                "Episodes the gait drove (train.demonstration_share), counted in episodes_total too",
            )?,
            failed_goal_episodes: IntCounter::new(
                "lalb_actor_failed_goal_episodes_total",
                "Episodes aimed near a goal the policy failed to reach (train.failed_goal_share)",
            )?,
            failed_goals_held: IntGauge::new(
                "lalb_actor_failed_goals_held",
                "Failed goals the actor threads hold, summed (train.failed_goal_memory each)",
            )?,
            collision_takeovers: IntCounter::new(
                "lalb_actor_collision_takeovers_total",
                "Policy episodes the demonstrator took over, stuck against an obstacle \
                 (train.collision_takeover_steps)",
            )?,
            random_actions: IntCounter::new(
                "lalb_actor_random_actions_total",
                "Policy env steps that took a uniform action instead (train.random_action_share)",
            )?,
            recent: Mutex::new(VecDeque::with_capacity(SUCCESS_WINDOW)),
        };
        registry.register(Box::new(m.env_steps.clone()))?;
        registry.register(Box::new(m.episodes.clone()))?;
        registry.register(Box::new(m.episode_return.clone()))?;
        registry.register(Box::new(m.episode_length.clone()))?;
        registry.register(Box::new(m.success_rate.clone()))?;
        registry.register(Box::new(m.policy_version.clone()))?;
        registry.register(Box::new(m.policy_incarnation.clone()))?;
        registry.register(Box::new(m.policy_lag.clone()))?;
        registry.register(Box::new(m.episodes_dropped.clone()))?;
        registry.register(Box::new(m.episodes_delivered.clone()))?;
        registry.register(Box::new(m.outbox.clone()))?;
        for reason in DROP_REASONS {
            m.episodes_dropped.with_label_values(&[reason]);
        }
        registry.register(Box::new(m.insert_waits.clone()))?;
        registry.register(Box::new(m.policies_rejected.clone()))?;
        registry.register(Box::new(m.eval_targets.clone()))?;
        registry.register(Box::new(m.eval_requests_refused.clone()))?;
        registry.register(Box::new(m.eval_requests_abandoned.clone()))?;
        registry.register(Box::new(m.eval_seconds.clone()))?;
        registry.register(Box::new(m.demonstrations.clone()))?;
        registry.register(Box::new(m.failed_goal_episodes.clone()))?;
        registry.register(Box::new(m.failed_goals_held.clone()))?;
        registry.register(Box::new(m.collision_takeovers.clone()))?;
        registry.register(Box::new(m.random_actions.clone()))?;
        // "run": another run's weights; "stale": older than those held; the codec's reasons
        // ("invalid" for shapes and values); the signature's ("unsigned", "signer", "signature").
        for reason in lalb_proto::DecodeError::REASONS
            .iter()
            .chain(&["run", "stale"])
            .chain(&SignatureError::REASONS)
        {
            m.policies_rejected.with_label_values(&[reason]);
        }
        for reason in REFUSE_REASONS {
            m.eval_requests_refused.with_label_values(&[reason]);
        }
        for reason in ABANDON_REASONS {
            m.eval_requests_abandoned.with_label_values(&[reason]);
        }
        for o in Outcome::ALL {
            m.episodes.with_label_values(&[o.name()]);
            m.eval_targets.with_label_values(&[o.name()]);
        }
        Ok(Arc::new(m))
    }

    fn episode_finished(&self, e: &Episode, episode_return: f64, lag: u64) {
        self.episodes.with_label_values(&[e.outcome.name()]).inc();
        if e.demonstration {
            // The gait's, not the policy's: kept out of the return, length and success figures.
            self.demonstrations.inc();
            return;
        }
        self.episode_return.observe(episode_return);
        self.episode_length.observe(e.steps() as f64);
        self.policy_version.set(e.policy_version as i64);
        self.policy_lag.set(lag as i64);
        let mut recent = self.recent.lock().unwrap();
        if recent.len() == SUCCESS_WINDOW {
            recent.pop_front();
        }
        recent.push_back(e.outcome == Outcome::Reached);
        let reached = recent.iter().filter(|&&r| r).count();
        self.success_rate.set(reached as f64 / recent.len() as f64);
    }
}

/// The reasons of `lalb_actor_episodes_dropped_total`.
const DROP_REASONS: [&str; 4] = ["unfinished", "outbox_full", "refused", "undelivered"];

/// Finished episodes an actor holds while the replay server does not answer: about 150 KB
/// each at 500 env steps. The actor runs no new episode while it gets no answer, so the outbox
/// holds the one or two it finished as the replay server went away; the bound is for a server
/// that answers the rate limiter but not deliveries.
pub const OUTBOX_EPISODES: usize = 64;

/// How long a delivery waits for the replay server's answer (storing takes milliseconds).
const DELIVERY_TIMEOUT: Duration = Duration::from_secs(5);

/// Finished episodes not yet answered by the replay server, oldest first, encoded.
struct Outbox {
    waiting: VecDeque<(u64, Vec<u8>)>,
    key: String,
    /// When a delivery last went unanswered: deliveries pause for a second after one.
    unanswered: Option<Instant>,
}

impl Outbox {
    fn new(key: String) -> Self {
        Self {
            waiting: VecDeque::new(),
            key,
            unanswered: None,
        }
    }

    fn push(&mut self, episode_id: u64, bytes: Vec<u8>, metrics: &ActorMetrics) {
        if self.waiting.len() == OUTBOX_EPISODES {
            let (dropped, _) = self.waiting.pop_front().expect("a full outbox");
            metrics
                .episodes_dropped
                .with_label_values(&["outbox_full"])
                .inc();
            tracing::warn!(
                episode = dropped,
                "outbox full ({OUTBOX_EPISODES} episodes unanswered): dropped the oldest"
            );
        }
        self.waiting.push_back((episode_id, bytes));
        metrics.outbox.set(self.waiting.len() as i64);
    }

    /// Delivers the waiting episodes in order until one goes unanswered; returns how many
    /// were answered (stored, or refused and dropped).
    fn deliver(&mut self, session: &Session, metrics: &ActorMetrics, force: bool) -> usize {
        if !force
            && self
                .unanswered
                .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return 0;
        }
        let mut answered = 0;
        while let Some((episode_id, bytes)) = self.waiting.front() {
            let replies = session
                .get(&self.key)
                .payload(bytes.clone())
                .timeout(DELIVERY_TIMEOUT)
                .wait();
            let reply = match replies {
                Ok(replies) => replies.recv().ok(),
                Err(e) => {
                    tracing::warn!("delivering episode {episode_id}: {e}");
                    None
                }
            };
            // Zenoh's own timeout comes as an error reply too: only the replay server's refusal
            // is an answer.
            let answer = |r: &zenoh::query::Reply| match r.result() {
                Ok(_) => Some(None),
                Err(e) => {
                    let text = e.payload().try_to_string().unwrap_or_default().into_owned();
                    text.starts_with(keys::REFUSED).then_some(Some(text))
                }
            };
            let Some(refusal) = reply.as_ref().and_then(answer) else {
                if self.unanswered.is_none() {
                    tracing::warn!(
                        episode = episode_id,
                        waiting = self.waiting.len(),
                        "no replay server answers a delivery; the episodes wait"
                    );
                }
                self.unanswered = Some(Instant::now());
                break;
            };
            if self.unanswered.take().is_some() {
                tracing::info!(
                    episode = episode_id,
                    "the replay server answers deliveries again"
                );
            }
            match refusal {
                None => metrics.episodes_delivered.inc(),
                Some(refusal) => {
                    metrics
                        .episodes_dropped
                        .with_label_values(&["refused"])
                        .inc();
                    tracing::warn!(episode = episode_id, "the replay server {refusal}");
                }
            }
            self.waiting.pop_front();
            answered += 1;
        }
        metrics.outbox.set(self.waiting.len() as i64);
        answered
    }

    fn len(&self) -> usize {
        self.waiting.len()
    }
}

/// What an actor did, returned when it stops.
#[derive(Clone, Debug, Default)]
pub struct ActorReport {
    pub episodes: u64,
    pub env_steps: u64,
    pub reached: u64,
    /// Episodes not delivered: cut short by shutdown, or still unanswered when it stopped.
    pub dropped: u64,
    pub last_policy_version: u64,
    /// The policy version held right after the start-up query for the current weights (0:
    /// none yet, the actor starts with random actions).
    pub joined_with_policy_version: u64,
    /// Evaluation targets run for `lalb eval --cluster`.
    pub eval_targets: u64,
    /// Episodes aimed near a remembered failed goal (`train.failed_goal_share`).
    pub failed_goal_episodes: u64,
    /// Policy episodes the demonstrator took over, stuck against an obstacle.
    pub collision_takeovers: u64,
    /// The policy's env steps that took a uniform action instead (`random_action_share`).
    pub random_actions: u64,
}

/// The newest policy weights received, by [`PolicyId`]: a later learner start's weights
/// replace an earlier start's whatever their versions.
#[derive(Default)]
pub(crate) struct NewestPolicy {
    held: Mutex<Option<(PolicyId, Arc<Policy>)>>,
    /// The last learner start whose stale weights were logged: logged once each.
    stale_logged: AtomicU64,
}

/// What became of weights offered to [`NewestPolicy`].
enum Offer {
    Taken,
    /// The weights held already (the start-up query and the publication can bring both).
    Held,
    /// Older than those held: a learner start that was replaced, still publishing.
    Stale(PolicyId),
}

impl NewestPolicy {
    /// Keeps `weights` if they are newer than what is held.
    fn offer(&self, weights: PolicyWeights) -> Result<Offer, lalb_proto::PolicyError> {
        let id = weights.id();
        let mut held = self.held.lock().unwrap();
        match held.as_ref().map(|(h, _)| *h) {
            Some(h) if h == id => return Ok(Offer::Held),
            Some(h) if h > id => return Ok(Offer::Stale(h)),
            _ => {}
        }
        *held = Some((id, Arc::new(Policy::new(weights)?)));
        Ok(Offer::Taken)
    }

    pub(crate) fn current(&self) -> Option<(PolicyId, Arc<Policy>)> {
        self.held.lock().unwrap().clone()
    }

    fn id(&self) -> Option<PolicyId> {
        self.held.lock().unwrap().as_ref().map(|(id, _)| *id)
    }
}

/// Episodes behind the newest policy: the versions between the one an episode ran and the
/// newest received; at least 1 where the newest is a later learner start's (its versions
/// count again from its checkpoint, so the difference says nothing).
fn policy_lag(ran: Option<PolicyId>, newest: Option<PolicyId>) -> u64 {
    match (ran, newest) {
        (Some(r), Some(n)) if r.learner_incarnation == n.learner_incarnation => {
            n.policy_version.saturating_sub(r.policy_version)
        }
        (Some(r), Some(n)) if r < n => n.policy_version.saturating_sub(r.policy_version).max(1),
        (None, Some(n)) => n.policy_version,
        _ => 0,
    }
}

/// Where policy messages arrive, and what an actor checks them against.
struct PolicyInbox {
    run: String,
    newest: Arc<NewestPolicy>,
    metrics: Arc<ActorMetrics>,
    verifier: Option<Arc<dyn PolicyVerifier>>,
}

impl PolicyInbox {
    /// Checks a policy message's signature (where the actor has a verifier), then decodes it
    /// for the run and keeps it if it is the newest; a refusal is counted by reason and logged.
    fn accept(&self, bytes: &[u8], attachment: Option<&[u8]>) {
        let reject = |reason: &str, detail: String| {
            self.metrics
                .policies_rejected
                .with_label_values(&[reason])
                .inc();
            tracing::warn!(reason, "dropped a policy message: {detail}");
        };
        if let Some(verifier) = &self.verifier
            && let Err(e) = verifier.verify(bytes, attachment)
        {
            return reject(e.reason, e.detail);
        }
        let run = &self.run;
        match decode::<PolicyWeights>(bytes) {
            Ok(w) if &w.run_id != run => {
                reject("run", format!("run id {:?}, not {run:?}", w.run_id))
            }
            Ok(w) => {
                let id = w.id();
                match self.newest.offer(w) {
                    Ok(Offer::Taken) => tracing::debug!(%id, "new policy weights"),
                    Ok(Offer::Held) => {}
                    Ok(Offer::Stale(held)) => {
                        self.metrics
                            .policies_rejected
                            .with_label_values(&["stale"])
                            .inc();
                        let start = id.learner_incarnation;
                        if self.newest.stale_logged.swap(start, Ordering::Relaxed) != start {
                            tracing::warn!(
                                reason = "stale",
                                "dropped policy {id}: older than the held {held} (a learner \
                                 that was replaced is still publishing; logged once for its \
                                 start)"
                            );
                        }
                    }
                    Err(e) => reject("invalid", e.to_string()),
                }
            }
            Err(e) => reject(e.reason(), e.to_string()),
        }
    }
}

/// Asks the replay server whether to start an episode, waiting while it says the actors are
/// ahead of the learner, and while no replay server answers (the episode could neither be
/// admitted by the rate limiter nor delivered). `meanwhile` runs before each ask, told
/// whether the actor is idle (the last ask got a wait or no answer). Returns false if shutdown
/// came first.
fn admitted(
    session: &Session,
    run: &str,
    shutdown: &CancellationToken,
    metrics: &ActorMetrics,
    mut meanwhile: impl FnMut(bool),
) -> bool {
    let (mut told, mut unanswered, mut idle) = (false, false, false);
    loop {
        meanwhile(idle);
        idle = true;
        if shutdown.is_cancelled() {
            return false;
        }
        let reply = session
            .get(keys::admit(run))
            .timeout(Duration::from_secs(1))
            .wait()
            .ok()
            .and_then(|replies| replies.recv().ok());
        // An error reply is the rate limiter's wait (a SampleWait) or Zenoh's own timeout.
        let waits = |reply: &zenoh::query::Reply| {
            reply
                .result()
                .err()
                .is_some_and(|e| decode::<SampleWait>(&e.payload().to_bytes()).is_ok())
        };
        match reply {
            Some(reply) if waits(&reply) => {
                metrics.insert_waits.inc();
                if !told {
                    tracing::debug!("waiting for the learner before the next episode");
                    told = true;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Some(reply) if reply.result().is_ok() => {
                if unanswered {
                    tracing::info!("the replay server answers again; episodes go on");
                }
                return true;
            }
            _ => {
                if !unanswered {
                    tracing::warn!("no replay server answers; the next episode waits for one");
                    unanswered = true;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

/// What the actor role can fail at; each message says what it was doing.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    RunId(#[from] keys::KeyError),
    /// A Zenoh declaration or query failed; `action` says which.
    #[error("{action}: {source}")]
    Zenoh {
        action: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("building the simulator: {0}")]
    Simulator(#[source] TrainingError),
    /// A training episode failed in the simulator or drawing its goal.
    #[error(transparent)]
    Training(#[from] TrainingError),
    /// An evaluation's episode failed in the simulator.
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("starting the actor thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the actor thread panicked")]
    Panicked,
    /// `lalb actor --id auto` got no id.
    #[error(
        "--id auto: no actor id from the replay server on {key} within {seconds} s ({last}); \
         start the replay server first, or give --id a number"
    )]
    NoActorId {
        key: String,
        seconds: f64,
        last: String,
    },
    #[error("{key} answered {text:?}, which is not an actor id")]
    NotAnActorId { key: String, text: String },
}

impl ServiceError {
    fn zenoh(action: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let action = action.into();
        move |source| Self::Zenoh { action, source }
    }
}

/// Asks the replay server for an actor id (`keys::actor_ids`), once a second until it answers
/// or `patience` has passed: the router may still be starting.
pub async fn claim_actor_id(
    session: &Session,
    run: &str,
    patience: Duration,
    shutdown: &CancellationToken,
) -> Result<u32, ServiceError> {
    let key = keys::actor_ids(run);
    let asker = session.zid().to_string();
    let deadline = Instant::now() + patience;
    let mut last = String::from("no replay server answered");
    while Instant::now() < deadline && !shutdown.is_cancelled() {
        let replies = session
            .get(&key)
            .payload(asker.clone())
            .timeout(Duration::from_secs(2))
            .await
            .map_err(ServiceError::zenoh(format!("asking {key} for an actor id")))?;
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => {
                    let text = sample.payload().try_to_string().unwrap_or_default();
                    return text.parse().map_err(|_| ServiceError::NotAnActorId {
                        key: key.clone(),
                        text: text.into_owned(),
                    });
                }
                Err(e) => {
                    last = format!(
                        "the replay server refused: {}",
                        e.payload().try_to_string().unwrap_or_default()
                    )
                }
            }
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    Err(ServiceError::NoActorId {
        key,
        seconds: patience.as_secs_f64(),
        last,
    })
}

/// Runs one actor until `shutdown` is cancelled or `max_episodes` are finished.
pub async fn run(
    session: Session,
    config: ActorServiceConfig,
    metrics: Arc<ActorMetrics>,
    shutdown: CancellationToken,
) -> Result<ActorReport, ServiceError> {
    keys::check_chunk("run id", &config.run_id)?;
    let run_id = config.run_id.clone();
    let newest = Arc::new(NewestPolicy::default());
    let inbox = Arc::new(PolicyInbox {
        run: run_id.clone(),
        newest: newest.clone(),
        metrics: metrics.clone(),
        verifier: config.policy_verifier.clone(),
    });
    let _policy_subscriber = {
        let inbox = inbox.clone();
        session
            .declare_subscriber(keys::policy(&run_id))
            .callback(move |sample| {
                let attachment = sample.attachment().map(|a| a.to_bytes());
                inbox.accept(&sample.payload().to_bytes(), attachment.as_deref())
            })
            .await
            .map_err(ServiceError::zenoh("declaring the policy subscriber"))?
    };
    let _token = session
        .liveliness()
        .declare_token(keys::alive(
            &run_id,
            Role::Actor,
            &config.actor_id.to_string(),
        ))
        .await
        .map_err(ServiceError::zenoh("declaring the liveliness token"))?;
    // A late joiner asks for the current weights instead of waiting for the next publication.
    let replies = session
        .get(keys::latest_policy(&run_id))
        .timeout(config.latest_policy_timeout)
        .await
        .map_err(ServiceError::zenoh("querying the latest policy"))?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let attachment = sample.attachment().map(|a| a.to_bytes());
            inbox.accept(&sample.payload().to_bytes(), attachment.as_deref());
        }
    }
    let (env_digest, sim_digest) = (config.layout.digest(), config.sim.digest());
    let (eval_queue, eval_requests) = mpsc::channel::<PendingEval>();
    // Declared before the queryable, so no asker's token can go unseen while its request waits;
    // with the tokens already there.
    let askers = Arc::new(Askers::default());
    let _asker_subscriber = {
        let askers = askers.clone();
        let key = keys::all_alive(&run_id, Role::EvalAsker);
        session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                if let Some(asker) = keys::alive_id(sample.key_expr().as_str(), Role::EvalAsker) {
                    match sample.kind() {
                        SampleKind::Put => askers.arrived(asker),
                        SampleKind::Delete => askers.left(asker),
                    }
                }
            })
            .await
            .map_err(ServiceError::zenoh(format!(
                "declaring the liveliness subscriber on {key}"
            )))?
    };
    let _eval_queryable = {
        let (run, metrics) = (run_id.clone(), metrics.clone());
        let (env, digest) = (config.layout.name.clone(), env_digest.clone());
        let (settings, limits) = (config.sim.eval_settings(), config.eval);
        session
            .declare_queryable(keys::eval(&run_id, config.actor_id))
            .callback(move |query| {
                accept_eval(
                    query,
                    &run,
                    (&env, &digest),
                    (&settings, &limits),
                    &eval_queue,
                    &metrics,
                )
            })
            .await
            .map_err(ServiceError::zenoh("declaring the evaluation queryable"))?
    };
    let mut outbox = Outbox::new(keys::episodes(&run_id, config.actor_id));
    // Which start of this actor: its episode ids begin again at each one.
    let incarnation = u64::from_str_radix(
        &lalb_proto::digest::fnv1a_hex(session.zid().to_string().into_bytes()),
        16,
    )
    .expect("16 hex digits");
    let joined_with_policy_version = newest.id().map_or(0, |id| id.policy_version);
    tracing::info!(
        actor = config.actor_id,
        policy_version = joined_with_policy_version,
        env = config.layout.name,
        env_digest,
        sim_digest,
        "actor started"
    );

    let session_thread = session.clone();
    let thread = std::thread::Builder::new()
        .name(format!("actor-{}", config.actor_id))
        .spawn(move || -> Result<ActorReport, ServiceError> {
            let mut runner = EpisodeRunner::new(
                config.train.clone(),
                config.sim.clone(),
                config.layout.clone(),
                config.td3_noise_std,
                config.seed,
                EpisodeIdentity {
                    run_id: config.run_id.clone(),
                    actor_id: config.actor_id,
                    incarnation,
                },
            )
            .map_err(ServiceError::Simulator)?;
            let mut report = ActorReport {
                joined_with_policy_version,
                ..ActorReport::default()
            };
            let mut episode_id = config.first_episode_id;
            let mut evaluations = Evaluations::new(eval_requests, &config.eval);
            'episodes: while config.max_episodes.is_none_or(|n| report.episodes < n) {
                if shutdown.is_cancelled() {
                    break;
                }
                let mut eval_failure = None;
                let go = admitted(
                    &session_thread,
                    &config.run_id,
                    &shutdown,
                    &metrics,
                    |idle| {
                        outbox.deliver(&session_thread, &metrics, false);
                        if eval_failure.is_none() {
                            match evaluations
                                .serve(idle, &askers, &newest, &config, &shutdown, &metrics)
                            {
                                Ok(n) => report.eval_targets += n,
                                Err(e) => eval_failure = Some(e),
                            }
                        }
                    },
                );
                if let Some(e) = eval_failure {
                    return Err(e.into());
                }
                if !go {
                    break;
                }
                // The newest weights, taken between episodes.
                // An own copy: the forward pass keeps scratch buffers.
                let mut policy = newest.current().map(|(id, p)| (id, Policy::clone(&p)));
                let ran = policy.as_ref().map(|(id, _)| *id);
                let version = ran.map_or(0, |id| id.policy_version);
                let started = Instant::now();
                let mut ep = runner.begin(episode_id, version, policy.is_some())?;
                if ep.near_failure() {
                    report.failed_goal_episodes += 1;
                    metrics.failed_goal_episodes.inc();
                }
                loop {
                    if shutdown.is_cancelled() {
                        report.dropped += 1;
                        metrics
                            .episodes_dropped
                            .with_label_values(&["unfinished"])
                            .inc();
                        break 'episodes;
                    }
                    let step = runner.step(&mut ep, policy.as_mut().map(|(_, p)| p))?;
                    metrics.env_steps.inc();
                    if step.random_action {
                        report.random_actions += 1;
                        metrics.random_actions.inc();
                    }
                    if step.rescued {
                        report.collision_takeovers += 1;
                        metrics.collision_takeovers.inc();
                    }
                    if step.over {
                        break;
                    }
                }
                let held = runner.failed_goals_held() as i64;
                let FinishedEpisode {
                    episode,
                    episode_return,
                    ..
                } = runner.finish(ep);
                metrics
                    .failed_goals_held
                    .add(runner.failed_goals_held() as i64 - held);
                outbox.push(episode_id, encode(&episode), &metrics);
                outbox.deliver(&session_thread, &metrics, true);
                let lag = policy_lag(ran, newest.id());
                metrics.episode_finished(&episode, episode_return, lag);
                if let Some(id) = ran.filter(|_| !episode.demonstration) {
                    metrics
                        .policy_incarnation
                        .set(id.learner_incarnation as i64);
                }
                report.episodes += 1;
                report.env_steps += episode.steps() as u64;
                report.reached += u64::from(episode.outcome == Outcome::Reached);
                report.last_policy_version = version;
                evaluations.trained(started.elapsed().as_secs_f64());
                episode_id += 1;
            }
            // What still waits gets a few more tries; the rest is counted as dropped.
            let deadline = Instant::now() + DELIVERY_TIMEOUT;
            while outbox.len() > 0 && Instant::now() < deadline {
                if outbox.deliver(&session_thread, &metrics, true) == 0 {
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
            if outbox.len() > 0 {
                tracing::warn!(
                    episodes = outbox.len(),
                    "stopping with episodes no replay server answered: dropped"
                );
                metrics
                    .episodes_dropped
                    .with_label_values(&["undelivered"])
                    .inc_by(outbox.len() as u64);
                report.dropped += outbox.len() as u64;
            }
            Ok(report)
        })
        .map_err(ServiceError::Thread)?;
    let report = tokio::task::spawn_blocking(move || thread.join())
        .await
        .map_err(|_| ServiceError::Panicked)?
        .map_err(|_| ServiceError::Panicked)??;
    tracing::info!(
        episodes = report.episodes,
        env_steps = report.env_steps,
        "actor stopped"
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(learner_incarnation: u64, policy_version: u64) -> Option<PolicyId> {
        Some(PolicyId {
            learner_incarnation,
            policy_version,
        })
    }

    #[test]
    fn the_lag_counts_versions_and_at_least_one_across_learner_starts() {
        assert_eq!(policy_lag(id(1, 40), id(1, 70)), 30);
        assert_eq!(policy_lag(None, id(1, 70)), 70);
        assert_eq!(policy_lag(None, None), 0);
        // The newest is a resumed learner's, counting from an older checkpoint.
        assert_eq!(policy_lag(id(1, 31_650), id(2, 29_550)), 1);
        assert_eq!(policy_lag(id(1, 100), id(2, 300)), 200);
    }
}
