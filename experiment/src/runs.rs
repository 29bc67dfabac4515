//! What a run of an experiment has done, read from its directory: whether it is trained to
//! its budget, the budget it was last given, and how soon it learned.

use std::path::{Path, PathBuf};

use lalb_run::{FileError, RunDir, RunRecord};

use crate::ExperimentError;

type Result<T, E = ExperimentError> = std::result::Result<T, E>;

/// Whether the run in `dir` is trained to `budget`: its metrics CSV has the budget's env steps
/// (the budget counts published episodes, so a run stopped by it has them on record however
/// it was stopped after), none of them recorded after the learner checkpoint (a run killed
/// between checkpoints is resumed, which runs those again).
pub fn trained_to(dir: &Path, budget: u64) -> Result<bool> {
    if !RunDir::csv_path(dir).exists() {
        return Ok(false);
    }
    let p = lalb_run::Progress::read(dir)?;
    Ok(p.env_steps >= budget && p.last_opt_steps <= RunDir::checkpointed_opt_steps(dir)?)
}

/// The env-step budget a run was last given.
#[derive(Debug, PartialEq)]
pub enum GivenBudget {
    /// The `env_steps_budget` of its report.json (the last `lalb train` to finish on it; a
    /// resumed one's new total), or, before any finished, its config.toml's `[train]
    /// env_steps`: `file` is the one it is read from.
    Recorded { budget: u64, file: PathBuf },
    /// Episodes were recorded after the report.json of a run stopped on its budget: a
    /// `lalb train` given a larger one went on and did not finish.
    WentOn { reported: u64, file: PathBuf },
}

/// The budget the run in `dir` was last given, `done` being what its metrics CSV holds.
pub fn given_budget(dir: &Path, done: &lalb_run::Progress) -> Result<GivenBudget> {
    let file = RunDir::report_path(dir);
    let Some(r) = RunRecord::read(dir)? else {
        return Ok(GivenBudget::Recorded {
            budget: RunDir::load_config(dir)?.train.env_steps,
            file: RunDir::config_path(dir),
        });
    };
    let Some(budget) = r.env_steps_budget else {
        return Err(ExperimentError::NoBudget { file });
    };
    let went_on =
        r.stopped_by.as_deref() == Some("budget") && r.episodes.is_some_and(|n| done.episodes > n);
    Ok(match went_on {
        true => GivenBudget::WentOn {
            reported: budget,
            file,
        },
        false => GivenBudget::Recorded { budget, file },
    })
}

/// Wall seconds until the success over the last 100 training episodes (demonstrations left
/// out) first reached `threshold`, from the run's metrics CSV.
pub fn time_to_threshold(dir: &Path, threshold: f64) -> Result<Option<f64>> {
    let path = RunDir::csv_path(dir);
    let text = std::fs::read_to_string(&path).map_err(FileError::with("reading", &path))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| ExperimentError::NoColumn {
                path: path.clone(),
                name: name.to_owned(),
                what: "a run's metrics.csv",
            })
    };
    let (outcome, wall, demo) = (col("outcome")?, col("wall_s")?, col("demonstration")?);
    let mut recent = std::collections::VecDeque::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(demo) == Some(&"1") {
            continue;
        }
        if recent.len() == 100 {
            recent.pop_front();
        }
        recent.push_back(f.get(outcome) == Some(&"reached"));
        let rate = recent.iter().filter(|&&r| r).count() as f64 / 100.0;
        if recent.len() == 100 && rate >= threshold {
            let t = f.get(wall).and_then(|w| w.parse().ok());
            return Ok(t);
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lalb_run::RunConfig;

    #[test]
    fn a_runs_budget_is_its_last_finished_trainings_or_else_its_configs() {
        let dir = std::env::temp_dir().join(format!("lalb-budget-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut cfg = RunConfig::default();
        cfg.train.env_steps = 300;
        std::fs::write(RunDir::config_path(&dir), toml::to_string(&cfg).unwrap()).unwrap();
        let done = |episodes| lalb_run::Progress {
            episodes,
            ..Default::default()
        };
        let recorded = |budget, file| GivenBudget::Recorded { budget, file };
        // No lalb train has finished: the config's.
        assert_eq!(
            given_budget(&dir, &done(4)).unwrap(),
            recorded(300, RunDir::config_path(&dir))
        );
        // Started at 300, stopped and resumed to 150, which finished: the report's.
        let report = |stopped_by: &str| {
            let r = serde_json::json!({
                "stopped_by": stopped_by,
                "env_steps_budget": 150,
                "episodes": 5,
            });
            std::fs::write(RunDir::report_path(&dir), r.to_string()).unwrap();
        };
        report("budget");
        let file = RunDir::report_path(&dir);
        assert_eq!(
            given_budget(&dir, &done(5)).unwrap(),
            recorded(150, file.clone())
        );
        // Episodes after a report of a run stopped on its budget: a larger budget went on.
        assert_eq!(
            given_budget(&dir, &done(7)).unwrap(),
            GivenBudget::WentOn {
                reported: 150,
                file: file.clone()
            }
        );
        // After one stopped by a signal, its resumption may have had the same budget.
        report("signal");
        assert_eq!(given_budget(&dir, &done(7)).unwrap(), recorded(150, file));
        std::fs::write(RunDir::report_path(&dir), "{}").unwrap();
        let err = given_budget(&dir, &done(7)).unwrap_err().to_string();
        assert!(err.contains("report.json: no env_steps_budget"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn time_to_threshold_skips_demonstrations_and_needs_a_full_window() {
        let dir = std::env::temp_dir().join(format!("lalb-ttt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut csv = format!("{}\n", lalb_run::CSV_HEADER);
        // 100 policy episodes, every other one reached, each followed by a reached
        // demonstration that must not count; then 100 reached ones.
        let mut wall = 0.0;
        for i in 0..300 {
            wall += 1.0;
            let (outcome, demo) = match i {
                0..200 if i % 2 == 1 => ("reached", 1),
                0..200 if i % 4 == 0 => ("reached", 0),
                0..200 => ("truncated", 0),
                _ => ("reached", 0),
            };
            csv.push_str(&format!("{i},0,{i},1.0,10,{outcome},1,1,1,{wall},{demo}\n"));
        }
        std::fs::write(RunDir::csv_path(&dir), csv).unwrap();
        // The 100th policy episode (wall 199) completes a window that reached half; 75 % needs
        // 50 more reached ones.
        assert_eq!(time_to_threshold(&dir, 0.5).unwrap(), Some(199.0));
        assert_eq!(time_to_threshold(&dir, 0.75).unwrap(), Some(250.0));
        assert_eq!(time_to_threshold(&dir, 1.01).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
