//! Experiments and their statistics. [`compare`] sets two variants' evaluated runs side by
//! side, seed by seed: who leads, Welch's and the paired t test, the targets only one reaches,
//! how many runs would settle it, and optionally their training success over a window of env
//! steps.

pub mod compare;
pub mod error;

pub use compare::{Comparison, EnvStepWindow, Evaluated, Trained};
pub use error::ExperimentError;
