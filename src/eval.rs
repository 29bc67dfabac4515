//! `lalb eval`: run every target of a set with a greedy policy (an episode ends when the target
//! is reached) and report the paper's Table 4 row: targets, success rate, average steps over the
//! successes, maximum steps. Offline, the policy is a checkpoint's, or several checkpoints' as
//! an ensemble whose critics choose each action (or, as a reference, a hand-written controller
//! drives), and the targets run in parallel over the machine's cores; with `--cluster`, the set
//! goes over Zenoh to the actors of a running cluster, which run it with their current policy
//! between training episodes (`crate::eval_cluster`).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::evaluate::{Ensemble, Member, run_episode, run_greedy};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
use lalb_learner::Learner;
use lalb_proto::{
    ACTION_DIM, Critics, EvalSettings, Goal, OBS_DIM, Obs, Outcome, Policy, TargetEpisode,
};
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::run_dir::RunDir;

#[derive(Args)]
pub struct EvalArgs {
    /// A run directory (its checkpoints/learner.ckpt and config.toml) or a checkpoint file.
    /// Given more than once, the checkpoints act as an ensemble: at each env step the action
    /// run is the candidate that the members' critics rate highest on average (min(Q1, Q2)).
    #[arg(long, required_unless_present_any = ["cluster", "controller"], conflicts_with_all = ["cluster", "controller"])]
    checkpoint: Vec<PathBuf>,
    /// Candidate actions per checkpoint at each env step: its greedy action and, above 1, that
    /// many minus one drawn as its policy explores (seeded by the target's reset seed); the
    /// critics choose among them. 1 with one checkpoint is the plain greedy policy.
    #[arg(long, default_value_t = 1, requires = "checkpoint")]
    candidates: usize,
    /// Run the set with a hand-written controller instead of a policy: `gait`, the reference
    /// of what rolling toward the target with local obstacle avoidance reaches, `planned`, the
    /// gait along a route planned round the obstacles (the demonstrator), or `random`.
    #[arg(long, conflicts_with = "cluster")]
    controller: Option<ControllerKind>,
    /// Run the checkpoint's actor as trained, not the average of its weights that a learner
    /// with `policy_average` > 0 publishes (refused for a checkpoint that keeps no average).
    #[arg(long, requires = "checkpoint")]
    online_actor: bool,
    /// A run config. For `--controller`: its simulator settings (default: the built-in ones).
    /// For `--cluster`: only the actors running its simulator settings take the set, and its
    /// `[service] run_id` is the default of `--run-id` (without it, the actors' own settings,
    /// which must then be the same for all). A checkpoint runs with its run directory's
    /// config.toml, or, given as a file, the built-in settings.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Target set (CSV `x,y` or JSON), checked against the environment first.
    #[arg(long)]
    targets: PathBuf,
    /// Environment: a built-in layout or a layout file [default: `--config`'s `[train] env`,
    /// else train].
    #[arg(long)]
    env: Option<String>,
    /// Step limit of one evaluation episode, in env steps.
    #[arg(long, default_value_t = 500)]
    max_steps: u32,
    /// Seed of the reset seeds (the start heading); target i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Threads; default: every core (offline only).
    #[arg(long, conflicts_with = "cluster")]
    threads: Option<usize>,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
    /// Write eval.csv (one row per target), eval.json and targets.png here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    pub cluster: crate::eval_cluster::ClusterArgs,
}

/// One target's episode, and who ran it.
#[derive(Clone, Debug)]
pub struct TargetResult {
    pub episode: TargetEpisode,
    /// The policy version that ran it (offline: the checkpoint's optimiser steps).
    pub policy_version: u64,
    /// The actor that ran it (`None` offline).
    pub actor: Option<u32>,
}

