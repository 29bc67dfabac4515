//! The final report of a `lalb train` run, `report.json`: written typed, and read back typed
//! for what `lalb experiment` needs of it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{FileError, RunDir, RunError};

/// The final report of a `lalb train` run (`report.json`).
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub stopped_by: &'static str,
    /// The run's budgets: `[train] episodes` and `env_steps` (0: none).
    pub episodes_budget: u64,
    pub env_steps_budget: u64,
    pub actors: usize,
    pub episodes: u64,
    pub env_steps: u64,
    pub opt_steps: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    pub learner_busy_ratio: f64,
    pub success_rate_last_100: f64,
    pub replay_transitions: u64,
    /// Transitions the replay server stored over the run, by kind, and look-back relabels per
    /// env step tried (0 with `look_back = "off"`: HER's look-ahead alone).
    pub stored_original: u64,
    pub stored_look_ahead: u64,
    pub stored_look_back: u64,
    pub look_back_per_env_step: f64,
    /// Episodes the actors aimed near a goal their policy had failed to reach
    /// (`train.failed_goal_share`), since this process started (a resumed run counts anew).
    pub failed_goal_episodes: u64,
    /// Policy episodes the demonstrator took over, stuck against an obstacle
    /// (`train.collision_takeover_steps`), since this process started.
    pub collision_takeovers: u64,
    /// The policy's training env steps that took a uniform action instead
    /// (`train.random_action_share`), since this process started.
    pub random_actions: u64,
    pub checkpoint: Option<PathBuf>,
    pub replay_snapshot: Option<PathBuf>,
}

impl RunReport {
    /// The report as JSON, written to the run directory `dir`'s report.json where one is
    /// given.
    pub fn write(&self, dir: Option<&Path>) -> Result<String, RunError> {
        let json = serde_json::to_string_pretty(self).expect("a report serialises");
        if let Some(dir) = dir {
            let path = RunDir::report_path(dir);
            std::fs::write(&path, &json).map_err(FileError::with("writing", &path))?;
        }
        Ok(json)
    }
}

/// A report.json read back: the fields `lalb experiment` reads. A field that a report of an
/// older build lacks is `None`.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct RunRecord {
    pub stopped_by: Option<String>,
    pub episodes: Option<u64>,
    pub env_steps_budget: Option<u64>,
    pub look_back_per_env_step: Option<f64>,
}

impl RunRecord {
    /// Reads the run directory `dir`'s report.json; `None` where no `lalb train` has
    /// finished on it yet.
    pub fn read(dir: &Path) -> Result<Option<Self>, RunError> {
        let path = RunDir::report_path(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(FileError::with("reading", &path)(e).into()),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| RunError::NotAReport { path, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_report_reads_back_and_an_absent_one_is_none() {
        let dir = std::env::temp_dir().join(format!("lalb-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(RunRecord::read(&dir).unwrap().is_none());
        let report = RunReport {
            stopped_by: "budget",
            episodes_budget: 0,
            env_steps_budget: 1_000,
            actors: 1,
            episodes: 12,
            env_steps: 1_004,
            opt_steps: 700,
            wall_s: 2.0,
            env_steps_per_s: 502.0,
            updates_per_s: 350.0,
            learner_busy_ratio: 0.9,
            success_rate_last_100: 0.25,
            replay_transitions: 9_000,
            stored_original: 1_004,
            stored_look_ahead: 6_000,
            stored_look_back: 1_996,
            look_back_per_env_step: 1.99,
            failed_goal_episodes: 0,
            collision_takeovers: 0,
            random_actions: 0,
            checkpoint: None,
            replay_snapshot: None,
        };
        let json = report.write(Some(&dir)).unwrap();
        assert_eq!(
            std::fs::read_to_string(RunDir::report_path(&dir)).unwrap(),
            json
        );
        let back = RunRecord::read(&dir).unwrap().unwrap();
        assert_eq!(back.stopped_by.as_deref(), Some("budget"));
        assert_eq!(
            (back.episodes, back.env_steps_budget),
            (Some(12), Some(1_000))
        );
        assert_eq!(back.look_back_per_env_step, Some(1.99));
        // A report of an older build lacks fields: read as not recorded.
        std::fs::write(RunDir::report_path(&dir), "{\"episodes\": 3}").unwrap();
        let old = RunRecord::read(&dir).unwrap().unwrap();
        assert_eq!((old.episodes, old.env_steps_budget), (Some(3), None));
        std::fs::write(RunDir::report_path(&dir), "[]").unwrap();
        let e = RunRecord::read(&dir).unwrap_err();
        assert!(matches!(e, RunError::NotAReport { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
