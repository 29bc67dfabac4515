//! `lalb buffer RUN_DIR`: what a run's replay snapshot holds, by transition kind (original,
//! look-ahead, look-back): the share of each, how far its goals lie from where its steps start,
//! how many of its steps reach their goal and how many keep the episode's own goal.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_replay::ReplayBuffer;
use lalb_replay::summary::summarise;

use lalb_run::RunDir;

#[derive(Args)]
pub struct BufferArgs {
    /// A run directory (its replay.snapshot and config.toml).
    run_dir: PathBuf,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: BufferArgs) -> Result<()> {
    let dir = &args.run_dir;
    if dir.exists() && !dir.is_dir() {
        bail!(
            "{}: a file, not a run directory (give the directory `lalb train --out` wrote)",
            dir.display()
        );
    }
    if !dir.is_dir() {
        bail!("{}: no such run directory", dir.display());
    }
    let config = RunDir::load_config(dir)?;
    let snapshot = RunDir::snapshot_path(dir);
    if !snapshot.exists() {
        bail!(
            "{}: no replay snapshot (replay.snapshot) there; `lalb train` writes one every [service] snapshot_interval_s and when it stops (a `--sync` run keeps its buffer in memory only)",
            dir.display()
        );
    }
    let buffer = ReplayBuffer::restore(&snapshot, config.replay_config(), config.sim.reward, None)
        .with_context(|| format!("reading the replay snapshot {}", snapshot.display()))?;
    let summary = summarise(&buffer);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{summary}");
    }
    Ok(())
}
