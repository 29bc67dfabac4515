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
//! Every run gets the same budget in env steps. Each run is a child `lalb train` process in
//! `OUT/<run>/`, seed by seed (every variant of the first seed, then of the next), so a
//! half-done experiment already has pairs to compare. By default the runs go one after another,
//! each with the machine to itself; `--jobs N` runs N at once, each on its share of the cores
//! (its actor threads, unless the config sets them, and its evaluation's threads), with its
//! output in `OUT/<run>.log`: on a machine of many cores, many seeds. Running the command again
//! resumes: a run with its evaluation is skipped, a run that stopped on its budget is evaluated,
//! an interrupted one is resumed with `lalb train --resume`, and one trained past this budget
//! toward a larger one it was given is refused (its figures are not this budget's). The
//! ablation's report pairs the training episodes of the budget's second half as well (`lalb
//! compare --training-window`). Ctrl-C or SIGTERM stops the runs in
//! progress (they checkpoint) and the command, which says how to go on.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use crate::net;
use lalb_eval::EvalRecord;
use lalb_experiment::plan::{Variant, ablation, chosen, grid};
use lalb_experiment::report::Measured;
use lalb_experiment::runs::{GivenBudget, given_budget, time_to_threshold, trained_to};
use lalb_run::RunConfig;
use lalb_run::RunDir;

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

/// The target set every run is evaluated on: its file, its size, its fingerprint
/// (`targets::digest`) and its environment's name.
struct EvalSet {
    path: PathBuf,
    targets: usize,
    digest: String,
    env: String,
    /// The layout's fingerprint: an evaluation in another layout of the same name is redone.
    env_digest: String,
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
    let env = base.train.env.clone();
    // The environment and a given target set are checked before OUT is made.
    let layout = lalb_actor::sim::EnvLayout::load(&env)?;
    let run_dir = |v: &Variant, seed: u64| common.out.join(format!("{}-seed{seed}", v.name));
    // A run already there must have trained where this experiment trains: its evaluation in
    // another environment would be reported as this one's.
    for (v, &seed) in variants
        .iter()
        .flat_map(|v| common.seeds.iter().map(move |s| (v, s)))
    {
        let dir = run_dir(v, seed);
        if !RunDir::config_path(&dir).exists() {
            continue;
        }
        // One written before `[train] env` cannot tell; `lalb train --resume --env` takes
        // this experiment's for it.
        if RunDir::records_env(&dir)? {
            let trained_in = RunDir::load_config(&dir)?.train.env;
            if trained_in != env {
                bail!(
                    "{} trained in `{trained_in}` (its config.toml's [train] env), this \
                     experiment's environment is `{env}`: give another --out for another \
                     environment; no run was started",
                    dir.display()
                );
            }
        }
        // Nor in a layout file edited since it started.
        RunDir::check_env_digest(&dir, &layout, &env).context("no run was started")?;
        // Nor trained to a larger budget, whose figures would be reported as this one's (a
        // run short of this budget is resumed to it, whatever it was given before).
        if trained_to(&dir, common.env_steps)? {
            let done = lalb_run::Progress::read(&dir)?;
            let on_record = done.env_steps;
            match given_budget(&dir, &done)? {
                GivenBudget::Recorded { budget, file } if budget > common.env_steps => bail!(
                    "{} was trained to a budget of {budget} env steps ({}; {on_record} on \
                     record), more than --env-steps {}: give that budget or another --out; no \
                     run was started",
                    dir.display(),
                    file.display(),
                    common.env_steps
                ),
                GivenBudget::WentOn { reported, file } => bail!(
                    "{} trained on after the budget of {reported} env steps its {} records, in \
                     a `lalb train` that did not finish ({on_record} env steps on record): its \
                     budget is not on record; resume it with `lalb train --resume DIR \
                     --env-steps N` to the one it was given, or give another --out; no run was \
                     started",
                    dir.display(),
                    file.display()
                ),
                _ => {}
            }
        }
    }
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
    let targets = match &common.targets {
        Some(t) => t.clone(),
        None => {
            let t = common.out.join("targets.csv");
            if !t.exists() {
                lalb(&[
                    "targets",
                    "generate",
                    "--env",
                    &env,
                    "--count",
                    "100",
                    "--seed",
                    "1",
                    "-o",
                    path_str(&t)?,
                ])?;
            }
            t
        }
    };
    // Read once: what a run's evaluation must have been made on to count.
    let goals = crate::targets::read_usable(&targets, &layout, "; no run was started")?;
    let set = EvalSet {
        targets: goals.len(),
        digest: lalb_eval::targets::digest(&goals),
        env_digest: layout.digest(),
        env: layout.name,
        path: targets.clone(),
    };
    // Signals reach the child `lalb train` through the process group (Ctrl-C) or are passed on
    // to it (SIGTERM to this process); this process outlives them to say how to resume.
    // A worker thread keeps watching for signals while this thread waits on the runs.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (_signals, stop) = runtime.block_on(async { net::shutdown_on_signals() });

