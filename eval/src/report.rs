//! The Table 4 row of an evaluation (`eval.json`), each target's episode (`eval.csv`) and the
//! top view of where the targets lie and which were reached (`targets.png`).

use std::path::{Path, PathBuf};

use lalb_actor::sim::EnvLayout;
use lalb_proto::{EvalSettings, Goal, Outcome, TargetEpisode};
use serde::{Deserialize, Serialize};

use crate::EvalError;

/// One target's episode, and who ran it.
#[derive(Clone, Debug)]
pub struct TargetResult {
    pub episode: TargetEpisode,
    /// The policy version that ran it (offline: the checkpoint's optimiser steps).
    pub policy_version: u64,
    /// The actor that ran it (`None` offline).
    pub actor: Option<u32>,
}

/// An `eval.json` read back: the fields of [`EvalReport`] that `lalb compare` and
/// `lalb experiment` use. A field that a report of an older build lacks is `None`, so a reader
/// tells "not recorded" from a value; a file without the row itself is not an evaluation.
#[derive(Clone, Debug, Deserialize)]
pub struct EvalRecord {
    pub env: String,
    pub env_digest: Option<String>,
    /// `sim_digest` and `start_yaw_jitter_deg`, where the report records them.
    #[serde(flatten)]
    pub settings: Option<EvalSettings>,
    pub opt_steps: Option<u64>,
    pub targets: usize,
    pub targets_digest: Option<String>,
    pub answered: usize,
    pub complete: bool,
    pub reached: usize,
    pub success_rate: f64,
    pub avg_steps: Option<f64>,
    pub max_steps: Option<u32>,
    pub max_steps_limit: u32,
}

impl EvalRecord {
    /// Reads `path`; an error names the file and what is missing.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        let text =
            std::fs::read_to_string(path).map_err(lalb_run::FileError::with("reading", path))?;
        serde_json::from_str(&text).map_err(|source| EvalError::NotAReport {
            path: path.to_owned(),
            source,
        })
    }
}

/// The Table 4 row, and where it came from.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub env: String,
    /// The layout's fingerprint (`EnvLayout::digest`): which environment, not only its name.
    pub env_digest: String,
    /// What the set ran under besides the layout (`sim_digest`, the fingerprint of the robot,
    /// physics and reward settings, and `start_yaw_jitter_deg`): a checkpoint's run
    /// directory's config.toml (the built-in settings for a checkpoint file), `--config`'s for
    /// a controller, the answering actors' (one for all) in a cluster.
    #[serde(flatten)]
    pub settings: Option<EvalSettings>,
    /// `checkpoint`, `cluster`, or the controller's name (`gait`, `planned`, `random`).
    pub source: &'static str,
    /// The checkpoint file (offline only).
    pub checkpoint: Option<PathBuf>,
    /// The checkpoint's optimiser steps (offline only).
    pub opt_steps: Option<u64>,
    /// Whether the policy run was the average of the checkpoint's actor weights
    /// (`learner.policy_average` > 0 without `--online-actor`; offline checkpoints only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub averaged_policy: Option<bool>,
    /// Several checkpoints, or candidates drawn per step: how the critics chose (offline only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ensemble: Option<EnsembleReport>,
    /// Oldest and newest policy version that ran a target.
    pub policy_versions: Option<[u64; 2]>,
    /// Targets in the set.
    pub targets: usize,
    /// The set's fingerprint (`targets::digest`): which targets, not only how many.
    pub targets_digest: String,
    /// Targets that ran and were answered. Below `targets`, the report is incomplete.
    pub answered: usize,
    /// Whether every target of the set was answered.
    pub complete: bool,
    pub reached: usize,
    /// Reached over answered targets.
    pub success_rate: f64,
    /// Mean env steps of the successful episodes (`null` without one).
    pub avg_steps: Option<f64>,
    /// Most env steps of a successful episode (`null` without one).
    pub max_steps: Option<u32>,
    pub max_steps_limit: u32,
    /// Mean distance from the body centre to the target at the end over the answered targets,
    /// m: how near the failures came.
    pub mean_final_distance_m: Option<f64>,
    /// Actors that took part (cluster only), by id.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub actors: Vec<u32>,
    /// Why the report is incomplete, or what an actor refused (cluster only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub problems: Vec<String>,
}

