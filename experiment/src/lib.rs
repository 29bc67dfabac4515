//! Experiments and their statistics. [`compare`] sets two variants' evaluated runs side by
//! side, seed by seed: who leads, Welch's and the paired t test, the targets only one reaches,
//! how many runs would settle it, and optionally their training success over a window of env
//! steps. [`plan`] holds the paper's comparisons as variants of a base run config, and
//! [`runs`] reads what a run of them has done from its directory; [`report`] writes their
//! Markdown report; [`driver`] runs them as child `lalb train` and `lalb eval` processes.

pub mod compare;
pub mod driver;
pub mod error;
pub mod plan;
pub mod report;
pub mod runs;

pub use compare::{Comparison, EnvStepWindow, Evaluated, Trained};
pub use driver::{DriverError, EvalSet, Experiment};
pub use error::ExperimentError;
