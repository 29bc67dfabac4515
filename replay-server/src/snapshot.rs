//! Snapshots: the buffer and its counters on disk, written atomically and checked on restore.
//!
//! [`ReplayBuffer::snapshot`] freezes the buffer by cloning the `Arc`s of its chunks (and, in
//! indexed mode, copying the index's entry order, 4 bytes per transition); [`Snapshot::write`] then encodes and writes it on any thread while the buffer
//! goes on ingesting and sampling. A chunk the buffer writes while a snapshot holds it is copied
//! once (copy on write), so the stall is a pointer copy, not the write.
//!
//! The file is a `lalb_envelope` (magic `LALBRPLY`, version, CRC-32, written atomically)
//! around, little-endian: header length (u64), header (bincode), the slot chunks and the row
//! chunks as raw arrays, and in indexed mode the index's entry order. Version 2's header ends
//! with the fingerprint of the simulator settings the stored episodes ran under (or none),
//! version 3's then with the delivery log; version 1 and 2 files are still read (with an empty
//! log).

use std::collections::VecDeque;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use lalb_envelope::{self as envelope, EnvelopeError, FileKind};

use lalb_proto::episode::MAX_EPISODE_STEPS;
use lalb_proto::{ACTION_DIM, GOAL_DIM, OBS_DIM, RewardParams, StepFlags};
use serde::{Deserialize, Serialize};

use crate::buffer::{ReplayBuffer, ReplayCounters, RngState, SetupError};
use crate::config::{LookBackMode, ReplayConfig, SampleLimits};
use crate::delivered::{Delivered, DeliveryLog};
use crate::limiter::RateLimiter;
use crate::store::{ROW_CHUNK, RowChunk, Rows, SLOT_CHUNK, Slot, SlotChunk, Slots, meta_kind};

/// Most bytes a header may take (a few hundred, and up to about 100 KB of delivery log).
const MAX_HEADER_BYTES: usize = 1 << 20;
/// Longest simulator settings' fingerprint a header may carry (`SimConfig::digest` gives 16).
const MAX_DIGEST_LEN: usize = 256;

/// Bump on any change to the file layout.
/// 2: the header ends with the simulator settings' fingerprint ([`Snapshot::with_sim_digest`]).
/// 3: then the delivery log (`delivered`: the newest episode stored per actor process).
pub const SNAPSHOT_VERSION: u32 = 3;
const KIND: FileKind = FileKind {
    magic: b"LALBRPLY",
    name: "replay snapshot",
    version: SNAPSHOT_VERSION,
    oldest_version: 1,
};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Header {
    config: StoredConfig,
    reward: RewardParams,
    counters: ReplayCounters,
    limiter: RateLimiter,
    ingest_rng: RngState,
    sample_rng: RngState,
    capacity: u64,
    len: u64,
    next: u64,
    slot_chunks: u64,
    rows_first: u64,
    rows_end: u64,
    row_chunks: u64,
    /// tau of the look-back index whose entry order follows the rows (indexed mode only).
    index_tau: Option<f32>,
}

/// The settings a snapshot records, for a reader of the file: the buffer's config with the rate
/// limiter's counts in place of the ratio they came from, in the field order of every version.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct StoredConfig {
    capacity: usize,
    look_ahead_goals: usize,
    look_back: LookBackMode,
    look_back_probes: usize,
    look_back_goals: usize,
    similarity_m: f32,
    warmup_episodes: u64,
    seed: u64,
    rate_limiter: SampleLimits,
}

impl StoredConfig {
    fn of(c: &ReplayConfig) -> Self {
        Self {
            capacity: c.capacity,
            look_ahead_goals: c.look_ahead_goals,
            look_back: c.look_back,
            look_back_probes: c.look_back_probes,
            look_back_goals: c.look_back_goals,
            similarity_m: c.similarity_m,
            warmup_episodes: c.warmup_episodes,
            seed: c.seed,
            rate_limiter: c.rate_limiter.limits(c.pace),
        }
    }
}

/// A frozen copy of a buffer, cheap to take, written with [`Snapshot::write`].
#[derive(Clone)]
pub struct Snapshot {
    header: Header,
    /// The fingerprint of the simulator settings the stored episodes ran under, if known.
    sim_digest: Option<String>,
    delivered: Vec<Delivered>,
    slot_chunks: Vec<Arc<SlotChunk>>,
    row_chunks: VecDeque<Arc<RowChunk>>,
    /// Each slot's place in its look-back index cell (indexed mode only).
    index_order: Option<Vec<u32>>,
}

