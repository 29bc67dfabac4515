//! Random minibatches of the robot's shapes, for benchmarks and tests of the update.

use lalb_proto::layout::S3;
use lalb_proto::{ACTION_DIM, Algorithm, Batch, OBS_DIM};
use rand::Rng;

use crate::LearnerConfig;

/// The robot's shapes with small hidden layers and batches, so that tests are quick.
pub fn small_config(algorithm: Algorithm) -> LearnerConfig {
    LearnerConfig {
        algorithm,
        hidden: vec![64, 32],
        batch_size: 32,
        ..Default::default()
    }
}

/// `n` observations: joint extensions (s3) uniform in the robot's [0, 0.1] m stroke, every
/// other value uniform in [-1, 1].
pub fn observations(n: usize, rng: &mut impl Rng) -> Vec<f32> {
    (0..n * OBS_DIM)
        .map(|i| {
            if S3.contains(&(i % OBS_DIM)) {
                rng.random_range(0.0..0.1)
            } else {
                rng.random_range(-1.0..1.0)
            }
        })
        .collect()
}

/// `n` transitions: [`observations`], actions uniform in [-1, 1], rewards in [-20, 20], every
/// seventh one terminal.
pub fn batch(n: usize, rng: &mut impl Rng) -> Batch {
    Batch {
        obs: observations(n, rng),
        actions: (0..n * ACTION_DIM)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        rewards: (0..n).map(|_| rng.random_range(-20.0..20.0)).collect(),
        next_obs: observations(n, rng),
        masks: (0..n).map(|i| if i % 7 == 0 { 0.0 } else { 1.0 }).collect(),
        demos: (0..n).map(|i| if i % 5 == 0 { 1.0 } else { 0.0 }).collect(),
    }
}
