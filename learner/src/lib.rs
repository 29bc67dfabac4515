//! The lalb learner: SAC and TD3 with burn, policy export and checkpoints.
//!
//! [`Learner`] is the core with no I/O: `update(batch)` takes one optimiser step, so the
//! distributed service, the single-process Algorithm-1 loop, benchmarks and the learning tests
//! all drive the same code. The actors never link this crate to act: they run the exported
//! [`lalb_proto::PolicyWeights`] with `lalb_proto::Policy`, a plain forward pass.

pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod critics;
pub mod learner;
pub mod nets;
pub mod service;
pub mod synthetic;

/// Whether flex's AVX-512 matrix kernels were compiled in (feature `x86-v4`); a CPU without
/// AVX-512 runs its AVX2 kernels either way.
pub const X86_V4_KERNELS: bool = cfg!(feature = "x86-v4");

pub use checkpoint::{CHECKPOINT_VERSION, CheckpointError, CheckpointInfo};
pub use config::{Backend, ConfigError, LearnerConfig, SacConfig, Td3Config};
pub use critics::{CriticNet, CriticWeights};
pub use learner::{
    Learner, SetupError, UpdateError, UpdateStats, fill_standard_normals, matmul_gflop_per_s,
    standard_normals,
};
