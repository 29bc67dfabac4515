//! The replay buffer's bench (`lalb bench replay`): ingestion, sampling, memory and snapshots of a full replay buffer.
//!
//! The buffer is filled with synthetic 500-step episodes (`lalb_replay::synthetic`: body paths
//! shaped like the robot's in the training arena) until it is full and overwriting, then
//! `episodes` more are ingested one by one and timed, for each look-back mode and k_h.

use std::time::{Duration, Instant};

use lalb_proto::{Batch, Episode, RewardParams};
use lalb_replay::{LookBackMode, ReplayBuffer, ReplayConfig, synthetic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::BenchError;

type Result<T, E = BenchError> = std::result::Result<T, E>;

const EPISODE_STEPS: usize = 500;
const PROBES: [usize; 3] = [30, 50, 200];
const BATCH: usize = 256;

#[derive(Serialize)]
pub struct IngestFigure {
    pub look_back: &'static str,
    pub look_back_probes: usize,
    /// Median time to store one 500-step episode with all its relabels, ms.
    pub ingest_ms: f64,
    /// Transitions stored per episode, all kinds.
    pub transitions_per_episode: f64,
    /// Look-back relabels per env step (the hit rate).
    pub look_back_per_step: f64,
    /// Look-back cost per env step: probes (sampled) or index entries examined (indexed).
    pub look_back_examined_per_step: f64,
    pub bytes_per_transition: f64,
    pub memory_mib: f64,
}

#[derive(Serialize)]
pub struct ReplayBench {
    pub capacity: usize,
    pub episode_steps: usize,
    pub look_ahead_goals: usize,
    pub look_back_goals: usize,
    pub timed_episodes: usize,
    /// Ingest at k_h = 30, ms per 500-step episode.
    pub ingest_ms_sampled: f64,
    pub ingest_ms_indexed: f64,
    /// The buffer is single-threaded: one core ingests and samples.
    pub threads: usize,
    /// Time to sample one minibatch of 256 from the full buffer in the default look-back mode
    /// (`sampled`), µs; the median of 25 blocks of 200 minibatches.
    pub sample_256_us: f64,
    /// The same from the full buffer in `indexed` mode (more look-back relabels stored, so
    /// fewer env steps in the same capacity).
    pub sample_256_us_indexed: f64,
    /// Full buffer, default (`sampled`) mode: heap bytes / transitions.
    pub bytes_per_transition: f64,
    pub bytes_per_transition_indexed: f64,
    /// A naive store of (obs, action, reward, next_obs, mask) per transition, for comparison.
    pub bytes_per_transition_naive: usize,
    /// Time `snapshot()` holds the full indexed buffer (the stall), µs; the write runs beside
    /// ingestion. Most of it is copying the index order, 4 bytes per transition.
    pub snapshot_freeze_us: f64,
    /// The same for the full buffer in sampled mode (no index): pointer copies only.
    pub snapshot_freeze_us_sampled: f64,
    pub snapshot_write_ms: f64,
    pub snapshot_restore_ms: f64,
    pub snapshot_mib: f64,
    /// Peak resident memory of this process, MiB (all buffers built during the run).
    pub peak_rss_mib: Option<f64>,
    pub ingest: Vec<IngestFigure>,
}

fn config(capacity: usize, mode: LookBackMode, probes: usize) -> ReplayConfig {
    ReplayConfig {
        capacity,
        look_back: mode,
        look_back_probes: probes,
        warmup_episodes: 0,
        seed: 1,
        ..Default::default()
    }
}

/// A buffer filled with synthetic episodes until full and 5 % overwritten.
fn filled(c: ReplayConfig, rng: &mut ChaCha8Rng) -> Result<ReplayBuffer> {
    let mut b = ReplayBuffer::new(c, RewardParams::default())?;
    let mut id = 0;
    while b.counters().overwritten < (c.capacity / 20) as u64 {
        b.ingest(&synthetic::episode(rng, id, EPISODE_STEPS))?;
        id += 1;
    }
    Ok(b)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn ingest_figure(
    capacity: usize,
    mode: LookBackMode,
    probes: usize,
    timed: &[Episode],
) -> Result<(IngestFigure, ReplayBuffer)> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut b = filled(config(capacity, mode, probes), &mut rng)?;
    let before = *b.counters();
    let mut times = Vec::with_capacity(timed.len());
    for e in timed {
        let t0 = Instant::now();
        b.ingest(e)?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let after = b.counters();
    let stored = |c: &lalb_replay::ReplayCounters| c.original + c.look_ahead + c.look_back;
    let steps = (after.env_steps - before.env_steps) as f64;
    let figure = IngestFigure {
        look_back: mode.name(),
        look_back_probes: probes,
        ingest_ms: median(times),
        transitions_per_episode: (stored(after) - stored(&before)) as f64 / timed.len() as f64,
        look_back_per_step: (after.look_back - before.look_back) as f64 / steps,
        look_back_examined_per_step: (after.look_back_examined - before.look_back_examined) as f64
            / steps,
        bytes_per_transition: b.memory_bytes() as f64 / b.len() as f64,
        memory_mib: b.memory_bytes() as f64 / (1 << 20) as f64,
    };
    Ok((figure, b))
}

/// Minibatches of 256 from a full buffer: the median of 25 blocks of 200, µs per minibatch, so
/// that a pause of the machine in one block does not move the figure.
fn time_sampling(b: &mut ReplayBuffer) -> Result<f64> {
    let mut batch = Batch::with_capacity(BATCH);
    for _ in 0..200 {
        b.sample_into(BATCH, &mut batch)?;
    }
    let mut blocks = Vec::with_capacity(25);
    for _ in 0..25 {
        let t0 = Instant::now();
        for _ in 0..200 {
            b.sample_into(BATCH, &mut batch)?;
        }
        blocks.push(t0.elapsed().as_secs_f64() * 1e6 / 200.0);
    }
    Ok(median(blocks))
}

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Fills a buffer of `capacity` transitions for each look-back mode and k_h, times the
/// ingestion of `episodes` more, then sampling, memory and snapshots. `each` is called with
/// every ingest figure as it is measured.
pub fn measure(
    capacity: usize,
    episodes: usize,
    each: &dyn Fn(&IngestFigure),
) -> Result<ReplayBench> {
    if episodes == 0 {
        return Err(BenchError::NothingToTime { flag: "--episodes" });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let timed: Vec<Episode> = (0..episodes as u64)
        .map(|id| synthetic::episode(&mut rng, 1_000_000 + id, EPISODE_STEPS))
        .collect();
    let mut ingest = Vec::new();
    let (mut kept, mut kept_sampled) = (None, None);
    let mut freeze_sampled = None;
    for mode in [LookBackMode::Sampled, LookBackMode::Indexed] {
        for probes in PROBES {
            let (figure, buffer) = ingest_figure(capacity, mode, probes, &timed)?;
            each(&figure);
            ingest.push(figure);
            if mode == LookBackMode::Indexed && probes == PROBES[0] {
                kept = Some(buffer);
            } else if mode == LookBackMode::Sampled && probes == PROBES[0] {
                let t0 = Instant::now();
                let snapshot = buffer.snapshot();
                freeze_sampled = Some(t0.elapsed());
                drop(snapshot);
                kept_sampled = Some(buffer);
            }
        }
    }
    let mut sampled = kept_sampled.expect("the sampled buffer at k_h 30 was kept");
    let sample_256_us = time_sampling(&mut sampled)?;
    drop(sampled);
    let mut b = kept.expect("the indexed buffer at k_h 30 was kept");
    let sample_256_us_indexed = time_sampling(&mut b)?;

    let dir = std::env::temp_dir().join(format!("lalb-bench-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(BenchError::io(&dir))?;
    let path = dir.join("replay.snapshot");
    let t0 = Instant::now();
    let snapshot = b.snapshot();
    let freeze = t0.elapsed();
    let t0 = Instant::now();
    let info = snapshot.write(&path)?;
    let write = t0.elapsed();
    drop(snapshot);
    let t0 = Instant::now();
    let restored = ReplayBuffer::restore(&path, *b.config(), *b.reward_params(), None)?;
    let restore = t0.elapsed();
    if restored.len() != b.len() {
        return Err(BenchError::Restored {
            stored: b.len(),
            restored: restored.len(),
        });
    }
    drop(restored);
    std::fs::remove_dir_all(&dir).map_err(BenchError::io(&dir))?;

    let pick = |mode: &str, probes: usize| {
        ingest
            .iter()
            .find(|f| f.look_back == mode && f.look_back_probes == probes)
            .expect("measured")
    };
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let report = ReplayBench {
        capacity,
        episode_steps: EPISODE_STEPS,
        look_ahead_goals: b.config().look_ahead_goals,
        look_back_goals: b.config().look_back_goals,
        timed_episodes: episodes,
        ingest_ms_sampled: pick("sampled", 30).ingest_ms,
        ingest_ms_indexed: pick("indexed", 30).ingest_ms,
        threads: 1,
        sample_256_us,
        sample_256_us_indexed,
        bytes_per_transition: pick("sampled", 30).bytes_per_transition,
        bytes_per_transition_indexed: pick("indexed", 30).bytes_per_transition,
        bytes_per_transition_naive: 4 * (2 * lalb_proto::OBS_DIM + lalb_proto::ACTION_DIM + 2),
        snapshot_freeze_us: freeze.as_secs_f64() * 1e6,
        snapshot_freeze_us_sampled: freeze_sampled.expect("measured").as_secs_f64() * 1e6,
        snapshot_write_ms: ms(write),
        snapshot_restore_ms: ms(restore),
        snapshot_mib: info.bytes as f64 / (1 << 20) as f64,
        peak_rss_mib: peak_rss_mib(),
        ingest,
    };
    Ok(report)
}

/// The figures as a reader wants them on a terminal.
impl std::fmt::Display for ReplayBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "replay, {} transitions, 500-step episodes, k = {}:",
            self.capacity, self.look_ahead_goals
        )?;
        writeln!(
            f,
            "  look-back  k_h  ingest ms  transitions/episode  look-back/step  examined/step  bytes/transition"
        )?;
        for i in &self.ingest {
            writeln!(
                f,
                "  {:<9} {:>4} {:>10.2} {:>20.0} {:>15.2} {:>14.1} {:>17.1}",
                i.look_back,
                i.look_back_probes,
                i.ingest_ms,
                i.transitions_per_episode,
                i.look_back_per_step,
                i.look_back_examined_per_step,
                i.bytes_per_transition
            )?;
        }
        writeln!(
            f,
            "  sample 256: {:.1} µs sampled mode ({:.0} minibatches/s), {:.1} µs indexed; one thread",
            self.sample_256_us,
            1e6 / self.sample_256_us,
            self.sample_256_us_indexed
        )?;
        writeln!(
            f,
            "  memory: {:.1} bytes per transition sampled mode, {:.1} indexed (naive copy {}); peak RSS {}",
            self.bytes_per_transition,
            self.bytes_per_transition_indexed,
            self.bytes_per_transition_naive,
            self.peak_rss_mib
                .map_or("unknown".into(), |m| format!("{m:.0} MiB"))
        )?;
        writeln!(
            f,
            "  snapshot: freeze {:.0} µs ({:.0} µs without an index), write {:.0} ms ({:.1} MiB), restore {:.0} ms",
            self.snapshot_freeze_us,
            self.snapshot_freeze_us_sampled,
            self.snapshot_write_ms,
            self.snapshot_mib,
            self.snapshot_restore_ms
        )?;
        Ok(())
    }
}
