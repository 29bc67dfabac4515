//! `lalb`: the one binary. Each subcommand parses its arguments and hands them to a library.

mod bench;
mod bench_learner;
mod bench_replay;
mod render;
mod sim_cmd;
mod train_sync;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "lalb",
    version,
    about = "SAC/TD3 + LALB-HER for a spherical robot with 12 telescopic legs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one episode of the simulator with a hand-written controller and summarise it.
    Sim(sim_cmd::SimArgs),
    /// Measure throughput of a component on this machine.
    Bench(bench::BenchArgs),
    /// Train a policy: `--sync` runs the paper's Algorithm 1 on one thread.
    Train(train_sync::TrainArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim_cmd::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Train(args) => train_sync::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
