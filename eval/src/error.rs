//! What an evaluation can refuse or fail at. Each message names the file, the flag or the actor
//! and the offending value; a cause spelled out in a message is also its `source`.

use std::collections::BTreeSet;
use std::path::PathBuf;

use lalb_proto::{ACTION_DIM, EvalSettings, OBS_DIM};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    File(#[from] lalb_run::FileError),
    /// The output directory holds a directory where a report file goes.
    #[error(
        "--out {}: {} is a directory, where the evaluation writes its {file}; nothing was run",
        dir.display(), path.display()
    )]
    OutBlocked {
        dir: PathBuf,
        path: PathBuf,
        file: &'static str,
    },
    #[error("--out {}: creating it: {source}", dir.display())]
    OutCreate {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not an evaluation report: {source}", path.display())]
    NotAReport {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(transparent)]
    Run(#[from] lalb_run::RunError),
    #[error(transparent)]
    TargetSet(#[from] crate::targets::TargetSetError),
    #[error(
        "{} holds no checkpoint ({} does not exist): give a run directory or a checkpoint file",
        dir.display(), ckpt.display()
    )]
    NoCheckpoint { dir: PathBuf, ckpt: PathBuf },
    #[error("loading the checkpoint: {0}")]
    Checkpoint(#[source] lalb_learner::checkpoint::CheckpointError),
    #[error(
        "checkpoint {} has observations of {obs_dim} and actions of {action_dim} values; this \
         robot has {OBS_DIM} and {ACTION_DIM}",
        ckpt.display()
    )]
    RobotSize {
        ckpt: PathBuf,
        obs_dim: usize,
        action_dim: usize,
    },
    #[error(
        "--online-actor: checkpoint {} keeps no average of the actor's weights \
         (learner.policy_average = 0), so its policy is the actor as trained already",
        ckpt.display()
    )]
    NoAverage { ckpt: PathBuf },
    #[error(
        "--candidates {candidates}: {}",
        if *candidates == 0 {
            "each checkpoint proposes at least its greedy action".to_owned()
        } else {
            format!(
                "at most {}; every candidate costs each member's critics an evaluation at \
                 every env step",
                crate::offline::MAX_CANDIDATES
            )
        }
    )]
    Candidates { candidates: usize },
    #[error(
        "checkpoints {} and {} were trained with different simulator settings ([sim] of their \
         config.toml), so their critics rate different tasks",
        first.display(), other.display()
    )]
    OtherSim { first: PathBuf, other: PathBuf },
    #[error(
        "checkpoint {} has gamma {} and reward scale {}, checkpoint {} has {} and {}: their \
         critics' values are not comparable",
        first.display(), first_values.0, first_values.1,
        other.display(), other_values.0, other_values.1
    )]
    OtherValues {
        first: PathBuf,
        /// gamma and the reward scale.
        first_values: (f32, f32),
        other: PathBuf,
        other_values: (f32, f32),
    },
    #[error("no checkpoint given")]
    NoCheckpointGiven,
    #[error(transparent)]
    Policy(#[from] lalb_proto::PolicyError),
    #[error(transparent)]
    Sim(#[from] lalb_actor::sim::SimError),
    #[error("an evaluation thread panicked")]
    Panicked,
    /// A bug: an offline evaluation runs every target.
    #[error("{missing} target(s) were not run")]
    NotRun { missing: usize },
    #[error(transparent)]
    Figure(#[from] lalb_figures::FigureError),
    /// A Zenoh call of a cluster evaluation failed; `action` says which.
    #[error("{action}: {source}")]
    Zenoh {
        action: String,
        #[source]
        source: zenoh::Error,
    },
    #[error(
        "no actors of run {run:?} are present at {at}: no liveliness token matched {key} within \
         {within_s} s; start the cluster, or check --run-id and the endpoints (--connect, \
         --zenoh-config)"
    )]
    NoActors {
        run: String,
        /// Where the session looked: its endpoints, or the peers it found.
        at: String,
        key: String,
        within_s: f64,
    },
    #[error("{}", mixed_settings(.0))]
    MixedSettings(Vec<(EvalSettings, BTreeSet<u32>)>),
}

impl EvalError {
    pub(crate) fn zenoh(action: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let action = action.into();
        move |source| Self::Zenoh { action, source }
    }
}

/// Why actors of several settings cannot answer one set: their results would be one row of
/// several robots or tasks.
fn mixed_settings(sims: &[(EvalSettings, BTreeSet<u32>)]) -> String {
    let each: Vec<String> = sims
        .iter()
        .map(|(settings, actors)| {
            let ids: Vec<String> = actors.iter().map(u32::to_string).collect();
            let who = if actors.len() == 1 { "actor" } else { "actors" };
            format!("{who} {} under {settings}", ids.join(", "))
        })
        .collect();
    format!(
        "the actors run different simulator settings ({}: their configs' [sim.robot], \
         [sim.physics], [sim.reward] or sim.start_yaw_jitter_deg differ), so their results are \
         not one evaluation; give --config with the run's config to evaluate on the actors of \
         its settings only",
        each.join("; ")
    )
}
