//! The replay buffer's behaviour: exact relabelling, look-ahead and look-back as Algorithm 1
//! states them, the index across wrap-around, uniform sampling, refused episodes, the limiter.

use std::collections::HashMap;

use lalb_proto::layout::body_position;
use lalb_proto::{Batch, Episode, EpisodeError, Outcome, RewardParams, goal_reward, relabel};
use lalb_replay::synthetic;
use lalb_replay::{
    LookBackMode, ReplayBuffer, ReplayConfig, SampleError, StoredTransition, TransitionKind, Wait,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn config(capacity: usize, mode: LookBackMode) -> ReplayConfig {
    ReplayConfig {
        capacity,
        look_back: mode,
        warmup_episodes: 0,
        look_back_probes: 30,
        ..Default::default()
    }
}

fn buffer(c: ReplayConfig) -> ReplayBuffer {
    ReplayBuffer::new(c, RewardParams::default()).unwrap()
}

fn episodes(seed: u64, n: usize, steps: usize) -> Vec<Episode> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n as u64)
        .map(|id| synthetic::episode(&mut rng, id, steps))
        .collect()
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The stored reward and mask must be what `relabel` gives from scratch, bit for bit.
fn assert_exact(t: &StoredTransition, params: &RewardParams) {
    let r = relabel(
        params,
        &t.obs,
        &t.next_obs,
        t.goal_free_reward,
        t.flags,
        t.goal,
    );
    assert_eq!(r.reward.to_bits(), t.reward.to_bits(), "{t:?}");
    assert_eq!(r.mask.to_bits(), t.mask.to_bits(), "{t:?}");
}

fn by_row(buffer: &ReplayBuffer, kind: TransitionKind) -> HashMap<u64, Vec<StoredTransition>> {
    let mut map: HashMap<u64, Vec<StoredTransition>> = HashMap::new();
    for t in buffer.transitions().filter(|t| t.kind == kind) {
        map.entry(t.row).or_default().push(t);
    }
    map
}

#[test]
fn warm_up_episodes_are_stored_without_relabels() {
    let mut b = buffer(ReplayConfig {
        warmup_episodes: 3,
        ..config(100_000, LookBackMode::Indexed)
    });
    for (i, e) in episodes(1, 5, 50).iter().enumerate() {
        let report = b.ingest(e).unwrap();
        assert_eq!(report.original, 50);
        if i < 3 {
            assert_eq!((report.look_ahead, report.look_back), (0, 0), "episode {i}");
        } else {
            assert!(report.look_ahead > 0 && report.look_back > 0, "{report:?}");
        }
    }
    assert_eq!(b.counters().episodes, 5);
    assert_eq!(b.counters().env_steps, 250);
}

#[test]
fn look_ahead_takes_k_distinct_future_positions_of_the_same_episode() {
    let k = 10;
    let mut b = buffer(ReplayConfig {
        look_ahead_goals: k,
        look_back: LookBackMode::Off,
        ..config(100_000, LookBackMode::Off)
    });
    let e = &episodes(2, 1, 40)[0];
    let report = b.ingest(e).unwrap();
    let steps = e.steps();
    let expected: usize = (0..steps).map(|t| k.min(steps - t)).sum();
    assert_eq!(report.look_ahead as usize, expected);
    let first_row = 0;
    let look_ahead = by_row(&b, TransitionKind::LookAhead);
    for t in 0..steps {
        let goals = &look_ahead[&(first_row + t as u64)];
        assert_eq!(goals.len(), k.min(steps - t), "step {t}");
        let mut future: Vec<usize> = goals
            .iter()
            .map(|g| {
                (t + 1..=steps)
                    .find(|&j| {
                        let [x, y, _] = body_position(e.obs(j));
                        [x, y] == g.goal
                    })
                    .unwrap_or_else(|| panic!("step {t}: goal {:?} is not in its future", g.goal))
            })
            .collect();
        future.sort();
        future.dedup();
        assert_eq!(future.len(), goals.len(), "step {t}: a future index twice");
    }
    // The last step's only look-ahead goal is where it ends: reached, terminal.
    let last = &look_ahead[&(first_row + steps as u64 - 1)][0];
    assert_eq!((last.mask, last.reward > 400.0), (0.0, true), "{last:?}");
}

