//! Storage: each episode's observations once, and a ring of transitions that refer to them.
//!
//! A *row* is one observation of an episode with the action taken from it, its goal-free reward
//! and its flags; an episode of T steps appends T + 1 rows. A *transition* is a row reference
//! (its next observation is the next row), a goal, the reward and mask for that goal, and its
//! kind. Relabelling therefore costs 17 bytes per transition instead of two copies of a
//! 49-float observation.
//!
//! Both stores are chunked behind `Arc`s so a snapshot freezes them by cloning pointers; a chunk
//! is copied only when it is written while a snapshot still holds it (copy on write).
//!
//! Row references in the transition ring never decrease from the oldest transition to the
//! newest (episodes are stored in order, and an episode's transitions in step order), so rows
//! older than the oldest transition's are freed from the front.

use std::collections::VecDeque;
use std::sync::Arc;

use lalb_proto::layout::{S5, body_position};
use lalb_proto::{ACTION_DIM, GOAL_DIM, Goal, OBS_DIM, Obs, StepFlags};
use serde::{Deserialize, Serialize};

/// Rows per row chunk (about 1 MB).
pub(crate) const ROW_CHUNK: usize = 4096;
/// Transition slots per slot chunk (about 1.1 MB).
pub(crate) const SLOT_CHUNK: usize = 1 << 16;

/// Bytes one row takes: observation, action, goal-free reward, flags.
pub const ROW_BYTES: usize = 4 * (OBS_DIM + ACTION_DIM + 1) + std::mem::size_of::<StepFlags>();
/// Bytes one transition slot takes: row reference, goal, reward, mask and kind.
pub const SLOT_BYTES: usize = 4 + 4 * GOAL_DIM + 4 + 1;

/// What made a stored transition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TransitionKind {
    /// The transition as the actor ran it, with the episode's goal.
    Original,
    /// Relabelled with a body position the episode reached later (HER "future").
    LookAhead,
    /// Relabelled with the goal of a stored transition whose body position was similar.
    LookBack,
}

impl TransitionKind {
    pub const ALL: [Self; 3] = [Self::Original, Self::LookAhead, Self::LookBack];

    pub fn name(self) -> &'static str {
        match self {
            Self::Original => "original",
            Self::LookAhead => "look_ahead",
            Self::LookBack => "look_back",
        }
    }

    fn bits(self) -> u8 {
        match self {
            Self::Original => 0,
            Self::LookAhead => 1,
            Self::LookBack => 2,
        }
    }

    fn from_bits(b: u8) -> Option<Self> {
        match b {
            0 => Some(Self::Original),
            1 => Some(Self::LookAhead),
            2 => Some(Self::LookBack),
            _ => None,
        }
    }
}

/// Packs a mask (0 or 1), a kind and whether the action is a demonstration's into one byte:
/// bit 0 the mask, bits 1–2 the kind, bit 3 the demonstration.
#[inline]
pub(crate) fn pack_meta(mask: f32, kind: TransitionKind, demo: bool) -> u8 {
    u8::from(mask != 0.0) | (kind.bits() << 1) | (u8::from(demo) << 3)
}

#[inline]
pub(crate) fn meta_demo(meta: u8) -> f32 {
    f32::from((meta >> 3) & 1)
}

#[inline]
pub(crate) fn meta_mask(meta: u8) -> f32 {
    f32::from(meta & 1)
}

#[inline]
pub(crate) fn meta_kind(meta: u8) -> Option<TransitionKind> {
    if meta >> 4 != 0 {
        return None;
    }
    TransitionKind::from_bits((meta >> 1) & 3)
}

/// Asks the CPU to bring the cache line holding `address` in, without waiting for it. Reads of
/// a store larger than the cache are cache misses; prefetching many first makes them overlap.
#[inline(always)]
fn prefetch_address(address: *const u8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint: it never faults, reads nothing into the program and
    // changes no state it sees, whatever the address.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(address.cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = address;
}

/// Prefetches the cache line `value` starts in.
#[inline(always)]
fn prefetch<T>(value: &T) {
    prefetch_address(std::ptr::from_ref(value).cast());
}

