//! Throughput measured by the system itself, on this machine (`lalb bench`): the simulator's env
//! steps, the replay buffer's ingestion and sampling at capacity, and the learner's optimiser
//! steps. Each bench returns its figures with what they were measured on (threads, mode,
//! sizes); they print as JSON (serde) or as text (`Display`).

pub mod learner;
pub mod replay;
pub mod sim;

use std::path::PathBuf;

/// What a bench can fail at.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A count of zero leaves nothing to time; `flag` names it.
    #[error("{flag} 0: nothing to time")]
    NothingToTime { flag: &'static str },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the restored buffer holds {restored} transitions, the stored one {stored}")]
    Restored { stored: usize, restored: usize },
    #[error(transparent)]
    Sim(#[from] lalb_actor::sim::SimError),
    #[error(transparent)]
    ReplaySetup(#[from] lalb_replay::SetupError),
    #[error(transparent)]
    Ingest(#[from] lalb_replay::IngestError),
    #[error(transparent)]
    Sample(#[from] lalb_replay::SampleError),
    #[error(transparent)]
    Snapshot(#[from] lalb_replay::SnapshotError),
    #[error(transparent)]
    LearnerSetup(#[from] lalb_learner::SetupError),
    #[error(transparent)]
    Update(#[from] lalb_learner::UpdateError),
    #[error(transparent)]
    Checkpoint(#[from] lalb_learner::CheckpointError),
    #[error(transparent)]
    Policy(#[from] lalb_proto::PolicyError),
}

impl BenchError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.to_owned();
        move |source| Self::Io { path, source }
    }
}