/// What a written snapshot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SnapshotInfo {
    pub bytes: u64,
    pub transitions: u64,
}

/// Why a snapshot could not be written or restored. A refused file is never modified.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Missing, unreadable, foreign, of another version, truncated or corrupt.
    #[error(transparent)]
    File(#[from] EnvelopeError),
    #[error("snapshot {path} is malformed: {reason}")]
    Malformed { path: PathBuf, reason: String },
    #[error("snapshot {path} was made with {field} = {snapshot}, the config has {config}")]
    Mismatch {
        path: PathBuf,
        field: &'static str,
        snapshot: String,
        config: String,
    },
}

impl ReplayBuffer {
    /// Freezes the buffer's current state for writing; O(chunks), no data copied.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            header: Header {
                config: StoredConfig::of(&self.config),
                reward: self.reward,
                counters: self.counters,
                limiter: self.limiter,
                ingest_rng: RngState::of(&self.ingest_rng),
                sample_rng: RngState::of(&self.sample_rng),
                capacity: self.slots.capacity as u64,
                len: self.slots.len as u64,
                next: self.slots.next as u64,
                slot_chunks: self.slots.chunks.len() as u64,
                rows_first: self.rows.first,
                rows_end: self.rows.end,
                row_chunks: self.rows.chunks.len() as u64,
                index_tau: self.index.as_ref().map(|i| i.tau()),
            },
            sim_digest: None,
            delivered: self.delivered.entries(),
            slot_chunks: self.slots.chunks.clone(),
            row_chunks: self.rows.chunks.clone(),
            index_order: self.index.as_ref().map(|i| i.order(self.slots.len)),
        }
    }

    /// Restores a buffer from a snapshot file. The snapshot must have been made with this
    /// capacity and these reward parameters (its stored rewards depend on them), and, where
    /// both are known, under the simulator settings of fingerprint `sim_digest` (its stored
    /// observations do); the other settings are taken from `config` and apply to episodes
    /// stored from now on.
    pub fn restore(
        path: &Path,
        config: ReplayConfig,
        reward: RewardParams,
        sim_digest: Option<&str>,
    ) -> Result<Self, SnapshotError> {
        Self::restore_labelled(path, config, reward, sim_digest).map(|(buffer, _)| buffer)
    }

    /// [`restore`](Self::restore), also returning the simulator settings' fingerprint the
    /// snapshot was labelled with: `None` for a version 1 file or an unlabelled one, which
    /// nothing was checked against.
    pub fn restore_labelled(
        path: &Path,
        config: ReplayConfig,
        reward: RewardParams,
        sim_digest: Option<&str>,
    ) -> Result<(Self, Option<String>), SnapshotError> {
        // Checks the settings first, so a bad config is named before the file is read.
        config
            .validate()
            .map_err(SetupError::from)
            .and_then(|()| reward.validate().map_err(SetupError::from))
            .map_err(|e| SnapshotError::Malformed {
                path: path.into(),
                reason: format!("the config to restore into is invalid: {e}"),
            })?;
        let (bytes, payload) = envelope::read_checked(path, KIND)?;
        let payload = &bytes[payload];
        let malformed = |reason: String| SnapshotError::Malformed {
            path: path.into(),
            reason,
        };
        let mut r = Reader { bytes: payload };
        let header_len = r.u64().map_err(&malformed)? as usize;
        let header_bytes = r.take(header_len).map_err(&malformed)?;
        // The limit bounds what a crafted length prefix (the fingerprint's) can allocate.
        let limited = bincode::config::standard().with_limit::<MAX_HEADER_BYTES>();
        let decoded = match envelope::version_of(&bytes) {
            Some(1) => bincode::serde::decode_from_slice(header_bytes, limited)
                .map(|(h, used)| ((h, None, Vec::new()), used)),
            Some(2) => bincode::serde::decode_from_slice(header_bytes, limited)
                .map(|((h, d), used)| ((h, d, Vec::new()), used)),
            _ => bincode::serde::decode_from_slice(header_bytes, limited),
        };
        type Decoded = (Header, Option<String>, Vec<Delivered>);
        let ((header, recorded, delivered), used): (Decoded, usize) =
            decoded.map_err(|e| malformed(format!("header: {e}")))?;
        let delivered = DeliveryLog::from_entries(&delivered).map_err(&malformed)?;
        if used != header_len {
            return Err(malformed("header has trailing bytes".into()));
        }
        if let Some(d) = recorded.as_ref().filter(|d| d.len() > MAX_DIGEST_LEN) {
            return Err(malformed(format!(
                "a simulator settings' fingerprint of {} bytes, over {MAX_DIGEST_LEN}",
                d.len()
            )));
        }
        if header.capacity != config.capacity as u64 {
            return Err(SnapshotError::Mismatch {
                path: path.into(),
                field: "replay.capacity",
                snapshot: header.capacity.to_string(),
                config: config.capacity.to_string(),
            });
        }
        if header.reward != reward {
            return Err(SnapshotError::Mismatch {
                path: path.into(),
                field: "reward",
                snapshot: format!("{:?}", header.reward),
                config: format!("{reward:?}"),
            });
        }
        if let (Some(recorded), Some(now)) = (&recorded, sim_digest)
            && recorded != now
        {
            return Err(SnapshotError::Mismatch {
                path: path.into(),
                field: "the simulator settings' fingerprint ([sim.robot], [sim.physics], [sim.reward])",
                snapshot: recorded.clone(),
                config: now.to_owned(),
            });
        }
        check_counts(&header).map_err(&malformed)?;
        let slots = read_slots(&mut r, &header).map_err(&malformed)?;
        let rows = read_rows(&mut r, &header).map_err(&malformed)?;
        let index_order = match header.index_tau {
            Some(_) => Some(
                r.u32s(header.len as usize)
                    .map_err(&malformed)?
                    .collect::<Vec<_>>(),
            ),
            None => None,
        };
        if !r.bytes.is_empty() {
            return Err(malformed(format!("{} bytes after the data", r.bytes.len())));
        }
        let limiter = header.limiter.with_config(
            config.rate_limiter.limits(config.pace),
            config.warmup_episodes,
        );
        let mut buffer = ReplayBuffer::assemble(
            config,
            reward,
            rows,
            slots,
            limiter,
            header.counters,
            header.ingest_rng.rng(),
            header.sample_rng.rng(),
        );
        buffer.delivered = delivered;
        // Every reference is checked before the index reads positions through them.
        buffer.verify().map_err(&malformed)?;
        buffer.build_index();
        // The saved entry order makes look-back continue exactly; it applies only to an index
        // of the same tau (a changed mode or tau starts from a fresh order).
        if let (Some(index), Some(order)) = (&mut buffer.index, &index_order)
            && header.index_tau == Some(index.tau())
        {
            index.reorder(order).map_err(&malformed)?;
        }
        Ok((buffer, recorded))
    }
}