/// Prefetches every cache line of `values`: one prefetch per 64 bytes reaches each line the
/// slice covers, whatever its start, and the last value the final one.
#[inline(always)]
fn prefetch_all(values: &[f32]) {
    for v in values.iter().step_by(16).chain(values.last()) {
        prefetch(v);
    }
}

/// Floats one row keeps side by side: its observation, then the action taken from it.
pub(crate) const ROW_FLOATS: usize = OBS_DIM + ACTION_DIM;

/// A chunk of rows. Each row's observation and action are side by side, and the next row's
/// observation follows: what a sampled transition reads is one run of memory.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct RowChunk {
    /// `ROW_FLOATS` per row: observation, action.
    pub values: Vec<f32>,
    pub goal_free_rewards: Vec<f32>,
    pub flags: Vec<StepFlags>,
}

/// A copy made for copy-on-write keeps a whole chunk's room, so appending to it never
/// reallocates.
impl Clone for RowChunk {
    fn clone(&self) -> Self {
        let mut c = Self::new();
        c.values.extend_from_slice(&self.values);
        c.goal_free_rewards
            .extend_from_slice(&self.goal_free_rewards);
        c.flags.extend_from_slice(&self.flags);
        c
    }
}

impl RowChunk {
    pub(crate) fn new() -> Self {
        Self {
            values: Vec::with_capacity(ROW_CHUNK * ROW_FLOATS),
            goal_free_rewards: Vec::with_capacity(ROW_CHUNK),
            flags: Vec::with_capacity(ROW_CHUNK),
        }
    }

    pub fn len(&self) -> usize {
        self.goal_free_rewards.len()
    }

    /// Row `i`'s observation.
    pub fn obs(&self, i: usize) -> &Obs {
        self.values[i * ROW_FLOATS..i * ROW_FLOATS + OBS_DIM]
            .try_into()
            .expect("OBS_DIM floats")
    }

    /// Row `i`'s action.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.values[i * ROW_FLOATS + OBS_DIM..(i + 1) * ROW_FLOATS]
    }

    fn bytes(&self) -> usize {
        4 * (self.values.capacity() + self.goal_free_rewards.capacity())
            + self.flags.capacity() * std::mem::size_of::<StepFlags>()
    }
}

/// The rows of the episodes still referred to, oldest first.
#[derive(Clone, Debug, Default)]
pub(crate) struct Rows {
    /// Chunk `i` holds rows `first + i * ROW_CHUNK ..`; `first` is a multiple of `ROW_CHUNK`.
    pub chunks: VecDeque<Arc<RowChunk>>,
    pub first: u64,
    /// Sequence number of the next row appended.
    pub end: u64,
}

impl Rows {
    #[inline]
    fn locate(&self, seq: u64) -> (usize, usize) {
        debug_assert!(seq >= self.first && seq < self.end, "row {seq} is not live");
        let rel = (seq - self.first) as usize;
        (rel / ROW_CHUNK, rel % ROW_CHUNK)
    }

    #[inline]
    pub fn obs(&self, seq: u64) -> &Obs {
        let (c, i) = self.locate(seq);
        self.chunks[c].obs(i)
    }

    #[inline]
    pub fn action(&self, seq: u64) -> &[f32] {
        let (c, i) = self.locate(seq);
        self.chunks[c].action(i)
    }

    #[inline]
    pub fn goal_free_reward(&self, seq: u64) -> f32 {
        let (c, i) = self.locate(seq);
        self.chunks[c].goal_free_rewards[i]
    }

    #[inline]
    pub fn flags(&self, seq: u64) -> StepFlags {
        let (c, i) = self.locate(seq);
        self.chunks[c].flags[i]
    }

    #[inline]
    pub fn position(&self, seq: u64) -> [f32; 3] {
        body_position(self.obs(seq))
    }

