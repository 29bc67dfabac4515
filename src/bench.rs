//! `lalb bench`: throughput measured by the system itself, on this machine (`lalb_bench`).

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use lalb_actor::sim::{EnvLayout, SimConfig};
use serde::Serialize;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    target: BenchTarget,
    /// Print one JSON object.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
enum BenchTarget {
    /// RL env steps per second on one core, random leg commands every env step.
    Sim {
        /// Environment: a built-in layout or a layout file.
        #[arg(long, default_value = "train")]
        env: String,
        /// Env steps to time (after a warm-up of a tenth as many).
        #[arg(long, default_value_t = 20_000)]
        steps: u32,
        /// Simulator config (TOML, the layout of configs/sim.toml).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
    },
    /// Replay buffer: episode ingestion with relabelling per look-back mode and k_h, minibatch
    /// sampling, memory, snapshots; the buffer full.
    Replay {
        /// Transitions the replay buffer holds (the paper's 1,000,000; at least 10,000, two
        /// 500-step episodes with their relabels).
        #[arg(long, default_value_t = 1_000_000)]
        capacity: usize,
        /// Episodes of 500 env steps timed per setting, after the buffer is full.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
    },
    /// Learner: SAC and TD3 optimiser steps per second per backend, batch-1 policy inference.
    Learner {
        /// Optimiser steps timed per algorithm and backend.
        #[arg(long, default_value_t = 100)]
        updates: usize,
        /// Backends (flex, ndarray); default every one compiled in.
        #[arg(long, value_delimiter = ',')]
        backend: Vec<String>,
        /// Thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Algorithms (sac, td3).
        #[arg(long, value_delimiter = ',', default_value = "sac,td3")]
        algorithm: Vec<String>,
    },
}

/// The smallest buffer `bench replay` fills: two of its 500-step episodes with their
/// look-ahead and look-back relabels (about 5,500 transitions each).
const MIN_BENCH_CAPACITY: usize = 10_000;

pub fn run(args: BenchArgs) -> Result<()> {
    let json = args.json;
    match args.target {
        BenchTarget::Sim { env, steps, config } => {
            let layout = EnvLayout::load(&env)?;
            let cfg = config
                .as_deref()
                .map(SimConfig::load)
                .transpose()?
                .unwrap_or_default();
            print(&lalb_bench::sim::measure(&cfg, &layout, steps)?, json)
        }
        BenchTarget::Replay { capacity, episodes } => {
            if capacity < MIN_BENCH_CAPACITY {
                bail!(
                    "--capacity {capacity}: at least {MIN_BENCH_CAPACITY}; the bench fills the buffer with 500-step episodes and their relabels, about 5,500 transitions each"
                );
            }
            let each = |f: &lalb_bench::replay::IngestFigure| {
                if !json {
                    eprintln!(
                        "ingest {:>7} k_h {:>3}: {:.2} ms per episode, {:.2} look-back relabels per step",
                        f.look_back, f.look_back_probes, f.ingest_ms, f.look_back_per_step
                    );
                }
            };
            print(
                &lalb_bench::replay::measure(capacity, episodes, &each)?,
                json,
            )
        }
        BenchTarget::Learner {
            updates,
            backend,
            threads,
            algorithm,
        } => {
            use lalb_learner::Backend;
            use lalb_proto::Algorithm;
            let backends = chosen(
                "--backend",
                &backend,
                &[Backend::Flex, Backend::NdArray],
                Backend::name,
                Backend::compiled(),
            )?;
            if let Some(bad) = threads.iter().find(|&&t| t == 0 || t > 256) {
                bail!("--threads {bad}: must be in [1, 256]");
            }
            let algorithms = chosen(
                "--algorithm",
                &algorithm,
                &[Algorithm::Sac, Algorithm::Td3],
                Algorithm::name,
                vec![Algorithm::Sac, Algorithm::Td3],
            )?;
            let each = |f: &lalb_bench::learner::UpdateFigure| {
                if !json {
                    eprintln!(
                        "{} {} {} thread(s): {:.1} updates/s",
                        f.backend, f.algorithm, f.threads, f.updates_per_s
                    );
                }
            };
            let b = lalb_bench::learner::measure(updates, &backends, &threads, &algorithms, &each)?;
            print(&b, json)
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