/// An `eval.json` read back: the fields of [`EvalReport`] that `lalb compare` and
/// `lalb experiment` use. A field that a report of an older build lacks is `None`, so a reader
/// tells "not recorded" from a value; a file without the row itself is not an evaluation.
#[derive(Clone, Debug, Deserialize)]
pub struct EvalRecord {
    pub env: String,
    pub env_digest: Option<String>,
    /// `sim_digest` and `start_yaw_jitter_deg`, where the report records them.
    #[serde(flatten)]
    pub settings: Option<EvalSettings>,
    pub opt_steps: Option<u64>,
    pub targets: usize,
    pub targets_digest: Option<String>,
    pub answered: usize,
    pub complete: bool,
    pub reached: usize,
    pub success_rate: f64,
    pub avg_steps: Option<f64>,
    pub max_steps: Option<u32>,
    pub max_steps_limit: u32,
}

impl EvalRecord {
    /// Reads `path`; an error names the file and what is missing.
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not an evaluation report", path.display()))
    }
}

/// The Table 4 row, and where it came from.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub env: String,
    /// The layout's fingerprint (`EnvLayout::digest`): which environment, not only its name.
    pub env_digest: String,
    /// What the set ran under besides the layout (`sim_digest`, the fingerprint of the robot,
    /// physics and reward settings, and `start_yaw_jitter_deg`): a checkpoint's run
    /// directory's config.toml (the built-in settings for a checkpoint file), `--config`'s for
    /// a controller, the answering actors' (one for all) in a cluster.
    #[serde(flatten)]
    pub settings: Option<EvalSettings>,
    /// `checkpoint`, `cluster`, or the controller's name (`gait`, `planned`, `random`).
    pub source: &'static str,
    /// The checkpoint file (offline only).
    pub checkpoint: Option<PathBuf>,
    /// The checkpoint's optimiser steps (offline only).
    pub opt_steps: Option<u64>,
    /// Whether the policy run was the average of the checkpoint's actor weights
    /// (`learner.policy_average` > 0 without `--online-actor`; offline checkpoints only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub averaged_policy: Option<bool>,
    /// Several checkpoints, or candidates drawn per step: how the critics chose (offline only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ensemble: Option<EnsembleReport>,
    /// Oldest and newest policy version that ran a target.
    pub policy_versions: Option<[u64; 2]>,
    /// Targets in the set.
    pub targets: usize,
    /// The set's fingerprint (`targets::digest`): which targets, not only how many.
    pub targets_digest: String,
    /// Targets that ran and were answered. Below `targets`, the report is incomplete.
    pub answered: usize,
    /// Whether every target of the set was answered.
    pub complete: bool,
    pub reached: usize,
    /// Reached over answered targets.
    pub success_rate: f64,
    /// Mean env steps of the successful episodes (`null` without one).
    pub avg_steps: Option<f64>,
    /// Most env steps of a successful episode (`null` without one).
    pub max_steps: Option<u32>,
    pub max_steps_limit: u32,
    /// Mean distance from the body centre to the target at the end over the answered targets,
    /// m: how near the failures came.
    pub mean_final_distance_m: Option<f64>,
    /// Actors that took part (cluster only), by id.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub actors: Vec<u32>,
    /// Why the report is incomplete, or what an actor refused (cluster only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub problems: Vec<String>,
}

/// An evaluation whose critics chose the actions among several checkpoints' or drawn candidates.
#[derive(Clone, Debug, Serialize)]
pub struct EnsembleReport {
    /// Every member's checkpoint file, in the order given (the first is `checkpoint`).
    pub checkpoints: Vec<PathBuf>,
    /// Each member's optimiser steps.
    pub opt_steps: Vec<u64>,
    /// Candidate actions each member proposed per env step (its greedy action first).
    pub candidates: usize,
    /// Share of the env steps at which each member's proposal was run.
    pub chosen_share: Vec<f64>,
}