/// An evaluation whose critics chose the actions among several checkpoints' or drawn candidates.
#[derive(Clone, Debug, Serialize)]
pub struct EnsembleReport {
    /// Every member's checkpoint file, in the order given (the first is `checkpoint`).
    pub checkpoints: Vec<PathBuf>,
    /// Each member's optimiser steps.
    pub opt_steps: Vec<u64>,
    /// Candidate actions each member proposed per env step (its greedy action first).
    pub candidates: usize,
    /// Share of the env steps at which each member's proposal was run.
    pub chosen_share: Vec<f64>,
}

/// The Table 4 row over the answered targets; unanswered ones make the report incomplete.
pub fn summarise(
    layout: &EnvLayout,
    targets: &[Goal],
    results: &[Option<TargetResult>],
    max_steps_limit: u32,
) -> EvalReport {
    let answered: Vec<&TargetResult> = results.iter().flatten().collect();
    let reached: Vec<u32> = answered
        .iter()
        .filter(|r| r.episode.outcome == Outcome::Reached)
        .map(|r| r.episode.steps)
        .collect();
    let versions = answered.iter().map(|r| r.policy_version);
    let mut actors: Vec<u32> = answered.iter().filter_map(|r| r.actor).collect();
    actors.sort_unstable();
    actors.dedup();
    EvalReport {
        env: layout.name.clone(),
        env_digest: layout.digest(),
        settings: None,
        source: "checkpoint",
        checkpoint: None,
        opt_steps: None,
        averaged_policy: None,
        ensemble: None,
        policy_versions: versions
            .clone()
            .min()
            .zip(versions.max())
            .map(|(a, b)| [a, b]),
        targets: results.len(),
        targets_digest: crate::targets::digest(targets),
        answered: answered.len(),
        complete: answered.len() == results.len(),
        reached: reached.len(),
        success_rate: if answered.is_empty() {
            0.0
        } else {
            reached.len() as f64 / answered.len() as f64
        },
        avg_steps: (!reached.is_empty())
            .then(|| reached.iter().map(|&s| f64::from(s)).sum::<f64>() / reached.len() as f64),
        max_steps: reached.iter().copied().max(),
        max_steps_limit,
        mean_final_distance_m: (!answered.is_empty()).then(|| {
            answered
                .iter()
                .map(|r| f64::from(r.episode.final_distance_m))
                .sum::<f64>()
                / answered.len() as f64
        }),
        actors,
        problems: Vec::new(),
    }
}

/// What `--out DIR` holds after an evaluation.
pub const REPORT_FILES: [&str; 3] = ["eval.csv", "eval.json", "targets.png"];

/// The directory an evaluation writes its files into, made and checked before any target runs,
/// so that no evaluation is lost to a directory that cannot take it. Dropped before
/// [`OutDir::keep`], it removes the directories it made (the directory and its missing
/// parents, innermost first) while they are still empty: a refused evaluation leaves none.
pub struct OutDir {
    pub dir: PathBuf,
    made: Vec<PathBuf>,
    kept: bool,
}

impl OutDir {
    pub fn prepare(dir: &Path) -> Result<OutDir, EvalError> {
        let made = dir
            .ancestors()
            .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
            .map(Path::to_path_buf)
            .collect();
        let out = OutDir {
            dir: dir.to_owned(),
            made,
            kept: false,
        };
        std::fs::create_dir_all(dir).map_err(|source| EvalError::OutCreate {
            dir: dir.to_owned(),
            source,
        })?;
        for file in REPORT_FILES {
            let path = dir.join(file);
            if path.is_dir() {
                return Err(EvalError::OutBlocked {
                    dir: dir.to_owned(),
                    path,
                    file,
                });
            }
        }
        Ok(out)
    }

    /// Keeps the directories made, whatever they hold.
    pub fn keep(mut self) {
        self.kept = true;
    }
}

impl Drop for OutDir {
    fn drop(&mut self) {
        if self.kept {
            return;
        }
        for dir in &self.made {
            if std::fs::remove_dir(dir).is_err() {
                break;
            }
        }
    }
}

/// The row as the paper's Table 4 prints it, in Markdown: targets, success rate, average and
/// maximum env steps of the successes.
pub fn table(report: &EvalReport) -> String {
    let fmt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.1}"));
    format!(
        "| targets | success | avg steps | max steps |\n|---|---|---|---|\n| {}{} | {:.1} % | {} | {} |",
        report.answered,
        if report.complete {
            String::new()
        } else {
            format!(" of {} (INCOMPLETE)", report.targets)
        },
        100.0 * report.success_rate,
        fmt(report.avg_steps),
        report.max_steps.map_or("—".into(), |m| m.to_string())
    )
}

