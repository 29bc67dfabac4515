//! An experiment as child processes: each run a `lalb train` in `OUT/<run>/`, then its `lalb
//! eval` on one target set, seed by seed (every variant of the first seed, then of the next), so
//! a half-done experiment already has pairs to compare. With `jobs` above 1 the runs share the
//! machine, each on its share of the cores, its output in `OUT/<run>.log`. Running it again
//! resumes: a run with its evaluation is skipped, a run that stopped on its budget is evaluated,
//! an interrupted one is resumed with `lalb train --resume`, and one trained past this budget
//! toward a larger one it was given is refused (its figures are not this budget's). The report
//! is written again after every run.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::Mutex;
use std::time::Duration;

use lalb_actor::sim::EnvLayout;
use lalb_eval::EvalRecord;
use lalb_run::{FileError, RunConfig, RunDir, RunRecord};
use tokio_util::sync::CancellationToken;

use crate::ExperimentError;
use crate::plan::Variant;
use crate::report::{Measured, Shared, markdown};
use crate::runs::{GivenBudget, given_budget, time_to_threshold, trained_to};

/// What went wrong in driving the runs.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error(transparent)]
    Experiment(#[from] ExperimentError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Config(#[from] lalb_run::ConfigError),
    #[error(transparent)]
    Checkpoint(#[from] lalb_learner::CheckpointError),
    #[error(transparent)]
    Targets(#[from] lalb_eval::targets::TargetSetError),
    #[error("writing the run config: {0}")]
    Toml(#[from] toml::ser::Error),
    #[error(
        "{} trained in `{trained_in}` (its config.toml's [train] env), this experiment's \
         environment is `{env}`: give another --out for another environment; no run was started",
        dir.display()
    )]
    TrainedElsewhere {
        dir: PathBuf,
        trained_in: String,
        env: String,
    },
    #[error("{0}; no run was started")]
    OtherLayout(#[source] lalb_run::RunError),
    #[error(
        "{} was trained to a budget of {budget} env steps ({}; {on_record} on record), more \
         than --env-steps {env_steps}: give that budget or another --out; no run was started",
        dir.display(), file.display()
    )]
    LargerBudget {
        dir: PathBuf,
        budget: u64,
        file: PathBuf,
        on_record: u64,
        env_steps: u64,
    },
    #[error(
        "{} trained on after the budget of {reported} env steps its {} records, in a `lalb \
         train` that did not finish ({on_record} env steps on record): its budget is not on \
         record; resume it with `lalb train --resume DIR --env-steps N` to the one it was \
         given, or give another --out; no run was started",
        dir.display(), file.display()
    )]
    WentOn {
        dir: PathBuf,
        reported: u64,
        file: PathBuf,
        on_record: u64,
    },
    #[error("{} is not valid UTF-8", .0.display())]
    NotUtf8(PathBuf),
    #[error("starting lalb {command}: {source}")]
    Start {
        command: String,
        #[source]
        source: std::io::Error,
    },
    #[error("lalb {command} failed ({status})")]
    Failed { command: String, status: ExitStatus },
    #[error(
        "{label}, seed {seed}: stopped before its budget; run the same command again to resume"
    )]
    StoppedShort { label: String, seed: u64 },
    #[error("writing the report: {0}")]
    Report(#[source] Box<DriverError>),
    #[error("stopped; run the same command again to resume")]
    Stopped,
    /// The first run that failed is the error; the others are listed after it.
    #[error("{first}")]
    Runs {
        first: Box<DriverError>,
        /// `label, seed N: error` of each other run that failed beside it.
        others: Vec<String>,
    },
}

/// The target set every run is evaluated on: its file, its size, its fingerprint
/// (`lalb_eval::targets::digest`) and its environment's name and fingerprint (an evaluation in
/// another layout of the same name is redone).
pub struct EvalSet {
    pub path: PathBuf,
    pub targets: usize,
    pub digest: String,
    pub env: String,
    pub env_digest: String,
}

/// An experiment: its variants of a base config, run for every seed to one env-step budget.
pub struct Experiment {
    /// The `lalb` executable whose `train` and `eval` the runs are.
    pub exe: PathBuf,
    pub out: PathBuf,
    pub title: &'static str,
    pub variants: Vec<Variant>,
    pub seeds: Vec<u64>,
    pub env_steps: u64,
    /// The grid's success that counts as learned; the ablation has none.
    pub threshold: Option<f64>,
    /// The config every variant changes, in the experiment's environment.
    pub base: RunConfig,
    pub eval_max_steps: u32,
    pub jobs: usize,
}

