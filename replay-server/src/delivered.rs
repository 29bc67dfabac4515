//! Which episodes the buffer already stored, so a repeat is refused: an actor that got no
//! answer to a delivery (the replay server went down after storing it, or the reply was lost)
//! sends it again, and it must be stored once.
//!
//! An actor delivers its episodes in order, one at a time, so the newest episode id stored per
//! actor process (actor id and incarnation, [`Episode::incarnation`]) is the whole record: an
//! id at or below it is a repeat. The log is part of the buffer's snapshot, so a restored
//! server refuses what its snapshot already holds.

use std::collections::HashMap;

use lalb_proto::Episode;

/// How many actor processes the log remembers: the least recently stored-to are forgotten
/// first. An actor process that had delivered nothing for that many others is long gone.
pub const REMEMBERED_INCARNATIONS: usize = 4096;

/// One actor process's newest stored episode, and when (the buffer's episode count then).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Delivered {
    pub actor_id: u32,
    pub incarnation: u64,
    pub episode_id: u64,
    pub stored_at: u64,
}

#[derive(Clone, Debug, Default)]
pub struct DeliveryLog {
    newest: HashMap<(u32, u64), (u64, u64)>,
}

impl DeliveryLog {
    /// The episode was stored before (or an older one of its process was stored after it).
    pub fn is_repeat(&self, e: &Episode) -> bool {
        self.newest
            .get(&(e.actor_id, e.incarnation))
            .is_some_and(|&(id, _)| e.episode_id <= id)
    }

    /// Records that `e` was stored as the buffer's `stored_at`-th episode.
    pub fn record(&mut self, e: &Episode, stored_at: u64) {
        self.newest
            .insert((e.actor_id, e.incarnation), (e.episode_id, stored_at));
        if self.newest.len() > REMEMBERED_INCARNATIONS {
            let oldest = *self
                .newest
                .iter()
                .min_by_key(|(_, (_, at))| *at)
                .map(|(k, _)| k)
                .expect("a full log");
            self.newest.remove(&oldest);
        }
    }

    /// The log as stored in a snapshot, in a fixed order.
    pub fn entries(&self) -> Vec<Delivered> {
        let mut v: Vec<Delivered> = self
            .newest
            .iter()
            .map(
                |(&(actor_id, incarnation), &(episode_id, stored_at))| Delivered {
                    actor_id,
                    incarnation,
                    episode_id,
                    stored_at,
                },
            )
            .collect();
        v.sort_by_key(|d| (d.stored_at, d.actor_id, d.incarnation));
        v
    }

    /// The log of a snapshot's entries; refuses more than it keeps, or one process twice.
    pub fn from_entries(entries: &[Delivered]) -> Result<Self, String> {
        if entries.len() > REMEMBERED_INCARNATIONS {
            return Err(format!(
                "{} actor processes in the delivery log, more than the {REMEMBERED_INCARNATIONS} kept",
                entries.len()
            ));
        }
        let mut log = Self::default();
        for d in entries {
            let old = log
                .newest
                .insert((d.actor_id, d.incarnation), (d.episode_id, d.stored_at));
            if old.is_some() {
                return Err(format!(
                    "actor {} incarnation {:016x} is in the delivery log twice",
                    d.actor_id, d.incarnation
                ));
            }
        }
        Ok(log)
    }

    pub fn len(&self) -> usize {
        self.newest.len()
    }

    pub fn is_empty(&self) -> bool {
        self.newest.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic;
    use rand::SeedableRng;

    fn episode(actor_id: u32, incarnation: u64, episode_id: u64) -> Episode {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut e = synthetic::episode(&mut rng, episode_id, 5);
        (e.actor_id, e.incarnation) = (actor_id, incarnation);
        e
    }

    #[test]
    fn an_episode_at_or_below_its_process_newest_stored_id_is_a_repeat() {
        let mut log = DeliveryLog::default();
        assert!(!log.is_repeat(&episode(0, 7, 0)));
        log.record(&episode(0, 7, 3), 1);
        assert!(log.is_repeat(&episode(0, 7, 3)));
        assert!(log.is_repeat(&episode(0, 7, 2)));
        assert!(!log.is_repeat(&episode(0, 7, 4)));
        // Another start of the same actor numbers its episodes from 0 again.
        assert!(!log.is_repeat(&episode(0, 8, 0)));
        assert!(!log.is_repeat(&episode(1, 7, 0)));
    }

    #[test]
    fn the_log_keeps_the_most_recently_stored_processes_and_round_trips() {
        let mut log = DeliveryLog::default();
        for i in 0..=REMEMBERED_INCARNATIONS as u64 {
            log.record(&episode(0, i, 0), i);
        }
        assert_eq!(log.len(), REMEMBERED_INCARNATIONS);
        assert!(
            !log.is_repeat(&episode(0, 0, 0)),
            "the oldest was forgotten"
        );
        assert!(log.is_repeat(&episode(0, 1, 0)));
        let back = DeliveryLog::from_entries(&log.entries()).unwrap();
        assert_eq!(back.entries(), log.entries());
        let mut twice = log.entries()[..2].to_vec();
        twice[1].incarnation = twice[0].incarnation;
        assert!(
            DeliveryLog::from_entries(&twice)
                .unwrap_err()
                .contains("twice")
        );
    }
}
