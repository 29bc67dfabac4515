//! Evaluation inside a running cluster (`lalb eval --cluster`). The asker finds the actors of the
//! run by their liveliness tokens, splits the target set among them and sends each its share on
//! `lalb/<run>/eval/<actor>`; each actor runs its share greedily with its current policy between
//! training episodes and replies once per target. Shares an actor refused (no policy yet) or
//! left unanswered (it stopped) go to the actors that answered, in rounds, until every target is
//! answered or the deadline passes; what is still unanswered then makes the report incomplete.
//! While it waits the asker holds a liveliness token, `lalb/<run>/alive/eval-asker/<its session
//! id>`; once the token goes, however the command ends, the actors drop what is left of its
//! shares.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use lalb_actor::sim::EnvLayout;
use lalb_proto::keys::{self, Role};
use lalb_proto::{EvalReply, EvalRequest, EvalSettings, EvalTarget, Goal, decode, encode};
use zenoh::query::ConsolidationMode;

use crate::report::{EvalReport, TargetResult, summarise};
use crate::{EvalError, Evaluation};

/// One evaluation by a cluster's actors, over a session the caller opened.
pub struct Cluster<'a> {
    pub session: &'a zenoh::Session,
    pub run_id: &'a str,
    pub layout: &'a EnvLayout,
    pub targets: &'a [Goal],
    /// Step limit of one evaluation episode, at most `MAX_EPISODE_STEPS`.
    pub max_steps: u32,
    /// Target i resets with seed + i (its start heading).
    pub seed: u64,
    /// The settings an actor must run to take a share, or `None` for the actors' own, which
    /// must then be one for all.
    pub settings: Option<EvalSettings>,
    /// How long to look for actors before giving up.
    pub discover: Duration,
    /// How long the whole set may take; targets unanswered by then are not run.
    pub timeout: Duration,
    /// Where the session looks for actors (its endpoints, or "peers found by this session"),
    /// for the error when none answer.
    pub endpoints: String,
    /// Called with (targets answered, targets) after each answer.
    pub progress: &'a (dyn Fn(usize, usize) + Sync),
}

/// Evaluates the set on the actors of a running cluster. While it runs a liveliness token
/// says that this asker still waits; it goes when this returns.
pub async fn evaluate(c: &Cluster<'_>) -> Result<Evaluation, EvalError> {
    // While this token lives the actors run its shares; once it goes (the asker ends, however
    // it ends, the process killed too) they drop what is left of them.
    let asker = c.session.zid().to_string();
    let key = keys::alive(c.run_id, Role::EvalAsker, &asker);
    let token = c
        .session
        .liveliness()
        .declare_token(&key)
        .await
        .map_err(EvalError::zenoh(format!(
            "declaring the liveliness token {key}"
        )))?;
    let round = Round { c, asker: &asker };
    let result = round.evaluate().await;
    let _ = token.undeclare().await;
    let (report, results) = result?;
    Ok(Evaluation { report, results })
}

struct Round<'a> {
    c: &'a Cluster<'a>,
    /// The id of this asker's liveliness token (its session's).
    asker: &'a str,
}