    /// Prefetches what a minibatch copies for row `seq`: its observation and action and the
    /// next row's observation.
    #[inline]
    pub fn prefetch_transition(&self, seq: u64) {
        let (c, i) = self.locate(seq);
        let chunk = &self.chunks[c];
        let start = i * ROW_FLOATS;
        if i + 1 < chunk.len() {
            prefetch_all(&chunk.values[start..start + ROW_FLOATS + OBS_DIM]);
        } else {
            prefetch_all(&chunk.values[start..start + ROW_FLOATS]);
            prefetch_all(self.obs(seq + 1));
        }
    }

    /// Prefetches the body position of row `seq`.
    #[inline]
    pub fn prefetch_position(&self, seq: u64) {
        prefetch(&self.obs(seq)[S5.start]);
    }

    /// Appends one row; returns its sequence number.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        goal_free_reward: f32,
        flags: StepFlags,
    ) -> u64 {
        if self.chunks.back().is_none_or(|c| c.len() == ROW_CHUNK) {
            self.chunks.push_back(Arc::new(RowChunk::new()));
        }
        let chunk = Arc::make_mut(self.chunks.back_mut().expect("a chunk was just ensured"));
        chunk.values.extend_from_slice(obs);
        chunk.values.extend_from_slice(action);
        chunk.goal_free_rewards.push(goal_free_reward);
        chunk.flags.push(flags);
        self.end += 1;
        self.end - 1
    }

    /// Frees every chunk whose rows are all older than `oldest_live`.
    pub fn free_before(&mut self, oldest_live: u64) {
        while self.chunks.len() > 1 && self.first + ROW_CHUNK as u64 <= oldest_live {
            self.chunks.pop_front();
            self.first += ROW_CHUNK as u64;
        }
    }

    pub fn live(&self) -> u64 {
        self.end - self.first
    }

    pub fn bytes(&self) -> usize {
        self.chunks.iter().map(|c| c.bytes()).sum::<usize>()
            + self.chunks.capacity() * std::mem::size_of::<Arc<RowChunk>>()
    }

    /// The 32-bit reference a transition stores for row `seq`.
    #[inline]
    pub fn reference(seq: u64) -> u32 {
        seq as u32
    }

    /// The row a 32-bit reference denotes: the live row with those low bits. Live rows span
    /// fewer than 2^32 sequence numbers (capacity ≤ 2^30), so the answer is unique.
    #[inline]
    pub fn resolve(&self, reference: u32) -> u64 {
        self.first + u64::from(reference.wrapping_sub(self.first as u32))
    }
}

/// One chunk of the ring: its transitions side by side, so that sampling one reads one or two
/// cache lines.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct SlotChunk {
    pub slots: Vec<Slot>,
}

/// A copy made for copy-on-write keeps the chunk's room (see `RowChunk`).
impl Clone for SlotChunk {
    fn clone(&self) -> Self {
        let mut c = Self::new(self.slots.capacity().max(self.slots.len()));
        c.slots.extend_from_slice(&self.slots);
        c
    }
}