#[test]
fn indexed_look_back_gives_every_step_min_k_neighbours() {
    let kb = 10;
    let tau = 0.05;
    let mut b = buffer(ReplayConfig {
        look_ahead_goals: 4,
        look_back_goals: kb,
        ..config(1_000_000, LookBackMode::Indexed)
    });
    let all = episodes(3, 12, 200);
    let mut with_neighbours = 0;
    for e in &all {
        let before: Vec<([f32; 3], [f32; 2])> = b
            .transitions()
            .map(|t| (body_position(&t.obs), t.goal))
            .collect();
        let end_row = b.next_row();
        b.ingest(e).unwrap();
        let look_back = by_row(&b, TransitionKind::LookBack);
        for t in 0..e.steps() {
            let p = body_position(e.obs(t));
            let near = before
                .iter()
                .filter(|(q, _)| distance(p, *q) <= tau)
                .count();
            let got = look_back.get(&(end_row + t as u64)).map_or(0, Vec::len);
            assert_eq!(got, near.min(kb), "step {t}: {near} neighbours");
            with_neighbours += usize::from(near > 0);
        }
    }
    assert!(
        with_neighbours > 200,
        "too few steps had neighbours: {with_neighbours}"
    );
}

#[test]
fn sampled_look_back_probes_k_h_and_finds_fewer() {
    let mut sampled = buffer(config(1_000_000, LookBackMode::Sampled));
    let mut indexed = buffer(config(1_000_000, LookBackMode::Indexed));
    for e in &episodes(4, 20, 300) {
        sampled.ingest(e).unwrap();
        indexed.ingest(e).unwrap();
    }
    let (s, i) = (sampled.counters(), indexed.counters());
    // k_h = 30 probes per step once the buffer holds more than 30 transitions.
    assert_eq!(s.look_back_examined, 30 * s.look_back_steps);
    assert!(s.look_back > 0, "{s:?}");
    assert!(
        i.look_back_hit_rate() > 3.0 * s.look_back_hit_rate(),
        "indexed {} vs sampled {} relabels per step",
        i.look_back_hit_rate(),
        s.look_back_hit_rate()
    );
}

#[test]
fn sampled_look_back_that_stops_early_draws_only_the_probes_it_made() {
    // Every stored transition is within tau, so the first probe fills look_back_goals = 1 and
    // the search stops: k_h = 30 must then leave the generator where k_h = 1 leaves it, or
    // the next step's look-ahead goals would differ.
    let stops_early = |probes| ReplayConfig {
        look_back_probes: probes,
        look_back_goals: 1,
        similarity_m: 100.0,
        warmup_episodes: 1,
        ..config(100_000, LookBackMode::Sampled)
    };
    let (mut thirty, mut one) = (buffer(stops_early(30)), buffer(stops_early(1)));
    for e in &episodes(6, 6, 50) {
        thirty.ingest(e).unwrap();
        one.ingest(e).unwrap();
    }
    let c = thirty.counters();
    assert_eq!((c.look_back, c.look_back_examined), (250, 250), "{c:?}");
    assert!(thirty.transitions().eq(one.transitions()));
}

#[test]
fn a_full_buffer_overwrites_the_oldest_and_frees_their_rows() {
    let mut b = buffer(config(5_000, LookBackMode::Indexed));
    for e in &episodes(5, 60, 100) {
        b.ingest(e).unwrap();
        b.verify().unwrap();
    }
    assert_eq!(b.len(), 5_000);
    let c = b.counters();
    assert_eq!(
        c.original + c.look_ahead + c.look_back - c.overwritten,
        5_000
    );
    // Rows still held: the episodes the ring refers to, plus at most a chunk.
    let oldest = b.transitions().next().unwrap().row;
    let newest = b.transitions().last().unwrap().row;
    assert!(
        b.rows() <= newest + 2 - oldest + 4096,
        "{} rows held",
        b.rows()
    );
    let per_transition = b.memory_bytes() as f64 / b.len() as f64;
    assert!(
        per_transition < 400.0,
        "{per_transition} bytes per transition"
    );
}

