//! `lalb bench`: throughput measured by the system itself, on this machine (`lalb_bench`).

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use lalb_actor::sim::EnvLayout;
use serde::Serialize;

#[derive(Args)]
pub struct BenchArgs {
    /// What to measure.
    target: BenchTarget,
    /// Environment for `sim`: a built-in layout or a layout file [default: train].
    #[arg(long)]
    env: Option<String>,
    /// Env steps to time for `sim` (after a warm-up of a tenth as many) [default: 20000].
    #[arg(long)]
    steps: Option<u32>,
    /// Simulator config for `sim` (TOML, the layout of configs/sim.toml).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Transitions the replay buffer holds for `replay` (the paper's 1,000,000; at least
    /// 10,000, two 500-step episodes with their relabels) [default: 1000000].
    #[arg(long)]
    capacity: Option<usize>,
    /// Episodes of 500 env steps timed per setting for `replay`, after the buffer is full
    /// [default: 50].
    #[arg(long)]
    episodes: Option<usize>,
    /// Optimiser steps timed per algorithm and backend for `learner` [default: 100].
    #[arg(long)]
    updates: Option<usize>,
    /// Backends for `learner` (flex, ndarray); default every one compiled in.
    #[arg(long, value_delimiter = ',')]
    backend: Vec<String>,
    /// Thread counts for `learner` [default: 1,2].
    #[arg(long, value_delimiter = ',')]
    threads: Vec<usize>,
    /// Algorithms for `learner` (sac, td3) [default: sac,td3].
    #[arg(long, value_delimiter = ',')]
    algorithm: Vec<String>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchTarget {
    /// RL env steps per second on one core, random leg commands every env step.
    Sim,
    /// Replay buffer: episode ingestion with relabelling per look-back mode and k_h, minibatch
    /// sampling, memory, snapshots; the buffer full.
    Replay,
    /// Learner: SAC and TD3 optimiser steps per second per backend, batch-1 policy inference.
    Learner,
}

/// The smallest buffer `bench replay` fills: two of its 500-step episodes with their
/// look-ahead and look-back relabels (about 5,500 transitions each).
const MIN_BENCH_CAPACITY: usize = 10_000;

pub fn run(args: BenchArgs) -> Result<()> {
    // A flag of another bench would be ignored: refused instead, by name.
    let given = [
        ("--env", args.env.is_some(), [true, false, false]),
        ("--threads", !args.threads.is_empty(), [false, false, true]),
        (
            "--algorithm",
            !args.algorithm.is_empty(),
            [false, false, true],
        ),
        ("--steps", args.steps.is_some(), [true, false, false]),
        ("--config", args.config.is_some(), [true, false, false]),
        ("--capacity", args.capacity.is_some(), [false, true, false]),
        ("--episodes", args.episodes.is_some(), [false, true, false]),
        ("--updates", args.updates.is_some(), [false, false, true]),
        ("--backend", !args.backend.is_empty(), [false, false, true]),
    ];
    let (index, name) = match args.target {
        BenchTarget::Sim => (0, "sim"),
        BenchTarget::Replay => (1, "replay"),
        BenchTarget::Learner => (2, "learner"),
    };
    let foreign: Vec<&str> = given
        .iter()
        .filter(|(_, present, applies)| *present && !applies[index])
        .map(|(flag, _, _)| *flag)
        .collect();
    if !foreign.is_empty() {
        bail!(
            "{}: not a flag of `lalb bench {name}` (see `lalb bench --help`)",
            foreign.join(", ")
        );
    }
    match args.target {
        BenchTarget::Sim => {
            let layout = EnvLayout::load(args.env.as_deref().unwrap_or("train"))?;
            let cfg = crate::sim_cmd::load_sim_config(args.config.as_deref())?;
            let b = lalb_bench::sim::measure(&cfg, &layout, args.steps.unwrap_or(20_000))?;
            print(&b, args.json)
        }
        BenchTarget::Replay => {
            let capacity = args.capacity.unwrap_or(1_000_000);
            if capacity < MIN_BENCH_CAPACITY {
                bail!(
                    "--capacity {capacity}: at least {MIN_BENCH_CAPACITY}; the bench fills the buffer with 500-step episodes and their relabels, about 5,500 transitions each"
                );
            }
            let each = |f: &lalb_bench::replay::IngestFigure| {
                if !args.json {
                    eprintln!(
                        "ingest {:>7} k_h {:>3}: {:.2} ms per episode, {:.2} look-back relabels per step",
                        f.look_back, f.look_back_probes, f.ingest_ms, f.look_back_per_step
                    );
                }
            };
            let b = lalb_bench::replay::measure(capacity, args.episodes.unwrap_or(50), &each)?;
            print(&b, args.json)
        }
        BenchTarget::Learner => {
            use lalb_learner::Backend;
            use lalb_proto::Algorithm;
            let backends = chosen(
                "--backend",
                &args.backend,
                &[Backend::Flex, Backend::NdArray],
                Backend::name,
                Backend::compiled(),
            )?;
            if let Some(bad) = args.threads.iter().find(|&&t| t == 0 || t > 256) {
                bail!("--threads {bad}: must be in [1, 256]");
            }
            let threads = if args.threads.is_empty() {
                vec![1, 2]
            } else {
                args.threads.clone()
            };
            let algorithms = chosen(
                "--algorithm",
                &args.algorithm,
                &[Algorithm::Sac, Algorithm::Td3],
                Algorithm::name,
                vec![Algorithm::Sac, Algorithm::Td3],
            )?;
            let each = |f: &lalb_bench::learner::UpdateFigure| {
                if !args.json {
                    eprintln!(
                        "{} {} {} thread(s): {:.1} updates/s",
                        f.backend, f.algorithm, f.threads, f.updates_per_s
                    );
                }
            };
            let b = lalb_bench::learner::measure(
                args.updates.unwrap_or(100),
                &backends,
                &threads,
                &algorithms,
                &each,
            )?;
            print(&b, args.json)
        }
    }
}

/// The values a list flag names, each one of `choices` by its `name` (all of `default` when none
/// is given); an unknown name is refused, naming it and the choices.
fn chosen<T: Copy>(
    flag: &str,
    names: &[String],
    choices: &[T],
    name: fn(T) -> &'static str,
    default: Vec<T>,
) -> Result<Vec<T>> {
    if names.is_empty() {
        return Ok(default);
    }
    names
        .iter()
        .map(|given| {
            choices
                .iter()
                .copied()
                .find(|&c| name(c) == given)
                .ok_or_else(|| {
                    let expected: Vec<&str> = choices.iter().map(|&c| name(c)).collect();
                    anyhow::anyhow!("{flag} {given}: expected {}", expected.join(" or "))
                })
        })
        .collect()
}

/// A bench's figures as one JSON object, or as text.
fn print(bench: &(impl Serialize + std::fmt::Display), json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(bench)?);
    } else {
        print!("{bench}");
    }
    Ok(())
}
