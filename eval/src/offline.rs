//! An evaluation on this machine: every target of a set run by a checkpoint's greedy policy,
//! by several checkpoints as an ensemble whose critics choose each action, or by a hand-written
//! controller, the targets in parallel over the machine's cores.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::evaluate::{GreedyEpisode, run_episode, run_greedy};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
use lalb_learner::Learner;
use lalb_proto::{ACTION_DIM, Goal, OBS_DIM, Obs, Policy, TargetEpisode};
use lalb_run::{RunConfig, RunDir};

use crate::EvalError;
use crate::critics::{Critics, Ensemble, Member};
use crate::report::{EnsembleReport, EvalReport, TargetResult, summarise};

/// What every offline evaluation is given: the set and how each target runs.
#[derive(Clone, Copy)]
pub struct Offline<'a> {
    pub layout: &'a EnvLayout,
    pub targets: &'a [Goal],
    /// Step limit of one evaluation episode, in env steps.
    pub max_steps: u32,
    /// Target i resets with seed + i (its start heading).
    pub seed: u64,
    /// Threads; `None`: every core.
    pub threads: Option<usize>,
    /// Called with (targets done, targets) after each target.
    pub progress: &'a (dyn Fn(usize, usize) + Sync),
}

/// An evaluation's row and each target's episode (`None`: not run).
pub struct Evaluation {
    pub report: EvalReport,
    pub results: Vec<Option<TargetResult>>,
}

/// Runs the set with one checkpoint's policy: the published one (the average of the actor's
/// weights where one is kept) or, with `online_actor`, the actor as trained. `checkpoint` is a
/// run directory (its checkpoint runs with its config.toml's simulator) or a checkpoint file
/// (the built-in simulator).
pub fn checkpoint(
    o: &Offline,
    checkpoint: &Path,
    online_actor: bool,
) -> Result<Evaluation, EvalError> {
    let (learner, sim_config, ckpt) = load(checkpoint)?;
    let version = learner.opt_steps();
    let policy = policy_of(online_actor, &learner, &ckpt)?;
    let (mut e, _) = offline(o, Driver::Policy(Box::new(policy), version), sim_config)?;
    e.report.checkpoint = Some(ckpt);
    e.report.opt_steps = Some(version);
    e.report.averaged_policy = Some(learner.policy_is_averaged() && !online_actor);
    Ok(e)
}

/// Runs the set with a hand-written controller under `sim`.
pub fn controller(
    o: &Offline,
    kind: ControllerKind,
    sim: SimConfig,
) -> Result<Evaluation, EvalError> {
    let (mut e, _) = offline(o, Driver::Controller(kind), sim)?;
    e.report.source = kind.name();
    Ok(e)
}

/// Runs the set with several checkpoints (or one drawing `candidates` actions) as an ensemble:
/// at each env step, the candidate the members' critics rate highest on average runs. The
/// report says how often each member's proposal ran.
pub fn ensemble(
    o: &Offline,
    checkpoints: &[PathBuf],
    online_actor: bool,
    candidates: usize,
) -> Result<Evaluation, EvalError> {
    let loaded = load_ensemble(checkpoints, online_actor, candidates)?;
    let (mut e, chosen) = offline(
        o,
        Driver::Ensemble(Box::new(loaded.ensemble), loaded.opt_steps[0]),
        loaded.sim,
    )?;
    let report = &mut e.report;
    report.checkpoint = loaded.files.first().cloned();
    report.opt_steps = loaded.opt_steps.first().copied();
    report.averaged_policy = Some(loaded.averaged);
    report.ensemble = Some(EnsembleReport {
        checkpoints: loaded.files,
        opt_steps: loaded.opt_steps,
        candidates,
        chosen_share: {
            let total = chosen.iter().sum::<u64>().max(1) as f64;
            chosen.iter().map(|&c| c as f64 / total).collect()
        },
    });
    Ok(e)
}

