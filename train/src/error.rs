//! What a training run can fail with. A role's or a file's error is the `source`, so the
//! caller's message says which part failed and why.

use lalb_proto::PolicyError;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Run(#[from] lalb_run::RunError),
    #[error("--resume: {0}")]
    Resume(#[source] lalb_run::RunError),
    #[error(transparent)]
    Config(#[from] lalb_run::ConfigError),
    /// A resumed run keeps its environment.
    #[error(
        "--env {env}: the run in {} trains in `{trained}` (its config.toml's [train] env); a \
         resumed run keeps its environment",
        dir.display()
    )]
    OtherEnv {
        env: String,
        dir: std::path::PathBuf,
        trained: String,
    },
    /// The environment could not be loaded; `what` says where it was named.
    #[error("{what}: {source}")]
    Env {
        what: String,
        #[source]
        source: Box<lalb_actor::sim::LayoutError>,
    },
    #[error(transparent)]
    Net(#[from] lalb_net::NetError),
    #[error("registering the metrics: {0}")]
    Metrics(#[from] prometheus::Error),
    /// A role did not come up: its liveliness token never appeared.
    #[error("the {role} role declared no liveliness token ({key}) within {seconds} s of starting")]
    NotAlive {
        role: &'static str,
        key: String,
        seconds: u64,
    },
    #[error("liveliness query {key}: {source}")]
    Liveliness {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("closing the session: {0}")]
    Close(#[source] zenoh::Error),
    #[error("an actor failed: {0}")]
    Actor(#[source] lalb_actor::service::ServiceError),
    #[error("the learner failed: {0}")]
    Learner(#[source] lalb_learner::service::ServiceError),
    #[error("the replay server failed: {0}")]
    Replay(#[source] lalb_replay::service::ServiceError),
    #[error("a role's task: {0}")]
    Task(#[from] tokio::task::JoinError),
    #[error("the recorder of the metrics CSV panicked")]
    RecorderPanicked,
    /// `--sync` takes options the service has no use for, or none to run.
    #[error("{0}")]
    Sync(String),
    #[error(transparent)]
    Training(#[from] lalb_actor::training::TrainingError),
    #[error(transparent)]
    ReplaySetup(#[from] lalb_replay::SetupError),
    #[error(transparent)]
    Ingest(#[from] lalb_replay::IngestError),
    #[error(transparent)]
    Sample(#[from] lalb_replay::SampleError),
    #[error(transparent)]
    LearnerSetup(#[from] lalb_learner::SetupError),
    #[error(transparent)]
    Update(#[from] lalb_learner::UpdateError),
    #[error(transparent)]
    Checkpoint(#[from] lalb_learner::CheckpointError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
}
