//! Evaluation, the paper's Table 4 row: every target of a set run with a greedy policy (an
//! episode ends when the target is reached), reported as targets, success rate, average steps
//! over the successes and maximum steps. [`offline`] runs a checkpoint, an ensemble of them or a
//! hand-written controller on this machine; [`cluster`] sends the set over Zenoh to the actors
//! of a running cluster, which run it with their current policy between training episodes.
//! [`targets`] reads, draws and writes the test target sets; [`critics`] lets checkpoints' critics
//! choose the action.

pub mod cluster;
pub mod critics;
pub mod error;
pub mod offline;
pub mod report;
pub mod targets;

pub use error::EvalError;
pub use offline::{Evaluation, Offline};
pub use report::{EnsembleReport, EvalRecord, EvalReport, TargetResult};
