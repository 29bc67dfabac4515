//! The run directory: the resolved config, the metrics CSV (one row per episode, the learning
//! curve), checkpoints, the replay snapshot and the final report.

use std::io::Write;
use std::path::{Path, PathBuf};

use lalb_actor::sim::EnvLayout;

use crate::config::RunConfig;
use crate::error::{FileError, RunError};

type Result<T, E = RunError> = std::result::Result<T, E>;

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
    /// The run's resolved config; a directory without one is not a run directory.
    pub fn load_config(dir: &Path) -> Result<RunConfig> {
        let path = Self::config_path(dir);
        if !path.exists() {
            return Err(RunError::NotRunDirectory {
                dir: dir.to_owned(),
            });
        }
        RunConfig::load(Some(&path))
    }
    /// Whether the run's config.toml names its environment (`[train] env`); one written
    /// before the key reads as `train` whatever it trained in.
    pub fn records_env(dir: &Path) -> Result<bool> {
        let path = Self::config_path(dir);
        let text = std::fs::read_to_string(&path).map_err(FileError::with("reading", &path))?;
        // Read by lines, not as a TOML table, whose integers stop at i64 (an experiment's
        // `episodes` is u64::MAX); `open` writes the file, one `key = value` a line under
        // its `[section]`.
        let mut section = "";
        for line in text.lines().map(str::trim) {
            if line.starts_with('[') {
                section = line;
            } else if section == "[train]"
                && line
                    .split_once('=')
                    .is_some_and(|(key, _)| key.trim() == "env")
            {
                return Ok(true);
            }
        }
        Ok(false)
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
    pub fn report_path(dir: &Path) -> PathBuf {
        dir.join("report.json")
    }

    /// Before a new run in `dir`: refuses a directory that already holds a run (its config,
    /// metrics CSV, checkpoint, replay snapshot or report), so a new run never writes over
    /// one. Nothing is written either way.
    pub fn refuse_existing_run(dir: &Path) -> Result<()> {
        let held: Vec<String> = [
            Self::config_path(dir),
            Self::csv_path(dir),
            Self::checkpoint_path(dir),
            Self::snapshot_path(dir),
            Self::report_path(dir),
        ]
        .iter()
        .filter(|p| p.exists())
        .map(|p| p.strip_prefix(dir).unwrap_or(p).display().to_string())
        .collect();
        if !held.is_empty() {
            return Err(RunError::RunExists {
                dir: dir.to_owned(),
                held,
            });
        }
        Ok(())
    }

    /// Before a role (`lalb replay`, `lalb learner`) writes `file` into `dir`: the directory
    /// must be one (or not exist yet), and without `resume` it must not hold `file` already
    /// (the replay snapshot or the learner checkpoint), so a restart without `--resume`
    /// loses nothing. `what` names the file in the refusal.
    pub fn check_role_dir(dir: &Path, file: &Path, what: &'static str, resume: bool) -> Result<()> {
        if dir.exists() && !dir.is_dir() {
            return Err(RunError::NotDirectory {
                dir: dir.to_owned(),
            });
        }
        if !resume && file.exists() {
            return Err(RunError::RoleFileExists {
                dir: dir.to_owned(),
                file: file.to_owned(),
                what,
            });
        }
        Ok(())
    }

    /// Where a resumed run keeps the CSV rows it set aside (`set_aside_unrestored`).
    pub fn unrestored_path(dir: &Path) -> PathBuf {
        dir.join("metrics-not-restored.csv")
    }

    /// The optimiser steps of the run's learner checkpoint: what a resumed learner starts
    /// from (0 where there is none yet, as a learner resumed without one starts afresh).
    pub fn checkpointed_opt_steps(dir: &Path) -> Result<u64> {
        let path = Self::checkpoint_path(dir);
        if !path.exists() {
            return Ok(0);
        }
        Ok(lalb_learner::checkpoint::checkpoint_opt_steps(&path)?)
    }

    /// Before a resume: keeps the metrics CSV's rows of the episodes the restored replay
    /// buffer holds (its first `restored_episodes`: the recorder writes a row for each stored
    /// episode, in the order stored) and moves the rest, whose transitions were lost with the
    /// process, to `metrics-not-restored.csv`, appended under one header; their env steps run
    /// again, so the budget counts what the run holds. A row cut short by the crash goes with
    /// them. The moved rows are written and synced first, then the CSV is replaced whole by
    /// a rename: a crash in between leaves a row in both files, never in neither. Returns how
    /// many rows moved. Refuses, writing nothing, a CSV of another build's columns, and a
    /// buffer of stored episodes without its CSV: the CSV is the run's count of episodes and
    /// env steps, and without it the budget would start again on a buffer that holds some.
    pub fn set_aside_unrestored(dir: &Path, restored_episodes: u64) -> Result<usize> {
        let path = Self::csv_path(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && restored_episodes == 0 => {
                return Ok(0);
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(RunError::CsvMissing {
                    dir: dir.to_owned(),
                    path,
                    restored_episodes,
                });
            }
            Err(e) => return Err(FileError::with("reading", &path)(e).into()),
        };
        let mut lines = text.lines();
        let header = lines.next().unwrap_or("");
        if header != CSV_HEADER {
            return Err(RunError::CsvHeader {
                path,
                header: header.to_owned(),
                untouched: true,
            });
        }
        let columns = CSV_HEADER.split(',').count();
        let (mut kept, mut moved) = (String::new(), String::new());
        let mut held = 0u64;
        for line in lines {
            let whole = line.split(',').count() == columns;
            let to = if whole && held < restored_episodes && moved.is_empty() {
                held += 1;
                &mut kept
            } else {
                &mut moved
            };
            to.push_str(line);
            to.push('\n');
        }
        if moved.is_empty() {
            return Ok(0);
        }
        let n = moved.lines().count();
        let aside = Self::unrestored_path(dir);
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&aside)
            .map_err(FileError::with("opening", &aside))?;
        let empty = file
            .metadata()
            .map_err(FileError::with("reading", &aside))?
            .len()
            == 0;
        let text = if empty {
            format!("{header}\n{moved}")
        } else {
            moved
        };
        file.write_all(text.as_bytes())
            .and_then(|()| file.sync_all())
            .map_err(FileError::with("writing", &aside))?;
        let tmp = dir.join("metrics.csv.tmp");
        std::fs::write(&tmp, format!("{header}\n{kept}"))
            .map_err(FileError::with("writing", &tmp))?;
        std::fs::rename(&tmp, &path).map_err(FileError::with("replacing", &path))?;
        Ok(n)
    }

    /// The fingerprint (`EnvLayout::digest`) of the layout the run trains in: a layout file
    /// edited since the run started is another environment.
    pub fn env_digest_path(dir: &Path) -> PathBuf {
        dir.join("env-digest")
    }

    /// Before a resume: refuses a layout that is not the one the run started in (a layout
    /// file edited since). A run directory written before the fingerprint is not checked.
    pub fn check_env_digest(dir: &Path, layout: &EnvLayout, env: &str) -> Result<()> {
        let path = Self::env_digest_path(dir);
        let recorded = match std::fs::read_to_string(&path) {
            Ok(text) => text.trim().to_owned(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(FileError::with("reading", &path)(e).into()),
        };
        let now = layout.digest();
        if recorded != now {
            return Err(RunError::EnvChanged {
                dir: dir.to_owned(),
                env: env.to_owned(),
                recorded,
                now,
                path,
            });
        }
        Ok(())
    }

    /// A resumed learner trains with its checkpoint's config: refuses a run whose config.toml
    /// gives it other networks (algorithm, layers, inputs, sizes), which the checkpoint's weights
    /// cannot be, and says which other `[learner]` settings the checkpoint's values override.
    /// `config` names the config file in the messages. Returns what the checkpoint overrides,
    /// one sentence, empty where nothing.
    pub fn check_resumed_learner(
        dir: &Path,
        configured: &lalb_learner::LearnerConfig,
        config: &str,
    ) -> Result<String> {
        let path = Self::checkpoint_path(dir);
        if !path.exists() {
            return Ok(String::new());
        }
        let saved = lalb_learner::checkpoint::checkpoint_config(&path)?;
        let as_json = |c: &lalb_learner::LearnerConfig| {
            serde_json::to_value(c).expect("a learner config serialises")
        };
        let (saved, configured) = (as_json(&saved), as_json(configured));
        // Every setting by its dotted key (`sac.initial_alpha`), where the two differ.
        fn differences(
            prefix: &str,
            a: &serde_json::Value,
            b: &serde_json::Value,
            out: &mut Vec<(String, String, String)>,
        ) {
            match (a, b) {
                (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
                    for (k, va) in a {
                        let vb = b.get(k).unwrap_or(&serde_json::Value::Null);
                        differences(&format!("{prefix}{k}."), va, vb, out);
                    }
                }
                _ if a != b => out.push((
                    prefix.trim_end_matches('.').to_owned(),
                    a.to_string(),
                    b.to_string(),
                )),
                _ => {}
            }
        }
        let mut diffs = Vec::new();
        differences("", &saved, &configured, &mut diffs);
        let networks = [
            "algorithm",
            "hidden",
            "network_input",
            "obs_dim",
            "action_dim",
        ];
        let said = |d: &[&(String, String, String)]| {
            d.iter()
                .map(|(k, s, c)| format!("learner.{k} = {s} in the checkpoint, {c} in {config}"))
                .collect::<Vec<_>>()
                .join("; ")
        };
        // The actors' exploration noise is read from config.toml, not from the checkpoint.
        diffs.retain(|(k, _, _)| k != "td3.exploration_noise");
        let (fatal, others): (Vec<_>, Vec<_>) = diffs
            .iter()
            .partition(|(k, _, _)| networks.contains(&k.as_str()));
        if !fatal.is_empty() {
            return Err(RunError::OtherNetworks {
                dir: dir.to_owned(),
                differences: said(&fatal),
                checkpoint: path,
                config: config.to_owned(),
            });
        }
        Ok(said(&others))
    }

    /// Creates (or, resuming, reopens for appending) the run directory and writes the config
    /// and the layout's fingerprint.
    pub fn open(dir: &Path, cfg: &RunConfig, layout: &EnvLayout, resume: bool) -> Result<Self> {
        std::fs::create_dir_all(dir.join("checkpoints"))
            .map_err(FileError::with("creating run directory", dir))?;
        let digest = Self::env_digest_path(dir);
        if !resume || !digest.exists() {
            std::fs::write(&digest, format!("{}\n", layout.digest()))
                .map_err(FileError::with("writing", &digest))?;
        }
        if !resume {
            let config = Self::config_path(dir);
            std::fs::write(&config, toml::to_string(cfg)?)
                .map_err(FileError::with("writing", &config))?;
        }
        let path = Self::csv_path(dir);
        let fresh = !resume || !path.exists();
        if !fresh {
            let text = std::fs::read_to_string(&path).map_err(FileError::with("reading", &path))?;
            let header = text.lines().next().unwrap_or("");
            if header != CSV_HEADER {
                return Err(RunError::CsvHeader {
                    header: header.to_owned(),
                    path,
                    untouched: false,
                });
            }
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(!fresh)
            .write(true)
            .truncate(fresh)
            .open(&path)
            .map_err(FileError::with("opening", &path))?;
        let mut csv = std::io::BufWriter::new(file);
        if fresh {
            writeln!(csv, "{CSV_HEADER}").map_err(FileError::with("writing", &path))?;
        }
        Ok(Self {
            dir: dir.to_owned(),
            csv,
        })
    }

    pub fn write_row(&mut self, r: &EpisodeRow) -> Result<()> {
        let written = writeln!(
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
        )
        // A row is on disk as soon as its episode is over: a killed run keeps its curve.
        .and_then(|()| self.csv.flush());
        Ok(written.map_err(FileError::with("writing", Self::csv_path(&self.dir)))?)
    }
}

/// What a resumed run continues from, read from its metrics CSV.
#[derive(Clone, Debug, Default)]
pub struct Progress {
    pub episodes: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    /// The optimiser steps of the last row: above the checkpoint's where the run was
    /// stopped between checkpoints.
    pub last_opt_steps: u64,
    /// Episodes recorded per actor id.
    pub per_actor: std::collections::BTreeMap<u32, u64>,
}

impl Progress {
    pub fn read(dir: &Path) -> Result<Self> {
        let path = RunDir::csv_path(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(FileError::with("reading", &path)(e).into()),
        };
        let mut p = Self::default();
        for (i, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != CSV_HEADER.split(',').count() {
                // A line cut by a crash is the only one that can be short: the last.
                if i + 1 == text.lines().count() {
                    break;
                }
                return Err(RunError::CsvColumns { path, line: i + 1 });
            }
            let num = |k: usize| -> Result<f64> {
                f[k].parse::<f64>().map_err(|_| RunError::CsvNumber {
                    path: path.clone(),
                    line: i + 1,
                    field: f[k].to_owned(),
                })
            };
            p.episodes += 1;
            *p.per_actor.entry(num(1)? as u32).or_default() += 1;
            p.env_steps = num(2)? as u64;
            p.last_opt_steps = num(7)? as u64;
            p.wall_s = num(9)?;
        }
        Ok(p)
    }
}

/// The returns of a run's policy episodes, in order, from its metrics CSV (the demonstrations
/// left out: they are not the policy's).
#[derive(Clone, Debug, PartialEq)]
pub struct Returns {
    pub returns: Vec<f64>,
    /// The line (counted from 1) of a last row cut short by a killed run, left out: a resume
    /// sets it aside too.
    pub cut_short: Option<usize>,
}

impl Returns {
    /// Reads `run`: a run directory, or a metrics CSV itself.
    pub fn read(run: &Path) -> Result<Returns> {
        let path = if run.is_dir() {
            RunDir::csv_path(run)
        } else {
            run.to_owned()
        };
        let text = std::fs::read_to_string(&path)
            .map_err(FileError::with("reading the metrics CSV", &path))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let Some(col) = header.iter().position(|h| *h == "return") else {
            return Err(RunError::NoReturns { path });
        };
        let demo_col = header.iter().position(|h| *h == "demonstration");
        let rows: Vec<&str> = lines.collect();
        let mut read = Returns {
            returns: Vec::new(),
            cut_short: None,
        };
        for (i, line) in rows.iter().enumerate() {
            let number = i + 2;
            if i + 1 == rows.len() && line.split(',').count() < header.len() {
                read.cut_short = Some(number);
                continue;
            }
            if demo_col.is_some_and(|c| line.split(',').nth(c) == Some("1")) {
                continue;
            }
            let field = line.split(',').nth(col).unwrap_or("");
            match field.parse::<f64>() {
                Ok(value) if value.is_finite() => read.returns.push(value),
                _ => {
                    return Err(RunError::Return {
                        path,
                        line: number,
                        field: field.to_owned(),
                    });
                }
            }
        }
        if read.returns.is_empty() {
            return Err(RunError::NoEpisodes { path });
        }
        Ok(read)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u64, env_steps: u64, opt_steps: u64) -> String {
        format!("{episode},0,{env_steps},-5.0,10,truncated,1,{opt_steps},100,1.000,0\n")
    }

    #[test]
    fn rows_the_restored_buffer_lacks_are_set_aside_not_lost() {
        let dir = std::env::temp_dir().join(format!("lalb-run-dir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(RunDir::set_aside_unrestored(&dir, 0).unwrap(), 0, "no CSV");
        let e = RunDir::set_aside_unrestored(&dir, 3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds 3 episodes"), "{e}");
        // The snapshot holds the first two episodes: the rest and a crash-cut line move.
        let csv = format!(
            "{CSV_HEADER}\n{}{}{}{}5,0,12",
            row(0, 10, 0),
            row(1, 20, 0),
            row(2, 30, 40),
            row(3, 40, 90)
        );
        std::fs::write(RunDir::csv_path(&dir), &csv).unwrap();
        assert_eq!(RunDir::set_aside_unrestored(&dir, 2).unwrap(), 3);
        let p = Progress::read(&dir).unwrap();
        assert_eq!((p.episodes, p.env_steps, p.last_opt_steps), (2, 20, 0));
        let aside = std::fs::read_to_string(RunDir::unrestored_path(&dir)).unwrap();
        assert_eq!(
            aside,
            format!("{CSV_HEADER}\n{}{}5,0,12\n", row(2, 30, 40), row(3, 40, 90))
        );
        assert_eq!(
            RunDir::set_aside_unrestored(&dir, 2).unwrap(),
            0,
            "done once"
        );
        // A second crash appends under the same header.
        let mut again = std::fs::read_to_string(RunDir::csv_path(&dir)).unwrap();
        again += &row(2, 35, 7);
        std::fs::write(RunDir::csv_path(&dir), again).unwrap();
        assert_eq!(RunDir::set_aside_unrestored(&dir, 2).unwrap(), 1);
        let aside = std::fs::read_to_string(RunDir::unrestored_path(&dir)).unwrap();
        assert_eq!(aside.matches("episode,").count(), 1, "{aside}");
        assert!(aside.ends_with(&row(2, 35, 7)), "{aside}");
        assert_eq!(Progress::read(&dir).unwrap().episodes, 2);
        // Another build's columns: refused, the files as they were.
        let before = std::fs::read_to_string(RunDir::csv_path(&dir)).unwrap();
        std::fs::write(
            RunDir::csv_path(&dir),
            before.replacen("episode,", "ep,", 1),
        )
        .unwrap();
        let e = RunDir::set_aside_unrestored(&dir, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nothing was changed"), "{e}");
        assert!(
            std::fs::read_to_string(RunDir::csv_path(&dir))
                .unwrap()
                .starts_with("ep,")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
