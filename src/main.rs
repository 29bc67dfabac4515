//! `lalb`: the one binary. Each subcommand parses its arguments and hands them to a library.

mod bench;
mod buffer_cmd;
mod certs;
mod compare;
mod eval;
mod experiment;
mod net;
mod plot;
mod progress;
mod roles;
mod sim_cmd;
mod targets;
mod train;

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
    /// Train a policy: every role in one process over one Zenoh session (`--sync`: the
    /// paper's Algorithm 1 on one thread).
    Train(train::TrainArgs),
    /// Evaluate a greedy policy on a target set (the paper's Table 4 row): a checkpoint's, or
    /// with --cluster the running actors' current one.
    Eval(eval::EvalArgs),
    /// Set two variants' evaluated runs side by side, seed by seed: who leads, Welch's t, the
    /// targets only one reaches, how many runs would settle it.
    Compare(compare::CompareArgs),
    /// Run the paper's comparisons (ablation, k × k_h grid) as budgeted, resumable training
    /// runs, and report them beside the paper's figures.
    Experiment(experiment::ExperimentArgs),
    /// Draw learning curves.
    Plot(plot::PlotArgs),
    /// Generate or check test target sets.
    Targets(targets::TargetsArgs),
    /// Run an actor: simulate episodes with the newest policy and publish them.
    Actor(roles::ActorArgs),
    /// Run the replay server: store episodes with their relabels, serve minibatches.
    Replay(roles::ReplayArgs),
    /// Summarise a run's replay snapshot by transition kind: shares, goal distances, goals
    /// reached, goals kept.
    Buffer(buffer_cmd::BufferArgs),
    /// Run the learner: SAC or TD3 updates on sampled minibatches, publish the policy.
    Learner(roles::LearnerArgs),
    /// Make the run's certificate authority and one credential per role, for --credentials.
    Certs(certs::CertsArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim_cmd::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Compare(args) => compare::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Targets(args) => targets::run(args),
        Command::Actor(args) => roles::run_actor(args),
        Command::Replay(args) => roles::run_replay(args),
        Command::Buffer(args) => buffer_cmd::run(args),
        Command::Learner(args) => roles::run_learner(args),
        Command::Certs(args) => certs::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", describe(&e));
            ExitCode::from(2)
        }
    }
}

/// An error and its causes, joined by ": ", leaving out a cause the link above already spells
/// out (an error that prints its source in its own message, as `"{path}: {source}"` does), and
/// without the source locations Zenoh appends to its messages, wherever in the chain (the role
/// crates pass Zenoh's errors on as they come).
fn describe(e: &anyhow::Error) -> String {
    let mut text = String::new();
    let mut above = String::new();
    for link in e.chain() {
        let this = net::zenoh_error(link.to_string());
        if !above.is_empty() && above.contains(&this) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&this);
        above = this;
    }
    text
}

#[cfg(test)]
mod tests {
    use super::describe;
    use anyhow::Context;

    #[test]
    fn a_cause_is_named_once() {
        // The envelope error spells out its io::Error, which is also its source.
        let e = Err::<(), _>(lalb_envelope::EnvelopeError::Io {
            path: "/x/learner.ckpt".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        })
        .context("loading the checkpoint /x")
        .unwrap_err();
        assert_eq!(e.chain().count(), 3);
        assert_eq!(
            describe(&e),
            "loading the checkpoint /x: /x/learner.ckpt: no such file"
        );
        // A cause the message does not spell out is kept.
        let e = Err::<(), _>(std::io::Error::other("disk full"))
            .context("writing report.json")
            .unwrap_err();
        assert_eq!(describe(&e), "writing report.json: disk full");
        // A Zenoh error passed on by a role crate as text: its source location goes.
        let e = Err::<(), _>(anyhow::anyhow!(
            "declaring the evaluation queryable: Session closed at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-1.7.1/src/api/session.rs:1234."
        ))
        .context("starting actor 3")
        .unwrap_err();
        assert_eq!(
            describe(&e),
            "starting actor 3: declaring the evaluation queryable: Session closed"
        );
        // Also where it ends a link above another.
        let e = Err::<(), _>(std::io::Error::other("refused"))
            .context("Unable to connect at /root/.cargo/registry/src/zenoh-1.7.1/src/net.rs:77.")
            .context("opening the Zenoh session")
            .unwrap_err();
        assert_eq!(
            describe(&e),
            "opening the Zenoh session: Unable to connect: refused"
        );
    }
}
