//! The lalb learner: SAC and TD3 with burn, checkpoints, and the policy weights the actors run.
//!
//! Not built yet (issue 3). This crate holds no code so that nothing here can be mistaken for a
//! working learner; the workspace already pins burn and burn-ndarray for it.
