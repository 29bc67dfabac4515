//! `lalb eval`: run every target of a set with the greedy policy of a checkpoint (an episode
//! ends when the target is reached), in parallel over the machine's cores, and report the
//! paper's Table 4 row: targets, success rate, average steps over the successes, maximum steps.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
use lalb_learner::Learner;
use lalb_proto::{ACTION_DIM, Goal, OBS_DIM, Outcome, Policy};
use serde::Serialize;

use crate::config::RunConfig;
use crate::run_dir::RunDir;

#[derive(Args)]
pub struct EvalArgs {
    /// A run directory (its checkpoints/learner.ckpt and config.toml) or a checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Target set (CSV `x,y` or JSON), checked against the environment first.
    #[arg(long)]
    targets: PathBuf,
    /// Environment: a built-in layout or a layout file.
    #[arg(long, default_value = "train")]
    env: String,
    /// Step limit of one evaluation episode, in env steps.
    #[arg(long, default_value_t = 500)]
    max_steps: u32,
    /// Seed of the reset seeds (the start heading); target i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Threads; default: every core.
    #[arg(long)]
    threads: Option<usize>,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
    /// Write eval.csv (one row per target), eval.json and targets.png here.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// One target's episode.
#[derive(Clone, Debug, Serialize)]
pub struct TargetResult {
    pub x: f32,
    pub y: f32,
    pub outcome: &'static str,
    pub steps: u32,
    #[serde(rename = "return")]
    pub episode_return: f64,
}

/// The Table 4 row.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub env: String,
    pub checkpoint: PathBuf,
    pub opt_steps: u64,
    pub targets: usize,
    pub reached: usize,
    pub success_rate: f64,
    /// Mean env steps of the successful episodes (`null` without one).
    pub avg_steps: Option<f64>,
    /// Most env steps of a successful episode (`null` without one).
    pub max_steps: Option<u32>,
    pub max_steps_limit: u32,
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
        (RunDir::checkpoint_path(checkpoint), sim)
    } else {
        (checkpoint.to_owned(), SimConfig::default())
    };
    let learner = Learner::load_checkpoint(&ckpt)
        .with_context(|| format!("loading the checkpoint {}", ckpt.display()))?;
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

