//! The replay buffer: episode ingestion with look-ahead and look-back relabelling (Algorithm 1,
//! lines 18–41), uniform minibatch sampling, counters and invariant checks.

use lalb_proto::layout::{body_position, set_goal};
use lalb_proto::reward::RewardParamsError;
use lalb_proto::{
    ACTION_DIM, Batch, Episode, EpisodeError, Goal, Obs, RewardParams, StepFlags, goal_reward,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, LookBackMode, ReplayConfig};
use crate::delivered::DeliveryLog;
use crate::index::SpatialIndex;
use crate::limiter::{RateLimiter, Wait};
use crate::store::{Rows, Slot, Slots, TransitionKind, meta_demo, meta_kind, meta_mask, pack_meta};

/// Counters over the buffer's life; kept in snapshots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayCounters {
    /// Episodes stored.
    pub episodes: u64,
    /// Env steps stored (the original transitions).
    pub env_steps: u64,
    /// Episodes refused as invalid.
    pub episodes_rejected: u64,
    /// Transitions stored, by kind.
    pub original: u64,
    pub look_ahead: u64,
    pub look_back: u64,
    /// Transitions overwritten by newer ones.
    pub overwritten: u64,
    /// Env steps for which look-back was tried.
    pub look_back_steps: u64,
    /// Look-back cost: stored transitions probed (`sampled`) or index entries examined
    /// (`indexed`).
    pub look_back_examined: u64,
    /// Transitions sampled into minibatches.
    pub sampled: u64,
    /// Sample requests the rate limiter turned away.
    pub sample_waits: u64,
}

impl ReplayCounters {
    /// Look-back relabels per env step tried: the look-back hit rate.
    pub fn look_back_hit_rate(&self) -> f64 {
        if self.look_back_steps == 0 {
            0.0
        } else {
            self.look_back as f64 / self.look_back_steps as f64
        }
    }

    pub fn stored(&self, kind: TransitionKind) -> u64 {
        match kind {
            TransitionKind::Original => self.original,
            TransitionKind::LookAhead => self.look_ahead,
            TransitionKind::LookBack => self.look_back,
        }
    }

    fn add_stored(&mut self, kind: TransitionKind) {
        match kind {
            TransitionKind::Original => self.original += 1,
            TransitionKind::LookAhead => self.look_ahead += 1,
            TransitionKind::LookBack => self.look_back += 1,
        }
    }
}

/// What storing one episode did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IngestReport {
    pub env_steps: u64,
    pub original: u64,
    pub look_ahead: u64,
    pub look_back: u64,
    /// Env steps for which look-back was tried (0 during the warm-up).
    pub look_back_steps: u64,
    pub look_back_examined: u64,
    pub overwritten: u64,
}

/// An episode the buffer refused; nothing of it was stored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("episode {episode_id} of actor {actor_id} refused: {reason}")]
pub struct IngestError {
    pub actor_id: u32,
    pub episode_id: u64,
    pub reason: EpisodeError,
}

/// Why no minibatch was sampled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("the replay buffer is empty")]
    Empty,
    #[error("minibatch size {0} must be in [1, {max}]", max = lalb_proto::batch::MAX_BATCH_TRANSITIONS)]
    Size(usize),
    #[error("sample must wait: {0}")]
    Wait(#[from] Wait),
}

/// A buffer that cannot be made from its settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Reward(#[from] RewardParamsError),
}

/// One stored transition as the buffer holds it: the observations are the rows as the actor
/// sent them (s2 made for the episode's goal); `relabel` with `goal` gives the trained ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredTransition {
    pub kind: TransitionKind,
    /// Sequence number of the row of `obs` (one per observation ever stored).
    pub row: u64,
    pub goal: Goal,
    pub reward: f32,
    pub mask: f32,
    pub obs: Obs,
    pub next_obs: Obs,
    pub action: [f32; ACTION_DIM],
    pub goal_free_reward: f32,
    pub flags: StepFlags,
}

