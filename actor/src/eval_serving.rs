//! An actor's side of `lalb eval --cluster`: evaluation requests checked as they arrive,
//! queued, and run between training episodes with the newest policy, one greedy episode per
//! target, each answered as it finishes.
//!
//! Evaluation shares the actor with training: after each training episode, evaluation may run
//! for `share / (1 − share)` of that episode's time (a share of 0.5 alternates them evenly),
//! and freely while the rate limiter holds training back. A request is bounded in targets
//! and in env steps per target, and dropped when its asker is gone, was never seen, or its
//! timeout has passed.

use std::collections::{HashSet, VecDeque};
use std::sync::Mutex;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lalb_proto::{
    EvalReply, EvalRequest, EvalSettings, EvalTargetResult, Policy, TargetEpisode, decode, encode,
};
use tokio_util::sync::CancellationToken;
use zenoh::Wait;
use zenoh::query::Query;

use crate::evaluate::run_greedy;
use crate::service::{ActorMetrics, ActorServiceConfig, NewestPolicy};
use crate::sim::{Sim, SimConfig, SimError};

/// What one evaluation request may ask of an actor, and how much of its time evaluation takes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalLimits {
    /// Most targets in one request.
    pub max_targets: u32,
    /// Most env steps per target (the request's step limit).
    pub max_env_steps: u32,
    /// Share of the actor's time evaluation takes while training goes on, in (0, 1]; 1 runs
    /// each request to its end before training resumes.
    pub share: f64,
}

impl Default for EvalLimits {
    /// The paper's largest table (2,000 targets × 500 env steps) fits five times over in
    /// targets and four times in steps; evaluation and training alternate evenly.
    fn default() -> Self {
        Self {
            max_targets: 10_000,
            max_env_steps: 2_000,
            share: 0.5,
        }
    }
}

/// An asker whose token has not been seen this long after its request arrived is taken as
/// gone: `lalb eval --cluster` declares its token before it sends a request.
pub const ASKER_GRACE: Duration = Duration::from_secs(5);

/// How long evaluation runs while training is held back before the actor asks the rate
/// limiter again: training resumes within about this once it may.
pub const IDLE_SLICE: Duration = Duration::from_millis(500);

/// An evaluation request waiting for the actor thread, with the query its replies answer and
/// when it arrived.
pub(crate) type PendingEval = (Query, EvalRequest, Instant);

/// Which askers (`EvalRequest::asker`) hold a liveliness token now, and which held one and
/// lost it: `lalb eval --cluster` finished, failed, was interrupted or killed, and nobody reads
/// what is left of its requests. The newest [`GONE_ASKERS_KEPT`] gone ones only: a request
/// waits in the queue behind at most a few others.
#[derive(Debug, Default)]
pub(crate) struct Askers(Mutex<(HashSet<String>, VecDeque<String>)>);

/// How many gone askers an actor remembers.
const GONE_ASKERS_KEPT: usize = 1024;

/// Where an asker stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Asker {
    Alive,
    Gone,
    /// No token seen yet: alive within [`ASKER_GRACE`], gone after.
    Unseen,
}

impl Askers {
    pub(crate) fn arrived(&self, asker: &str) {
        let mut held = self.0.lock().expect("askers");
        // A token that comes back (a link flap) is not taken back: the CLI does not ask an
        // actor again once its share was cut short.
        if !held.1.iter().any(|a| a == asker) {
            held.0.insert(asker.to_owned());
        }
    }

    pub(crate) fn left(&self, asker: &str) {
        let mut held = self.0.lock().expect("askers");
        held.0.remove(asker);
        if held.1.iter().any(|a| a == asker) {
            return;
        }
        if held.1.len() == GONE_ASKERS_KEPT {
            held.1.pop_front();
        }
        held.1.push_back(asker.to_owned());
    }

    fn state(&self, asker: &str) -> Asker {
        let held = self.0.lock().expect("askers");
        if held.1.iter().any(|a| a == asker) {
            Asker::Gone
        } else if held.0.contains(asker) {
            Asker::Alive
        } else {
            Asker::Unseen
        }
    }

    /// Why the request's asker no longer waits, if it does not.
    fn gone(&self, asker: &str, arrived: Instant) -> Option<&'static str> {
        match self.state(asker) {
            Asker::Alive => None,
            Asker::Gone => Some("asker_gone"),
            Asker::Unseen if arrived.elapsed() >= ASKER_GRACE => Some("asker_unseen"),
            Asker::Unseen => None,
        }
    }
}

/// The reasons of `lalb_actor_eval_requests_abandoned_total`.
pub const ABANDON_REASONS: [&str; 3] = ["asker_gone", "asker_unseen", "timeout"];