/// Runs one target greedily until it is reached, the robot leaves the arena, or the limit;
/// appends the body centre after reset and after every env step to `path` if given.
pub(crate) fn run_target(
    sim: &mut Sim,
    policy: &mut Policy,
    goal: Goal,
    seed: u64,
    mut path: Option<&mut Vec<[f32; 3]>>,
) -> Result<TargetResult> {
    let mut obs = sim.reset(goal, seed)?;
    let mut episode_return = 0.0;
    let mut steps = 0;
    if let Some(p) = path.as_mut() {
        p.push(sim.body_position());
    }
    let outcome = loop {
        let action = policy.greedy(&obs);
        let s = sim.step(&action)?;
        steps += 1;
        episode_return += f64::from(s.reward);
        obs = s.obs;
        if let Some(p) = path.as_mut() {
            p.push(sim.body_position());
        }
        if s.reached {
            break Outcome::Reached;
        }
        if s.flags.out_of_bounds {
            break Outcome::OutOfBounds;
        }
        if s.truncated || s.terminal {
            break Outcome::Truncated;
        }
    };
    Ok(TargetResult {
        x: goal[0],
        y: goal[1],
        outcome: outcome.name(),
        steps,
        episode_return,
    })
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.max_steps == 0 {
        bail!("--max-steps 0: must be at least 1 env step");
    }
    let layout = EnvLayout::load(&args.env)?;
    let targets = match crate::targets::read(&args.targets, &layout)? {
        Ok(t) => t,
        Err(problems) => {
            for p in &problems {
                eprintln!("{}: {}: {}", args.targets.display(), p.place, p.reason);
            }
            bail!(
                "{}: {} bad target(s) for {}; nothing was run",
                args.targets.display(),
                problems.len(),
                layout.name
            );
        }
    };
    let (learner, mut sim_config, ckpt) = load(&args.checkpoint)?;
    sim_config.max_env_steps = args.max_steps;
    let policy = Policy::new(learner.export_policy("eval", learner.opt_steps()))?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, targets.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<TargetResult>>> = Mutex::new(vec![None; targets.len()]);
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    std::thread::scope(|scope| -> Result<()> {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                let (sim_config, layout, mut policy) =
                    (sim_config.clone(), layout.clone(), policy.clone());
                let (next, done, results, targets) = (&next, &done, &results, &targets);
                scope.spawn(move || -> Result<()> {
                    let mut sim = Sim::new(sim_config, layout)?;
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&goal) = targets.get(i) else {
                            return Ok(());
                        };
                        let r = run_target(
                            &mut sim,
                            &mut policy,
                            goal,
                            args.seed.wrapping_add(i as u64),
                            None,
                        )?;
                        results.lock().unwrap()[i] = Some(r);
                        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                        let n = targets.len();
                        if (tty && d % (n / 100).max(1) == 0) || d % (n / 10).max(1) == 0 || d == n
                        {
                            eprint!("{}evaluated {d}/{n} targets", if tty { "\r" } else { "" });
                            if !tty || d == n {
                                eprintln!();
                            }
                        }
                    }
                })
            })
            .collect();
        for w in workers {
            w.join()
                .map_err(|_| anyhow::anyhow!("an evaluation thread panicked"))??;
        }
        Ok(())
    })?;
    // Every target has run: a missing result would be a bug, never a success.
    let results: Vec<TargetResult> = results
        .into_inner()
        .unwrap()
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.with_context(|| format!("target {} was not run", i + 1)))
        .collect::<Result<_>>()?;
    let reached: Vec<u32> = results
        .iter()
        .filter(|r| r.outcome == Outcome::Reached.name())
        .map(|r| r.steps)
        .collect();
    let report = EvalReport {
        env: layout.name.clone(),
        checkpoint: ckpt,
        opt_steps: learner.opt_steps(),
        targets: results.len(),
        reached: reached.len(),
        success_rate: reached.len() as f64 / results.len() as f64,
        avg_steps: (!reached.is_empty())
            .then(|| reached.iter().map(|&s| f64::from(s)).sum::<f64>() / reached.len() as f64),
        max_steps: reached.iter().copied().max(),
        max_steps_limit: args.max_steps,
    };
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut csv = String::from("target,x,y,outcome,steps,return\n");
        for (i, r) in results.iter().enumerate() {
            csv.push_str(&format!(
                "{},{},{},{},{},{}\n",
                i + 1,
                r.x,
                r.y,
                r.outcome,
                r.steps,
                r.episode_return
            ));
        }
        std::fs::write(dir.join("eval.csv"), csv)?;
        std::fs::write(
            dir.join("eval.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        // Each target drawn at its place, ringed in its outcome's colour.
        let points: Vec<(Vec<[f32; 3]>, Goal, Outcome)> = results
            .iter()
            .map(|r| {
                let outcome = Outcome::ALL
                    .into_iter()
                    .find(|o| o.name() == r.outcome)
                    .expect("an outcome name");
                (vec![[r.x, r.y, 0.0]], [r.x, r.y], outcome)
            })
            .collect();
        let refs: Vec<_> = points.iter().map(|(p, g, o)| (p, *g, *o)).collect();
        crate::render::top_view(&layout, &refs, &dir.join("targets.png"))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let fmt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.1}"));
        println!("| targets | success | avg steps | max steps |");
        println!("|---|---|---|---|");
        println!(
            "| {} | {:.1} % | {} | {} |",
            report.targets,
            100.0 * report.success_rate,
            fmt(report.avg_steps),
            report.max_steps.map_or("—".into(), |m| m.to_string())
        );
    }
    Ok(())
}
