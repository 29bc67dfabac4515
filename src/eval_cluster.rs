//! `lalb eval --cluster`: evaluation inside a running cluster. The CLI finds the actors of the
//! run by their liveliness tokens, splits the target set among them and sends each its share on
//! `lalb/<run>/eval/<actor>`; each actor runs its share greedily with its current policy between
//! training episodes and replies once per target. Shares an actor refused (no policy yet) or
//! left unanswered (it stopped) go to the actors that answered, in rounds, until every target is
//! answered or the deadline passes; what is still unanswered then makes the report incomplete.
//! While it waits the CLI holds a liveliness token, `lalb/<run>/alive/eval-asker/<its session
//! id>`; once the token goes, however the command ends, the actors drop what is left of its
//! shares.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use clap::Args;
use lalb_actor::sim::EnvLayout;
use lalb_proto::keys::{self, Role};
use lalb_proto::{EvalReply, EvalRequest, EvalSettings, EvalTarget, Goal, decode, encode};
use zenoh::query::ConsolidationMode;

use crate::config::RunConfig;
use crate::eval::{EvalReport, TargetResult, progress, summarise};
use crate::net::{self, ZenohArgs};
use crate::security::NetRole;

#[derive(Args, Clone, Debug)]
pub struct ClusterArgs {
    /// Send the set over Zenoh to the actors of a running cluster, which run it with their
    /// current policy, instead of loading a checkpoint.
    #[arg(long)]
    pub cluster: bool,
    /// The run whose actors evaluate: its config's `[service] run_id` [default: `--config`'s,
    /// else lalb].
    #[arg(long)]
    pub run_id: Option<String>,
    /// Seconds to look for actors before giving up with an error [default: 5].
    #[arg(long, allow_hyphen_values = true)]
    pub discover_timeout_s: Option<f64>,
    /// Seconds the whole set may take; targets unanswered by then are reported as not run
    /// [default: 600].
    #[arg(long, allow_hyphen_values = true)]
    pub timeout_s: Option<f64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    const WEEK_S: f64 = 7.0 * 24.0 * 3600.0;
    if !(s.is_finite() && s > 0.0 && s <= WEEK_S) {
        bail!("{flag} {s}: must be a positive number of seconds, at most a week ({WEEK_S})");
    }
    Ok(Duration::from_secs_f64(s))
}

impl ClusterArgs {
    /// The flags given that only an evaluation by the cluster reads, by name.
    pub fn cluster_only_flags(&self) -> Vec<&'static str> {
        [
            ("--run-id", self.run_id.is_some()),
            ("--discover-timeout-s", self.discover_timeout_s.is_some()),
            ("--timeout-s", self.timeout_s.is_some()),
        ]
        .into_iter()
        .filter_map(|(flag, given)| given.then_some(flag))
        .chain(self.zenoh.given_flags())
        .collect()
    }
}

/// Evaluates `targets` on the actors of a running cluster. `run` is the run config given
/// with `--config`, if any: its run id is the default of `--run-id`, and only actors of its
/// simulator settings run the set.
pub fn run(
    args: &ClusterArgs,
    run: Option<&RunConfig>,
    layout: &EnvLayout,
    targets: &[Goal],
    max_steps: u32,
    seed: u64,
) -> Result<(EvalReport, Vec<Option<TargetResult>>)> {
    let run_id = args
        .run_id
        .as_deref()
        .or(run.map(|c| c.service.run_id.as_str()))
        .unwrap_or("lalb");
    keys::check_chunk("--run-id", run_id)?;
    let limit = lalb_proto::episode::MAX_EPISODE_STEPS;
    if max_steps as usize > limit {
        bail!("--max-steps {max_steps}: an actor runs at most {limit} env steps per target");
    }
    let discover = seconds(
        "--discover-timeout-s",
        args.discover_timeout_s.unwrap_or(5.0),
    )?;
    let timeout = seconds("--timeout-s", args.timeout_s.unwrap_or(600.0))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (session, _) = net::open_session(&args.zenoh, NetRole::Eval, run_id).await?;
        // While this token lives the actors run its shares; once it goes (this command ends,
        // however it ends, the process killed too) they drop what is left of them.
        let asker = session.zid().to_string();
        let key = keys::alive(run_id, Role::EvalAsker, &asker);
        let token = session
            .liveliness()
            .declare_token(&key)
            .await
            .map_err(|e| {
                anyhow!(
                    "declaring the liveliness token {key}: {}",
                    crate::net::zenoh_error(e)
                )
            })?;
        let round = Round {
            session: &session,
            run: run_id,
            layout,
            targets,
            max_steps,
            seed,
            settings: run.map(|c| c.sim.eval_settings()),
            asker: &asker,
        };
        let result = round.evaluate(discover, timeout, &args.zenoh).await;
        let _ = token.undeclare().await;
        let _ = session.close().await;
        result
    })
}