/// Loads the policy and the simulator settings a checkpoint was trained with.
pub fn load(checkpoint: &Path) -> Result<(Learner, SimConfig, PathBuf), EvalError> {
    let (ckpt, sim) = if checkpoint.is_dir() {
        let cfg_path = RunDir::config_path(checkpoint);
        let sim = if cfg_path.exists() {
            RunConfig::load(Some(&cfg_path))?.sim
        } else {
            SimConfig::default()
        };
        let ckpt = RunDir::checkpoint_path(checkpoint);
        if !ckpt.exists() {
            return Err(EvalError::NoCheckpoint {
                dir: checkpoint.to_owned(),
                ckpt,
            });
        }
        (ckpt, sim)
    } else {
        (checkpoint.to_owned(), SimConfig::default())
    };
    // Every checkpoint error names the file.
    let learner = Learner::load_checkpoint(&ckpt).map_err(EvalError::Checkpoint)?;
    let c = learner.config();
    if (c.obs_dim, c.action_dim) != (OBS_DIM, ACTION_DIM) {
        return Err(EvalError::RobotSize {
            ckpt,
            obs_dim: c.obs_dim,
            action_dim: c.action_dim,
        });
    }
    Ok((learner, sim, ckpt))
}

/// The policy `lalb eval` runs from a checkpoint: the published one (the average of the
/// actor's weights where one is kept) or, with `--online-actor`, the actor as trained.
fn policy_of(online_actor: bool, learner: &Learner, ckpt: &Path) -> Result<Policy, EvalError> {
    let version = learner.opt_steps();
    if online_actor && !learner.policy_is_averaged() {
        return Err(EvalError::NoAverage {
            ckpt: ckpt.to_owned(),
        });
    }
    let weights = if online_actor {
        learner.export_online_policy("eval", version)
    } else {
        learner.export_policy("eval", version)
    };
    Ok(Policy::new(weights)?)
}