impl SlotChunk {
    pub(crate) fn new(len: usize) -> Self {
        Self {
            slots: Vec::with_capacity(len),
        }
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    fn bytes(&self) -> usize {
        self.slots.capacity() * std::mem::size_of::<Slot>()
    }
}

/// One transition as stored: packed, `SLOT_BYTES` bytes, no padding.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, packed)]
pub(crate) struct Slot {
    pub row: u32,
    pub goal: Goal,
    pub reward: f32,
    pub meta: u8,
}

const _: () = assert!(std::mem::size_of::<Slot>() == SLOT_BYTES);

/// The fixed-capacity ring of transitions.
#[derive(Clone, Debug)]
pub(crate) struct Slots {
    pub capacity: usize,
    pub chunks: Vec<Arc<SlotChunk>>,
    /// Transitions stored (≤ capacity).
    pub len: usize,
    /// The slot the next transition goes to; when full, also the oldest transition.
    pub next: usize,
}

impl Slots {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            chunks: Vec::new(),
            len: 0,
            next: 0,
        }
    }

    #[inline]
    pub fn get(&self, slot: usize) -> Slot {
        self.chunks[slot / SLOT_CHUNK].slots[slot % SLOT_CHUNK]
    }

    /// Prefetches one transition: the line it starts in and the one it ends in, where it
    /// straddles two.
    #[inline]
    pub fn prefetch(&self, slot: usize) {
        let start = std::ptr::from_ref(&self.chunks[slot / SLOT_CHUNK].slots[slot % SLOT_CHUNK]);
        prefetch_address(start.cast());
        prefetch_address(start.cast::<u8>().wrapping_add(SLOT_BYTES - 1));
    }

    #[inline]
    pub fn row(&self, slot: usize) -> u32 {
        self.get(slot).row
    }

    #[inline]
    pub fn goal(&self, slot: usize) -> Goal {
        self.get(slot).goal
    }

    /// Stores transitions from `next` on, overwriting the oldest when full. One copy-on-write
    /// check per chunk written, not per transition.
    pub fn extend(&mut self, items: &[Slot]) {
        let mut items = items;
        while !items.is_empty() {
            let slot = self.next;
            let (c, i) = (slot / SLOT_CHUNK, slot % SLOT_CHUNK);
            let chunk_len = SLOT_CHUNK.min(self.capacity - c * SLOT_CHUNK);
            if c == self.chunks.len() {
                self.chunks.push(Arc::new(SlotChunk::new(chunk_len)));
            }
            let n = items.len().min(chunk_len - i);
            let (now, later) = items.split_at(n);
            let chunk = Arc::make_mut(&mut self.chunks[c]);
            // Overwrite what is stored from `i`, append the rest.
            let overwrite = n.min(chunk.len().saturating_sub(i));
            chunk.slots[i..i + overwrite].copy_from_slice(&now[..overwrite]);
            chunk.slots.extend_from_slice(&now[overwrite..]);
            self.len = (self.len + n).min(self.capacity);
            self.next = (slot + n) % self.capacity;
            items = later;
        }
    }

    /// Stores one transition; returns its slot.
    #[cfg(test)]
    pub fn push(&mut self, s: Slot) -> usize {
        let slot = self.next;
        self.extend(&[s]);
        slot
    }

    /// The oldest transition's slot, if any.
    pub fn oldest(&self) -> Option<usize> {
        match self.len {
            0 => None,
            n if n == self.capacity => Some(self.next),
            _ => Some(0),
        }
    }

    /// Live slots from the oldest to the newest.
    pub fn in_age_order(&self) -> impl Iterator<Item = usize> + '_ {
        let start = self.oldest().unwrap_or(0);
        (0..self.len).map(move |i| (start + i) % self.capacity)
    }

    pub fn bytes(&self) -> usize {
        self.chunks.iter().map(|c| c.bytes()).sum::<usize>()
            + self.chunks.capacity() * std::mem::size_of::<Arc<SlotChunk>>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meta_round_trips() {
        for kind in TransitionKind::ALL {
            for mask in [0.0, 1.0] {
                for demo in [false, true] {
                    let m = pack_meta(mask, kind, demo);
                    assert_eq!((meta_mask(m), meta_kind(m)), (mask, Some(kind)));
                    assert_eq!(meta_demo(m), f32::from(u8::from(demo)));
                }
            }
        }
        assert_eq!(meta_kind(3 << 1), None);
        assert_eq!(meta_kind(0x10), None);
    }

    #[test]
    fn references_resolve_across_the_32_bit_wrap() {
        let rows = Rows {
            chunks: VecDeque::new(),
            first: (1u64 << 32) - ROW_CHUNK as u64,
            end: (1u64 << 32) + 10,
        };
        for seq in [rows.first, rows.first + 5, 1 << 32, (1 << 32) + 9] {
            assert_eq!(rows.resolve(Rows::reference(seq)), seq);
        }
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut s = Slots::new(3);
        let slot = |row| Slot {
            row,
            goal: [0.0; 2],
            reward: 0.0,
            meta: 0,
        };
        for r in 0..5 {
            s.push(slot(r));
        }
        assert_eq!((s.len, s.next, s.oldest()), (3, 2, Some(2)));
        let rows: Vec<u32> = s.in_age_order().map(|i| s.row(i)).collect();
        assert_eq!(rows, [2, 3, 4]);
    }
}
