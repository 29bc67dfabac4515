//! The real `lalb` binary, as a user runs it, one module per command.

#[path = "../common/mod.rs"]
mod common;

mod errors;
mod eval;
mod experiment;
mod plot;
mod sim;
mod targets;
mod train_sync;
