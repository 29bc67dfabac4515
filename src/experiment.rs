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

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lalb_proto::Algorithm;
use lalb_replay::LookBackMode;

use crate::net;
use lalb_eval::EvalRecord;
use lalb_experiment::compare::mean_sd;
use lalb_experiment::{Comparison, EnvStepWindow, Evaluated, ExperimentError};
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

/// One run of an experiment: a name and what it changes in the base config.
struct Variant {
    name: String,
    label: String,
    /// The paper's figure for this variant, as printed in the report.
    paper: String,
    apply: Box<dyn Fn(&mut RunConfig) + Send + Sync>,
}

fn ablation() -> Vec<Variant> {
    let paper = |a: Algorithm, lb: LookBackMode| match (a, lb) {
        (Algorithm::Sac, LookBackMode::Off) => "86.1 %",
        (Algorithm::Sac, _) => "94.2 %",
        (Algorithm::Td3, LookBackMode::Off) => "84.9 %",
        (Algorithm::Td3, _) => "92.7 %",
    };
    let mut v = Vec::new();
    for (algorithm, a) in [(Algorithm::Sac, "sac"), (Algorithm::Td3, "td3")] {
        for (look_back, h) in [(LookBackMode::Off, "her"), (LookBackMode::Sampled, "lalb")] {
            v.push(Variant {
                name: format!("{a}-{h}"),
                label: format!(
                    "{}+{}",
                    a.to_uppercase(),
                    if h == "her" { "HER" } else { "LALB-HER" }
                ),
                paper: paper(algorithm, look_back).to_owned(),
                apply: Box::new(move |c: &mut RunConfig| {
                    c.learner.algorithm = algorithm;
                    c.replay.look_back = look_back;
                }),
            });
        }
    }
    v
}

fn grid() -> Vec<Variant> {
    // Table 3: training time in hours, mean ± sd.
    let paper = |k: usize, kh: usize| match (k, kh) {
        (5, 30) => "35.37 ± 0.55 h",
        (10, 30) => "32.67 ± 1.24 h",
        (15, 30) => "42.13 ± 1.06 h",
        (5, 40) => "43.07 ± 1.29 h",
        (10, 40) => "38.31 ± 0.61 h",
        (15, 40) => "49.66 ± 0.59 h",
        (5, 50) => "52.93 ± 1.63 h",
        (10, 50) => "46.77 ± 1.15 h",
        _ => "61.33 ± 1.16 h",
    };
    let mut v = Vec::new();
    for kh in [30, 40, 50] {
        for k in [5, 10, 15] {
            v.push(Variant {
                name: format!("k{k}-kh{kh}"),
                label: format!("({k}, {kh})"),
                paper: paper(k, kh).to_owned(),
                apply: Box::new(move |c: &mut RunConfig| {
                    c.learner.algorithm = Algorithm::Sac;
                    c.replay.look_back = LookBackMode::Sampled;
                    c.replay.look_ahead_goals = k;
                    c.replay.look_back_goals = k;
                    c.replay.look_back_probes = kh;
                }),
            });
        }
    }
    v
}

/// The variants named by `--variants`, in the experiment's order; all of them when none is.
fn chosen(all: Vec<Variant>, names: &[String]) -> Result<Vec<Variant>> {
    if names.is_empty() {
        return Ok(all);
    }
    for (i, name) in names.iter().enumerate() {
        if !all.iter().any(|v| v.name == *name) {
            let known: Vec<&str> = all.iter().map(|v| v.name.as_str()).collect();
            bail!(
                "--variants: unknown variant {name:?}; this experiment's are {}",
                known.join(", ")
            );
        }
        if names[..i].contains(name) {
            bail!("--variants: {name:?} is given twice");
        }
    }
    Ok(all
        .into_iter()
        .filter(|v| names.contains(&v.name))
        .collect())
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

/// What one finished run measured.
struct Measured {
    env_steps: u64,
    opt_steps: u64,
    wall_s: f64,
    /// Wall seconds until the training episodes' success over the last 100 first reached the
    /// threshold (grid only).
    time_to_threshold_s: Option<f64>,
    success_rate: f64,
    avg_steps: Option<f64>,
    max_steps: Option<u64>,
    /// Look-back relabels per env step, from the run's report.json (absent in runs written
    /// before it was reported).
    look_back_per_env_step: Option<f64>,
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

/// A JSON file's value; an error names the file.
pub fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))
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
    let train_report = RunDir::report_path(dir);
    let train = match train_report.exists() {
        true => read_json(&train_report)?,
        false => serde_json::Value::Null,
    };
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
        look_back_per_env_step: train["look_back_per_env_step"].as_f64(),
    })
}

