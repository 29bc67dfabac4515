//! `lalb plot curve`: the learning curve of one or more runs, the mean return of each episode
//! and the 100 before it (the paper's Figure 8), as SVG or PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use lalb_figures::{Curve, Trajectory};
use lalb_run::RunDir;

#[derive(Args)]
pub struct PlotArgs {
    #[command(subcommand)]
    command: PlotCommand,
}

#[derive(Subcommand)]
enum PlotCommand {
    /// Mean return of each episode and the 100 before it, one line per run.
    Curve {
        /// Run directories (their metrics.csv) or metrics CSV files.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Output picture, .svg or .png.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        /// Episodes averaged: each point is the mean of its episode and this many before it.
        #[arg(long, default_value_t = 100)]
        window: usize,
    },
    /// One greedy evaluation episode's path over the arena (the paper's Figures 3, 4, 6, 7).
    Episode {
        /// A run directory or a checkpoint file; given more than once, the checkpoints act as
        /// the ensemble of `lalb eval`, their critics choosing each action.
        #[arg(long, required = true)]
        checkpoint: Vec<PathBuf>,
        /// Candidate actions per checkpoint at each env step, as for `lalb eval`.
        #[arg(long, default_value_t = 1)]
        candidates: usize,
        /// Environment: a built-in layout or a layout file.
        #[arg(long, default_value = "train")]
        env: String,
        /// The target X,Y; default: the layout's training target.
        #[arg(long, value_parser = crate::sim_cmd::parse_goal, allow_hyphen_values = true)]
        target: Option<[f32; 2]>,
        /// Reset seed (the start heading).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 500)]
        max_steps: u32,
        /// Output picture, .svg or .png.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
}

/// The episode returns of a run's metrics CSV, in episode order.
pub fn read_returns(run: &Path) -> Result<Vec<f64>> {
    let path = if run.is_dir() {
        RunDir::csv_path(run)
    } else {
        run.to_owned()
    };
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading the metrics CSV {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let Some(col) = header.iter().position(|h| *h == "return") else {
        bail!("{}: no \"return\" column in its header", path.display());
    };
    // Demonstrations (the gait's episodes) are not the policy's: left out of its curve.
    let demo_col = header.iter().position(|h| *h == "demonstration");
    let mut returns = Vec::new();
    let rows: Vec<&str> = lines.collect();
    for (i, line) in rows.iter().enumerate() {
        // A last row with fewer columns than the header was cut short by a killed run (a
        // resume sets it aside too): not an episode.
        if i + 1 == rows.len() && line.split(',').count() < header.len() {
            eprintln!(
                "lalb plot: {} line {}: fewer columns than its header (a row cut short), left out",
                path.display(),
                i + 2
            );
            continue;
        }
        if demo_col.is_some_and(|c| line.split(',').nth(c) == Some("1")) {
            continue;
        }
        let Some(field) = line.split(',').nth(col) else {
            bail!(
                "{} line {}: missing the return column",
                path.display(),
                i + 2
            );
        };
        let value = field.parse::<f64>().with_context(|| {
            format!(
                "{} line {}: return {field:?} is not a number",
                path.display(),
                i + 2
            )
        })?;
        if !value.is_finite() {
            bail!(
                "{} line {}: return {field:?} is not a finite number",
                path.display(),
                i + 2
            );
        }
        returns.push(value);
    }
    if returns.is_empty() {
        bail!("{}: no episodes yet", path.display());
    }
    Ok(returns)
}

/// The mean of each value and the `window` before it, each summed afresh so that one huge
/// value does not leave its rounding in the means after it.
pub fn trailing_mean(values: &[f64], window: usize) -> Vec<f64> {
    (0..values.len())
        .map(|i| {
            let w = &values[i.saturating_sub(window)..=i];
            let n = w.len() as f64;
            match w.iter().sum::<f64>() {
                sum if sum.is_finite() => sum / n,
                // Finite values near f64::MAX overflow their sum, not their mean.
                _ => w.iter().map(|v| v / n).sum(),
            }
        })
        .collect()
}

pub fn run(args: PlotArgs) -> Result<()> {
    match args.command {
        PlotCommand::Curve { runs, out, window } => curve(&runs, &out, window),
        PlotCommand::Episode {
            checkpoint,
            candidates,
            env,
            target,
            seed,
            max_steps,
            out,
        } => episode(&checkpoint, candidates, &env, target, seed, max_steps, &out),
    }
}

fn episode(
    checkpoints: &[PathBuf],
    candidates: usize,
    env: &str,
    target: Option<[f32; 2]>,
    seed: u64,
    max_steps: u32,
    out: &Path,
) -> Result<()> {
    use lalb_actor::sim::{EnvLayout, Sim, TargetSampler};
    let layout = EnvLayout::load(env)?;
    let goal = target.unwrap_or(layout.target);
    if let Err(p) = TargetSampler::new(&layout).check(goal[0], goal[1]) {
        bail!("--target {},{}: {p}", goal[0], goal[1]);
    }
    if max_steps == 0 {
        bail!("--max-steps 0: must be at least 1 env step");
    }
    let mut path = Vec::new();
    let r = if let ([checkpoint], 1) = (checkpoints, candidates) {
        let (learner, mut sim_config, _) = lalb_eval::offline::load(checkpoint)?;
        sim_config.max_env_steps = max_steps;
        let mut policy =
            lalb_proto::Policy::new(learner.export_policy("plot", learner.opt_steps()))?;
        let mut sim = Sim::new(sim_config, layout.clone())?;
        lalb_actor::evaluate::run_greedy(&mut sim, &mut policy, goal, seed, Some(&mut path))?
    } else {
        let mut loaded = lalb_eval::offline::load_ensemble(checkpoints, false, candidates)?;
        loaded.sim.max_env_steps = max_steps;
        let mut sim = Sim::new(loaded.sim, layout.clone())?;
        let ensemble = &mut loaded.ensemble;
        ensemble.reset(seed);
        let mut act = |_: &Sim, obs: &lalb_proto::Obs| ensemble.act(obs);
        lalb_actor::evaluate::run_episode(&mut sim, &mut act, goal, seed, Some(&mut path))?
    };
    let title = format!(
        "Greedy episode to ({:.2}, {:.2}) on {}: {} after {} env steps",
        goal[0],
        goal[1],
        layout.name,
        r.outcome.name(),
        r.steps
    );
    let drawn = Trajectory {
        path: &path,
        goal,
        outcome: r.outcome,
    };
    lalb_figures::top_view(&layout, &[drawn], &title, out)?;
    let t = r.term_sums;
    println!(
        "target ({}, {}): {} after {} env steps, return {:.0} (R1 {:.0}, R2 {:.0}, R3 {:.0}, R4 {:.0}, R5 {:.0}, R6 {:.0}), {:.2} m from it at the end; path in {}",
        goal[0],
        goal[1],
        r.outcome.name(),
        r.steps,
        r.episode_return,
        t[0],
        t[1],
        t[2],
        t[3],
        t[4],
        t[5],
        r.final_distance_m,
        out.display()
    );
    Ok(())
}

fn curve(runs: &[PathBuf], out: &Path, window: usize) -> Result<()> {
    let curves: Vec<Curve> = runs
        .iter()
        .map(|r| {
            let name = r.file_name().map_or_else(
                || r.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok(Curve {
                name,
                means: trailing_mean(&read_returns(r)?, window),
            })
        })
        .collect::<Result<_>>()?;
    lalb_figures::learning_curves(&curves, window, out)?;
    println!(
        "learning curves of {} runs written to {}",
        curves.len(),
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailing_mean_is_the_episode_and_the_window_before_it() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(trailing_mean(&v, 2), vec![1.0, 1.5, 2.0, 3.0, 4.0]);
        assert_eq!(trailing_mean(&v, 100), vec![1.0, 1.5, 2.0, 2.5, 3.0]);
        assert_eq!(trailing_mean(&v, 0), v.to_vec());
    }

    #[test]
    fn a_huge_return_leaves_no_rounding_in_the_means_after_it() {
        let v = [1e20, -1341.0, -1341.0];
        assert_eq!(trailing_mean(&v, 1)[2], -1341.0);
        // Returns near f64::MAX: their sum overflows, their mean does not.
        let huge = [1.7e308, 1.7e308, 5.0];
        assert_eq!(trailing_mean(&huge, 100)[1], 1.7e308);
        assert!(trailing_mean(&huge, 100).iter().all(|m| m.is_finite()));
    }
}