/// Loads the policy and the simulator settings a checkpoint was trained with.
pub(crate) fn load(checkpoint: &Path) -> Result<(Learner, SimConfig, PathBuf)> {
    let (ckpt, sim) = if checkpoint.is_dir() {
        let cfg_path = RunDir::config_path(checkpoint);
        let sim = if cfg_path.exists() {
            RunConfig::load(Some(&cfg_path))?.sim
        } else {
            SimConfig::default()
        };
        let ckpt = RunDir::checkpoint_path(checkpoint);
        if !ckpt.exists() {
            bail!(
                "{} holds no checkpoint ({} does not exist): give a run directory or a checkpoint file",
                checkpoint.display(),
                ckpt.display()
            );
        }
        (ckpt, sim)
    } else {
        (checkpoint.to_owned(), SimConfig::default())
    };
    // Every checkpoint error names the file.
    let learner = Learner::load_checkpoint(&ckpt).context("loading the checkpoint")?;
    let c = learner.config();
    if (c.obs_dim, c.action_dim) != (OBS_DIM, ACTION_DIM) {
        bail!(
            "checkpoint {} has observations of {} and actions of {} values; this robot has {OBS_DIM} and {ACTION_DIM}",
            ckpt.display(),
            c.obs_dim,
            c.action_dim
        );
    }
    Ok((learner, sim, ckpt))
}

/// Shows `d/n targets evaluated`: a bar with its rate and time left on a terminal, a line at
/// every tenth otherwise.
pub(crate) fn progress(done: usize, n: usize) {
    static BAR: std::sync::OnceLock<indicatif::ProgressBar> = std::sync::OnceLock::new();
    let bar = BAR.get_or_init(|| crate::progress::bar(n as u64, 0, "targets evaluated"));
    if !bar.is_hidden() {
        bar.set_position(done as u64);
        if done == n {
            bar.finish();
        }
    } else if done.is_multiple_of((n / 10).max(1)) || done == n {
        eprintln!("evaluated {done}/{n} targets");
    }
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.max_steps == 0 {
        bail!("--max-steps 0: must be at least 1 env step");
    }
    // --config is refused with a checkpoint here, to say why; --online-actor here because
    // clap's `requires` gives way where the required flag conflicts with one given.
    if let (Some(config), false) = (&args.config, args.checkpoint.is_empty()) {
        bail!(
            "--config {}: a checkpoint runs with its run directory's config.toml (a checkpoint file with the built-in settings); --config is for --controller or --cluster",
            config.display()
        );
    }
    if args.online_actor && args.checkpoint.is_empty() {
        bail!("--online-actor needs --checkpoint: it picks which of a checkpoint's actors runs");
    }
    let ignored = args.cluster.cluster_only_flags();
    if !args.cluster.cluster && !ignored.is_empty() {
        bail!(
            "{} {} --cluster: an offline evaluation uses no network",
            ignored.join(", "),
            if ignored.len() == 1 { "needs" } else { "need" }
        );
    }
    let run_config = args
        .config
        .as_deref()
        .map(|path| RunConfig::load(Some(path)))
        .transpose()?;
    let env = match (&args.env, &run_config) {
        (Some(env), _) => env.clone(),
        (None, Some(c)) => c.train.env.clone(),
        (None, None) => "train".to_owned(),
    };
    let layout = EnvLayout::load(&env)?;
    let targets = crate::targets::read_usable(&args.targets, &layout, "; nothing was run")?;
    // Where the results go is settled before anything runs, so no evaluation is lost to a
    // bad --out after it; the directories made for a refused one (--out and its missing
    // parents, innermost first) go again.
    let made: Vec<PathBuf> = args
        .out
        .iter()
        .flat_map(|dir| dir.ancestors())
        .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
        .map(Path::to_path_buf)
        .collect();
    let result = evaluate_into_out(&args, run_config.as_ref(), &layout, &targets);
    if result.is_err() {
        // Only while empty: whatever the evaluation wrote before failing stays.
        for dir in &made {
            if std::fs::remove_dir(dir).is_err() {
                break;
            }
        }
    }
    result
}

