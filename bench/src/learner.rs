//! The learner's bench (`lalb bench learner`): SAC and TD3 optimiser steps per second and batch-1 policy inference,
//! at the paper's shapes (batch 256, hidden 256-256, the 82 features → 12).

use std::time::Instant;

use lalb_learner::synthetic::batch;
use lalb_learner::{Backend, Learner, LearnerConfig};
use lalb_proto::{Algorithm, Batch, OBS_DIM, Policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::BenchError;

type Result<T, E = BenchError> = std::result::Result<T, E>;

#[derive(Serialize)]
pub struct UpdateFigure {
    pub backend: &'static str,
    pub algorithm: &'static str,
    pub threads: usize,
    pub updates_per_s: f64,
    pub ms_per_update: f64,
}

/// Matrix products alone, at the shapes of an optimiser step: its ceiling.
#[derive(Serialize)]
pub struct MatmulFigure {
    pub backend: &'static str,
    pub threads: usize,
    /// `[m, k, n]`: `[m, k] × [k, n]`.
    pub shape: [usize; 3],
    pub gflop_per_s: f64,
}

#[derive(Serialize)]
pub struct LearnerBench {
    /// Whether flex's AVX-512 kernels were compiled in (cargo feature `x86-v4`).
    pub x86_v4: bool,
    /// Whether this CPU runs them: without AVX-512, flex's matrix products use AVX2 and FMA.
    pub cpu_avx512: bool,
    pub batch_size: usize,
    pub hidden: Vec<usize>,
    pub timed_updates: usize,
    /// Threads of the figures below: the learner's default (`learner.threads`).
    pub threads: usize,
    /// SAC and TD3 optimiser steps per second, the default backend (flex) at `threads`; null
    /// where `--backend`, `--threads` or `--algorithm` left that setting out.
    pub sac_updates_per_s: Option<f64>,
    pub td3_updates_per_s: Option<f64>,
    /// One observation through the exported policy (`lalb_proto::Policy`), µs.
    pub infer_batch1_us: f64,
    /// The same through burn (flex, no autodiff), µs.
    pub infer_batch1_us_burn: f64,
    /// Writing a checkpoint of the default SAC learner (networks, targets, Adam moments), the
    /// learner stopped meanwhile, ms; its size; and loading it back, ms. The best of 5.
    pub checkpoint_write_ms: f64,
    pub checkpoint_mib: f64,
    pub checkpoint_load_ms: f64,
    pub updates: Vec<UpdateFigure>,
    /// Matrix products of a minibatch through a hidden layer and through the first layer.
    pub matmul: Vec<MatmulFigure>,
}

fn cpu_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// The best of five writes and loads of `learner`'s checkpoint in a temporary directory:
/// (write ms, MiB, load ms).
fn time_checkpoint(learner: &Learner) -> Result<(f64, f64, f64)> {
    let dir = std::env::temp_dir().join(format!("lalb-bench-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(BenchError::io(&dir))?;
    let path = dir.join("learner.ckpt");
    let (mut write, mut load, mut bytes) = (f64::INFINITY, f64::INFINITY, 0);
    for _ in 0..5 {
        let t0 = Instant::now();
        bytes = learner.save_checkpoint(&path)?.bytes;
        write = write.min(t0.elapsed().as_secs_f64() * 1e3);
        let t0 = Instant::now();
        std::hint::black_box(Learner::load_checkpoint(&path)?);
        load = load.min(t0.elapsed().as_secs_f64() * 1e3);
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok((write, bytes as f64 / (1 << 20) as f64, load))
}

fn time_updates(
    backend: Backend,
    algorithm: Algorithm,
    threads: usize,
    updates: usize,
) -> Result<f64> {
    let mut learner = Learner::new(LearnerConfig {
        algorithm,
        backend,
        threads,
        ..Default::default()
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pool: Vec<Batch> = (0..8).map(|_| batch(256, &mut rng)).collect();
    for b in pool.iter().cycle().take(10) {
        learner.update(b)?;
    }
    let t0 = Instant::now();
    for b in pool.iter().cycle().take(updates) {
        learner.update(b)?;
    }
    Ok(updates as f64 / t0.elapsed().as_secs_f64())
}

/// Times `updates` optimiser steps for each backend, thread count and algorithm, matrix
/// products at the step's shapes, batch-1 inference and the checkpoint. `each` is called with
/// every update figure as it is measured.
pub fn measure(
    updates: usize,
    backends: &[Backend],
    thread_counts: &[usize],
    algorithms: &[Algorithm],
    each: &dyn Fn(&UpdateFigure),
) -> Result<LearnerBench> {
    if updates == 0 {
        return Err(BenchError::NothingToTime { flag: "--updates" });
    }
    let mut figures = Vec::new();
    let default_threads = LearnerConfig::default().threads;
    for &backend in backends {
        for &threads in thread_counts {
            for &algorithm in algorithms {
                let rate = time_updates(backend, algorithm, threads, updates)?;
                let figure = UpdateFigure {
                    backend: backend.name(),
                    algorithm: algorithm.name(),
                    threads,
                    updates_per_s: rate,
                    ms_per_update: 1e3 / rate,
                };
                each(&figure);
                figures.push(figure);
            }
        }
    }

    let mut matmul = Vec::new();
    for &backend in backends {
        for &threads in thread_counts {
            for shape in [[256, 256, 256], [256, 82, 256]] {
                matmul.push(MatmulFigure {
                    backend: backend.name(),
                    threads,
                    shape,
                    gflop_per_s: lalb_learner::matmul_gflop_per_s(backend, threads, shape, 200)?,
                });
            }
        }
    }

    let learner = Learner::new(LearnerConfig::default())?;
    let mut policy = Policy::new(learner.export_policy("bench", 1))?;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let observations: Vec<[f32; OBS_DIM]> = (0..64)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    let mut sink = 0.0f32;
    let rounds = 20_000;
    for o in observations.iter().cycle().take(1000) {
        sink += policy.greedy(o)[0];
    }
    let t0 = Instant::now();
    for o in observations.iter().cycle().take(rounds) {
        sink += policy.greedy(o)[0];
    }
    let infer_batch1_us = t0.elapsed().as_secs_f64() * 1e6 / rounds as f64;
    let burn_rounds = 2_000;
    let t0 = Instant::now();
    for o in observations.iter().cycle().take(burn_rounds) {
        sink += learner.actor_output(o).0[0];
    }
    let infer_batch1_us_burn = t0.elapsed().as_secs_f64() * 1e6 / burn_rounds as f64;
    std::hint::black_box(sink);
    let (checkpoint_write_ms, checkpoint_mib, checkpoint_load_ms) = time_checkpoint(&learner)?;

    let pick = |algorithm: &str| {
        figures
            .iter()
            .find(|f| {
                f.backend == "flex" && f.algorithm == algorithm && f.threads == default_threads
            })
            .map(|f| f.updates_per_s)
    };
    let report = LearnerBench {
        x86_v4: lalb_learner::X86_V4_KERNELS,
        cpu_avx512: cpu_avx512(),
        batch_size: 256,
        hidden: vec![256, 256],
        timed_updates: updates,
        threads: default_threads,
        sac_updates_per_s: pick("sac"),
        td3_updates_per_s: pick("td3"),
        infer_batch1_us,
        infer_batch1_us_burn,
        checkpoint_write_ms,
        checkpoint_mib,
        checkpoint_load_ms,
        updates: figures,
        matmul,
    };
    Ok(report)
}

/// The figures as a reader wants them on a terminal.
impl std::fmt::Display for LearnerBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let updates = self.timed_updates;
        writeln!(
            f,
            "learner, batch 256, hidden 256-256, {updates} timed updates each (flex AVX-512 kernels {}, {}):",
            if self.x86_v4 {
                "compiled in"
            } else {
                "not compiled in"
            },
            if self.cpu_avx512 {
                "this CPU has AVX-512"
            } else {
                "this CPU has no AVX-512: AVX2 kernels"
            }
        )?;
        for u in &self.updates {
            writeln!(
                f,
                "  {:<8} {:<4} {} thread(s) {:>7.1} updates/s ({:.2} ms each)",
                u.backend, u.algorithm, u.threads, u.updates_per_s, u.ms_per_update
            )?;
        }
        for m in &self.matmul {
            writeln!(
                f,
                "  {:<8} matmul [{}, {}] × [{}, {}] {} thread(s) {:>6.1} GFLOP/s",
                m.backend, m.shape[0], m.shape[1], m.shape[1], m.shape[2], m.threads, m.gflop_per_s
            )?;
        }
        writeln!(
            f,
            "  batch-1 inference: {:.1} µs exported policy, {:.1} µs through burn",
            self.infer_batch1_us, self.infer_batch1_us_burn
        )?;
        writeln!(
            f,
            "  checkpoint (SAC, best of 5): write {:.1} ms ({:.1} MiB), load {:.1} ms",
            self.checkpoint_write_ms, self.checkpoint_mib, self.checkpoint_load_ms
        )?;
        Ok(())
    }
}
