//! `lalb eval`: run every target of a set with a greedy policy and report the paper's Table 4
//! row (`lalb_eval`). Offline, the policy is a checkpoint's, or several checkpoints' as an
//! ensemble whose critics choose each action (or, as a reference, a hand-written controller
//! drives); with `--cluster`, the set goes over Zenoh to the actors of a running cluster.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;
use lalb_actor::controller::ControllerKind;
use lalb_actor::sim::{EnvLayout, SimConfig};
use lalb_eval::cluster::Cluster;
use lalb_eval::report::OutDir;
use lalb_eval::{Evaluation, Offline};
use lalb_proto::Goal;
use lalb_proto::keys;
use lalb_run::RunConfig;

use crate::net::{self, ZenohArgs};
use lalb_net::security::NetRole;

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
    pub cluster: ClusterArgs,
}

#[derive(Args, Clone, Debug)]
pub struct ClusterArgs {
    /// Send the set over Zenoh to the actors of a running cluster, which run it with their
    /// current policy, instead of loading a checkpoint.
    #[arg(long)]
    pub cluster: bool,
    /// The run whose actors evaluate: its config's `[service] run_id` [default: `--config`'s,
    /// else lalb].
    #[arg(long)]
    pub run_id: Option<String>,
    /// Seconds to look for actors before giving up with an error [default: 5].
    #[arg(long, allow_hyphen_values = true)]
    pub discover_timeout_s: Option<f64>,
    /// Seconds the whole set may take; targets unanswered by then are reported as not run
    /// [default: 600].
    #[arg(long, allow_hyphen_values = true)]
    pub timeout_s: Option<f64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl ClusterArgs {
    /// The flags given that only an evaluation by the cluster reads, by name.
    pub fn cluster_only_flags(&self) -> Vec<&'static str> {
        [
            ("--run-id", self.run_id.is_some()),
            ("--discover-timeout-s", self.discover_timeout_s.is_some()),
            ("--timeout-s", self.timeout_s.is_some()),
        ]
        .into_iter()
        .filter_map(|(flag, given)| given.then_some(flag))
        .chain(self.zenoh.given_flags())
        .collect()
    }
}

/// Shows `d/n targets evaluated`: a bar with its rate and time left on a terminal, a line at
/// every tenth otherwise.
fn progress(done: usize, n: usize) {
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
    // Where the results go is settled before anything runs; a refused evaluation leaves no
    // directory it made.
    let out = args.out.as_deref().map(OutDir::prepare).transpose()?;
    evaluate_into(&args, run_config.as_ref(), &layout, &targets, out.as_ref())?;
    if let Some(out) = out {
        out.keep();
    }
    Ok(())
}

fn evaluate_into(
    args: &EvalArgs,
    run_config: Option<&RunConfig>,
    layout: &EnvLayout,
    targets: &[Goal],
    out: Option<&OutDir>,
) -> Result<()> {
    let offline = Offline {
        layout,
        targets,
        max_steps: args.max_steps,
        seed: args.seed,
        threads: args.threads,
        progress: &progress,
    };
    let Evaluation { report, results } = match (args.checkpoint.first(), args.controller) {
        (Some(_), _) if args.checkpoint.len() > 1 || args.candidates != 1 => {
            lalb_eval::offline::ensemble(
                &offline,
                &args.checkpoint,
                args.online_actor,
                args.candidates,
            )?
        }
        (Some(checkpoint), _) => {
            lalb_eval::offline::checkpoint(&offline, checkpoint, args.online_actor)?
        }
        (None, Some(kind)) => {
            let sim_config = run_config.map_or_else(SimConfig::default, |c| c.sim.clone());
            lalb_eval::offline::controller(&offline, kind, sim_config)?
        }
        (None, None) => cluster(
            &args.cluster,
            run_config,
            layout,
            targets,
            args.max_steps,
            args.seed,
        )?,
    };
    if report.answered == 0 {
        bail!(
            "no target of {} was evaluated: {}",
            args.targets.display(),
            report.problems.join("; ")
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", lalb_eval::report::table(&report));
    }
    if let Some(out) = out {
        lalb_eval::report::write_files(&out.dir, layout, &report, targets, &results)?;
    }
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

/// `--cluster`: opens a session to the run's actors and has them run the set. `run` is the
/// run config given with `--config`, if any: its run id is the default of `--run-id`, and only
/// actors of its simulator settings run the set.
fn cluster(
    args: &ClusterArgs,
    run: Option<&RunConfig>,
    layout: &EnvLayout,
    targets: &[Goal],
    max_steps: u32,
    seed: u64,
) -> Result<Evaluation> {
    let run_id = args
        .run_id
        .as_deref()
        .or(run.map(|c| c.service.run_id.as_str()))
        .unwrap_or("lalb");
    keys::check_chunk("--run-id", run_id)?;
    let limit = lalb_proto::episode::MAX_EPISODE_STEPS;
    if max_steps as usize > limit {
        bail!("--max-steps {max_steps}: an actor runs at most {limit} env steps per target");
    }
    let discover = seconds(
        "--discover-timeout-s",
        args.discover_timeout_s.unwrap_or(5.0),
    )?;
    let timeout = seconds("--timeout-s", args.timeout_s.unwrap_or(600.0))?;
    let z = &args.zenoh;
    let endpoints = match (&z.zenoh_config, z.connect.is_empty()) {
        (_, false) => z.connect.join(", "),
        (Some(path), true) => format!(
            "peers found by this session (--zenoh-config {})",
            path.display()
        ),
        (None, true) => "peers found by this session".to_owned(),
    };
    let runtime = lalb_net::process::runtime()?;
    runtime.block_on(async {
        let (session, _) = net::open_session(z, NetRole::Eval, run_id).await?;
        let result = lalb_eval::cluster::evaluate(&Cluster {
            session: &session,
            run_id,
            layout,
            targets,
            max_steps,
            seed,
            settings: run.map(|c| c.sim.eval_settings()),
            discover,
            timeout,
            endpoints,
            progress: &progress,
        })
        .await;
        let _ = session.close().await;
        Ok(result?)
    })
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    const WEEK_S: f64 = 7.0 * 24.0 * 3600.0;
    if !(s.is_finite() && s > 0.0 && s <= WEEK_S) {
        bail!("{flag} {s}: must be a positive number of seconds, at most a week ({WEEK_S})");
    }
    Ok(Duration::from_secs_f64(s))
}