/// `run` once the set is read: makes and checks `--out`, evaluates, reports. `run_config` is
/// `--config`'s.
fn evaluate_into_out(
    args: &EvalArgs,
    run_config: Option<&RunConfig>,
    layout: &EnvLayout,
    targets: &[Goal],
) -> Result<()> {
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out {}: creating it", dir.display()))?;
        for file in REPORT_FILES {
            let path = dir.join(file);
            if path.is_dir() {
                bail!(
                    "--out {}: {} is a directory, where the evaluation writes its {file}; nothing was run",
                    dir.display(),
                    path.display()
                );
            }
        }
    }
    let report = match (args.checkpoint.first(), args.controller) {
        (Some(_), _) if args.checkpoint.len() > 1 || args.candidates != 1 => {
            evaluate_ensemble(args, layout, targets)?
        }
        (Some(checkpoint), _) => {
            let (learner, sim_config, ckpt) = load(checkpoint)?;
            let version = learner.opt_steps();
            let policy = policy_of(args.online_actor, &learner, &ckpt)?;
            let (mut report, results, _) = offline(
                args,
                Driver::Policy(Box::new(policy), version),
                sim_config,
                layout,
                targets,
            )?;
            report.checkpoint = Some(ckpt);
            report.opt_steps = Some(version);
            report.averaged_policy = Some(learner.policy_is_averaged() && !args.online_actor);
            (report, results)
        }
        (None, Some(kind)) => {
            let sim_config = run_config.map_or_else(SimConfig::default, |c| c.sim.clone());
            let (mut report, results, _) =
                offline(args, Driver::Controller(kind), sim_config, layout, targets)?;
            report.source = kind.name();
            (report, results)
        }
        (None, None) => crate::eval_cluster::run(
            &args.cluster,
            run_config,
            layout,
            targets,
            args.max_steps,
            args.seed,
        )?,
    };
    let (report, results) = report;
    if report.answered == 0 {
        bail!(
            "no target of {} was evaluated: {}",
            args.targets.display(),
            report.problems.join("; ")
        );
    }
    write_report(args, layout, &report, targets, &results)?;
    if !report.complete {
        bail!(
            "incomplete: {} of {} targets answered ({}); the row above covers only those",
            report.answered,
            report.targets,
            report.problems.join("; ")
        );
    }
    Ok(())
}

/// The policy `lalb eval` runs from a checkpoint: the published one (the average of the
/// actor's weights where one is kept) or, with `--online-actor`, the actor as trained.
fn policy_of(online_actor: bool, learner: &Learner, ckpt: &Path) -> Result<Policy> {
    let version = learner.opt_steps();
    if online_actor && !learner.policy_is_averaged() {
        bail!(
            "--online-actor: checkpoint {} keeps no average of the actor's weights (learner.policy_average = 0), so its policy is the actor as trained already",
            ckpt.display()
        );
    }
    let weights = if online_actor {
        learner.export_online_policy("eval", version)
    } else {
        learner.export_policy("eval", version)
    };
    Ok(Policy::new(weights)?)
}

/// Checkpoints loaded as one [`Ensemble`], and what they are.
pub(crate) struct LoadedEnsemble {
    pub ensemble: Ensemble,
    /// The members' common simulator settings.
    pub sim: SimConfig,
    pub files: Vec<PathBuf>,
    pub opt_steps: Vec<u64>,
    /// Whether every member runs the average of its actor's weights.
    pub averaged: bool,
}

/// The most candidate actions a checkpoint proposes per env step (`--candidates`): 1024
/// already makes an evaluation episode three orders of magnitude slower than greedy.
pub(crate) const MAX_CANDIDATES: usize = 1024;