/// Why actors of several settings cannot answer one set: their results would be one row of
/// several robots or tasks.
fn mixed_settings(sims: &[(EvalSettings, BTreeSet<u32>)]) -> String {
    let each: Vec<String> = sims
        .iter()
        .map(|(settings, actors)| {
            let ids: Vec<String> = actors.iter().map(u32::to_string).collect();
            let who = if actors.len() == 1 { "actor" } else { "actors" };
            format!("{who} {} under {settings}", ids.join(", "))
        })
        .collect();
    format!(
        "the actors run different simulator settings ({}: their configs' [sim.robot], [sim.physics], [sim.reward] or sim.start_yaw_jitter_deg differ), so their results are not one evaluation; give --config with the run's config to evaluate on the actors of its settings only",
        each.join("; ")
    )
}

/// What one evaluation needs from the command line.
struct Round<'a> {
    session: &'a zenoh::Session,
    run: &'a str,
    layout: &'a EnvLayout,
    targets: &'a [Goal],
    max_steps: u32,
    seed: u64,
    /// The settings an actor must run to take a share (`--config`'s), or `None` for the
    /// actors' own, which must then be one for all.
    settings: Option<EvalSettings>,
    /// The id of this command's liveliness token (its session's).
    asker: &'a str,
}

impl Round<'_> {
    /// The ids of the actors present, retried until one shows or `within` passes.
    async fn discover(&self, within: Duration, zenoh: &ZenohArgs) -> Result<Vec<u32>> {
        let key = keys::all_alive(self.run, Role::Actor);
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = self
                .session
                .liveliness()
                .get(&key)
                .timeout(left.max(Duration::from_millis(100)))
                .await
                .map_err(|e| anyhow!("liveliness query {key}: {}", crate::net::zenoh_error(e)))?;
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
                let at = match (&zenoh.zenoh_config, zenoh.connect.is_empty()) {
                    (_, false) => zenoh.connect.join(", "),
                    (Some(path), true) => {
                        format!(
                            "peers found by this session (--zenoh-config {})",
                            path.display()
                        )
                    }
                    (None, true) => "peers found by this session".to_owned(),
                };
                bail!(
                    "no actors of run {:?} are present at {at}: no liveliness token matched {key} within {} s; start the cluster, or check --run-id and the endpoints (--connect, --zenoh-config)",
                    self.run,
                    within.as_secs_f64()
                );
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }

    async fn evaluate(
        &self,
        discover: Duration,
        timeout: Duration,
        zenoh: &ZenohArgs,
    ) -> Result<(EvalReport, Vec<Option<TargetResult>>)> {
        let mut actors = self.discover(discover, zenoh).await?;
        let deadline = Instant::now() + timeout;
        let n = self.targets.len();
        let mut results: Vec<Option<TargetResult>> = vec![None; n];
        let mut problems = Vec::new();
        let mut answered = 0;
        // The settings of the actors that accepted a share, and which actors those are.
        let mut sims: Vec<(EvalSettings, BTreeSet<u32>)> = Vec::new();
        eprintln!(
            "sending {n} targets to {} actor(s) of run {:?}: {:?}",
            actors.len(),
            self.run,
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
                    goal: self.targets[i],
                });
            }
            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
            for (actor, share) in &shares {
                if share.is_empty() {
                    continue;
                }
                let request = EvalRequest {
                    run_id: self.run.to_owned(),
                    env_id: self.layout.name.clone(),
                    env_digest: self.layout.digest(),
                    settings: self.settings.clone(),
                    max_env_steps: self.max_steps,
                    seed: self.seed,
                    timeout_ms: left.as_millis() as u64,
                    asker: self.asker.to_owned(),
                    targets: share.clone(),
                };
                let replies = self
                    .session
                    .get(keys::eval(self.run, *actor))
                    .payload(encode(&request))
                    // Every reply shares the key: consolidation would keep only the last.
                    .consolidation(ConsolidationMode::None)
                    .timeout(left)
                    .await
                    .map_err(|e| {
                        anyhow!(
                            "evaluation query to actor {actor}: {}",
                            crate::net::zenoh_error(e)
                        )
                    })?;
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
                        if let Some(wanted) = self.settings.as_ref().filter(|w| **w != settings) {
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
                            bail!("{}", mixed_settings(&sims));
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
                        if !ours || self.targets.get(i) != Some(&t.episode.goal) {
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
                            progress(answered, n);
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
        let mut report = summarise(self.layout, self.targets, &results, self.max_steps);
        report.source = "cluster";
        report.settings = sims.into_iter().next().map(|(settings, _)| settings);
        report.problems = problems;
        Ok((report, results))
    }
}
