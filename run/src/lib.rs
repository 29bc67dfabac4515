//! A training run as it lives on disk: the run config (one TOML file with `[train]`,
//! `[service]`, `[sim]`, `[replay]` and `[learner]` sections) and the run directory that holds
//! it beside the metrics CSV, the learner's checkpoint, the replay snapshot and the report
//! (`report.json`).
//! Both are read by `lalb train`, the roles, `lalb eval` and `lalb experiment`.

pub mod config;
pub mod error;
pub mod report;
pub mod run_dir;

pub use config::{RunConfig, ServiceConfig, TrainConfig};
pub use error::{ConfigError, FileError, RunError};
pub use report::{RunRecord, RunReport};
pub use run_dir::{CSV_HEADER, EpisodeRow, Progress, Returns, RunDir};
