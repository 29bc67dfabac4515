//! `lalb plot curve`: the learning curve of one or more runs, the mean return of each episode
//! and the 100 before it (the paper's Figure 8), as SVG or PNG.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};

use lalb_figures::{Curve, Trajectory, trailing_mean};
use lalb_run::Returns;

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
    use lalb_actor::sim::{EnvLayout, TargetSampler};
    let layout = EnvLayout::load(env)?;
    let goal = target.unwrap_or(layout.target);
    if let Err(p) = TargetSampler::new(&layout).check(goal[0], goal[1]) {
        bail!("--target {},{}: {p}", goal[0], goal[1]);
    }
    if max_steps == 0 {
        bail!("--max-steps 0: must be at least 1 env step");
    }
    let (r, path) =
        lalb_eval::offline::episode(checkpoints, candidates, &layout, goal, seed, max_steps)?;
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
            let read = Returns::read(r)?;
            if let Some(line) = read.cut_short {
                eprintln!(
                    "lalb plot: {} line {line}: fewer columns than its header (a row cut short), left out",
                    r.display()
                );
            }
            Ok(Curve {
                name,
                means: trailing_mean(&read.returns, window),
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