/// Loads several checkpoints (or one, to draw candidates) as an ensemble whose critics choose
/// each action. The members must agree on the simulator, the discount and the reward scale,
/// or their critics' values would not be comparable.
pub(crate) fn load_ensemble(
    checkpoints: &[PathBuf],
    online_actor: bool,
    candidates: usize,
) -> Result<LoadedEnsemble> {
    if candidates == 0 {
        bail!("--candidates 0: each checkpoint proposes at least its greedy action");
    }
    if candidates > MAX_CANDIDATES {
        bail!(
            "--candidates {candidates}: at most {MAX_CANDIDATES}; every candidate costs each member's critics an evaluation at every env step"
        );
    }
    let mut members = Vec::new();
    let mut files: Vec<PathBuf> = Vec::new();
    let mut opt_steps = Vec::new();
    let mut averaged = true;
    let mut first: Option<(SimConfig, f32, f32)> = None;
    for checkpoint in checkpoints {
        let (learner, sim, ckpt) = load(checkpoint)?;
        let c = learner.config();
        match &first {
            None => first = Some((sim, c.gamma, c.reward_scale)),
            Some((sim0, gamma0, scale0)) => {
                if *sim0 != sim {
                    bail!(
                        "checkpoints {} and {} were trained with different simulator settings ([sim] of their config.toml), so their critics rate different tasks",
                        files[0].display(),
                        ckpt.display()
                    );
                }
                if (*gamma0, *scale0) != (c.gamma, c.reward_scale) {
                    bail!(
                        "checkpoint {} has gamma {} and reward scale {}, checkpoint {} has {} and {}: their critics' values are not comparable",
                        files[0].display(),
                        gamma0,
                        scale0,
                        ckpt.display(),
                        c.gamma,
                        c.reward_scale
                    );
                }
            }
        }
        members.push(Member {
            policy: policy_of(online_actor, &learner, &ckpt)?,
            critics: Critics::new(learner.export_critics())?,
            td3_noise_std: c.td3.exploration_noise,
        });
        opt_steps.push(learner.opt_steps());
        averaged &= learner.policy_is_averaged() && !online_actor;
        files.push(ckpt);
    }
    let Some((sim, ..)) = first else {
        bail!("no checkpoint given");
    };
    Ok(LoadedEnsemble {
        ensemble: Ensemble::new(members, candidates),
        sim,
        files,
        opt_steps,
        averaged,
    })
}

/// `lalb eval` with an ensemble: the Table 4 row, and how the critics chose.
fn evaluate_ensemble(
    args: &EvalArgs,
    layout: &EnvLayout,
    targets: &[Goal],
) -> Result<(EvalReport, Vec<Option<TargetResult>>)> {
    let loaded = load_ensemble(&args.checkpoint, args.online_actor, args.candidates)?;
    let (mut report, results, chosen) = offline(
        args,
        Driver::Ensemble(Box::new(loaded.ensemble), loaded.opt_steps[0]),
        loaded.sim,
        layout,
        targets,
    )?;
    report.checkpoint = loaded.files.first().cloned();
    report.opt_steps = loaded.opt_steps.first().copied();
    report.averaged_policy = Some(loaded.averaged);
    report.ensemble = Some(EnsembleReport {
        checkpoints: loaded.files,
        opt_steps: loaded.opt_steps,
        candidates: args.candidates,
        chosen_share: {
            let total = chosen.iter().sum::<u64>().max(1) as f64;
            chosen.iter().map(|&c| c as f64 / total).collect()
        },
    });
    Ok((report, results))
}

/// What drives an offline evaluation: a checkpoint's greedy policy (with its optimiser steps),
/// an ensemble (with its first member's), or a hand-written controller.
#[derive(Clone)]
enum Driver {
    Policy(Box<Policy>, u64),
    Ensemble(Box<Ensemble>, u64),
    Controller(ControllerKind),
}

