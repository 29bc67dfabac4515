//! The lalb actor: the robot simulator, hand-written controllers and their route planner,
//! episode recording, rollouts,
//! the memory of failed training goals, training episodes without I/O (`training`), greedy
//! evaluation episodes, and the actor role over Zenoh.

pub mod controller;
pub mod episode;
pub mod eval_serving;
pub mod evaluate;
pub mod failed_goals;
pub mod planner;
pub mod rollout;
pub mod service;
pub mod sim;
pub mod training;