    // Seed by seed, every variant; `done[i]` is what the i-th run measured, so the report
    // lists (and pairs) the runs in this order whichever finishes first.
    let runs: Vec<(&Variant, u64)> = common
        .seeds
        .iter()
        .flat_map(|&seed| variants.iter().map(move |v| (v, seed)))
        .collect();
    let share = Share::new(&common, &base, runs.len());
    struct Progress<'a> {
        next: usize,
        done: Vec<Option<Measured>>,
        failed: Vec<(&'a Variant, u64, anyhow::Error)>,
    }
    let progress = std::sync::Mutex::new(Progress {
        next: 0,
        done: runs.iter().map(|_| None).collect(),
        failed: Vec::new(),
    });
    std::thread::scope(|scope| {
        for _ in 0..common.jobs.min(runs.len()) {
            scope.spawn(|| {
                loop {
                    let i = {
                        let mut p = progress.lock().expect("a run's thread panicked");
                        // After a failure or a stop, no new run starts; those running finish.
                        if p.next == runs.len() || !p.failed.is_empty() || stop.is_set() {
                            return;
                        }
                        p.next += 1;
                        p.next - 1
                    };
                    let (v, seed) = runs[i];
                    let dir = run_dir(v, seed);
                    let measured = run_one(
                        &common, &base, v, seed, &dir, &set, threshold, &share, &stop,
                    );
                    let mut p = progress.lock().expect("a run's thread panicked");
                    match measured {
                        Ok(m) => {
                            p.done[i] = Some(m);
                            let rows: Vec<(&Variant, u64, &Measured)> = runs
                                .iter()
                                .zip(&p.done)
                                .filter_map(|(&(v, seed), m)| Some((v, seed, m.as_ref()?)))
                                .collect();
                            let written = write_report(
                                &common, &env, title, threshold, &variants, &rows, &targets,
                            );
                            if let Err(e) = written {
                                p.failed.push((v, seed, e.context("writing the report")));
                            }
                        }
                        Err(e) => p.failed.push((v, seed, e)),
                    }
                }
            });
        }
    });
    let p = progress.into_inner().expect("a run's thread panicked");
    let mut failed = p.failed.into_iter();
    if let Some((_, _, first)) = failed.next() {
        // Runs beside the first that failed are told here; the first is the command's error.
        for (v, seed, e) in failed {
            eprintln!("error: {}, seed {seed}: {e:#}", v.label);
        }
        return Err(first);
    }
    if p.done.iter().any(Option::is_none) {
        bail!("stopped; run the same command again to resume");
    }
    eprintln!("report in {}", common.out.join("report.md").display());
    Ok(())
}

fn path_str(p: &Path) -> Result<&str> {
    p.to_str()
        .with_context(|| format!("{} is not valid UTF-8", p.display()))
}