impl Snapshot {
    /// Labels the snapshot with the fingerprint of the simulator settings its episodes ran
    /// under (`SimConfig::digest`), which [`ReplayBuffer::restore`] checks.
    pub fn with_sim_digest(mut self, digest: impl Into<String>) -> Self {
        self.sim_digest = Some(digest.into());
        self
    }

    /// Transitions in the snapshot.
    pub fn transitions(&self) -> u64 {
        self.header.len
    }

    /// Writes the snapshot to `path` atomically (see `lalb_proto::envelope`). On error `path`
    /// is untouched.
    pub fn write(&self, path: &Path) -> Result<SnapshotInfo, SnapshotError> {
        self.write_as(path, SNAPSHOT_VERSION)
    }

    /// Writes the file layout of format `version` (1 only in tests: files older builds wrote).
    fn write_as(&self, path: &Path, version: u32) -> Result<SnapshotInfo, SnapshotError> {
        let kind = FileKind { version, ..KIND };
        let bytes = envelope::write_atomic(path, kind, |w| self.write_payload(w, version))?;
        Ok(SnapshotInfo {
            bytes,
            transitions: self.header.len,
        })
    }

    fn write_payload(&self, w: &mut dyn Write, version: u32) -> io::Result<()> {
        let standard = bincode::config::standard();
        let header = match version {
            1 => bincode::serde::encode_to_vec(&self.header, standard),
            2 => bincode::serde::encode_to_vec((&self.header, &self.sim_digest), standard),
            _ => bincode::serde::encode_to_vec(
                (&self.header, &self.sim_digest, &self.delivered),
                standard,
            ),
        }
        .map_err(io::Error::other)?;
        w.write_all(&(header.len() as u64).to_le_bytes())?;
        w.write_all(&header)?;
        // The file keeps each chunk's fields one after another (rows, goals, rewards, metas),
        // whatever the layout in memory.
        for c in &self.slot_chunks {
            let rows: Vec<u32> = c.slots.iter().map(|s| s.row).collect();
            write_u32s(w, &rows)?;
            let goals: Vec<f32> = c.slots.iter().flat_map(|s| s.goal).collect();
            write_f32s(w, &goals)?;
            let rewards: Vec<f32> = c.slots.iter().map(|s| s.reward).collect();
            write_f32s(w, &rewards)?;
            let metas: Vec<u8> = c.slots.iter().map(|s| s.meta).collect();
            w.write_all(&metas)?;
        }
        for c in &self.row_chunks {
            w.write_all(&(c.len() as u64).to_le_bytes())?;
            // The file keeps a chunk's observations, then its actions.
            let obs: Vec<f32> = (0..c.len()).flat_map(|i| *c.obs(i)).collect();
            write_f32s(w, &obs)?;
            let actions: Vec<f32> = (0..c.len()).flat_map(|i| c.action(i)).copied().collect();
            write_f32s(w, &actions)?;
            write_f32s(w, &c.goal_free_rewards)?;
            let flags: Vec<u8> = c
                .flags
                .iter()
                .flat_map(|f| {
                    [
                        u8::from(f.out_of_bounds) | (u8::from(f.collision) << 1),
                        f.legs_on_ground,
                    ]
                })
                .collect();
            w.write_all(&flags)?;
        }
        if let Some(order) = &self.index_order {
            write_u32s(w, order)?;
        }
        Ok(())
    }
}