/// Whether the run in `dir` is trained to `budget`: its metrics CSV has the budget's env steps
/// (the budget counts published episodes, so a run stopped by it has them on record however
/// it was stopped after), none of them recorded after the learner checkpoint (a run killed
/// between checkpoints is resumed, which runs those again).
fn trained_to(dir: &Path, budget: u64) -> Result<bool> {
    if !RunDir::csv_path(dir).exists() {
        return Ok(false);
    }
    let p = lalb_run::Progress::read(dir)?;
    Ok(p.env_steps >= budget && p.last_opt_steps <= RunDir::checkpointed_opt_steps(dir)?)
}

/// The env-step budget a run was last given.
#[derive(Debug, PartialEq)]
enum GivenBudget {
    /// The `env_steps_budget` of its report.json (the last `lalb train` to finish on it; a
    /// resumed one's new total), or, before any finished, its config.toml's `[train]
    /// env_steps`: `file` is the one it is read from.
    Recorded { budget: u64, file: PathBuf },
    /// Episodes were recorded after the report.json of a run stopped on its budget: a
    /// `lalb train` given a larger one went on and did not finish.
    WentOn { reported: u64, file: PathBuf },
}

fn given_budget(dir: &Path, done: &lalb_run::Progress) -> Result<GivenBudget> {
    let file = RunDir::report_path(dir);
    if !file.exists() {
        return Ok(GivenBudget::Recorded {
            budget: RunDir::load_config(dir)?.train.env_steps,
            file: RunDir::config_path(dir),
        });
    }
    let r = read_json(&file)?;
    let Some(budget) = r["env_steps_budget"].as_u64() else {
        bail!(
            "{}: no env_steps_budget; a report.json of lalb train has one",
            file.display()
        );
    };
    let went_on =
        r["stopped_by"] == "budget" && r["episodes"].as_u64().is_some_and(|n| done.episodes > n);
    Ok(match went_on {
        true => GivenBudget::WentOn {
            reported: budget,
            file,
        },
        false => GivenBudget::Recorded { budget, file },
    })
}

/// Wall seconds until the success over the last 100 training episodes (demonstrations left
/// out) first reached `threshold`, from the run's metrics CSV.
fn time_to_threshold(dir: &Path, threshold: f64) -> Result<Option<f64>> {
    let path = RunDir::csv_path(dir);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no {name:?} column", path.display()))
    };
    let (outcome, wall, demo) = (col("outcome")?, col("wall_s")?, col("demonstration")?);
    let mut recent = std::collections::VecDeque::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(demo) == Some(&"1") {
            continue;
        }
        if recent.len() == 100 {
            recent.pop_front();
        }
        recent.push_back(f.get(outcome) == Some(&"reached"));
        let rate = recent.iter().filter(|&&r| r).count() as f64 / 100.0;
        if recent.len() == 100 && rate >= threshold {
            let t = f.get(wall).and_then(|w| w.parse().ok());
            return Ok(t);
        }
    }
    Ok(None)
}

