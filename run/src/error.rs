//! What reading, checking and writing a run's config and directory can refuse. Each message
//! names the file or the key and the offending value, and says what to do where there is a
//! choice; a cause spelled out in a message is also its `source`.

use std::path::PathBuf;

/// A run config value that cannot be used, named as it is written in the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// `key = value: reason`, for a key of `[service]` or one that relates two sections.
    #[error("{key} = {value}: {reason}")]
    Value {
        key: String,
        value: String,
        reason: String,
    },
    /// The learner's sizes are free for its own tests; a run trains this robot.
    #[error(
        "learner.obs_dim = {obs_dim}, learner.action_dim = {action_dim}: this robot's \
         observations have {robot_obs} values and its actions {robot_action}"
    )]
    RobotSize {
        obs_dim: usize,
        action_dim: usize,
        robot_obs: usize,
        robot_action: usize,
    },
    /// A warm-up that could never fill a first minibatch.
    #[error("replay.capacity = {capacity} is smaller than learner.batch_size = {batch_size}")]
    CapacityBelowBatch { capacity: usize, batch_size: usize },
    #[error(transparent)]
    RunId(#[from] lalb_proto::keys::KeyError),
    #[error(transparent)]
    Sim(lalb_actor::sim::SimError),
    #[error(transparent)]
    Train(#[from] lalb_actor::training::TrainConfigError),
    #[error(transparent)]
    Replay(#[from] lalb_replay::config::ConfigError),
    #[error(transparent)]
    Learner(#[from] lalb_learner::config::ConfigError),
}

impl ConfigError {
    pub(crate) fn value(
        key: impl Into<String>,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Self::Value {
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

/// A file or directory that could not be read or written: `action` says which, as in
/// "reading". The library crates of lalb that read a run's files share it.
#[derive(Debug, thiserror::Error)]
#[error("{action} {}: {source}", path.display())]
pub struct FileError {
    pub action: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

impl FileError {
    /// The error of `path` while `action`, for `map_err`.
    pub fn with(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self {
            action,
            path,
            source,
        }
    }
}

/// A run config or run directory that cannot be read, resumed or written.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    File(#[from] FileError),
    /// The config file is not TOML of the run config's sections and keys.
    #[error("config {}: {message}", path.display())]
    Syntax { path: PathBuf, message: String },
    /// The config file parses, but a value is refused.
    #[error("config {}: {source}", path.display())]
    Config {
        path: PathBuf,
        #[source]
        source: ConfigError,
    },
    #[error("--run-dir {}: not a directory", dir.display())]
    NotDirectory { dir: PathBuf },
    /// A role started without `--resume` on a directory holding the file it would write.
    #[error(
        "--run-dir {}: it holds a {what} ({}), which this process would write over; add \
         --resume to continue from it, or give --run-dir a new directory (nothing was written)",
        dir.display(), file.display()
    )]
    RoleFileExists {
        dir: PathBuf,
        file: PathBuf,
        what: &'static str,
    },
    #[error("{}: no config.toml there, so it is not a run directory", dir.display())]
    NotRunDirectory { dir: PathBuf },
    /// A new run was asked for in a directory that holds one: nothing is written over it.
    #[error(
        "--out {}: it already holds a run ({}); `lalb train --resume {}` continues it, or give \
         --out a new directory (nothing was written)",
        dir.display(), held.join(", "), dir.display()
    )]
    RunExists { dir: PathBuf, held: Vec<String> },
    /// A resume whose replay snapshot holds episodes the lost metrics CSV counted.
    #[error(
        "--resume {}: {} is missing, but the replay snapshot holds {restored_episodes} \
         episodes, so how many episodes and env steps the run has done is lost; restore the \
         file, or start a new run from scratch",
        dir.display(), path.display()
    )]
    CsvMissing {
        dir: PathBuf,
        path: PathBuf,
        restored_episodes: u64,
    },
    /// A metrics CSV of another build's columns: rows cannot be appended to it.
    #[error(
        "{}: its header {header:?} is not this build's {:?}, so rows cannot be appended; start \
         a new run{}",
        path.display(), crate::CSV_HEADER, if *untouched { " (nothing was changed)" } else { "" }
    )]
    CsvHeader {
        path: PathBuf,
        header: String,
        /// Whether the refusal left every file as it was.
        untouched: bool,
    },
    /// A metrics CSV line (counted from 1) that is not a row of this build's columns.
    #[error("{} line {line}: expected the columns {}", path.display(), crate::CSV_HEADER)]
    CsvColumns { path: PathBuf, line: usize },
    #[error("{}: no \"return\" column in its header", path.display())]
    NoReturns { path: PathBuf },
    #[error("{} line {line}: return {field:?} is not a finite number", path.display())]
    Return {
        path: PathBuf,
        line: usize,
        field: String,
    },
    #[error("{}: no episodes yet", path.display())]
    NoEpisodes { path: PathBuf },
    #[error("{} line {line}: {field:?} is not a number", path.display())]
    CsvNumber {
        path: PathBuf,
        line: usize,
        field: String,
    },
    /// A resume in a layout that is not the one the run started in.
    #[error(
        "{}: the environment `{env}` is not the layout the run started in (fingerprint \
         {recorded} in {}, {now} now): its layout file was edited since, or this build reads \
         layouts otherwise; restore the file, or start a new run (deleting {} skips this check)",
        dir.display(), path.display(), path.display()
    )]
    EnvChanged {
        dir: PathBuf,
        env: String,
        recorded: String,
        now: String,
        path: PathBuf,
    },
    #[error("{}: not a report of lalb train: {source}", path.display())]
    NotAReport {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A resumed learner's checkpoint holds other networks than the run's config describes.
    #[error(
        "--resume {}: {differences}: the checkpoint {} holds other networks than the run's \
         config describes; restore {config}'s [learner] or start a new run",
        dir.display(), checkpoint.display()
    )]
    OtherNetworks {
        dir: PathBuf,
        differences: String,
        checkpoint: PathBuf,
        config: String,
    },
    #[error(transparent)]
    Checkpoint(#[from] lalb_learner::checkpoint::CheckpointError),
    #[error("writing the run config: {0}")]
    Serialize(#[from] toml::ser::Error),
}