/// The counters must account for the transitions held and agree with the rate limiter's.
fn check_counts(h: &Header) -> Result<(), String> {
    let c = &h.counters;
    let stored = u128::from(c.original) + u128::from(c.look_ahead) + u128::from(c.look_back);
    if stored.checked_sub(u128::from(c.overwritten)) != Some(u128::from(h.len)) {
        return Err(format!(
            "counters say {stored} transitions stored and {} overwritten, the ring holds {}",
            c.overwritten, h.len
        ));
    }
    if c.env_steps != c.original || c.episodes > c.env_steps {
        return Err(format!(
            "counters say {} episodes, {} env steps and {} original transitions",
            c.episodes, c.env_steps, c.original
        ));
    }
    h.limiter.check_counts(c.episodes, c.env_steps)
}

fn read_slots(r: &mut Reader, h: &Header) -> Result<Slots, String> {
    let capacity = h.capacity as usize;
    let len = h.len as usize;
    let next = h.next as usize;
    let full_chunks = capacity.div_ceil(SLOT_CHUNK);
    if len > capacity || next >= capacity || (len < capacity && next != len) {
        return Err(format!(
            "ring state len {len}, next {next} impossible for capacity {capacity}"
        ));
    }
    let expected_chunks = len.div_ceil(SLOT_CHUNK);
    if h.slot_chunks as usize != expected_chunks || expected_chunks > full_chunks {
        return Err(format!(
            "{} slot chunks for {len} transitions",
            h.slot_chunks
        ));
    }
    let mut chunks = Vec::with_capacity(expected_chunks);
    for c in 0..expected_chunks {
        let n = SLOT_CHUNK.min(len - c * SLOT_CHUNK);
        let cap = SLOT_CHUNK.min(capacity - c * SLOT_CHUNK);
        let mut chunk = SlotChunk::new(cap);
        let rows: Vec<u32> = r.u32s(n)?.collect();
        let goals: Vec<f32> = r.f32s(n * GOAL_DIM)?.collect();
        let rewards: Vec<f32> = r.f32s(n)?.collect();
        let meta = r.take(n)?;
        if let Some(bad) = meta.iter().position(|&m| meta_kind(m).is_none()) {
            return Err(format!(
                "transition {} has invalid kind bits",
                c * SLOT_CHUNK + bad
            ));
        }
        chunk.slots.extend(
            rows.iter()
                .zip(goals.chunks_exact(GOAL_DIM))
                .zip(&rewards)
                .zip(meta)
                .map(|(((&row, g), &reward), &meta)| Slot {
                    row,
                    goal: [g[0], g[1]],
                    reward,
                    meta,
                }),
        );
        chunks.push(Arc::new(chunk));
    }
    Ok(Slots {
        capacity,
        chunks,
        len,
        next,
    })
}

