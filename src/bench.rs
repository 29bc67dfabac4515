//! `lalb bench`: throughput measured by the system itself, on this machine.

use std::time::Instant;

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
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

#[derive(Serialize)]
struct SimBench {
    env: String,
    env_steps: u32,
    env_steps_per_s: f64,
    physics_steps_per_s: f64,
    env_step_s: f32,
    physics_dt_s: f32,
    substeps: u32,
    solver_iterations: usize,
    episodes: u32,
    /// Worst distance of any joint beyond its travel during the timed steps, m.
    max_joint_overrun_m: f32,
    /// Fastest joint during the timed steps, m/s.
    max_joint_speed_m_per_s: f32,
    /// Range of the body height over 9 s of the all-zero action, after 1 s to settle, m.
    rest_height_range_m: f32,
}

/// How much the resting body moves: the all-zero action for 10 s, the last 9 s measured.
/// One episode long enough for all of it, whatever the config's step limit.
fn rest_height_range(cfg: &SimConfig, layout: &EnvLayout) -> Result<f32> {
    let steps = (10.0 / cfg.env_step_s()).round() as u32;
    let long = SimConfig {
        max_env_steps: cfg.max_env_steps.max(steps),
        ..cfg.clone()
    };
    let mut sim = Sim::new(long, layout.clone())?;
    sim.reset(layout.target, 0)?;
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for i in 0..steps {
        sim.step(&[0.0; lalb_proto::ACTION_DIM])?;
        if i >= steps / 10 {
            let z = sim.body_position()[2];
            (lo, hi) = (lo.min(z), hi.max(z));
        }
    }
    Ok(hi - lo)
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
        BenchTarget::Sim => bench_sim(&args),
        BenchTarget::Replay => {
            let capacity = args.capacity.unwrap_or(1_000_000);
            if capacity < MIN_BENCH_CAPACITY {
                bail!(
                    "--capacity {capacity}: at least {MIN_BENCH_CAPACITY}; the bench fills the buffer with 500-step episodes and their relabels, about 5,500 transitions each"
                );
            }
            crate::bench_replay::run(capacity, args.episodes.unwrap_or(50), args.json)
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
            crate::bench_learner::run(
                args.updates.unwrap_or(100),
                &backends,
                &threads,
                &algorithms,
                args.json,
            )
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

/// Random actions in episodes of the configured length: the warm-up's workload, including resets.
fn bench_sim(args: &BenchArgs) -> Result<()> {
    let steps = args.steps.unwrap_or(20_000);
    if steps == 0 {
        bail!("--steps 0: nothing to time");
    }
    let layout = EnvLayout::load(args.env.as_deref().unwrap_or("train"))?;
    let cfg: SimConfig = crate::sim_cmd::load_sim_config(args.config.as_deref())?;
    let mut sim = Sim::new(cfg.clone(), layout.clone())?;
    let mut controller = Controller::new(ControllerKind::Random, 1);
    let mut episodes = 0;
    let (mut overrun, mut speed) = (0.0f32, 0.0f32);
    let mut run = |steps: u32, sim: &mut Sim| -> Result<f64> {
        let t0 = Instant::now();
        let mut done = 0;
        while done < steps {
            sim.reset(layout.target, episodes as u64)?;
            episodes += 1;
            loop {
                let a = controller.act(sim);
                let s = sim.step(&a)?;
                done += 1;
                overrun = overrun.max(s.info.max_joint_overrun_m);
                speed = speed.max(s.info.max_joint_speed_m_per_s);
                if s.terminal || s.truncated || done >= steps {
                    break;
                }
            }
        }
        Ok(t0.elapsed().as_secs_f64())
    };
    run(steps / 10 + 1, &mut sim)?;
    let seconds = run(steps, &mut sim)?;
    let rate = steps as f64 / seconds;
    let rest_height_range_m = rest_height_range(&cfg, &layout)?;
    let b = SimBench {
        env: layout.name,
        env_steps: steps,
        env_steps_per_s: rate,
        physics_steps_per_s: rate * cfg.physics.substeps as f64,
        env_step_s: cfg.env_step_s(),
        physics_dt_s: cfg.physics.dt_s,
        substeps: cfg.physics.substeps,
        solver_iterations: cfg.physics.solver_iterations,
        episodes,
        max_joint_overrun_m: overrun,
        max_joint_speed_m_per_s: speed,
        rest_height_range_m,
    };
    if args.json {
        println!("{}", serde_json::to_string(&b)?);
    } else {
        println!(
            "sim ({}): {:.0} env steps/s on one core ({:.0} physics steps/s; env step {:.4} s = {} × {:.5} s, {} solver iterations)",
            b.env,
            b.env_steps_per_s,
            b.physics_steps_per_s,
            b.env_step_s,
            b.substeps,
            b.physics_dt_s,
            b.solver_iterations
        );
        println!(
            "stability: joints at most {:.1} mm beyond their travel, fastest joint {:.2} m/s, resting body height range {:.1} mm",
            b.max_joint_overrun_m * 1e3,
            b.max_joint_speed_m_per_s,
            b.rest_height_range_m * 1e3
        );
    }
    Ok(())
}