struct Planned {
    step: u32,
    kind: TransitionKind,
    goal: Goal,
}

/// The state of a ChaCha stream, enough to continue it exactly.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    pub fn rng(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

/// Appends `obs` made for `goal` (s2 rewritten, as `relabel` does) to `out`.
#[inline]
fn push_with_goal(out: &mut Vec<f32>, obs: &Obs, goal: Goal) {
    let start = out.len();
    out.extend_from_slice(obs);
    let made: &mut Obs = (&mut out[start..]).try_into().expect("OBS_DIM floats");
    set_goal(made, goal);
}

/// Stream ids: ingestion and sampling draw from separate streams, so a minibatch drawn between
/// two episodes does not change how the second is relabelled.
const INGEST_STREAM: u64 = 1;
const SAMPLE_STREAM: u64 = 2;

pub struct ReplayBuffer {
    pub(crate) config: ReplayConfig,
    pub(crate) reward: RewardParams,
    pub(crate) rows: Rows,
    pub(crate) slots: Slots,
    pub(crate) index: Option<SpatialIndex>,
    pub(crate) limiter: RateLimiter,
    pub(crate) counters: ReplayCounters,
    pub(crate) ingest_rng: ChaCha8Rng,
    pub(crate) sample_rng: ChaCha8Rng,
    /// The newest episode stored per actor process: what a repeated delivery is told by.
    pub(crate) delivered: DeliveryLog,
    plan: Vec<Planned>,
    chosen: Vec<u32>,
    group: Vec<Slot>,
    /// Scratch of the sampled look-back: the slots probed and their rows.
    probes: Vec<u32>,
    probe_rows: Vec<u64>,
    /// Scratch of sampling: the slots of a minibatch and their transitions.
    picks: Vec<u32>,
    picked: Vec<Slot>,
}

