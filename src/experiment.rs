//! `lalb experiment ablation|grid`: the paper's comparisons as sets of `lalb train` runs, each
//! evaluated on one target set, with a Markdown report that puts the paper's figures beside ours.
//!
//! - `ablation` (Table 5): SAC+HER, SAC+LALB-HER, TD3+HER, TD3+LALB-HER, each for every seed.
//! - `grid` (Table 3): k in {5, 10, 15} × k_h in {30, 40, 50} with SAC+LALB-HER: the time until
//!   the training episodes' success over the last 100 reaches a threshold, and the final success.
//!
//! The ablation's report also sets each algorithm's LALB-HER runs against its HER runs, seed
//! by seed, with `lalb compare`'s statistics (Welch's t, the targets only one reaches).
//!
//! Every run gets the same budget in env steps; the runs are child processes of this
//! executable, driven and resumed by `lalb_experiment::driver`. Here: the flags, their checks,
//! the target set, and the signals. Ctrl-C or SIGTERM stops the runs in progress (they
//! checkpoint) and the command, which says how to go on.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use crate::net;
use lalb_eval::targets;
use lalb_experiment::plan::{ablation, chosen, grid};
use lalb_experiment::{DriverError, EvalSet, Experiment};
use lalb_run::RunConfig;

#[derive(Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    kind: Kind,
}

#[derive(Subcommand)]
enum Kind {
    /// SAC/TD3 × HER/LALB-HER (the paper's Table 5).
    Ablation(Common),
    /// k in {5, 10, 15} × k_h in {30, 40, 50} with SAC+LALB-HER (the paper's Table 3).
    Grid {
        #[command(flatten)]
        common: Common,
        /// Success over the last 100 training episodes that counts as learned, in [0, 1].
        #[arg(long, default_value_t = 0.9)]
        threshold: f64,
    },
}

#[derive(Args)]
struct Common {
    /// Directory of the runs and the report; run again with the same one to resume.
    #[arg(long)]
    out: PathBuf,
    /// Env steps each run trains for.
    #[arg(long)]
    env_steps: u64,
    /// Seeds, comma-separated: each variant runs once per seed.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    seeds: Vec<u64>,
    /// Only these variants, comma-separated, by their runs' names (ablation: sac-her,
    /// sac-lalb, td3-her, td3-lalb; grid: k5-kh30 … k15-kh50); all of them by default. Runs of
    /// the others already in OUT are left alone and kept out of the report.
    #[arg(long, value_delimiter = ',')]
    variants: Vec<String>,
    /// Base run config; each variant changes only its own settings and the seeds.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Environment the runs train and are evaluated in: a built-in layout or a layout file
    /// (overrides the base config's [train] env, whose default is `train`).
    #[arg(long)]
    env: Option<String>,
    /// Target set every run is evaluated on; default: 100 targets drawn with seed 1, written to
    /// OUT/targets.csv.
    #[arg(long)]
    targets: Option<PathBuf>,
    /// Step limit of an evaluation episode.
    #[arg(long, default_value_t = 500)]
    eval_max_steps: u32,
    /// Runs trained (and evaluated) at once, each on its share of the cores, its output in
    /// OUT/<run>.log.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
}

pub fn run(args: ExperimentArgs) -> Result<()> {
    let (common, variants, threshold, title) = match args.kind {
        Kind::Ablation(c) => (c, ablation(), None, "Ablation: SAC/TD3 × HER/LALB-HER"),
        Kind::Grid { common, threshold } => {
            if !(0.0..=1.0).contains(&threshold) || threshold.is_nan() {
                bail!("--threshold {threshold}: must be a success rate in [0, 1]");
            }
            (common, grid(), Some(threshold), "Grid: k × k_h")
        }
    };
    if common.env_steps == 0 {
        bail!("--env-steps 0: each run needs a budget of at least 1 env step");
    }
    if common.seeds.is_empty() {
        bail!("--seeds: give at least one seed");
    }
    if common.jobs == 0 {
        bail!("--jobs 0: give at least 1 run at a time");
    }
    if common.eval_max_steps == 0 {
        bail!("--eval-max-steps 0: an evaluation episode needs at least 1 env step");
    }
    let variants = chosen(variants, &common.variants)?;
    if let Some(seed) = common
        .seeds
        .iter()
        .enumerate()
        .find_map(|(i, s)| common.seeds[..i].contains(s).then_some(s))
    {
        bail!("--seeds: seed {seed} is given twice; each variant runs once per seed");
    }
    // Every run trains in the experiment's environment: the base config's, or --env's.
    let mut base = RunConfig::load(common.config.as_deref())?;
    if let Some(env) = &common.env {
        base.train.env = env.clone();
    }
    // The environment, the runs already there and a given target set are checked before OUT
    // is made.
    let layout = lalb_actor::sim::EnvLayout::load(&base.train.env)?;
    let experiment = Experiment {
        exe: std::env::current_exe().context("finding the lalb executable")?,
        out: common.out.clone(),
        title,
        variants,
        seeds: common.seeds,
        env_steps: common.env_steps,
        threshold,
        base,
        eval_max_steps: common.eval_max_steps,
        jobs: common.jobs,
    };
    experiment.check_existing(&layout)?;
    if let Some(t) = &common.targets {
        crate::targets::read_usable(t, &layout, "; no run was started")?;
    }
    if common.out.exists() && !common.out.is_dir() {
        bail!(
            "--out {}: not a directory; an experiment keeps its runs and report in one",
            common.out.display()
        );
    }
    std::fs::create_dir_all(&common.out)
        .with_context(|| format!("--out {}: creating it", common.out.display()))?;
    // Default: 100 targets drawn with seed 1, as `lalb targets generate --count 100 --seed 1`.
    let path = match &common.targets {
        Some(t) => t.clone(),
        None => {
            let t = common.out.join("targets.csv");
            if !t.exists() {
                targets::write(&t, &targets::generate(&layout, 100, 1)?)?;
            }
            t
        }
    };
    // Read once: what a run's evaluation must have been made on to count.
    let goals = crate::targets::read_usable(&path, &layout, "; no run was started")?;
    let set = EvalSet {
        targets: goals.len(),
        digest: targets::digest(&goals),
        env_digest: layout.digest(),
        env: layout.name,
        path,
    };
    // Signals reach the child `lalb train` through the process group (Ctrl-C) or are passed on
    // to it (SIGTERM to this process); this process outlives them to say how to resume.
    // A worker thread keeps watching for signals while this thread waits on the runs.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let stop = runtime.block_on(async { net::shutdown_on_signals() });
    match experiment.run(&set, &stop, &|line| eprintln!("{line}")) {
        Err(DriverError::Runs { first, others }) => {
            // Runs beside the first that failed are told here; the first is the command's error.
            for other in others {
                eprintln!("error: {other}");
            }
            Err((*first).into())
        }
        result => {
            result?;
            eprintln!("report in {}", common.out.join("report.md").display());
            Ok(())
        }
    }
}
