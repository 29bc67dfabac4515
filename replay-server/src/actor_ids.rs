//! Actor ids for actors that do not bring one (`lalb actor --id auto`, as `docker compose up
//! --scale actor=N` starts them: N copies of one command line). The replay server is the one
//! process every actor reaches first, so it hands the ids out: the lowest id that no live actor
//! holds (its liveliness token) and that was not handed out or given up within the grace
//! period. An actor that asks again gets the id it was given, so a retried query after a lost
//! reply takes no second id.
//!
//! Synchronous and I/O-free; the service feeds it queries and liveliness changes.

use std::collections::{BTreeSet, HashMap};
use std::time::{Duration, Instant};

/// How long an id stays reserved after it was handed out without its token appearing, or after
/// its token went: longer than an actor takes to declare its token after asking, and than a
/// network cut the actor outlives (its token comes back with the same id when it reconnects).
pub const GRACE: Duration = Duration::from_secs(60);

#[derive(Debug, Clone, Copy)]
struct Claim {
    id: u32,
    /// When the id was handed out, or when its token last went.
    since: Instant,
}

/// The ids handed out and the ids live actors hold.
#[derive(Debug, Default)]
pub struct ActorIds {
    /// By the asker's Zenoh session id.
    claims: HashMap<String, Claim>,
    /// Ids whose liveliness token is present (an actor started with a fixed `--id` as well).
    live: BTreeSet<u32>,
}

impl ActorIds {
    /// The id for the actor whose Zenoh session id is `session`.
    pub fn claim(&mut self, session: &str, now: Instant) -> u32 {
        let live = &self.live;
        self.claims
            .retain(|_, c| live.contains(&c.id) || now.duration_since(c.since) < GRACE);
        if let Some(c) = self.claims.get(session) {
            return c.id;
        }
        let held: BTreeSet<u32> = self
            .claims
            .values()
            .map(|c| c.id)
            .chain(self.live.iter().copied())
            .collect();
        let id = (0..)
            .find(|i| !held.contains(i))
            .expect("fewer than 2^32 actors");
        self.claims
            .insert(session.to_owned(), Claim { id, since: now });
        id
    }

    /// An actor's liveliness token appeared.
    pub fn token_put(&mut self, id: u32) {
        self.live.insert(id);
    }

    /// An actor's liveliness token went: its id is free once the grace period has passed.
    pub fn token_deleted(&mut self, id: u32, now: Instant) {
        self.live.remove(&id);
        for c in self.claims.values_mut().filter(|c| c.id == id) {
            c.since = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_asker_gets_the_lowest_free_id_and_keeps_it() {
        let (mut ids, t) = (ActorIds::default(), Instant::now());
        assert_eq!(ids.claim("a", t), 0);
        assert_eq!(ids.claim("b", t), 1);
        // Asking again (a retry after a lost reply) gives the same id.
        assert_eq!(ids.claim("a", t), 0);
        // An actor started with a fixed id holds it.
        ids.token_put(2);
        assert_eq!(ids.claim("c", t), 3);
    }

    #[test]
    fn an_id_is_free_again_only_after_its_token_went_for_the_grace_period() {
        let (mut ids, t) = (ActorIds::default(), Instant::now());
        assert_eq!(ids.claim("a", t), 0);
        ids.token_put(0);
        // Long after the claim, the live token still holds it.
        let later = t + 10 * GRACE;
        assert_eq!(ids.claim("b", later), 1);
        // The token goes (the actor stopped or was cut off): reserved for the grace period.
        ids.token_deleted(0, later);
        assert_eq!(ids.claim("c", later + GRACE / 2), 2);
        // Back within it (a reconnect): still its own.
        assert_eq!(ids.claim("a", later + GRACE / 2), 0);
        ids.token_put(0);
        ids.token_deleted(0, later + GRACE);
        assert_eq!(ids.claim("d", later + GRACE + GRACE), 0);
    }

    #[test]
    fn an_id_whose_token_never_appeared_is_reused_after_the_grace_period() {
        let (mut ids, t) = (ActorIds::default(), Instant::now());
        assert_eq!(ids.claim("a", t), 0);
        assert_eq!(ids.claim("b", t + GRACE / 2), 1);
        assert_eq!(ids.claim("c", t + GRACE), 0);
    }
}