#[test]
fn rings_across_chunk_boundaries_stay_consistent() {
    // Capacities just past one slot chunk (65,536) and between chunks; enough episodes to wrap
    // twice and free row chunks.
    for capacity in [65_537, 70_000] {
        let mut b = buffer(config(capacity, LookBackMode::Indexed));
        let mut rng = ChaCha8Rng::seed_from_u64(capacity as u64);
        let mut id = 0;
        while b.counters().overwritten < 2 * capacity as u64 {
            b.ingest(&synthetic::episode(&mut rng, id, 400)).unwrap();
            id += 1;
            if id % 5 == 0 {
                b.verify().unwrap();
            }
        }
        b.verify().unwrap();
        assert!(
            b.rows() < b.next_row() / 2,
            "rows were not freed: {}",
            b.rows()
        );
    }
}

#[test]
fn invalid_episodes_are_refused_counted_and_change_nothing() {
    let mut b = buffer(config(10_000, LookBackMode::Indexed));
    let good = episodes(6, 3, 30);
    b.ingest(&good[0]).unwrap();
    let before: Vec<StoredTransition> = b.transitions().collect();
    let mut short = good[1].clone();
    short.actions.pop();
    let mut nan = good[1].clone();
    nan.obs[100] = f32::NAN;
    let mut early = good[1].clone();
    early.flags[5].out_of_bounds = true;
    let mut outcome = good[1].clone();
    outcome.outcome = Outcome::OutOfBounds;
    let bad = [short, nan, early, outcome];
    for e in &bad {
        let err = b.ingest(e).unwrap_err();
        assert_eq!(err.episode_id, e.episode_id);
        assert!(err.to_string().contains("refused"), "{err}");
    }
    assert!(matches!(
        b.ingest(&bad[1]).unwrap_err().reason,
        EpisodeError::NonFinite {
            field: "obs",
            index: 100,
            ..
        }
    ));
    assert_eq!(b.counters().episodes_rejected, 5);
    assert_eq!(b.counters().episodes, 1);
    assert_eq!(b.transitions().collect::<Vec<_>>(), before);
    b.verify().unwrap();
}

#[test]
fn sampling_is_uniform_over_stored_transitions() {
    // 50 original transitions; 200,000 draws; chi-square with 49 degrees of freedom.
    let mut b = buffer(ReplayConfig {
        warmup_episodes: 10,
        ..config(50, LookBackMode::Off)
    });
    b.ingest(&episodes(7, 1, 50)[0]).unwrap();
    let key = |action: &[f32]| action[0].to_bits() ^ action[1].to_bits().rotate_left(7);
    let ids: HashMap<u32, usize> = b
        .transitions()
        .enumerate()
        .map(|(i, t)| (key(&t.action), i))
        .collect();
    assert_eq!(ids.len(), 50, "actions must identify transitions");
    let mut counts = [0u64; 50];
    let mut batch = Batch::default();
    let rounds = 200_000 / 256;
    for _ in 0..rounds {
        b.sample_into(256, &mut batch).unwrap();
        batch.validate().unwrap();
        for a in batch.actions.chunks_exact(12) {
            counts[ids[&key(a)]] += 1;
        }
    }
    let expected = (rounds * 256) as f64 / 50.0;
    let chi2: f64 = counts
        .iter()
        .map(|&c| (c as f64 - expected).powi(2) / expected)
        .sum();
    // The 0.999 quantile of chi-square with 49 degrees of freedom is 85.35.
    assert!(chi2 < 85.35, "chi-square {chi2:.1}: {counts:?}");
}

