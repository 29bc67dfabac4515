//! Simulator throughput: one env step (1/24 s simulated) under random leg commands, and a reset.
//! `lalb bench sim` measures the same workload end to end.

use criterion::{Criterion, criterion_group, criterion_main};
use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};

fn env_step(c: &mut Criterion) {
    for env in ["train", "planks"] {
        let layout = EnvLayout::load(env).unwrap();
        let target = layout.target;
        let mut sim = Sim::new(SimConfig::default(), layout).unwrap();
        let mut controller = Controller::new(ControllerKind::Random, 1);
        let mut episode = 0;
        sim.reset(target, episode).unwrap();
        c.bench_function(&format!("sim/{env}/env_step_random"), |b| {
            b.iter(|| {
                let a = controller.act(&sim);
                let s = sim.step(&a).unwrap();
                if s.terminal || s.truncated {
                    episode += 1;
                    sim.reset(target, episode).unwrap();
                }
                s.reward
            })
        });
    }
    let layout = EnvLayout::load("train").unwrap();
    let target = layout.target;
    let mut sim = Sim::new(SimConfig::default(), layout).unwrap();
    let mut seed = 0;
    c.bench_function("sim/train/reset", |b| {
        b.iter(|| {
            seed += 1;
            sim.reset(target, seed).unwrap()
        })
    });
}

criterion_group!(benches, env_step);
criterion_main!(benches);