/// What each run gets of the machine: with one job all of it and the terminal; with more a
/// share of the cores, its output in `OUT/<run>.log`.
struct Share {
    /// `lalb train --actors`: the config's actor threads, or those that fit the share.
    actors: Option<usize>,
    /// `lalb eval --threads`.
    eval_threads: Option<usize>,
    log: bool,
}

impl Experiment {
    /// The run directory of variant `v` and `seed`.
    pub fn run_dir(&self, v: &Variant, seed: u64) -> PathBuf {
        self.out.join(format!("{}-seed{seed}", v.name))
    }

    /// Refuses runs already in OUT whose figures would not be this experiment's: trained in
    /// another environment or layout, or to a larger budget.
    pub fn check_existing(&self, layout: &EnvLayout) -> Result<(), DriverError> {
        let env = &self.base.train.env;
        for v in &self.variants {
            for &seed in &self.seeds {
                let dir = self.run_dir(v, seed);
                if !RunDir::config_path(&dir).exists() {
                    continue;
                }
                // One written before `[train] env` cannot tell; `lalb train --resume --env`
                // takes this experiment's for it.
                if RunDir::records_env(&dir).map_err(ExperimentError::from)? {
                    let trained_in = RunDir::load_config(&dir)
                        .map_err(ExperimentError::from)?
                        .train
                        .env;
                    if trained_in != *env {
                        return Err(DriverError::TrainedElsewhere {
                            dir,
                            trained_in,
                            env: env.clone(),
                        });
                    }
                }
                RunDir::check_env_digest(&dir, layout, env).map_err(DriverError::OtherLayout)?;
                // A run short of this budget is resumed to it, whatever it was given before.
                if trained_to(&dir, self.env_steps)? {
                    let done = lalb_run::Progress::read(&dir).map_err(ExperimentError::from)?;
                    let on_record = done.env_steps;
                    match given_budget(&dir, &done)? {
                        GivenBudget::Recorded { budget, file } if budget > self.env_steps => {
                            return Err(DriverError::LargerBudget {
                                dir,
                                budget,
                                file,
                                on_record,
                                env_steps: self.env_steps,
                            });
                        }
                        GivenBudget::WentOn { reported, file } => {
                            return Err(DriverError::WentOn {
                                dir,
                                reported,
                                file,
                                on_record,
                            });
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    }

    /// Runs every run not done yet, `jobs` at a time, and writes `OUT/report.md` after each.
    /// `say` hears a line per run started, skipped or evaluated, and the report's notes. After a
    /// failure or `stop`, no new run starts; those running finish (a stop reaches them as
    /// SIGTERM, and they checkpoint).
    pub fn run(
        &self,
        set: &EvalSet,
        stop: &CancellationToken,
        say: &(dyn Fn(&str) + Sync),
    ) -> Result<(), DriverError> {
        // Seed by seed, every variant; `done[i]` is what the i-th run measured, so the report
        // lists (and pairs) the runs in this order whichever finishes first.
        let runs: Vec<(&Variant, u64)> = self
            .seeds
            .iter()
            .flat_map(|&seed| self.variants.iter().map(move |v| (v, seed)))
            .collect();
        let share = self.share(runs.len());
        struct State<'a> {
            next: usize,
            done: Vec<Option<Measured>>,
            failed: Vec<(&'a Variant, u64, DriverError)>,
        }
        let state = Mutex::new(State {
            next: 0,
            done: runs.iter().map(|_| None).collect(),
            failed: Vec::new(),
        });
        std::thread::scope(|scope| {
            for _ in 0..self.jobs.min(runs.len()) {
                scope.spawn(|| {
                    loop {
                        let i = {
                            let mut p = state.lock().expect("a run's thread panicked");
                            if p.next == runs.len() || !p.failed.is_empty() || stop.is_cancelled() {
                                return;
                            }
                            p.next += 1;
                            p.next - 1
                        };
                        let (v, seed) = runs[i];
                        let measured = self.run_one(v, seed, set, &share, stop, say);
                        let mut p = state.lock().expect("a run's thread panicked");
                        match measured {
                            Ok(m) => {
                                p.done[i] = Some(m);
                                let rows: Vec<(&Variant, u64, &Measured)> = runs
                                    .iter()
                                    .zip(&p.done)
                                    .filter_map(|(&(v, seed), m)| Some((v, seed, m.as_ref()?)))
                                    .collect();
                                if let Err(e) = self.write_report(&rows, &set.path, say) {
                                    p.failed.push((v, seed, DriverError::Report(Box::new(e))));
                                }
                            }
                            Err(e) => p.failed.push((v, seed, e)),
                        }
                    }
                });
            }
        });
        let p = state.into_inner().expect("a run's thread panicked");
        let mut failed = p.failed.into_iter();
        if let Some((_, _, first)) = failed.next() {
            return Err(DriverError::Runs {
                first: Box::new(first),
                others: failed
                    .map(|(v, seed, e)| format!("{}, seed {seed}: {e}", v.label))
                    .collect(),
            });
        }
        if p.done.iter().any(Option::is_none) {
            return Err(DriverError::Stopped);
        }
        Ok(())
    }

    fn share(&self, runs: usize) -> Share {
        let jobs = self.jobs.min(runs);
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
            actors: Some(
                self.base
                    .service
                    .actor_threads_on(each, self.base.learner.threads),
            ),
            eval_threads: Some(each),
            log: true,
        }
    }

    /// This executable with `args`, its output appended to `log` where runs share the machine.
    fn command(&self, share: &Share, args: &[&str], log: &Path) -> Result<Command, DriverError> {
        let mut c = Command::new(&self.exe);
        c.args(args);
        if share.log {
            let open = FileError::with("opening", log);
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
                .map_err(open)?;
            let copy = file.try_clone().map_err(FileError::with("opening", log))?;
            c.stdout(copy).stderr(file);
        }
        Ok(c)
    }

    /// Runs `lalb train` with `args` until it exits, passing a stop request on as SIGTERM.
    fn train(
        &self,
        args: &[&str],
        share: &Share,
        log: &Path,
        stop: &CancellationToken,
    ) -> Result<(), DriverError> {
        let actors = share.actors.map(|n| n.to_string());
        let mut all = vec!["train"];
        all.extend_from_slice(args);
        if let Some(n) = &actors {
            all.extend(["--actors", n]);
        }
        let command = all.join(" ");
        let start = |source| DriverError::Start {
            command: command.clone(),
            source,
        };
        let mut child = self.command(share, &all, log)?.spawn().map_err(start)?;
        let mut told = false;
        let status = loop {
            if let Some(status) = child.try_wait().map_err(start)? {
                break status;
            }
            if stop.is_cancelled() && !told {
                // Ignore a failure: the child may have got the signal itself and be gone.
                let _ = Command::new("kill")
                    .args(["-TERM", &child.id().to_string()])
                    .status();
                told = true;
            }
            std::thread::sleep(Duration::from_millis(200));
        };
        if !status.success() {
            return Err(DriverError::Failed { command, status });
        }
        Ok(())
    }

    /// Trains, evaluates and measures one run, skipping what is done.
    fn run_one(
        &self,
        v: &Variant,
        seed: u64,
        set: &EvalSet,
        share: &Share,
        stop: &CancellationToken,
        say: &(dyn Fn(&str) + Sync),
    ) -> Result<Measured, DriverError> {
        let dir = self.run_dir(v, seed);
        let dir = dir.as_path();
        let log = dir.with_extension("log");
        let output = match share.log {
            true => format!(" (output in {})", log.display()),
            false => String::new(),
        };
        let eval_dir = dir.join("eval");
        let eval_path = eval_dir.join("eval.json");
        let env = &self.base.train.env;
        // Trained: `trained_to` the budget.
        // Evaluated: on the checkpoint written since, with this target set and these settings.
        let trained = || trained_to(dir, self.env_steps);
        let evaluated = || -> Result<bool, DriverError> {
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
                && e.max_steps_limit == self.eval_max_steps
                && e.env == set.env
                && e.env_digest.as_deref() == Some(set.env_digest.as_str()))
        };
        if trained()? && evaluated()? {
            say(&format!("{}, seed {seed}: done, skipped", v.label));
        } else {
            if !trained()? {
                let budget = self.env_steps.to_string();
                if RunDir::config_path(dir).exists() {
                    say(&format!(
                        "{}, seed {seed}: resuming {}{output}",
                        v.label,
                        dir.display()
                    ));
                    let episodes = u64::MAX.to_string();
                    let args = [
                        "--resume",
                        path_str(dir)?,
                        "--env",
                        env,
                        "--env-steps",
                        &budget,
                        "--episodes",
                        &episodes,
                    ];
                    self.train(&args, share, &log, stop)?;
                } else {
                    say(&format!(
                        "{}, seed {seed}: training in {}{output}",
                        v.label,
                        dir.display()
                    ));
                    let mut cfg = self.base.clone();
                    (v.apply)(&mut cfg);
                    cfg.set_seed(seed);
                    cfg.train.env_steps = self.env_steps;
                    // The env-step budget alone ends the run.
                    cfg.train.episodes = u64::MAX;
                    cfg.validate()?;
                    let cfg_path = dir.with_extension("toml");
                    std::fs::write(&cfg_path, toml::to_string(&cfg)?)
                        .map_err(FileError::with("writing", &cfg_path))?;
                    let args = [
                        "--config",
                        path_str(&cfg_path)?,
                        "--env",
                        env,
                        "--out",
                        path_str(dir)?,
                    ];
                    self.train(&args, share, &log, stop)?;
                }
                if !trained()? {
                    return Err(DriverError::StoppedShort {
                        label: v.label.clone(),
                        seed,
                    });
                }
            }
            let max_steps = self.eval_max_steps.to_string();
            let threads = share.eval_threads.map(|n| n.to_string());
            let mut args = vec![
                "eval",
                "--checkpoint",
                path_str(dir)?,
                "--targets",
                path_str(&set.path)?,
                "--env",
                env,
                "--max-steps",
                &max_steps,
                "--out",
                path_str(&eval_dir)?,
            ];
            if let Some(n) = &threads {
                args.extend(["--threads", n]);
            }
            if share.log {
                say(&format!("{}, seed {seed}: evaluating", v.label));
            }
            let command = args.join(" ");
            let status = self
                .command(share, &args, &log)?
                .status()
                .map_err(|source| DriverError::Start {
                    command: command.clone(),
                    source,
                })?;
            if !status.success() {
                return Err(DriverError::Failed { command, status });
            }
        }
        let progress = lalb_run::Progress::read(dir).map_err(ExperimentError::from)?;
        let eval = EvalRecord::read(&eval_path).map_err(ExperimentError::from)?;
        let train = RunRecord::read(dir)
            .map_err(ExperimentError::from)?
            .unwrap_or_default();
        Ok(Measured {
            env_steps: progress.env_steps,
            opt_steps: eval.opt_steps.unwrap_or(0),
            wall_s: progress.wall_s,
            time_to_threshold_s: match self.threshold {
                Some(t) => time_to_threshold(dir, t)?,
                None => None,
            },
            success_rate: eval.success_rate,
            avg_steps: eval.avg_steps,
            max_steps: eval.max_steps.map(u64::from),
            look_back_per_env_step: train.look_back_per_env_step,
        })
    }

    /// Writes `OUT/report.md` (`report::markdown`) for the runs done so far.
    fn write_report(
        &self,
        rows: &[(&Variant, u64, &Measured)],
        targets: &Path,
        say: &(dyn Fn(&str) + Sync),
    ) -> Result<(), DriverError> {
        let shared = Shared {
            out: self.out.clone(),
            env_steps: self.env_steps,
            seeds: self.seeds.clone(),
            env: self.base.train.env.clone(),
            targets: targets.to_owned(),
            eval_max_steps: self.eval_max_steps,
        };
        let (md, notes) = markdown(&shared, self.title, self.threshold, &self.variants, rows)?;
        for note in notes {
            say(&format!("note: {note}"));
        }
        let path = self.out.join("report.md");
        std::fs::write(&path, md).map_err(FileError::with("writing", &path))?;
        Ok(())
    }
}

fn path_str(p: &Path) -> Result<&str, DriverError> {
    p.to_str().ok_or_else(|| DriverError::NotUtf8(p.to_owned()))
}