#[test]
fn a_sampled_batch_is_the_stored_transitions_relabelled() {
    let mut b = buffer(config(20_000, LookBackMode::Indexed));
    for e in &episodes(8, 10, 100) {
        b.ingest(e).unwrap();
    }
    let stored: HashMap<(u32, [u32; 2]), StoredTransition> = b
        .transitions()
        .map(|t| ((t.action[0].to_bits(), t.goal.map(f32::to_bits)), t))
        .collect();
    let mut batch = Batch::default();
    b.sample_into(256, &mut batch).unwrap();
    batch.validate().unwrap();
    for i in 0..256 {
        let obs: [f32; 49] = batch.obs[i * 49..(i + 1) * 49].try_into().unwrap();
        let goal = lalb_proto::layout::goal_of(&obs);
        // Find the stored transition by action and a goal within rounding of the s2 offset.
        let t = stored
            .values()
            .filter(|t| t.action[0].to_bits() == batch.actions[i * 12].to_bits())
            .find(|t| (t.goal[0] - goal[0]).abs() < 1e-5 && (t.goal[1] - goal[1]).abs() < 1e-5)
            .expect("sampled transition is stored");
        let r = relabel(
            b.reward_params(),
            &t.obs,
            &t.next_obs,
            t.goal_free_reward,
            t.flags,
            t.goal,
        );
        assert_eq!(obs.map(f32::to_bits), r.obs.map(f32::to_bits));
        assert_eq!(&batch.next_obs[i * 49..(i + 1) * 49], &r.next_obs[..]);
        assert_eq!((batch.rewards[i], batch.masks[i]), (r.reward, r.mask));
    }
}

/// A demonstration taken over from the policy at step 40 (`Episode::demonstration_from`) is
/// cloned from that step on only, relabelled transitions included; a full one everywhere.
#[test]
fn sampled_transitions_are_demonstrations_from_the_takeover_on() {
    let mut b = buffer(config(20_000, LookBackMode::Indexed));
    let mut eps = episodes(9, 3, 100);
    (eps[0].demonstration, eps[0].demonstration_from) = (true, 40);
    (eps[1].demonstration, eps[1].demonstration_from) = (true, 0);
    let mut step_of = HashMap::new();
    for (i, e) in eps.iter().enumerate() {
        b.ingest(e).unwrap();
        for t in 0..e.steps() {
            step_of.insert(e.action(t).map(f32::to_bits), (i, t));
        }
    }
    let mut batch = Batch::default();
    let mut seen = [[0usize; 2]; 3];
    for _ in 0..8 {
        b.sample_into(256, &mut batch).unwrap();
        for i in 0..256 {
            let action: [f32; 12] = batch.actions[i * 12..(i + 1) * 12].try_into().unwrap();
            let (e, t) = step_of[&action.map(f32::to_bits)];
            let demo = batch.demos[i] == 1.0;
            assert_eq!(demo, eps[e].demonstrated(t), "episode {e} step {t}");
            seen[e][usize::from(demo)] += 1;
        }
    }
    // Both sides of the takeover were sampled; the others are all one or the other.
    assert!(seen[0][0] > 0 && seen[0][1] > 0, "{seen:?}");
    assert!(seen[1][0] == 0 && seen[2][1] == 0, "{seen:?}");
}

#[test]
fn the_rate_limiter_makes_the_learner_wait_and_counts_it() {
    let mut b = buffer(ReplayConfig {
        warmup_episodes: 2,
        // 2.56 sampled transitions per env step, from 257 env steps, with no lead.
        rate_limiter: lalb_replay::RateLimiterConfig {
            max_env_steps_ahead: None,
            counts: Some(lalb_replay::config::SampleCounts {
                samples_per_env_step: 2.56,
                min_env_steps: 257,
                sample_lead: 0.0,
            }),
            ..Default::default()
        },
        ..config(100_000, LookBackMode::Sampled)
    });
    let mut batch = Batch::default();
    let all = episodes(9, 4, 200);
    b.ingest(&all[0]).unwrap();
    assert!(matches!(
        b.try_sample_into(256, &mut batch),
        Err(SampleError::Wait(Wait::WarmUp {
            episodes: 1,
            needed: 2
        }))
    ));
    b.ingest(&all[1]).unwrap();
    // Sampling opens at 400 env steps with no lead: nothing earned yet.
    assert!(matches!(
        b.try_sample_into(256, &mut batch),
        Err(SampleError::Wait(Wait::AheadOfRatio {
            env_steps_needed: 100,
            ..
        }))
    ));
    b.ingest(&all[2]).unwrap();
    // 200 env steps at 2.56 samples each: two minibatches of 256.
    b.try_sample_into(256, &mut batch).unwrap();
    b.try_sample_into(256, &mut batch).unwrap();
    assert!(b.try_sample_into(256, &mut batch).is_err());
    assert_eq!(b.counters().sample_waits, 3);
    assert_eq!(b.counters().sampled, 512);
    // Without the limiter, sampling works whenever the buffer is not empty.
    b.sample_into(256, &mut batch).unwrap();
    assert_eq!(
        buffer(config(10, LookBackMode::Off)).sample_into(1, &mut batch),
        Err(SampleError::Empty)
    );
}

