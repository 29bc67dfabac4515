//! `lalb buffer RUN_DIR`: what a run's replay snapshot holds, by transition kind (original,
//! look-ahead, look-back): the share of each, how far its goals lie from where its steps start,
//! how many of its steps reach their goal and how many keep the episode's own goal.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_replay::ReplayBuffer;
use lalb_replay::summary::{BufferSummary, GOAL_CELL_M, summarise};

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
        print!("{}", table(&summary));
    }
    Ok(())
}

fn table(s: &BufferSummary) -> String {
    let mut out = format!(
        "{} transitions from {} episodes; reached: the next body position within {} m of the goal\n\n\
         | kind | transitions | share | goal distance, mean / median / p90 (m) | reached | episode's own goal | goal cells ({cell} m) | cells no other kind's goals cover |\n\
         |---|---|---|---|---|---|---|---|\n",
        s.transitions,
        s.episodes,
        s.success_radius_m,
        cell = GOAL_CELL_M
    );
    for k in &s.kinds {
        out += &format!(
            "| {} | {} | {:.1} % | {:.2} / {:.2} / {:.2} | {:.1} % | {:.1} % | {} | {} |\n",
            k.kind,
            k.transitions,
            100.0 * k.share,
            k.goal_distance_mean_m,
            k.goal_distance_median_m,
            k.goal_distance_p90_m,
            100.0 * k.reached,
            100.0 * k.own_goal,
            k.goal_cells,
            k.goal_cells_only
        );
    }
    out
}
