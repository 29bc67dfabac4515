//! `lalb train`: every role in one process over one Zenoh session, no router, no set-up — the
//! README's main job (`lalb_train::embedded`). `--sync` runs the paper's Algorithm 1 on one
//! thread instead (`lalb_train::sync`). Here: the flags, their checks, and the progress shown.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Result;
use clap::Args;
use indicatif::ProgressBar;
use lalb_train::{Embedded, Listen, Observer, Resolved, Started, Tick};

use crate::net;

#[derive(Args)]
pub struct TrainArgs {
    /// Run the paper's Algorithm 1 synchronously on one thread (deterministic for a seed):
    /// no actor threads, metrics endpoint or Zenoh, so those flags are refused with it.
    #[arg(long, conflicts_with_all = ["resume", "actors", "metrics", "listen", "credentials", "insecure"])]
    sync: bool,
    /// Run config (TOML with optional [train], [service], [sim], [replay] and [learner]
    /// sections; the documented defaults are configs/*.toml).
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Episodes to run in all (overrides [train] episodes; with --resume, the new total).
    #[arg(long)]
    episodes: Option<u64>,
    /// Env steps to run in all (overrides [train] env_steps; with --resume, the new total).
    #[arg(long)]
    env_steps: Option<u64>,
    /// One seed for the actors, the learner and the replay server (overrides [train] seed,
    /// [learner] seed and [replay] seed; a resumed run keeps its own).
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Run directory: resolved config, metrics CSV, checkpoint, replay snapshot, report, the
    /// layout's fingerprint (env-digest).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the stopped run in this directory, with its config.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Environment: a built-in layout or a layout file (overrides [train] env, whose default
    /// is `train`; a resumed run keeps its own, and a different one is refused).
    #[arg(long)]
    env: Option<String>,
    /// Actor threads (overrides [service] actors).
    #[arg(long)]
    actors: Option<usize>,
    /// Serve Prometheus metrics at http://ADDR/metrics, e.g. 127.0.0.1:9464.
    #[arg(long)]
    metrics: Option<String>,
    /// Also accept Zenoh peers and clients on this endpoint, e.g. tcp/127.0.0.1:7447, so that
    /// `lalb eval --cluster --connect` reaches the run's actors (repeatable; default: none, the
    /// roles talk through local routing only).
    #[arg(long)]
    listen: Vec<String>,
    /// With --listen: the replay credential made by `lalb certs` (e.g. certs/replay); the run
    /// is then the router of mutual-TLS clients under the run's access control.
    #[arg(long, requires = "listen")]
    credentials: Option<PathBuf>,
    /// With --listen: accept anyone who reaches the endpoint, without credentials.
    #[arg(long, requires = "listen", conflicts_with = "credentials")]
    insecure: bool,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let request = lalb_train::Request {
        config: args.config.clone(),
        out: args.out.clone(),
        resume: args.resume.clone(),
        env: args.env.clone(),
        episodes: args.episodes,
        env_steps: args.env_steps,
        seed: args.seed,
        actors: args.actors,
    };
    let Resolved {
        cfg,
        layout,
        out,
        resume,
    } = request.resolve(&mut |text| eprintln!("lalb train: {text}"))?;
    if args.sync {
        return Ok(lalb_train::sync::run(
            &cfg,
            &layout,
            out.as_deref(),
            &mut |e| {
                eprintln!(
                    "episode {}: return {:.0}, {} steps, {}; {} env steps, {} optimiser steps, \
                 success {:.0} % over the last {}, {:.0} env steps/s",
                    e.episode,
                    e.episode_return,
                    e.steps,
                    e.outcome.name(),
                    e.env_steps,
                    e.opt_steps,
                    e.success_rate * 100.0,
                    e.recent,
                    e.env_steps_per_s
                )
            },
        )?);
    }
    net::init_logging();
    let runtime = lalb_net::process::runtime()?;
    let shown = Arc::new(Shown {
        out: out.clone(),
        every: cfg.service.progress_interval_s,
        state: Mutex::new(None),
    });
    let run = Embedded {
        cfg,
        layout,
        out,
        resume,
        metrics: args.metrics,
        listen: Listen {
            endpoints: args.listen,
            credentials: args.credentials,
            insecure: args.insecure,
        },
    };
    runtime.block_on(async move {
        let signal = net::shutdown_on_signals();
        if let Some(trained) = run.run(signal, shown).await? {
            println!("{}", trained.json);
        }
        Ok(())
    })
}

/// The run's progress on stderr: on a terminal a bar toward the budget, with its rate and time
/// left; elsewhere (a log file, a container) a line every `progress_interval_s`.
struct Shown {
    out: Option<PathBuf>,
    every: f64,
    state: Mutex<Option<ShownAt>>,
}

/// The bar, what it counts, and the tick of the last plain line.
struct ShownAt {
    bar: ProgressBar,
    /// The bar counts env steps (toward the env-step budget), else episodes.
    steps: bool,
    base: u64,
    last: Tick,
}

impl Observer for Shown {
    fn notice(&self, text: &str) {
        eprintln!("lalb train: {text}");
    }

    fn started(&self, s: &Started) {
        let limits = match (s.episodes_left, s.env_steps_budget) {
            (None, 0) => "no episode or env-step limit".to_string(),
            (None, steps) => format!("until {steps} env steps in all"),
            (Some(left), 0) => format!("{left} episodes to run"),
            (Some(left), steps) => format!("{left} episodes to run or {steps} env steps in all"),
        };
        eprintln!(
            "lalb train: {} actor thread(s), {limits}{}",
            s.actors,
            self.out
                .as_ref()
                .map(|d| format!(", run directory {}", d.display()))
                .unwrap_or_default()
        );
        let (bar, steps, base) = if s.env_steps_budget > 0 {
            let bar = crate::progress::bar(s.env_steps_budget, s.done.env_steps, "env steps");
            (bar, true, s.done.env_steps)
        } else if s.episodes_left.is_some() {
            let bar = crate::progress::bar(s.episodes_budget, s.done.episodes, "episodes");
            (bar, false, s.done.episodes)
        } else {
            (ProgressBar::hidden(), false, 0)
        };
        *self.state.lock().unwrap() = Some(ShownAt {
            bar,
            steps,
            base,
            last: Tick::default(),
        });
    }

    fn tick(&self, t: &Tick) {
        let mut state = self.state.lock().unwrap();
        let Some(at) = state.as_mut() else { return };
        let (success, busy) = (t.success_rate * 100.0, t.learner_busy * 100.0);
        if !at.bar.is_hidden() {
            at.bar
                .set_position(at.base + if at.steps { t.env_steps } else { t.episodes });
            at.bar.set_message(format!(
                "success {success:.0} % (last 100), {} updates, learner busy {busy:.0} %",
                t.updates
            ));
            return;
        }
        let dt = t.elapsed_s - at.last.elapsed_s;
        if dt < self.every {
            return;
        }
        eprintln!(
            "[{:>6.0} s] {} episodes, {} env steps ({:.0}/s), success {success:.0} % (last 100), \
             {} updates ({:.0}/s, learner busy {busy:.0} %), {} transitions",
            t.elapsed_s,
            t.episodes,
            t.env_steps,
            (t.env_steps - at.last.env_steps) as f64 / dt,
            t.updates,
            (t.updates - at.last.updates) as f64 / dt,
            t.transitions
        );
        at.last = *t;
    }

    fn stopped(&self) {
        if let Some(at) = self.state.lock().unwrap().as_ref() {
            at.bar.abandon();
        }
    }
}