impl ReplayBuffer {
    /// An empty buffer. `reward` must be the actors' reward parameters: relabelled rewards are
    /// computed with them.
    pub fn new(config: ReplayConfig, reward: RewardParams) -> Result<Self, SetupError> {
        config.validate()?;
        reward.validate()?;
        let stream = |s| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(s);
            rng
        };
        let mut buffer = Self::assemble(
            config,
            reward,
            Rows::default(),
            Slots::new(config.capacity),
            RateLimiter::new(
                config.rate_limiter.limits(config.pace),
                config.warmup_episodes,
            ),
            ReplayCounters::default(),
            stream(INGEST_STREAM),
            stream(SAMPLE_STREAM),
        );
        buffer.build_index();
        Ok(buffer)
    }

    /// Puts a buffer together from its stored parts, with no look-back index yet.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        config: ReplayConfig,
        reward: RewardParams,
        rows: Rows,
        slots: Slots,
        limiter: RateLimiter,
        counters: ReplayCounters,
        ingest_rng: ChaCha8Rng,
        sample_rng: ChaCha8Rng,
    ) -> Self {
        Self {
            config,
            reward,
            rows,
            slots,
            index: None,
            limiter,
            counters,
            ingest_rng,
            sample_rng,
            delivered: DeliveryLog::default(),
            plan: Vec::new(),
            chosen: Vec::new(),
            group: Vec::new(),
            probes: Vec::new(),
            probe_rows: Vec::new(),
            picks: Vec::new(),
            picked: Vec::new(),
        }
    }

    /// Builds the look-back index over the stored transitions, in `indexed` mode.
    pub(crate) fn build_index(&mut self) {
        if self.config.look_back == LookBackMode::Indexed {
            let mut index = SpatialIndex::new(self.config.similarity_m);
            for slot in self.slots.in_age_order() {
                index.insert(slot, self.slot_position(slot));
            }
            self.index = Some(index);
        }
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.config
    }

    pub fn reward_params(&self) -> &RewardParams {
        &self.reward
    }

    pub fn counters(&self) -> &ReplayCounters {
        &self.counters
    }

    pub fn limiter(&self) -> &RateLimiter {
        &self.limiter
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.slots.len
    }

    pub fn is_empty(&self) -> bool {
        self.slots.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.slots.capacity
    }

    /// Observation rows held (T + 1 per episode still referred to).
    pub fn rows(&self) -> u64 {
        self.rows.live()
    }

    /// The row sequence number the next stored observation gets (rows are numbered from 0 in
    /// the order they were stored, T + 1 per episode).
    pub fn next_row(&self) -> u64 {
        self.rows.end
    }

    /// Heap bytes the buffer holds: rows, transition slots and the look-back index.
    pub fn memory_bytes(&self) -> usize {
        self.rows.bytes() + self.slots.bytes() + self.index.as_ref().map_or(0, |i| i.bytes())
    }

    #[inline]
    fn slot_position(&self, slot: usize) -> [f32; 3] {
        self.rows.position(self.rows.resolve(self.slots.row(slot)))
    }

    /// Stores an episode: its original transitions, then (after the warm-up) the look-ahead
    /// and look-back relabels of every step. Look-back draws on the transitions stored before
    /// this episode, never on the episode's own. An invalid episode is refused and counted;
    /// the buffer is then unchanged.
    pub fn ingest(&mut self, episode: &Episode) -> Result<IngestReport, IngestError> {
        if let Err(reason) = episode
            .validate()
            .and_then(|()| episode.check_rewards(&self.reward))
        {
            self.counters.episodes_rejected += 1;
            return Err(IngestError {
                actor_id: episode.actor_id,
                episode_id: episode.episode_id,
                reason,
            });
        }
        let steps = episode.steps();
        let relabelling = self.counters.episodes >= self.config.warmup_episodes;
        let mut report = IngestReport {
            env_steps: steps as u64,
            ..Default::default()
        };
        self.plan.clear();
        for t in 0..steps {
            self.plan.push(Planned {
                step: t as u32,
                kind: TransitionKind::Original,
                goal: episode.goal,
            });
            if relabelling {
                self.plan_look_ahead(episode, t);
                self.plan_look_back(episode, t, &mut report);
            }
        }

        let first_row = self.rows.end;
        let no_action = [0.0; ACTION_DIM];
        for t in 0..=steps {
            let (action, goal_free, flags) = if t < steps {
                (
                    &episode.action(t)[..],
                    episode.goal_free_rewards[t],
                    episode.flags[t],
                )
            } else {
                (&no_action[..], 0.0, StepFlags::default())
            };
            self.rows.push(episode.obs(t), action, goal_free, flags);
        }

        let plan = std::mem::take(&mut self.plan);
        // A step's transitions go in together: one cell lookup for the look-back index, the
        // slots they overwrite removed from it first. Groups are cut at the capacity so a
        // group never overwrites its own transitions.
        let mut rest = &plan[..];
        while let Some(first) = rest.first() {
            let t = first.step as usize;
            let same_step = rest.iter().take_while(|p| p.step == first.step).count();
            let n = same_step.min(self.slots.capacity);
            let (group, tail) = rest.split_at(n);
            rest = tail;
            let overwritten = (self.slots.len + n).saturating_sub(self.slots.capacity);
            if overwritten > 0 {
                if let Some(index) = &mut self.index {
                    // The first `n - overwritten` pushes fill free slots, the rest overwrite.
                    let (slots, rows) = (&self.slots, &self.rows);
                    let start = slots.next + (n - overwritten);
                    index.remove_all((0..overwritten).map(|i| {
                        let slot = (start + i) % slots.capacity;
                        (slot, rows.position(rows.resolve(slots.row(slot))))
                    }));
                }
                report.overwritten += overwritten as u64;
            }
            let first_slot = self.slots.next;
            let row = Rows::reference(first_row + t as u64);
            self.group.clear();
            for p in group {
                let r = goal_reward(
                    &self.reward,
                    episode.obs(t),
                    episode.obs(t + 1),
                    episode.goal_free_rewards[t],
                    episode.flags[t],
                    p.goal,
                );
                self.group.push(Slot {
                    row,
                    goal: p.goal,
                    reward: r.reward,
                    meta: pack_meta(r.mask, p.kind, episode.demonstrated(t)),
                });
                match p.kind {
                    TransitionKind::Original => report.original += 1,
                    TransitionKind::LookAhead => report.look_ahead += 1,
                    TransitionKind::LookBack => report.look_back += 1,
                }
                self.counters.add_stored(p.kind);
            }
            self.slots.extend(&self.group);
            if let Some(index) = &mut self.index {
                let capacity = self.slots.capacity;
                index.insert_all(
                    (0..n).map(|i| (first_slot + i) % capacity),
                    body_position(episode.obs(t)),
                );
            }
        }
        self.plan = plan;
        if let Some(oldest) = self.slots.oldest() {
            let oldest_row = self.rows.resolve(self.slots.row(oldest));
            self.rows.free_before(oldest_row);
        }

        let c = &mut self.counters;
        c.episodes += 1;
        c.env_steps += report.env_steps;
        c.overwritten += report.overwritten;
        c.look_back_steps += report.look_back_steps;
        c.look_back_examined += report.look_back_examined;
        self.limiter.inserted(report.env_steps);
        self.delivered.record(episode, c.episodes);
        Ok(report)
    }

    /// Whether `episode` was stored already: the same actor process's episode of this id or a
    /// later one is in the delivery log (`delivered`). The replay service refuses a repeat
    /// before [`ingest`](Self::ingest), which does not check it.
    pub fn is_repeat(&self, episode: &Episode) -> bool {
        self.delivered.is_repeat(episode)
    }

    /// Look-ahead: k' = min(k, T − t) distinct j in (t, T]; the goal is the body position (x, y)
    /// of observation j.
    fn plan_look_ahead(&mut self, episode: &Episode, t: usize) {
        let steps = episode.steps();
        let future = steps - t;
        let k = self.config.look_ahead_goals.min(future);
        self.chosen.clear();
        if k == future {
            self.chosen.extend((0..future).map(|i| i as u32));
        } else {
            // Floyd's algorithm: k distinct offsets in [0, future).
            for j in future - k..future {
                let r = self.ingest_rng.random_range(0..=j) as u32;
                let pick = if self.chosen.contains(&r) {
                    j as u32
                } else {
                    r
                };
                self.chosen.push(pick);
            }
        }
        for &offset in &self.chosen {
            let [x, y, _] = body_position(episode.obs(t + 1 + offset as usize));
            self.plan.push(Planned {
                step: t as u32,
                kind: TransitionKind::LookAhead,
                goal: [x, y],
            });
        }
    }

    /// Look-back: goals of stored transitions whose body position (3-D) is within tau of
    /// step t's, at most `look_back_goals`.
    fn plan_look_back(&mut self, episode: &Episode, t: usize, report: &mut IngestReport) {
        let k = self.config.look_back_goals;
        let p = body_position(episode.obs(t));
        self.chosen.clear();
        if k == 0 {
            return;
        }
        match self.config.look_back {
            LookBackMode::Off => return,
            LookBackMode::Sampled => {
                // Algorithm 1, line 26: only once the buffer holds more than k_h transitions.
                let len = self.slots.len;
                let probes = self.config.look_back_probes;
                if len <= probes {
                    return;
                }
                let tau2 = self.config.similarity_m * self.config.similarity_m;
                // Every probe is drawn first and prefetched, then its row reference read and
                // the row's position prefetched, then compared: at capacity each probe is two
                // dependent cache misses, and these passes make the probes' misses overlap.
                let drawn_from = self.ingest_rng.get_word_pos();
                self.probes.clear();
                for _ in 0..probes {
                    let slot = self.ingest_rng.random_range(0..len);
                    self.slots.prefetch(slot);
                    self.probes.push(slot as u32);
                }
                let (slots, rows) = (&self.slots, &self.rows);
                self.probe_rows.clear();
                self.probe_rows.extend(self.probes.iter().map(|&slot| {
                    let row = rows.resolve(slots.row(slot as usize));
                    rows.prefetch_position(row);
                    row
                }));
                for (i, (&slot, &row)) in self.probes.iter().zip(&self.probe_rows).enumerate() {
                    let q = rows.position(row);
                    report.look_back_examined += 1;
                    let (dx, dy, dz) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
                    if dx * dx + dy * dy + dz * dz <= tau2 && !self.chosen.contains(&slot) {
                        self.chosen.push(slot);
                        if self.chosen.len() == k {
                            // The search stops here: the generator is left where the probes
                            // drawn so far leave it, not after all k_h.
                            self.ingest_rng.set_word_pos(drawn_from);
                            for _ in 0..=i {
                                let _ = self.ingest_rng.random_range(0..len);
                            }
                            break;
                        }
                    }
                }
            }
            LookBackMode::Indexed => {
                if self.slots.len == 0 {
                    return;
                }
                let index = self.index.as_ref().expect("indexed mode has an index");
                report.look_back_examined +=
                    index.query(p, k, &mut self.ingest_rng, &mut self.chosen) as u64;
            }
        }
        report.look_back_steps += 1;
        for &slot in &self.chosen {
            self.plan.push(Planned {
                step: t as u32,
                kind: TransitionKind::LookBack,
                goal: self.slots.goal(slot as usize),
            });
        }
    }

    /// Samples `n` transitions uniformly (with replacement) into `batch`, ignoring the rate
    /// limiter (for a caller that paces itself, such as Algorithm 1's loop).
    pub fn sample_into(&mut self, n: usize, batch: &mut Batch) -> Result<(), SampleError> {
        if n == 0 || n > lalb_proto::batch::MAX_BATCH_TRANSITIONS {
            return Err(SampleError::Size(n));
        }
        let len = self.slots.len;
        if len == 0 {
            return Err(SampleError::Empty);
        }
        batch.clear();
        // Three passes, so that the reads of different transitions overlap: at capacity the
        // store is larger than the CPU's cache and each transition is about ten cache misses.
        // The slots drawn are prefetched, then read and their rows prefetched, then copied.
        self.picks.clear();
        for _ in 0..n {
            let slot = self.sample_rng.random_range(0..len);
            self.slots.prefetch(slot);
            self.picks.push(slot as u32);
        }
        self.picked.clear();
        for &slot in &self.picks {
            let s = self.slots.get(slot as usize);
            self.rows.prefetch_transition(self.rows.resolve(s.row));
            self.picked.push(s);
        }
        let rows = &self.rows;
        for s in &self.picked {
            let row = rows.resolve(s.row);
            let next = row + 1;
            debug_assert_eq!(
                goal_reward(
                    &self.reward,
                    rows.obs(row),
                    rows.obs(next),
                    rows.goal_free_reward(row),
                    rows.flags(row),
                    s.goal,
                )
                .reward
                .to_bits(),
                s.reward.to_bits()
            );
            push_with_goal(&mut batch.obs, rows.obs(row), s.goal);
            batch.actions.extend_from_slice(rows.action(row));
            batch.rewards.push(s.reward);
            push_with_goal(&mut batch.next_obs, rows.obs(next), s.goal);
            batch.masks.push(meta_mask(s.meta));
            batch.demos.push(meta_demo(s.meta));
        }
        self.counters.sampled += n as u64;
        self.limiter.sampled(n);
        Ok(())
    }

    /// Samples `n` transitions if the rate limiter allows it; otherwise says why to wait (and
    /// counts the wait), leaving `batch` untouched.
    pub fn try_sample_into(&mut self, n: usize, batch: &mut Batch) -> Result<(), SampleError> {
        if n == 0 || n > lalb_proto::batch::MAX_BATCH_TRANSITIONS {
            return Err(SampleError::Size(n));
        }
        if let Err(wait) = self.limiter.check(n) {
            self.counters.sample_waits += 1;
            return Err(SampleError::Wait(wait));
        }
        self.sample_into(n, batch)
    }

    /// Every stored transition, oldest first.
    pub fn transitions(&self) -> impl Iterator<Item = StoredTransition> + '_ {
        self.slots.in_age_order().map(|slot| self.transition(slot))
    }

    fn transition(&self, slot: usize) -> StoredTransition {
        let s = self.slots.get(slot);
        let row = self.rows.resolve(s.row);
        StoredTransition {
            kind: meta_kind(s.meta).expect("stored meta is valid"),
            row,
            goal: s.goal,
            reward: s.reward,
            mask: meta_mask(s.meta),
            obs: *self.rows.obs(row),
            next_obs: *self.rows.obs(row + 1),
            action: self.rows.action(row).try_into().expect("ACTION_DIM floats"),
            goal_free_reward: self.rows.goal_free_reward(row),
            flags: self.rows.flags(row),
        }
    }

    /// Checks every invariant of the store and the index, and that every stored reward and
    /// mask is the one recomputed for its goal; the error says which one broke. O(len): for
    /// tests and for a restored snapshot.
    pub fn verify(&self) -> Result<(), String> {
        let mut previous = None;
        for slot in self.slots.in_age_order() {
            let s = self.slots.get(slot);
            let row = self.rows.resolve(s.row);
            if row < self.rows.first || row + 1 >= self.rows.end {
                return Err(format!(
                    "slot {slot} refers to row {row}, outside the live rows [{}, {})",
                    self.rows.first, self.rows.end
                ));
            }
            if previous.is_some_and(|p| row < p) {
                return Err(format!(
                    "slot {slot}: row {row} is older than the slot before"
                ));
            }
            previous = Some(row);
            if meta_kind(s.meta).is_none() {
                return Err(format!(
                    "slot {slot}: kind bits {:#04x} are invalid",
                    s.meta
                ));
            }
            // Fields copied out: the stored slot is packed.
            let (goal, reward) = (s.goal, s.reward);
            if !goal.iter().all(|g| g.is_finite()) {
                return Err(format!("slot {slot}: non-finite goal {goal:?}"));
            }
            let r = goal_reward(
                &self.reward,
                self.rows.obs(row),
                self.rows.obs(row + 1),
                self.rows.goal_free_reward(row),
                self.rows.flags(row),
                goal,
            );
            if r.reward.to_bits() != reward.to_bits() || r.mask != meta_mask(s.meta) {
                return Err(format!(
                    "slot {slot}: reward {} and mask {} are not {} and {} recomputed for its goal",
                    reward,
                    meta_mask(s.meta),
                    r.reward,
                    r.mask
                ));
            }
            if let Some(index) = &self.index {
                let pos = self.rows.position(row);
                if !index.contains(slot, pos) {
                    return Err(format!("slot {slot} at {pos:?} is missing from the index"));
                }
            }
        }
        if let Some(index) = &self.index {
            if index.len() != self.slots.len {
                return Err(format!(
                    "index holds {} entries for {} transitions",
                    index.len(),
                    self.slots.len
                ));
            }
            for (slot, pos) in index.all() {
                let live = slot < self.slots.len;
                if !live || self.slot_position(slot) != pos {
                    return Err(format!(
                        "index entry for slot {slot} at {pos:?} is not a stored transition"
                    ));
                }
            }
        }
        Ok(())
    }
}
