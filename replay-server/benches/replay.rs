//! Criterion benches of the replay core with the buffer full at the paper's 1,000,000
//! transitions: ingesting a 500-step episode (k = 10) per look-back mode and k_h, and sampling
//! a minibatch of 256. `lalb bench replay` reports the same workloads with memory and
//! snapshot figures.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use lalb_proto::{Batch, Episode, RewardParams};
use lalb_replay::{LookBackMode, ReplayBuffer, ReplayConfig, synthetic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const CAPACITY: usize = 1_000_000;

fn full(mode: LookBackMode, probes: usize) -> ReplayBuffer {
    let c = ReplayConfig {
        capacity: CAPACITY,
        look_back: mode,
        look_back_probes: probes,
        warmup_episodes: 0,
        ..Default::default()
    };
    let mut b = ReplayBuffer::new(c, RewardParams::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut id = 0;
    while b.counters().overwritten < (CAPACITY / 20) as u64 {
        b.ingest(&synthetic::episode(&mut rng, id, 500)).unwrap();
        id += 1;
    }
    b
}

fn ingest(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let pool: Vec<Episode> = (0..32)
        .map(|id| synthetic::episode(&mut rng, 1_000_000 + id, 500))
        .collect();
    let mut group = c.benchmark_group("ingest_500_steps");
    group.sample_size(30);
    for mode in [LookBackMode::Sampled, LookBackMode::Indexed] {
        for probes in [30, 50, 200] {
            let mut b = full(mode, probes);
            let mut next = pool.iter().cycle();
            group.bench_function(BenchmarkId::new(mode.name(), probes), |bench| {
                bench.iter(|| b.ingest(next.next().unwrap()).unwrap())
            });
        }
    }
    group.finish();
}

fn sample(c: &mut Criterion) {
    let mut b = full(LookBackMode::Indexed, 30);
    let mut batch = Batch::with_capacity(256);
    c.bench_function("sample_256", |bench| {
        bench.iter(|| b.sample_into(256, &mut batch).unwrap())
    });
    c.bench_function("snapshot_freeze", |bench| bench.iter(|| b.snapshot()));
}

criterion_group!(benches, ingest, sample);
criterion_main!(benches);