/// Checks an evaluation query in the Zenoh callback: a malformed request, one for another
/// run, environment or simulator settings, or one over the actor's limits, is refused at once
/// with the reason; a good one goes to the actor thread.
pub(crate) fn accept_eval(
    query: Query,
    run: &str,
    (env, digest): (&str, &str),
    (settings, limits): (&EvalSettings, &EvalLimits),
    queue: &mpsc::Sender<PendingEval>,
    metrics: &ActorMetrics,
) {
    let request = match query
        .payload()
        .map(|p| decode::<EvalRequest>(&p.to_bytes()))
    {
        None => Err((
            "malformed",
            "an evaluation query needs an EvalRequest payload".to_owned(),
        )),
        Some(Err(e)) => Err(("malformed", format!("bad evaluation request: {e}"))),
        Some(Ok(r)) if r.run_id != run => Err((
            "run",
            format!(
                "evaluation request for run {:?}; this actor is in run {run:?}",
                r.run_id
            ),
        )),
        Some(Ok(r)) if r.env_id != env => Err((
            "env",
            format!(
                "evaluation request for environment {:?}; this actor runs {env:?}",
                r.env_id
            ),
        )),
        Some(Ok(r)) if r.env_digest != digest => Err((
            "env",
            format!(
                "evaluation request for a layout {env:?} with fingerprint {}; this actor's \
                 {env:?} has fingerprint {digest}: the same name, another layout",
                r.env_digest
            ),
        )),
        Some(Ok(r)) if r.settings.as_ref().is_some_and(|s| s != settings) => Err((
            "sim",
            format!(
                "evaluation request for {}; this actor runs {settings} (its config's \
                 [sim.robot], [sim.physics], [sim.reward] or sim.start_yaw_jitter_deg differ)",
                r.settings.as_ref().expect("a request's settings")
            ),
        )),
        Some(Ok(r)) if r.targets.len() > limits.max_targets as usize => Err((
            "over_limit",
            format!(
                "evaluation request of {} targets: over this actor's \
                 service.eval_max_targets = {}; split the set, or raise the limit in the \
                 actors' config",
                r.targets.len(),
                limits.max_targets
            ),
        )),
        Some(Ok(r)) if r.max_env_steps > limits.max_env_steps => Err((
            "over_limit",
            format!(
                "evaluation request with a step limit of {} env steps: over this actor's \
                 service.eval_max_env_steps = {}; ask for fewer (--max-steps), or raise the \
                 limit in the actors' config",
                r.max_env_steps, limits.max_env_steps
            ),
        )),
        Some(Ok(r)) => Ok(r),
    };
    match request {
        Ok(r) => {
            if let Err(mpsc::SendError((query, ..))) = queue.send((query, r, Instant::now())) {
                let _ = query.reply_err("the actor is stopping").wait();
            }
        }
        Err((reason, message)) => refuse(&query, reason, message, metrics),
    }
}

/// The reasons of `lalb_actor_eval_requests_refused_total`.
pub const REFUSE_REASONS: [&str; 6] = ["malformed", "run", "env", "sim", "over_limit", "no_policy"];

/// Answers a request with why it is refused, counted by `reason` and logged.
fn refuse(query: &Query, reason: &'static str, message: String, metrics: &ActorMetrics) {
    metrics
        .eval_requests_refused
        .with_label_values(&[reason])
        .inc();
    tracing::warn!(reason, "refused an evaluation request: {message}");
    let _ = query.reply_err(message).wait();
}

/// A request being run: the targets left, and the policy and simulator it runs with.
struct Running {
    query: Query,
    request: EvalRequest,
    arrived: Instant,
    next: usize,
    policy: Policy,
    policy_version: u64,
    sim: Sim,
}

/// The actor thread's evaluation work: the queue, the request under way, and how much time
/// evaluation may take before the next training episode.
pub(crate) struct Evaluations {
    queue: mpsc::Receiver<PendingEval>,
    running: Option<Running>,
    /// Seconds of evaluation allowed before the next training episode (negative: overspent
    /// by the last target).
    credit: f64,
    share: f64,
}

impl Evaluations {
    pub(crate) fn new(queue: mpsc::Receiver<PendingEval>, limits: &EvalLimits) -> Self {
        Self {
            queue,
            running: None,
            credit: 0.0,
            share: limits.share,
        }
    }