/// Checkpoints loaded as one [`Ensemble`], and what they are.
pub struct LoadedEnsemble {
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
pub const MAX_CANDIDATES: usize = 1024;

/// One greedy episode to `goal` from a reset with `seed`, by one checkpoint's policy or, with
/// several checkpoints or `candidates` above 1, by their ensemble; with the body centre after
/// the reset and after every env step (`lalb plot episode`).
pub fn episode(
    checkpoints: &[PathBuf],
    candidates: usize,
    layout: &EnvLayout,
    goal: Goal,
    seed: u64,
    max_steps: u32,
) -> Result<(GreedyEpisode, Vec<[f32; 3]>), EvalError> {
    let mut path = Vec::new();
    let episode = if let ([checkpoint], 1) = (checkpoints, candidates) {
        let (learner, mut sim_config, _) = load(checkpoint)?;
        sim_config.max_env_steps = max_steps;
        let mut policy = Policy::new(learner.export_policy("plot", learner.opt_steps()))?;
        let mut sim = Sim::new(sim_config, layout.clone())?;
        run_greedy(&mut sim, &mut policy, goal, seed, Some(&mut path))?
    } else {
        let mut loaded = load_ensemble(checkpoints, false, candidates)?;
        loaded.sim.max_env_steps = max_steps;
        let mut sim = Sim::new(loaded.sim, layout.clone())?;
        let ensemble = &mut loaded.ensemble;
        ensemble.reset(seed);
        let mut act = |_: &Sim, obs: &Obs| ensemble.act(obs);
        run_episode(&mut sim, &mut act, goal, seed, Some(&mut path))?
    };
    Ok((episode, path))
}

/// Loads several checkpoints (or one, to draw candidates) as an ensemble whose critics choose
/// each action. The members must agree on the simulator, the discount and the reward scale,
/// or their critics' values would not be comparable.
pub fn load_ensemble(
    checkpoints: &[PathBuf],
    online_actor: bool,
    candidates: usize,
) -> Result<LoadedEnsemble, EvalError> {
    if candidates == 0 || candidates > MAX_CANDIDATES {
        return Err(EvalError::Candidates { candidates });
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
                    return Err(EvalError::OtherSim {
                        first: files[0].clone(),
                        other: ckpt,
                    });
                }
                if (*gamma0, *scale0) != (c.gamma, c.reward_scale) {
                    return Err(EvalError::OtherValues {
                        first: files[0].clone(),
                        first_values: (*gamma0, *scale0),
                        other: ckpt,
                        other_values: (c.gamma, c.reward_scale),
                    });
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
        return Err(EvalError::NoCheckpointGiven);
    };
    Ok(LoadedEnsemble {
        ensemble: Ensemble::new(members, candidates),
        sim,
        files,
        opt_steps,
        averaged,
    })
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
    o: &Offline,
    driver: Driver,
    mut sim_config: SimConfig,
) -> Result<(Evaluation, Vec<u64>), EvalError> {
    let Offline {
        layout, targets, ..
    } = *o;
    sim_config.max_env_steps = o.max_steps;
    let version = match &driver {
        Driver::Policy(_, version) | Driver::Ensemble(_, version) => *version,
        // 0: no policy's actions (as in the episodes' own policy_version).
        Driver::Controller(_) => 0,
    };
    let threads = o
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, targets.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<TargetResult>>> = Mutex::new(vec![None; targets.len()]);
    let chosen = std::thread::scope(|scope| -> Result<Vec<u64>, EvalError> {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                let (sim_config, layout, mut driver) =
                    (sim_config.clone(), layout.clone(), driver.clone());
                let (next, done, results) = (&next, &done, &results);
                scope.spawn(move || -> Result<Vec<u64>, EvalError> {
                    let mut sim = Sim::new(sim_config, layout)?;
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&goal) = targets.get(i) else {
                            return Ok(match &driver {
                                Driver::Ensemble(e, _) => e.chosen().to_vec(),
                                _ => Vec::new(),
                            });
                        };
                        let seed = o.seed.wrapping_add(i as u64);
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
                        (o.progress)(done.fetch_add(1, Ordering::Relaxed) + 1, targets.len());
                    }
                })
            })
            .collect();
        let mut chosen = Vec::new();
        for w in workers {
            let c = w.join().map_err(|_| EvalError::Panicked)??;
            chosen.resize(c.len().max(chosen.len()), 0);
            for (sum, c) in chosen.iter_mut().zip(c) {
                *sum += c;
            }
        }
        Ok(chosen)
    })?;
    let results = results.into_inner().unwrap();
    let mut report = summarise(layout, targets, &results, o.max_steps);
    report.settings = Some(sim_config.eval_settings());
    // Every target has run here: a missing result is a bug, and never counts as a success.
    if !report.complete {
        return Err(EvalError::NotRun {
            missing: report.targets - report.answered,
        });
    }
    Ok((Evaluation { report, results }, chosen))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_controller_runs_every_target_alike_on_one_thread_or_two() {
        let layout = EnvLayout::load("train").unwrap();
        let targets = crate::targets::generate(&layout, 4, 3).unwrap();
        let calls = AtomicUsize::new(0);
        let progress = |done: usize, n: usize| {
            assert!(done <= n);
            calls.fetch_add(1, Ordering::Relaxed);
        };
        let run = |threads| {
            let o = Offline {
                layout: &layout,
                targets: &targets,
                max_steps: 40,
                seed: 5,
                threads: Some(threads),
                progress: &progress,
            };
            controller(&o, ControllerKind::Gait, SimConfig::default()).unwrap()
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(
            calls.load(Ordering::Relaxed),
            8,
            "one call per target and run"
        );
        let r = &one.report;
        assert_eq!(
            (r.source, r.targets, r.answered, r.complete),
            ("gait", 4, 4, true)
        );
        assert_eq!(r.max_steps_limit, 40);
        assert_eq!(r.targets_digest, crate::targets::digest(&targets));
        assert_eq!(r.settings, Some(SimConfig::default().eval_settings()));
        let episodes = |e: &Evaluation| -> Vec<TargetEpisode> {
            e.results
                .iter()
                .map(|r| r.clone().unwrap().episode)
                .collect()
        };
        assert_eq!(
            episodes(&one),
            episodes(&two),
            "the threads change no episode"
        );
        for (t, e) in targets.iter().zip(episodes(&one)) {
            assert_eq!(e.goal, *t);
            assert!(e.steps >= 1 && e.steps <= 40);
        }
    }

    #[test]
    fn a_run_directory_without_a_checkpoint_is_named() {
        let dir = std::env::temp_dir().join(format!("lalb-offline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = load(&dir).err().unwrap();
        assert!(matches!(e, EvalError::NoCheckpoint { .. }), "{e}");
        assert!(e.to_string().contains("holds no checkpoint"), "{e}");
        for candidates in [0, MAX_CANDIDATES + 1] {
            let e = load_ensemble(std::slice::from_ref(&dir), false, candidates)
                .err()
                .unwrap();
            assert!(matches!(e, EvalError::Candidates { .. }), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
