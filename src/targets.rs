//! `lalb targets generate | check`: test target sets (`lalb_eval::targets`) as CSV files with
//! the header `x,y`, or JSON (`[[x, y], ...]` or `[{"x": .., "y": ..}, ...]`).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use lalb_actor::sim::EnvLayout;
use lalb_eval::targets::{self, MAX_TARGETS, TargetSetError};
use lalb_proto::Goal;

#[derive(Args)]
pub struct TargetsArgs {
    #[command(subcommand)]
    command: TargetsCommand,
}

#[derive(Subcommand)]
enum TargetsCommand {
    /// Draw COUNT usable targets, uniform over the arena away from its edges and obstacles.
    Generate {
        /// Environment: a built-in layout or a layout file.
        #[arg(long)]
        env: String,
        #[arg(long)]
        count: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file; `.json` writes JSON, anything else CSV.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
    /// Check a target set: every bad line is reported with its number and reason.
    Check {
        file: PathBuf,
        /// Environment: a built-in layout or a layout file.
        #[arg(long)]
        env: String,
    },
}

/// Reads a target set that must be usable in `layout`. Every problem is printed to stderr with
/// its line or element; the error then says how many targets were bad, `then` appended.
pub fn read_usable(path: &Path, layout: &EnvLayout, then: &str) -> Result<Vec<Goal>> {
    let e = match targets::read(path, layout) {
        Ok(targets) => return Ok(targets),
        Err(e) => e,
    };
    let TargetSetError::Unusable { problems, .. } = &e else {
        return Err(e.into());
    };
    for p in problems {
        eprintln!("{}: {}: {}", path.display(), p.place, p.reason);
    }
    bail!("{e}{then}")
}

pub fn run(args: TargetsArgs) -> Result<()> {
    match args.command {
        TargetsCommand::Generate {
            env,
            count,
            seed,
            out,
        } => {
            if count == 0 || count > MAX_TARGETS {
                bail!("--count {count}: must be in 1 ..= {MAX_TARGETS}");
            }
            let layout = EnvLayout::load(&env)?;
            let drawn = targets::generate(&layout, count, seed)?;
            match targets::write(&out, &drawn) {
                // The library's refusal, named by the flag that gave the path.
                Err(e @ TargetSetError::Exists { .. }) => bail!("-o {e}"),
                written => written?,
            }
            eprintln!(
                "{count} targets for {} written to {}",
                layout.name,
                out.display()
            );
            Ok(())
        }
        TargetsCommand::Check { file, env } => {
            let layout = EnvLayout::load(&env)?;
            let set = read_usable(&file, &layout, "")?;
            // A target given twice counts twice in every success rate: said, not refused.
            let repeats = targets::repeats(&set);
            for &(i, first) in &repeats {
                eprintln!(
                    "note: target {} ({}, {}) repeats target {}",
                    i + 1,
                    set[i][0],
                    set[i][1],
                    first + 1
                );
            }
            println!(
                "{}: {} targets, all usable in {}{}",
                file.display(),
                set.len(),
                layout.name,
                if repeats.is_empty() {
                    String::new()
                } else {
                    format!(" ({} repeated)", repeats.len())
                }
            );
            Ok(())
        }
    }
}