/// Writes `REPORT_FILES` into `dir`, which exists: eval.csv with one row per target of the set
/// (`not_run` for an unanswered one), eval.json and targets.png.
pub fn write_files(
    dir: &Path,
    layout: &EnvLayout,
    report: &EvalReport,
    targets: &[Goal],
    results: &[Option<TargetResult>],
) -> Result<(), EvalError> {
    let mut csv = String::from(
        "target,x,y,outcome,steps,return,final_distance_m,final_x,final_y,policy_version,actor\n",
    );
    for (i, (goal, r)) in targets.iter().zip(results).enumerate() {
        let row = match r {
            Some(r) => format!(
                "{},{},{},{},{},{},{},{},{},{},{}",
                i + 1,
                goal[0],
                goal[1],
                r.episode.outcome.name(),
                r.episode.steps,
                r.episode.episode_return,
                r.episode.final_distance_m,
                r.episode.final_position[0],
                r.episode.final_position[1],
                r.policy_version,
                r.actor.map_or(String::new(), |a| a.to_string())
            ),
            None => format!("{},{},{},not_run,,,,,,,", i + 1, goal[0], goal[1]),
        };
        csv.push_str(&row);
        csv.push('\n');
    }
    let write = |file: &str, text: String| {
        let path = dir.join(file);
        std::fs::write(&path, text).map_err(lalb_run::FileError::with("writing", &path))
    };
    write("eval.csv", csv)?;
    write(
        "eval.json",
        serde_json::to_string_pretty(report).expect("a report serialises"),
    )?;
    // Each answered target drawn at its place in its outcome's colour.
    let points: Vec<(Goal, Outcome)> = results
        .iter()
        .flatten()
        .map(|r| (r.episode.goal, r.episode.outcome))
        .collect();
    let reached = points
        .iter()
        .filter(|(_, o)| *o == Outcome::Reached)
        .count();
    let title = format!(
        "lalb eval on {}: {reached} of {} targets reached",
        layout.name,
        targets.len()
    );
    lalb_figures::targets_view(layout, &points, &title, &dir.join("targets.png"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(goal: Goal, outcome: Outcome, steps: u32) -> Option<TargetResult> {
        Some(TargetResult {
            episode: TargetEpisode {
                goal,
                outcome,
                steps,
                episode_return: -1.0,
                final_distance_m: if outcome == Outcome::Reached {
                    0.1
                } else {
                    2.0
                },
                final_position: goal,
            },
            policy_version: u64::from(steps),
            actor: Some(steps % 2),
        })
    }

    #[test]
    fn the_row_counts_the_answered_targets_and_reads_back_typed() {
        let layout = EnvLayout::load("train").unwrap();
        let targets = [[0.5, 0.5], [1.0, 1.0], [1.5, 0.5], [0.5, 1.5]];
        let results = [
            result(targets[0], Outcome::Reached, 10),
            result(targets[1], Outcome::Truncated, 50),
            result(targets[2], Outcome::Reached, 31),
            None,
        ];
        let r = summarise(&layout, &targets, &results, 50);
        assert_eq!(
            (r.targets, r.answered, r.reached, r.complete),
            (4, 3, 2, false)
        );
        assert!((r.success_rate - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((r.avg_steps, r.max_steps), (Some(20.5), Some(31)));
        assert_eq!(r.policy_versions, Some([10, 50]));
        assert_eq!(r.actors, [0, 1]);
        assert!(table(&r).ends_with("| 3 of 4 (INCOMPLETE) | 66.7 % | 20.5 | 31 |"));

        let dir = std::env::temp_dir().join(format!("lalb-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write_files(&dir, &layout, &r, &targets, &results).unwrap();
        let back = EvalRecord::read(&dir.join("eval.json")).unwrap();
        assert_eq!((back.targets, back.answered, back.reached), (4, 3, 2));
        assert_eq!(
            back.targets_digest.as_deref(),
            Some(r.targets_digest.as_str())
        );
        let csv = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
        assert_eq!(csv.lines().count(), 5, "a header and a row per target");
        assert!(csv.lines().nth(4).unwrap().contains("not_run"), "{csv}");
        assert!(dir.join("targets.png").is_file());
        std::fs::write(dir.join("eval.json"), "{}").unwrap();
        let e = EvalRecord::read(&dir.join("eval.json")).unwrap_err();
        assert!(e.to_string().contains("not an evaluation report"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