    /// A training episode of `seconds` ended: evaluation earns its share of the time. What
    /// was not spent is not carried over, so a request arriving later gets no burst.
    pub(crate) fn trained(&mut self, seconds: f64) {
        let earned = if self.share >= 1.0 {
            f64::INFINITY
        } else {
            seconds * self.share / (1.0 - self.share)
        };
        self.credit = self.credit.min(0.0) + earned;
    }

    /// Runs waiting requests' targets while evaluation has credit, or for up to
    /// [`IDLE_SLICE`] while `idle` (training is held back by the rate limiter or has no replay
    /// server; the caller asks again after it): between targets it stops at shutdown, and
    /// drops a request whose asker has stopped waiting. Returns the targets run.
    pub(crate) fn serve(
        &mut self,
        idle: bool,
        askers: &Askers,
        newest: &NewestPolicy,
        config: &ActorServiceConfig,
        shutdown: &CancellationToken,
        metrics: &ActorMetrics,
    ) -> Result<u64, SimError> {
        let (mut run, slice) = (0, Instant::now());
        while !shutdown.is_cancelled()
            && (self.credit > 0.0 || (idle && slice.elapsed() < IDLE_SLICE))
        {
            let Some(mut r) = self
                .running
                .take()
                .or_else(|| self.start(newest, config, metrics))
            else {
                break;
            };
            let give_up = r.arrived + Duration::from_millis(r.request.timeout_ms);
            let abandoned = askers
                .gone(&r.request.asker, r.arrived)
                .or((Instant::now() >= give_up).then_some("timeout"));
            if let Some(reason) = abandoned {
                metrics
                    .eval_requests_abandoned
                    .with_label_values(&[reason])
                    .inc();
                tracing::warn!(
                    asker = r.request.asker,
                    reason,
                    "evaluation request given up: its asker stopped waiting"
                );
                continue;
            }
            let Some(t) = r.request.targets.get(r.next).copied() else {
                continue; // all answered: the reply ends as the query drops
            };
            let start = Instant::now();
            let e = run_greedy(
                &mut r.sim,
                &mut r.policy,
                t.goal,
                r.request.seed.wrapping_add(u64::from(t.index)),
                None,
            )?;
            let seconds = start.elapsed().as_secs_f64();
            self.credit -= seconds;
            metrics.eval_seconds.inc_by(seconds);
            run += 1;
            r.next += 1;
            metrics
                .eval_targets
                .with_label_values(&[e.outcome.name()])
                .inc();
            let result = EvalReply::Target(EvalTargetResult {
                index: t.index,
                episode: TargetEpisode {
                    goal: t.goal,
                    outcome: e.outcome,
                    steps: e.steps,
                    episode_return: e.episode_return,
                    final_distance_m: e.final_distance_m,
                    final_position: e.final_position,
                },
                actor_id: config.actor_id,
                policy_version: r.policy_version,
            });
            match r
                .query
                .reply(r.query.key_expr().clone(), encode(&result))
                .wait()
            {
                Ok(()) => self.running = Some(r),
                Err(e) => tracing::warn!("evaluation reply not sent, request abandoned: {e}"),
            }
        }
        Ok(run)
    }

    /// Takes the next request off the queue and accepts it (with the newest policy), or
    /// refuses it where the actor has no policy yet.
    fn start(
        &mut self,
        newest: &NewestPolicy,
        config: &ActorServiceConfig,
        metrics: &ActorMetrics,
    ) -> Option<Running> {
        loop {
            let (query, request, arrived) = self.queue.try_recv().ok()?;
            let Some((id, policy)) = newest.current() else {
                let message = format!(
                    "actor {} has no policy yet: it is still in the random warm-up",
                    config.actor_id
                );
                refuse(&query, "no_policy", message, metrics);
                continue;
            };
            let sim_config = SimConfig {
                max_env_steps: request.max_env_steps,
                ..config.sim.clone()
            };
            let sim = match Sim::new(sim_config, config.layout.clone()) {
                Ok(sim) => sim,
                Err(e) => {
                    let message = format!("building the evaluation simulator: {e}");
                    refuse(&query, "sim", message, metrics);
                    continue;
                }
            };
            let accepted = EvalReply::Accepted {
                actor_id: config.actor_id,
                policy_version: id.policy_version,
                targets: request.targets.len() as u32,
                settings: config.sim.eval_settings(),
            };
            if query
                .reply(query.key_expr().clone(), encode(&accepted))
                .wait()
                .is_err()
            {
                continue;
            }
            tracing::info!(
                targets = request.targets.len(),
                policy_version = id.policy_version,
                "evaluating"
            );
            return Some(Running {
                query,
                request,
                arrived,
                next: 0,
                policy: Policy::clone(&policy),
                policy_version: id.policy_version,
                sim,
            });
        }
    }
}