impl Round<'_> {
    /// The ids of the actors present, retried until one shows or `within` passes.
    async fn discover(&self, within: Duration) -> Result<Vec<u32>, EvalError> {
        let key = keys::all_alive(self.c.run_id, Role::Actor);
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = self
                .c
                .session
                .liveliness()
                .get(&key)
                .timeout(left.max(Duration::from_millis(100)))
                .await
                .map_err(EvalError::zenoh(format!("liveliness query {key}")))?;
            let mut found = BTreeSet::new();
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result()
                    && let Some(id) = keys::alive_id(sample.key_expr().as_str(), Role::Actor)
                    && let Ok(id) = id.parse::<u32>()
                {
                    found.insert(id);
                }
            }
            if !found.is_empty() {
                return Ok(found.into_iter().collect());
            }
            if Instant::now() >= deadline {
                return Err(EvalError::NoActors {
                    run: self.c.run_id.to_owned(),
                    at: self.c.endpoints.clone(),
                    key: key.to_string(),
                    within_s: within.as_secs_f64(),
                });
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }

    async fn evaluate(&self) -> Result<(EvalReport, Vec<Option<TargetResult>>), EvalError> {
        let c = self.c;
        let timeout = c.timeout;
        let mut actors = self.discover(c.discover).await?;
        let deadline = Instant::now() + timeout;
        let n = c.targets.len();
        let mut results: Vec<Option<TargetResult>> = vec![None; n];
        let mut problems = Vec::new();
        let mut answered = 0;
        // The settings of the actors that accepted a share, and which actors those are.
        let mut sims: Vec<(EvalSettings, BTreeSet<u32>)> = Vec::new();
        eprintln!(
            "sending {n} targets to {} actor(s) of run {:?}: {:?}",
            actors.len(),
            c.run_id,
            actors
        );
        loop {
            let pending: Vec<usize> = (0..n).filter(|&i| results[i].is_none()).collect();
            if pending.is_empty() {
                break;
            }
            if actors.is_empty() {
                problems.push("no actor is left to run the rest".to_owned());
                break;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                problems.push(format!("timed out after {} s", timeout.as_secs_f64()));
                break;
            }
            // Round robin over the actors, so each gets near and far targets alike.
            let mut shares: Vec<(u32, Vec<EvalTarget>)> =
                actors.iter().map(|&a| (a, Vec::new())).collect();
            for (k, &i) in pending.iter().enumerate() {
                shares[k % actors.len()].1.push(EvalTarget {
                    index: i as u32,
                    goal: c.targets[i],
                });
            }
            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
            for (actor, share) in &shares {
                if share.is_empty() {
                    continue;
                }
                let request = EvalRequest {
                    run_id: c.run_id.to_owned(),
                    env_id: c.layout.name.clone(),
                    env_digest: c.layout.digest(),
                    settings: c.settings.clone(),
                    max_env_steps: c.max_steps,
                    seed: c.seed,
                    timeout_ms: left.as_millis() as u64,
                    asker: self.asker.to_owned(),
                    targets: share.clone(),
                };
                let replies = c
                    .session
                    .get(keys::eval(c.run_id, *actor))
                    .payload(encode(&request))
                    // Every reply shares the key: consolidation would keep only the last.
                    .consolidation(ConsolidationMode::None)
                    .timeout(left)
                    .await
                    .map_err(EvalError::zenoh(format!(
                        "evaluation query to actor {actor}"
                    )))?;
                let (tx, actor) = (tx.clone(), *actor);
                tokio::spawn(async move {
                    while let Ok(reply) = replies.recv_async().await {
                        let r = match reply.result() {
                            Ok(s) => Ok(s.payload().to_bytes().to_vec()),
                            Err(e) => {
                                Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned())
                            }
                        };
                        let _ = tx.send((actor, r));
                    }
                });
            }
            drop(tx);
            let mut keep = Vec::new();
            let mut answers = vec![0usize; shares.len()];
            let mut refused = vec![false; shares.len()];
            let mut accepted = vec![false; shares.len()];
            // Each actor's replies, as they come; the channel closes when every query has
            // ended (its actor dropped it, or the deadline passed).
            while let Some((actor, r)) = rx.recv().await {
                let slot = shares
                    .iter()
                    .position(|(a, _)| *a == actor)
                    .expect("a share");
                let bytes = match r {
                    Ok(bytes) => bytes,
                    // After its acceptance an error ends the share (the deadline, or the actor
                    // stopping): counted below as answered short, not as a refusal.
                    Err(reason) if accepted[slot] => {
                        problems.push(format!("actor {actor}: {reason}"));
                        continue;
                    }
                    Err(reason) => {
                        refused[slot] = true;
                        problems.push(format!("actor {actor} refused: {reason}"));
                        continue;
                    }
                };
                match decode::<EvalReply>(&bytes) {
                    Ok(EvalReply::Accepted {
                        policy_version,
                        settings,
                        ..
                    }) => {
                        if let Some(wanted) = c.settings.as_ref().filter(|w| **w != settings) {
                            refused[slot] = true;
                            problems.push(format!(
                                "actor {actor} took its share under {settings}, not {wanted}; its results are ignored"
                            ));
                            continue;
                        }
                        accepted[slot] = true;
                        tracing::debug!(actor, policy_version, %settings, "share accepted");
                        match sims.iter_mut().find(|(s, _)| *s == settings) {
                            Some((_, actors)) => {
                                actors.insert(actor);
                            }
                            None => sims.push((settings, BTreeSet::from([actor]))),
                        }
                        if sims.len() > 1 {
                            return Err(EvalError::MixedSettings(sims));
                        }
                    }
                    // Results count only from a share accepted under known settings.
                    Ok(EvalReply::Target(t)) if !accepted[slot] => {
                        if !refused[slot] {
                            problems.push(format!(
                                "actor {actor} answered target {} without accepting its share; ignored",
                                t.index as usize + 1
                            ));
                        }
                    }
                    Ok(EvalReply::Target(t)) => {
                        let i = t.index as usize;
                        let ours = shares[slot].1.iter().any(|s| s.index == t.index);
                        if !ours || c.targets.get(i) != Some(&t.episode.goal) {
                            problems.push(format!(
                                "actor {actor} answered target {} at ({}, {}), which it was not sent; ignored",
                                i + 1,
                                t.episode.goal[0],
                                t.episode.goal[1]
                            ));
                            continue;
                        }
                        if results[i].is_none() {
                            results[i] = Some(TargetResult {
                                episode: t.episode,
                                policy_version: t.policy_version,
                                actor: Some(actor),
                            });
                            answers[slot] += 1;
                            answered += 1;
                            (c.progress)(answered, n);
                        }
                    }
                    Err(e) => problems.push(format!("actor {actor} sent a bad reply: {e}")),
                }
            }
            // An actor that ran its whole share may take more; one that refused or stopped
            // short (it shut down, or the deadline passed) is not asked again.
            for (slot, (actor, share)) in shares.iter().enumerate() {
                if share.is_empty() || (!refused[slot] && answers[slot] == share.len()) {
                    keep.push(*actor);
                } else if !refused[slot] {
                    problems.push(format!(
                        "actor {actor} answered {} of its {} targets",
                        answers[slot],
                        share.len()
                    ));
                }
            }
            actors = keep;
        }
        let mut report = summarise(c.layout, c.targets, &results, c.max_steps);
        report.source = "cluster";
        report.settings = sims.into_iter().next().map(|(settings, _)| settings);
        report.problems = problems;
        Ok((report, results))
    }
}
