//! The lalb actor: the robot simulator, hand-written controllers and episode rollouts.

pub mod controller;
pub mod rollout;
pub mod sim;