/// What each run gets of the machine: with `--jobs 1` all of it and the terminal; with
/// `--jobs N` a share of the cores, its output in `OUT/<run>.log`.
struct Share {
    /// `lalb train --actors`: the config's actor threads, or those that fit the share.
    actors: Option<usize>,
    /// `lalb eval --threads`.
    eval_threads: Option<usize>,
    log: bool,
}

impl Share {
    fn new(common: &Common, base: &RunConfig, runs: usize) -> Share {
        let jobs = common.jobs.min(runs);
        if jobs <= 1 {
            return Share {
                actors: None,
                eval_threads: None,
                log: false,
            };
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let each = (cores / jobs).max(1);
        Share {
            actors: Some(base.service.actor_threads_on(each, base.learner.threads)),
            eval_threads: Some(each),
            log: true,
        }
    }

    /// Where a run's output goes, for its progress lines: "" when it is the terminal.
    fn output(&self, log: &Path) -> String {
        match self.log {
            true => format!(" (output in {})", log.display()),
            false => String::new(),
        }
    }

    /// This executable with `args`, its output appended to `log` where runs share the machine.
    fn command(&self, args: &[&str], log: &Path) -> Result<Command> {
        let mut c = lalb_command(args)?;
        if self.log {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
                .with_context(|| format!("opening {}", log.display()))?;
            c.stdout(file.try_clone()?).stderr(file);
        }
        Ok(c)
    }
}

/// This executable with `args`.
fn lalb_command(args: &[&str]) -> Result<Command> {
    let exe = std::env::current_exe().context("finding the lalb executable")?;
    let mut c = Command::new(&exe);
    c.args(args);
    Ok(c)
}

/// Runs this executable with `args` and waits; an error names the command.
fn lalb(args: &[&str]) -> Result<()> {
    wait_for(lalb_command(args)?, args)
}

/// Runs `c` (this executable with `args`) and waits; an error names the command.
fn wait_for(mut c: Command, args: &[&str]) -> Result<()> {
    let status = c
        .status()
        .with_context(|| format!("starting lalb {}", args.join(" ")))?;
    if !status.success() {
        bail!("lalb {} failed ({status})", args.join(" "));
    }
    Ok(())
}

/// Runs `lalb train` with `args` until it exits, passing a stop request on as SIGTERM.
fn train(args: &[&str], share: &Share, log: &Path, stop: &lalb_proto::Shutdown) -> Result<()> {
    let actors = share.actors.map(|n| n.to_string());
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    if let Some(n) = &actors {
        all.extend(["--actors", n]);
    }
    let mut child = share
        .command(&all, log)?
        .spawn()
        .with_context(|| format!("starting lalb train {}", args.join(" ")))?;
    let mut told = false;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if stop.is_set() && !told {
            // Ignore a failure: the child may have got the signal itself and be gone.
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            told = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    if !status.success() {
        bail!("lalb train {} failed ({status})", args.join(" "));
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_one(
    common: &Common,
    base: &RunConfig,
    v: &Variant,
    seed: u64,
    dir: &Path,
    set: &EvalSet,
    threshold: Option<f64>,
    share: &Share,
    stop: &lalb_proto::Shutdown,
) -> Result<Measured> {
    let log = dir.with_extension("log");
    let eval_dir = dir.join("eval");
    let eval_path = eval_dir.join("eval.json");
    // Trained: `trained_to` the budget.
    // Evaluated: on the checkpoint written since, with this target set and these settings.
    let trained = || trained_to(dir, common.env_steps);
    let evaluated = || -> Result<bool> {
        if !eval_path.exists() {
            return Ok(false);
        }
        // A report this build cannot read (an older layout) is evaluated again.
        let Ok(e) = EvalRecord::read(&eval_path) else {
            return Ok(false);
        };
        let ckpt = lalb_learner::Learner::load_checkpoint(&RunDir::checkpoint_path(dir))?;
        Ok(e.opt_steps == Some(ckpt.opt_steps())
            && e.targets == set.targets
            && e.targets_digest.as_deref() == Some(set.digest.as_str())
            && e.max_steps_limit == common.eval_max_steps
            && e.env == set.env
            && e.env_digest.as_deref() == Some(set.env_digest.as_str()))
    };
    if trained()? && evaluated()? {
        eprintln!("{}, seed {seed}: done, skipped", v.label);
    } else {
        if !trained()? {
            let budget = common.env_steps.to_string();
            if RunDir::config_path(dir).exists() {
                eprintln!(
                    "{}, seed {seed}: resuming {}{}",
                    v.label,
                    dir.display(),
                    share.output(&log)
                );
                let episodes = u64::MAX.to_string();
                train(
                    &[
                        "--resume",
                        path_str(dir)?,
                        "--env",
                        &base.train.env,
                        "--env-steps",
                        &budget,
                        "--episodes",
                        &episodes,
                    ],
                    share,
                    &log,
                    stop,
                )?;
            } else {
                eprintln!(
                    "{}, seed {seed}: training in {}{}",
                    v.label,
                    dir.display(),
                    share.output(&log)
                );
                let mut cfg = base.clone();
                (v.apply)(&mut cfg);
                cfg.set_seed(seed);
                cfg.train.env_steps = common.env_steps;
                // The env-step budget alone ends the run.
                cfg.train.episodes = u64::MAX;
                cfg.validate()?;
                let cfg_path = dir.with_extension("toml");
                std::fs::write(&cfg_path, toml::to_string(&cfg)?)
                    .with_context(|| format!("writing {}", cfg_path.display()))?;
                train(
                    &[
                        "--config",
                        path_str(&cfg_path)?,
                        "--env",
                        &base.train.env,
                        "--out",
                        path_str(dir)?,
                    ],
                    share,
                    &log,
                    stop,
                )?;
            }
            if !trained()? {
                bail!(
                    "{}, seed {seed}: stopped before its budget; run the same command again to resume",
                    v.label
                );
            }
        }
        let max_steps = common.eval_max_steps.to_string();
        let threads = share.eval_threads.map(|n| n.to_string());
        let mut args = vec![
            "eval",
            "--checkpoint",
            path_str(dir)?,
            "--targets",
            path_str(&set.path)?,
            "--env",
            &base.train.env,
            "--max-steps",
            &max_steps,
            "--out",
            path_str(&eval_dir)?,
        ];
        if let Some(n) = &threads {
            args.extend(["--threads", n]);
        }
        if share.log {
            eprintln!("{}, seed {seed}: evaluating", v.label);
        }
        wait_for(share.command(&args, &log)?, &args)?;
    }
    let progress = lalb_run::Progress::read(dir)?;
    let eval = EvalRecord::read(&eval_path)?;
    let train = lalb_run::RunRecord::read(dir)?.unwrap_or_default();
    Ok(Measured {
        env_steps: progress.env_steps,
        opt_steps: eval.opt_steps.unwrap_or(0),
        wall_s: progress.wall_s,
        time_to_threshold_s: match threshold {
            Some(t) => time_to_threshold(dir, t)?,
            None => None,
        },
        success_rate: eval.success_rate,
        avg_steps: eval.avg_steps,
        max_steps: eval.max_steps.map(u64::from),
        look_back_per_env_step: train.look_back_per_env_step,
    })
}

/// Writes `OUT/report.md` (`lalb_experiment::report::markdown`) for the runs done so far.
fn write_report(
    common: &Common,
    env: &str,
    title: &str,
    threshold: Option<f64>,
    variants: &[Variant],
    rows: &[(&Variant, u64, &Measured)],
    targets: &Path,
) -> Result<()> {
    let shared = lalb_experiment::report::Shared {
        out: common.out.clone(),
        env_steps: common.env_steps,
        seeds: common.seeds.clone(),
        env: env.to_owned(),
        targets: targets.to_owned(),
        eval_max_steps: common.eval_max_steps,
    };
    let (md, notes) = lalb_experiment::report::markdown(&shared, title, threshold, variants, rows)?;
    for note in notes {
        eprintln!("note: {note}");
    }
    let path = common.out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