/// Runs every target with `driver` over the machine's cores. Also returns, for an ensemble,
/// the env steps at which each member's proposal was run.
fn offline(
    args: &EvalArgs,
    driver: Driver,
    mut sim_config: SimConfig,
    layout: &EnvLayout,
    targets: &[Goal],
) -> Result<(EvalReport, Vec<Option<TargetResult>>, Vec<u64>)> {
    sim_config.max_env_steps = args.max_steps;
    let version = match &driver {
        Driver::Policy(_, version) | Driver::Ensemble(_, version) => *version,
        // 0: no policy's actions (as in the episodes' own policy_version).
        Driver::Controller(_) => 0,
    };
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, targets.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<TargetResult>>> = Mutex::new(vec![None; targets.len()]);
    let chosen = std::thread::scope(|scope| -> Result<Vec<u64>> {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                let (sim_config, layout, mut driver) =
                    (sim_config.clone(), layout.clone(), driver.clone());
                let (next, done, results) = (&next, &done, &results);
                scope.spawn(move || -> Result<Vec<u64>> {
                    let mut sim = Sim::new(sim_config, layout)?;
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&goal) = targets.get(i) else {
                            return Ok(match &driver {
                                Driver::Ensemble(e, _) => e.chosen().to_vec(),
                                _ => Vec::new(),
                            });
                        };
                        let seed = args.seed.wrapping_add(i as u64);
                        let e = match &mut driver {
                            Driver::Policy(policy, _) => {
                                run_greedy(&mut sim, policy, goal, seed, None)?
                            }
                            Driver::Ensemble(ensemble, _) => {
                                ensemble.reset(seed);
                                let mut act = |_: &Sim, obs: &Obs| ensemble.act(obs);
                                run_episode(&mut sim, &mut act, goal, seed, None)?
                            }
                            Driver::Controller(kind) => {
                                let mut c = Controller::new(*kind, seed);
                                let mut act = |sim: &Sim, _: &Obs| c.act(sim);
                                run_episode(&mut sim, &mut act, goal, seed, None)?
                            }
                        };
                        results.lock().unwrap()[i] = Some(TargetResult {
                            episode: TargetEpisode {
                                goal,
                                outcome: e.outcome,
                                steps: e.steps,
                                episode_return: e.episode_return,
                                final_distance_m: e.final_distance_m,
                                final_position: e.final_position,
                            },
                            policy_version: version,
                            actor: None,
                        });
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, targets.len());
                    }
                })
            })
            .collect();
        let mut chosen = Vec::new();
        for w in workers {
            let c = w
                .join()
                .map_err(|_| anyhow::anyhow!("an evaluation thread panicked"))??;
            chosen.resize(c.len().max(chosen.len()), 0);
            for (sum, c) in chosen.iter_mut().zip(c) {
                *sum += c;
            }
        }
        Ok(chosen)
    })?;
    let results = results.into_inner().unwrap();
    let mut report = summarise(layout, targets, &results, args.max_steps);
    report.settings = Some(sim_config.eval_settings());
    // Every target has run here: a missing result is a bug, and never counts as a success.
    if !report.complete {
        bail!(
            "{} target(s) were not run",
            report.targets - report.answered
        );
    }
    Ok((report, results, chosen))
}

