//! The lalb replay server's core: the transition store, HER look-ahead and look-back
//! relabelling, uniform sampling, the samples-per-insert rate limiter and snapshots.
//!
//! Synchronous code with no network I/O, so the distributed service, a single-process
//! Algorithm-1 loop, benchmarks and tests all drive the same [`ReplayBuffer`]. Every relabelled
//! reward and mask comes from `lalb_proto`'s relabelling (`goal_reward` at ingestion, checked
//! again in debug builds when sampled), and the observations of a minibatch get their goal by
//! `set_goal`, as `relabel` gives it.

pub mod actor_ids;
pub mod buffer;
pub mod config;
pub mod delivered;
mod index;
pub mod limiter;
pub mod service;
pub mod snapshot;
pub mod store;
pub mod summary;
pub mod synthetic;

pub use buffer::{
    IngestError, IngestReport, ReplayBuffer, ReplayCounters, SampleError, SetupError,
    StoredTransition,
};
pub use config::{LookBackMode, Pace, RateLimiterConfig, ReplayConfig, SampleLimits};
pub use limiter::{RateLimiter, Wait};
pub use snapshot::{SNAPSHOT_VERSION, Snapshot, SnapshotError, SnapshotInfo};
pub use store::{ROW_BYTES, SLOT_BYTES, TransitionKind};