fn read_rows(r: &mut Reader, h: &Header) -> Result<Rows, String> {
    if !h.rows_first.is_multiple_of(ROW_CHUNK as u64) || h.rows_end < h.rows_first {
        return Err(format!(
            "row range [{}, {}) is invalid",
            h.rows_first, h.rows_end
        ));
    }
    let live = h.rows_end - h.rows_first;
    // Every step has its original transition in the ring, so the live rows are at most two per
    // slot (1-step episodes) plus a partly freed chunk and one episode being written.
    let max_live = 2 * h.capacity + (ROW_CHUNK + MAX_EPISODE_STEPS + 1) as u64;
    if h.rows_end > 1 << 62 || live > max_live {
        return Err(format!(
            "row range [{}, {}) is impossible for capacity {}",
            h.rows_first, h.rows_end, h.capacity
        ));
    }
    if h.row_chunks != live.div_ceil(ROW_CHUNK as u64) {
        return Err(format!("{} row chunks for {live} rows", h.row_chunks));
    }
    let mut chunks = VecDeque::with_capacity(h.row_chunks as usize);
    for c in 0..h.row_chunks {
        let n = r.u64()? as usize;
        let expected = (live - c * ROW_CHUNK as u64).min(ROW_CHUNK as u64) as usize;
        if n != expected {
            return Err(format!("row chunk {c} has {n} rows, expected {expected}"));
        }
        let mut chunk = RowChunk::new();
        let obs: Vec<f32> = r.f32s(n * OBS_DIM)?.collect();
        let actions: Vec<f32> = r.f32s(n * ACTION_DIM)?.collect();
        for (o, a) in obs
            .chunks_exact(OBS_DIM)
            .zip(actions.chunks_exact(ACTION_DIM))
        {
            chunk.values.extend_from_slice(o);
            chunk.values.extend_from_slice(a);
        }
        chunk.goal_free_rewards.extend(r.f32s(n)?);
        for f in r.take(2 * n)?.chunks_exact(2) {
            if f[0] > 3 || f[1] as usize > lalb_proto::LEGS {
                return Err(format!("row chunk {c} has invalid flags {f:?}"));
            }
            chunk.flags.push(StepFlags {
                out_of_bounds: f[0] & 1 != 0,
                collision: f[0] & 2 != 0,
                legs_on_ground: f[1],
            });
        }
        let finite = chunk
            .values
            .iter()
            .chain(&chunk.goal_free_rewards)
            .all(|v| v.is_finite());
        if !finite {
            return Err(format!("row chunk {c} holds a non-finite value"));
        }
        chunks.push_back(Arc::new(chunk));
    }
    Ok(Rows {
        chunks,
        first: h.rows_first,
        end: h.rows_end,
    })
}

fn write_f32s(w: &mut dyn Write, values: &[f32]) -> io::Result<()> {
    write_words(w, values, f32::to_le_bytes)
}

fn write_u32s(w: &mut dyn Write, values: &[u32]) -> io::Result<()> {
    write_words(w, values, u32::to_le_bytes)
}

/// Writes 4-byte values little-endian through a block buffer.
fn write_words<T: Copy>(
    w: &mut dyn Write,
    values: &[T],
    le_bytes: impl Fn(T) -> [u8; 4],
) -> io::Result<()> {
    let mut buf = [0u8; 4096];
    for block in values.chunks(buf.len() / 4) {
        for (b, &v) in buf.chunks_exact_mut(4).zip(block) {
            b.copy_from_slice(&le_bytes(v));
        }
        w.write_all(&buf[..block.len() * 4])?;
    }
    Ok(())
}

struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if self.bytes.len() < n {
            return Err(format!("{n} bytes wanted, {} left", self.bytes.len()));
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Ok(head)
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }

    fn f32s(&mut self, n: usize) -> Result<impl Iterator<Item = f32> + 'a, String> {
        Ok(self
            .take(n * 4)?
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))))
    }

    fn u32s(&mut self, n: usize) -> Result<impl Iterator<Item = u32> + 'a, String> {
        Ok(self
            .take(n * 4)?
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))))
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::synthetic;

    /// A fresh scratch directory and an empty small buffer.
    fn scratch(name: &str) -> (PathBuf, ReplayConfig, RewardParams, ReplayBuffer) {
        let dir = std::env::temp_dir().join(format!("lalb-snapshot-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config = ReplayConfig {
            capacity: 5_000,
            warmup_episodes: 1,
            ..Default::default()
        };
        let reward = RewardParams::default();
        let b = ReplayBuffer::new(config, reward).unwrap();
        (dir, config, reward, b)
    }

    #[test]
    fn the_delivery_log_survives_a_snapshot_and_older_files_read_with_none() {
        let (dir, config, reward, mut b) = scratch("log");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut episodes = Vec::new();
        for (id, incarnation) in [(0, 11), (1, 11), (0, 12)] {
            let mut e = synthetic::episode(&mut rng, id, 30);
            e.incarnation = incarnation;
            b.ingest(&e).unwrap();
            episodes.push(e);
        }
        let mut unseen = synthetic::episode(&mut rng, 1, 30);
        unseen.incarnation = 12;
        for (version, remembered) in [(SNAPSHOT_VERSION, true), (2, false)] {
            let path = dir.join(format!("v{version}.snapshot"));
            b.snapshot().write_as(&path, version).unwrap();
            let r = ReplayBuffer::restore(&path, config, reward, None).unwrap();
            for e in &episodes {
                assert_eq!(r.is_repeat(e), remembered, "version {version}");
            }
            assert!(!r.is_repeat(&unseen));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_simulator_settings_are_checked_where_known_and_version_1_files_still_read() {
        let (dir, config, reward, mut b) = scratch("sim");
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for id in 0..4 {
            b.ingest(&synthetic::episode(&mut rng, id, 60)).unwrap();
        }
        let contents: Vec<_> = b.transitions().collect();
        let restored = |path: &Path, digest| {
            ReplayBuffer::restore(path, config, reward, digest)
                .map(|r| r.transitions().collect::<Vec<_>>())
        };

        // Labelled: restored under the same settings or where the caller knows none; refused,
        // naming both fingerprints, under others, and the file is left as it was.
        let labelled = dir.join("labelled.snapshot");
        b.snapshot()
            .with_sim_digest("f690cf607740f321")
            .write(&labelled)
            .unwrap();
        assert!(restored(&labelled, Some("f690cf607740f321")).unwrap() == contents);
        assert!(restored(&labelled, None).unwrap() == contents);
        let bytes = std::fs::read(&labelled).unwrap();
        let err = restored(&labelled, Some("bc11edb208a241f1")).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, SnapshotError::Mismatch { .. })
                && text.contains("simulator settings")
                && text.contains("f690cf607740f321")
                && text.contains("bc11edb208a241f1"),
            "{text}"
        );
        assert_eq!(std::fs::read(&labelled).unwrap(), bytes);

        // Unlabelled (version 2 without a fingerprint, or a version 1 file, which had none):
        // nothing to check, the contents the same.
        for (name, version) in [("unlabelled.snapshot", 2), ("v1.snapshot", 1)] {
            let path = dir.join(name);
            b.snapshot().write_as(&path, version).unwrap();
            assert_eq!(
                envelope::version_of(&std::fs::read(&path).unwrap()),
                Some(version)
            );
            assert!(restored(&path, Some("bc11edb208a241f1")).unwrap() == contents);
            let (_, label) =
                ReplayBuffer::restore_labelled(&path, config, reward, Some("bc11edb208a241f1"))
                    .unwrap();
            assert_eq!(label, None, "{name}");
        }

        // A crafted fingerprint length (2^40 bytes) behind a valid checksum is refused as
        // malformed, not allocated; so is one over the length limit.
        let good = std::fs::read(&labelled).unwrap();
        let payload = &good[12..good.len() - 12];
        let header_len = u64::from_le_bytes(payload[..8].try_into().unwrap()) as usize;
        let rest = &payload[8 + header_len..];
        let header =
            bincode::serde::encode_to_vec(&b.snapshot().header, bincode::config::standard())
                .unwrap();
        let mut huge = header.clone();
        huge.extend([1, 253]);
        huge.extend((1u64 << 40).to_le_bytes());
        let mut long = header;
        long.extend([1, 251]);
        long.extend(300u16.to_le_bytes());
        long.extend([b'f'; 300]);
        // An empty delivery log (version 3).
        long.push(0);
        for (name, header, says) in [("huge", huge, "header"), ("long", long, "300 bytes")] {
            let path = dir.join(name);
            envelope::write_atomic(&path, KIND, |w| {
                w.write_all(&(header.len() as u64).to_le_bytes())?;
                w.write_all(&header)?;
                w.write_all(rest)
            })
            .unwrap();
            let err = restored(&path, None).unwrap_err();
            assert!(
                matches!(err, SnapshotError::Malformed { .. }) && err.to_string().contains(says),
                "{name}: {err}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