fn write_report(
    common: &Common,
    env: &str,
    title: &str,
    threshold: Option<f64>,
    variants: &[Variant],
    rows: &[(&Variant, u64, &Measured)],
    targets: &Path,
) -> Result<()> {
    let mut md = String::new();
    writeln!(md, "# {title}\n")?;
    writeln!(
        md,
        "Each run: {} env steps on `{}`, seeds {:?}, evaluated greedily on `{}` (episodes of at most {} env steps). \
         Runs in `{}`; run the same `lalb experiment` command again to resume or extend.\n",
        common.env_steps,
        env,
        common.seeds,
        targets.display(),
        common.eval_max_steps,
        common.out.display()
    )?;
    let every = match threshold {
        None => ablation().len(),
        Some(_) => grid().len(),
    };
    if variants.len() < every {
        let names: Vec<&str> = variants.iter().map(|v| v.name.as_str()).collect();
        writeln!(md, "Only the variants {} (--variants).\n", names.join(", "))?;
    }
    let pct = |v: f64| format!("{:.1} %", 100.0 * v);
    let hours = |s: f64| {
        if s < 3600.0 {
            format!("{:.1} min", s / 60.0)
        } else {
            format!("{:.2} h", s / 3600.0)
        }
    };
    match threshold {
        None => {
            writeln!(
                md,
                "| variant | paper (Table 5, 2000 targets) | runs | success | avg steps | max steps | look-back relabels per env step | env steps | optimiser steps | wall |"
            )?;
            writeln!(md, "|---|---|---|---|---|---|---|---|---|---|")?;
        }
        Some(t) => {
            writeln!(
                md,
                "Time to learn: wall time until the success of the last 100 training episodes reached {:.0} %.\n",
                100.0 * t
            )?;
            writeln!(
                md,
                "| (k, k_h) | paper training time (Table 3) | runs | time to learn | success | avg steps | max steps | look-back relabels per env step | env steps | optimiser steps | wall |"
            )?;
            writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
        }
    }
    for v in variants {
        let mine: Vec<&Measured> = rows
            .iter()
            .filter(|(rv, _, _)| std::ptr::eq(*rv, v))
            .map(|(_, _, m)| *m)
            .collect();
        if mine.is_empty() {
            continue;
        }
        let rates: Vec<f64> = mine.iter().map(|m| m.success_rate).collect();
        let success = match mean_sd(&rates) {
            (mean, Some(sd)) => format!("{} ± {:.1}", pct(mean), 100.0 * sd),
            (mean, None) => pct(mean),
        };
        let avg: Vec<f64> = mine.iter().filter_map(|m| m.avg_steps).collect();
        let avg = if avg.is_empty() {
            "—".to_owned()
        } else {
            format!("{:.1}", mean_sd(&avg).0)
        };
        let max = mine
            .iter()
            .filter_map(|m| m.max_steps)
            .max()
            .map_or("—".to_owned(), |m| m.to_string());
        let sum =
            |f: fn(&Measured) -> f64| mine.iter().map(|m| f(m)).sum::<f64>() / mine.len() as f64;
        let look_back: Vec<f64> = mine
            .iter()
            .filter_map(|m| m.look_back_per_env_step)
            .collect();
        let look_back = if look_back.len() == mine.len() {
            format!("{:.2}", mean_sd(&look_back).0)
        } else {
            "—".to_owned()
        };
        let tail = format!(
            "{look_back} | {:.0} | {:.0} | {}",
            sum(|m| m.env_steps as f64),
            sum(|m| m.opt_steps as f64),
            hours(sum(|m| m.wall_s))
        );
        match threshold {
            None => writeln!(
                md,
                "| {} | {} | {} | {success} | {avg} | {max} | {tail} |",
                v.label,
                v.paper,
                mine.len()
            )?,
            Some(_) => {
                let reached: Vec<f64> = mine.iter().filter_map(|m| m.time_to_threshold_s).collect();
                let time = if reached.len() == mine.len() {
                    hours(mean_sd(&reached).0)
                } else {
                    format!(
                        "not reached in {} of {}",
                        mine.len() - reached.len(),
                        mine.len()
                    )
                };
                writeln!(
                    md,
                    "| {} | {} | {} | {time} | {success} | {avg} | {max} | {tail} |",
                    v.label,
                    v.paper,
                    mine.len()
                )?
            }
        }
    }
    if threshold.is_none() {
        // Each algorithm's LALB-HER runs against its HER runs, paired by seed: the seeds both
        // have finished, in the order given (with --jobs, one may be ahead of the other).
        for (a, name) in [("sac", "SAC"), ("td3", "TD3")] {
            let (her, lalb) = (format!("{a}-her"), format!("{a}-lalb"));
            let seeds = seeds_of_both(rows, &common.seeds, [&her, &lalb]);
            if seeds.is_empty() {
                continue;
            }
            let dirs = |variant: &str| -> Vec<PathBuf> {
                seeds
                    .iter()
                    .map(|seed| common.out.join(format!("{variant}-seed{seed}")))
                    .collect()
            };
            let (her, lalb) = (dirs(&her), dirs(&lalb));
            let names = [format!("{name}+HER"), format!("{name}+LALB-HER")];
            let evaluated = Evaluated::load_all;
            let mut c = Comparison::new(names, &evaluated(&her)?, &evaluated(&lalb)?)?;
            for note in c.notes() {
                eprintln!("note: {note}");
            }
            // How fast each learns: its training episodes over the budget's second half. A
            // budget too short for an episode to end there has no such section, and says why.
            let window = EnvStepWindow {
                from: common.env_steps / 2,
                to: common.env_steps,
            };
            let no_training = match c.add_training(window, &her, &lalb) {
                Ok(()) => None,
                Err(ExperimentError::NoEpisodeInWindow { metrics, window }) => {
                    Some((metrics, window))
                }
                Err(e) => return Err(e.into()),
            };
            writeln!(
                md,
                "\n## LALB-HER against HER, {name}\n\n{}",
                c.markdown_under("###")
            )?;
            if let Some((metrics, window)) = no_training {
                writeln!(
                    md,
                    "\nNo comparison of the training episodes over the budget's second half: in \
                     {}, no episode of the policy ended from {} up to {} env steps.",
                    metrics.display(),
                    window.from,
                    window.to
                )?;
            }
        }
    }
    let path = common.out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The seeds, in the order given, that both variants (by name) have among `rows`.
fn seeds_of_both(rows: &[(&Variant, u64, &Measured)], seeds: &[u64], names: [&str; 2]) -> Vec<u64> {
    let done = |name: &str, seed: u64| rows.iter().any(|(v, s, _)| v.name == name && *s == seed);
    seeds
        .iter()
        .copied()
        .filter(|&s| names.iter().all(|n| done(n, s)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_pairs_only_the_seeds_both_variants_have_finished() {
        let variants = ablation();
        let [sac_her, sac_lalb, td3_her, _] = &variants[..] else {
            panic!("four variants")
        };
        let m = Measured {
            env_steps: 1,
            opt_steps: 1,
            wall_s: 1.0,
            time_to_threshold_s: None,
            success_rate: 0.5,
            avg_steps: None,
            max_steps: None,
            look_back_per_env_step: None,
        };
        // With --jobs, LALB-HER's seed 2 finished before HER's; TD3's runs do not count.
        let rows = [
            (sac_her, 3, &m),
            (sac_lalb, 1, &m),
            (sac_lalb, 2, &m),
            (sac_her, 1, &m),
            (td3_her, 2, &m),
            (sac_lalb, 3, &m),
        ];
        let names = ["sac-her", "sac-lalb"];
        assert_eq!(seeds_of_both(&rows, &[3, 1, 2], names), [3, 1]);
        assert_eq!(seeds_of_both(&rows, &[2], names), Vec::<u64>::new());
        assert_eq!(seeds_of_both(&rows, &[1, 2], ["sac-lalb", "td3-her"]), [2]);
    }

    #[test]
    fn variants_are_chosen_by_name_in_the_experiments_order() {
        let names = |v: Vec<Variant>| v.into_iter().map(|v| v.name).collect::<Vec<_>>();
        let pick = |s: &[&str]| s.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(names(chosen(grid(), &[]).unwrap()).len(), 9);
        assert_eq!(
            names(chosen(grid(), &pick(&["k10-kh50", "k10-kh30"])).unwrap()),
            ["k10-kh30", "k10-kh50"]
        );
        let err = chosen(grid(), &pick(&["k10-kh60"]))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("\"k10-kh60\"") && err.contains("k15-kh50"),
            "{err}"
        );
    }

    #[test]
    fn a_runs_budget_is_its_last_finished_trainings_or_else_its_configs() {
        let dir = std::env::temp_dir().join(format!("lalb-budget-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut cfg = RunConfig::default();
        cfg.train.env_steps = 300;
        std::fs::write(RunDir::config_path(&dir), toml::to_string(&cfg).unwrap()).unwrap();
        let done = |episodes| lalb_run::Progress {
            episodes,
            ..Default::default()
        };
        let recorded = |budget, file| GivenBudget::Recorded { budget, file };
        // No lalb train has finished: the config's.
        assert_eq!(
            given_budget(&dir, &done(4)).unwrap(),
            recorded(300, RunDir::config_path(&dir))
        );
        // Started at 300, stopped and resumed to 150, which finished: the report's.
        let report = |stopped_by: &str| {
            let r = serde_json::json!({
                "stopped_by": stopped_by,
                "env_steps_budget": 150,
                "episodes": 5,
            });
            std::fs::write(RunDir::report_path(&dir), r.to_string()).unwrap();
        };
        report("budget");
        let file = RunDir::report_path(&dir);
        assert_eq!(
            given_budget(&dir, &done(5)).unwrap(),
            recorded(150, file.clone())
        );
        // Episodes after a report of a run stopped on its budget: a larger budget went on.
        assert_eq!(
            given_budget(&dir, &done(7)).unwrap(),
            GivenBudget::WentOn {
                reported: 150,
                file: file.clone()
            }
        );
        // After one stopped by a signal, its resumption may have had the same budget.
        report("signal");
        assert_eq!(given_budget(&dir, &done(7)).unwrap(), recorded(150, file));
        std::fs::write(RunDir::report_path(&dir), "{}").unwrap();
        let err = given_budget(&dir, &done(7)).unwrap_err().to_string();
        assert!(err.contains("report.json: no env_steps_budget"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn time_to_threshold_skips_demonstrations_and_needs_a_full_window() {
        let dir = std::env::temp_dir().join(format!("lalb-ttt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut csv = format!("{}\n", lalb_run::CSV_HEADER);
        // 100 policy episodes, every other one reached, each followed by a reached
        // demonstration that must not count; then 100 reached ones.
        let mut wall = 0.0;
        for i in 0..300 {
            wall += 1.0;
            let (outcome, demo) = match i {
                0..200 if i % 2 == 1 => ("reached", 1),
                0..200 if i % 4 == 0 => ("reached", 0),
                0..200 => ("truncated", 0),
                _ => ("reached", 0),
            };
            csv.push_str(&format!("{i},0,{i},1.0,10,{outcome},1,1,1,{wall},{demo}\n"));
        }
        std::fs::write(RunDir::csv_path(&dir), csv).unwrap();
        // The 100th policy episode (wall 199) completes a window that reached half; 75 % needs
        // 50 more reached ones.
        assert_eq!(time_to_threshold(&dir, 0.5).unwrap(), Some(199.0));
        assert_eq!(time_to_threshold(&dir, 0.75).unwrap(), Some(250.0));
        assert_eq!(time_to_threshold(&dir, 1.01).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
