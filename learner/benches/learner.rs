//! Criterion benches of the learner at the paper's shapes (batch 256, hidden 256-256, the 82 features → 12):
//! one SAC and one TD3 optimiser step, and one observation through the exported policy.
//! `lalb bench learner` reports the same with each backend and thread count.

use criterion::{Criterion, criterion_group, criterion_main};
use lalb_learner::synthetic::batch;
use lalb_learner::{Learner, LearnerConfig};
use lalb_proto::{Algorithm, Batch, OBS_DIM, Policy};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn updates(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pool: Vec<Batch> = (0..8).map(|_| batch(256, &mut rng)).collect();
    let mut group = c.benchmark_group("update_batch256_hidden256x256");
    group.sample_size(30);
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let mut learner = Learner::new(LearnerConfig {
            algorithm,
            ..Default::default()
        })
        .unwrap();
        let mut next = pool.iter().cycle();
        group.bench_function(algorithm.name(), |b| {
            b.iter(|| learner.update(next.next().unwrap()).unwrap())
        });
    }
    group.finish();
}

fn inference(c: &mut Criterion) {
    let learner = Learner::new(LearnerConfig::default()).unwrap();
    let mut policy = Policy::new(learner.export_policy("bench", 1)).unwrap();
    let obs = [0.1f32; OBS_DIM];
    c.bench_function("policy_forward_batch1", |b| b.iter(|| policy.greedy(&obs)));
}

criterion_group!(benches, updates, inference);
criterion_main!(benches);
