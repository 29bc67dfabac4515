//! The run directory: the resolved config, the metrics CSV (one row per episode, the learning
//! curve), checkpoints, the replay snapshot and the final report.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::config::RunConfig;

/// One CSV row per episode: the learning curve (Figure 8) and what produced it. `env_steps`,
/// `opt_steps` and `replay_transitions` are totals when the episode was recorded.
pub const CSV_HEADER: &str = "episode,actor,env_steps,return,length,outcome,policy_version,opt_steps,replay_transitions,wall_s,demonstration";

pub struct EpisodeRow<'a> {
    pub episode: u64,
    pub actor: u32,
    pub env_steps: u64,
    pub episode_return: f64,
    pub length: usize,
    pub outcome: &'a str,
    pub policy_version: u64,
    pub opt_steps: u64,
    pub replay_transitions: u64,
    pub wall_s: f64,
    /// The gait's episode, not the policy's.
    pub demonstration: bool,
}

pub struct RunDir {
    pub dir: PathBuf,
    csv: std::io::BufWriter<std::fs::File>,
}

impl RunDir {
    pub fn config_path(dir: &Path) -> PathBuf {
        dir.join("config.toml")
    }
    pub fn checkpoint_path(dir: &Path) -> PathBuf {
        dir.join("checkpoints").join("learner.ckpt")
    }
    pub fn snapshot_path(dir: &Path) -> PathBuf {
        dir.join("replay.snapshot")
    }
    pub fn csv_path(dir: &Path) -> PathBuf {
        dir.join("metrics.csv")
    }

    /// Creates (or, resuming, reopens for appending) the run directory and writes the config.
    pub fn open(dir: &Path, cfg: &RunConfig, resume: bool) -> Result<Self> {
        std::fs::create_dir_all(dir.join("checkpoints"))
            .with_context(|| format!("creating run directory {}", dir.display()))?;
        if !resume {
            std::fs::write(Self::config_path(dir), toml::to_string(cfg)?)
                .with_context(|| format!("writing {}", Self::config_path(dir).display()))?;
        }
        let path = Self::csv_path(dir);
        let fresh = !resume || !path.exists();
        if !fresh {
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let header = text.lines().next().unwrap_or("");
            if header != CSV_HEADER {
                bail!(
                    "{}: its header {header:?} is not this build's {CSV_HEADER:?}, so rows cannot be appended; start a new run",
                    path.display()
                );
            }
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(!fresh)
            .write(true)
            .truncate(fresh)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        let mut csv = std::io::BufWriter::new(file);
        if fresh {
            writeln!(csv, "{CSV_HEADER}")?;
        }
        Ok(Self {
            dir: dir.to_owned(),
            csv,
        })
    }

    pub fn write_row(&mut self, r: &EpisodeRow) -> Result<()> {
        writeln!(
            self.csv,
            "{},{},{},{},{},{},{},{},{},{:.3},{}",
            r.episode,
            r.actor,
            r.env_steps,
            r.episode_return,
            r.length,
            r.outcome,
            r.policy_version,
            r.opt_steps,
            r.replay_transitions,
            r.wall_s,
            u8::from(r.demonstration)
        )?;
        // A row is on disk as soon as its episode is over: a killed run keeps its curve.
        self.csv.flush()?;
        Ok(())
    }
}

/// What a resumed run continues from, read from its metrics CSV.
#[derive(Clone, Debug, Default)]
pub struct Progress {
    pub episodes: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    /// Episodes recorded per actor id.
    pub per_actor: std::collections::BTreeMap<u32, u64>,
}

impl Progress {
    pub fn read(dir: &Path) -> Result<Self> {
        let path = RunDir::csv_path(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let mut p = Self::default();
        for (i, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != CSV_HEADER.split(',').count() {
                // A line cut by a crash is the only one that can be short: the last.
                if i + 1 == text.lines().count() {
                    break;
                }
                anyhow::bail!(
                    "{} line {}: expected the columns {CSV_HEADER}",
                    path.display(),
                    i + 1
                );
            }
            let num = |k: usize| -> Result<f64> {
                f[k].parse::<f64>().with_context(|| {
                    format!(
                        "{} line {}: {:?} is not a number",
                        path.display(),
                        i + 1,
                        f[k]
                    )
                })
            };
            p.episodes += 1;
            *p.per_actor.entry(num(1)? as u32).or_default() += 1;
            p.env_steps = num(2)? as u64;
            p.wall_s = num(9)?;
        }
        Ok(p)
    }
}