#[test]
fn the_same_seed_relabels_and_samples_identically() {
    let run = || {
        let mut b = buffer(config(30_000, LookBackMode::Sampled));
        let mut batch = Batch::default();
        for e in &episodes(10, 8, 150) {
            b.ingest(e).unwrap();
            b.sample_into(64, &mut batch).unwrap();
        }
        (b.transitions().collect::<Vec<_>>(), batch)
    };
    assert_eq!(run(), run());
}

fn small_config() -> impl Strategy<Value = ReplayConfig> {
    (
        5usize..600,
        0usize..6,
        0usize..6,
        1usize..40,
        prop_oneof![
            Just(LookBackMode::Off),
            Just(LookBackMode::Sampled),
            Just(LookBackMode::Indexed)
        ],
        0u64..3,
        any::<u64>(),
    )
        .prop_map(|(capacity, k, kb, kh, mode, warmup, seed)| ReplayConfig {
            capacity,
            look_ahead_goals: k,
            look_back_goals: kb,
            look_back_probes: kh,
            look_back: mode,
            similarity_m: 0.08,
            warmup_episodes: warmup,
            seed,
            ..Default::default()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Through any sequence of episodes and wrap-arounds: every stored reward and mask is
    /// `relabel` recomputed from scratch, every look-back goal is the goal of a transition
    /// stored before within tau, and the index holds exactly the live slots.
    #[test]
    fn every_stored_transition_is_exact_and_every_look_back_goal_is_a_neighbours(
        c in small_config(),
        lengths in proptest::collection::vec(1usize..60, 1..10),
        terminal in proptest::collection::vec(any::<bool>(), 10),
        goal_x in proptest::collection::vec(-3.0f32..3.0, 10),
        goal_y in proptest::collection::vec(-1.5f32..5.0, 10),
        seed in any::<u64>(),
    ) {
        let params = RewardParams::default();
        let mut b = ReplayBuffer::new(c, params).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (i, &steps) in lengths.iter().enumerate() {
            let mut e = synthetic::episode(&mut rng, i as u64, steps);
            // Each episode its own goal, so original and look-back goals say where they came from.
            e.goal = [goal_x[i], goal_y[i]];
            for o in e.obs.chunks_exact_mut(lalb_proto::OBS_DIM) {
                lalb_proto::layout::set_goal(o.try_into().unwrap(), e.goal);
            }
            if terminal[i] {
                e.flags[steps - 1].out_of_bounds = true;
                e.outcome = Outcome::OutOfBounds;
            }
            let before: Vec<([f32; 3], [f32; 2])> = b
                .transitions()
                .map(|t| (body_position(&t.obs), t.goal))
                .collect();
            let first_new_row = b.next_row();
            let report = b.ingest(&e).unwrap();
            b.verify().map_err(TestCaseError::fail)?;
            let future: usize = (0..steps).map(|t| c.look_ahead_goals.min(steps - t)).sum();
            let relabelling = i as u64 >= c.warmup_episodes;
            prop_assert_eq!(report.look_ahead as usize, if relabelling { future } else { 0 });
            for t in b.transitions() {
                assert_exact(&t, &params);
                let g = goal_reward(&params, &t.obs, &t.next_obs, t.goal_free_reward, t.flags, t.goal);
                prop_assert_eq!(g.reward.to_bits(), t.reward.to_bits());
                if t.kind == TransitionKind::LookBack && t.row >= first_new_row {
                    let p = body_position(&t.obs);
                    prop_assert!(
                        before.iter().any(|(q, goal)| *goal == t.goal && distance(p, *q) <= c.similarity_m),
                        "look-back goal {:?} at {:?} has no stored neighbour with it", t.goal, p
                    );
                }
                if t.kind == TransitionKind::Original && t.row >= first_new_row {
                    prop_assert_eq!(t.goal, e.goal);
                }
            }
            prop_assert!(b.len() <= c.capacity);
        }
    }
}