/// The Table 4 row over the answered targets; unanswered ones make the report incomplete.
pub(crate) fn summarise(
    layout: &EnvLayout,
    targets: &[Goal],
    results: &[Option<TargetResult>],
    max_steps_limit: u32,
) -> EvalReport {
    let answered: Vec<&TargetResult> = results.iter().flatten().collect();
    let reached: Vec<u32> = answered
        .iter()
        .filter(|r| r.episode.outcome == Outcome::Reached)
        .map(|r| r.episode.steps)
        .collect();
    let versions = answered.iter().map(|r| r.policy_version);
    let mut actors: Vec<u32> = answered.iter().filter_map(|r| r.actor).collect();
    actors.sort_unstable();
    actors.dedup();
    EvalReport {
        env: layout.name.clone(),
        env_digest: layout.digest(),
        settings: None,
        source: "checkpoint",
        checkpoint: None,
        opt_steps: None,
        averaged_policy: None,
        ensemble: None,
        policy_versions: versions
            .clone()
            .min()
            .zip(versions.max())
            .map(|(a, b)| [a, b]),
        targets: results.len(),
        targets_digest: crate::targets::digest(targets),
        answered: answered.len(),
        complete: answered.len() == results.len(),
        reached: reached.len(),
        success_rate: if answered.is_empty() {
            0.0
        } else {
            reached.len() as f64 / answered.len() as f64
        },
        avg_steps: (!reached.is_empty())
            .then(|| reached.iter().map(|&s| f64::from(s)).sum::<f64>() / reached.len() as f64),
        max_steps: reached.iter().copied().max(),
        max_steps_limit,
        mean_final_distance_m: (!answered.is_empty()).then(|| {
            answered
                .iter()
                .map(|r| f64::from(r.episode.final_distance_m))
                .sum::<f64>()
                / answered.len() as f64
        }),
        actors,
        problems: Vec::new(),
    }
}

/// What `--out DIR` holds after an evaluation.
const REPORT_FILES: [&str; 3] = ["eval.csv", "eval.json", "targets.png"];

/// Prints the row (or the JSON report), then writes `--out`: eval.csv with one row per target
/// of the set (`not_run` for an unanswered one), eval.json and targets.png.
fn write_report(
    args: &EvalArgs,
    layout: &EnvLayout,
    report: &EvalReport,
    targets: &[Goal],
    results: &[Option<TargetResult>],
) -> Result<()> {
    if args.json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        let fmt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.1}"));
        println!("| targets | success | avg steps | max steps |");
        println!("|---|---|---|---|");
        println!(
            "| {}{} | {:.1} % | {} | {} |",
            report.answered,
            if report.complete {
                String::new()
            } else {
                format!(" of {} (INCOMPLETE)", report.targets)
            },
            100.0 * report.success_rate,
            fmt(report.avg_steps),
            report.max_steps.map_or("—".into(), |m| m.to_string())
        );
    }
    // `run` made the directory before any target ran.
    if let Some(dir) = &args.out {
        let mut csv = String::from(
            "target,x,y,outcome,steps,return,final_distance_m,final_x,final_y,policy_version,actor\n",
        );
        for (i, (goal, r)) in targets.iter().zip(results).enumerate() {
            let row = match r {
                Some(r) => format!(
                    "{},{},{},{},{},{},{},{},{},{},{}",
                    i + 1,
                    goal[0],
                    goal[1],
                    r.episode.outcome.name(),
                    r.episode.steps,
                    r.episode.episode_return,
                    r.episode.final_distance_m,
                    r.episode.final_position[0],
                    r.episode.final_position[1],
                    r.policy_version,
                    r.actor.map_or(String::new(), |a| a.to_string())
                ),
                None => format!("{},{},{},not_run,,,,,,,", i + 1, goal[0], goal[1]),
            };
            csv.push_str(&row);
            csv.push('\n');
        }
        let write = |file: &str, text: String| {
            let path = dir.join(file);
            std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
        };
        write("eval.csv", csv)?;
        write("eval.json", serde_json::to_string_pretty(report)?)?;
        // Each answered target drawn at its place in its outcome's colour.
        let points: Vec<(Goal, Outcome)> = results
            .iter()
            .flatten()
            .map(|r| (r.episode.goal, r.episode.outcome))
            .collect();
        let reached = points
            .iter()
            .filter(|(_, o)| *o == Outcome::Reached)
            .count();
        let title = format!(
            "lalb eval on {}: {reached} of {} targets reached",
            layout.name,
            targets.len()
        );
        lalb_figures::targets_view(layout, &points, &title, &dir.join("targets.png"))?;
    }
    Ok(())
}
