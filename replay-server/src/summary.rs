//! What a buffer holds, by transition kind: how far each kind's goals lie from where its steps
//! start, how many of its steps reach their goal, and how many keep their episode's own goal.
//! The figures that tell whether look-back brings goals the look-ahead does not.

use std::collections::HashSet;

use lalb_proto::layout::{body_position, goal_of};
use lalb_proto::reward::reached as goal_reached;
use serde::Serialize;

use crate::{ReplayBuffer, TransitionKind};

/// Goals within this of the episode's own goal count as that goal (metres, x–y).
pub const SAME_GOAL_M: f32 = 1e-3;
/// Side of the x–y cells whose count measures how widely a kind's goals spread, metres: the
/// success radius is 0.15 m, so a cell is about one target's worth of arena.
pub const GOAL_CELL_M: f32 = 0.25;

/// One transition kind's figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KindSummary {
    pub kind: &'static str,
    pub transitions: u64,
    /// This kind's share of the stored transitions.
    pub share: f64,
    /// Distance in x–y from the body position at the step's start to the goal, metres.
    pub goal_distance_mean_m: f64,
    pub goal_distance_median_m: f64,
    pub goal_distance_p90_m: f64,
    /// Share of this kind's steps whose next body position is within the success radius of
    /// the goal (R5 paid, the step terminal).
    pub reached: f64,
    /// Share of this kind's steps whose goal is the episode's own goal (within 1 mm): a
    /// relabel that brings nothing new.
    pub own_goal: f64,
    /// Distinct [`GOAL_CELL_M`] × [`GOAL_CELL_M`] x–y cells holding at least one of this
    /// kind's goals: how much of the arena its goals cover.
    pub goal_cells: u64,
    /// Of those cells, the ones no other kind's goal falls in: the places only this kind
    /// brings as goals.
    pub goal_cells_only: u64,
}

/// The whole buffer's figures: one entry per kind, in [`TransitionKind::ALL`]'s order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BufferSummary {
    pub transitions: u64,
    pub episodes: u64,
    pub success_radius_m: f32,
    pub kinds: Vec<KindSummary>,
}

/// A Markdown table, one row per kind, under a line saying what was summarised.
impl std::fmt::Display for BufferSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} transitions from {} episodes; reached: the next body position within {} m of the goal\n",
            self.transitions, self.episodes, self.success_radius_m
        )?;
        writeln!(
            f,
            "| kind | transitions | share | goal distance, mean / median / p90 (m) | reached | episode's own goal | goal cells ({GOAL_CELL_M} m) | cells no other kind's goals cover |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|---|")?;
        for k in &self.kinds {
            writeln!(
                f,
                "| {} | {} | {:.1} % | {:.2} / {:.2} / {:.2} | {:.1} % | {:.1} % | {} | {} |",
                k.kind,
                k.transitions,
                100.0 * k.share,
                k.goal_distance_mean_m,
                k.goal_distance_median_m,
                k.goal_distance_p90_m,
                100.0 * k.reached,
                100.0 * k.own_goal,
                k.goal_cells,
                k.goal_cells_only
            )?;
        }
        Ok(())
    }
}

/// Summarises every stored transition; O(len).
pub fn summarise(buffer: &ReplayBuffer) -> BufferSummary {
    let params = buffer.reward_params();
    let mut distances: [Vec<f32>; 3] = Default::default();
    let mut reached = [0u64; 3];
    let mut own = [0u64; 3];
    let mut cells: [HashSet<(i32, i32)>; 3] = Default::default();
    for t in buffer.transitions() {
        let k = TransitionKind::ALL
            .iter()
            .position(|&k| k == t.kind)
            .expect("every kind is in ALL");
        let xy = |p: [f32; 3]| [p[0], p[1]];
        let start = xy(body_position(&t.obs));
        distances[k].push(planar(start, t.goal));
        // The reward's own test, so "reached" means R5 was paid.
        reached[k] += u64::from(goal_reached(params, &t.next_obs, t.goal));
        own[k] += u64::from(planar(goal_of(&t.obs), t.goal) <= SAME_GOAL_M);
        cells[k].insert(cell(t.goal));
    }
    let total = buffer.len() as u64;
    let share = |n: u64, of: u64| if of == 0 { 0.0 } else { n as f64 / of as f64 };
    let kinds = TransitionKind::ALL
        .iter()
        .enumerate()
        .map(|(k, kind)| {
            let d = &mut distances[k];
            d.sort_by(f32::total_cmp);
            let n = d.len() as u64;
            KindSummary {
                kind: kind.name(),
                transitions: n,
                share: share(n, total),
                goal_distance_mean_m: if d.is_empty() {
                    0.0
                } else {
                    d.iter().map(|&v| f64::from(v)).sum::<f64>() / d.len() as f64
                },
                goal_distance_median_m: quantile(d, 0.5),
                goal_distance_p90_m: quantile(d, 0.9),
                reached: share(reached[k], n),
                own_goal: share(own[k], n),
                goal_cells: cells[k].len() as u64,
                goal_cells_only: cells[k]
                    .iter()
                    .filter(|c| (0..cells.len()).all(|o| o == k || !cells[o].contains(c)))
                    .count() as u64,
            }
        })
        .collect();
    BufferSummary {
        transitions: total,
        episodes: buffer.counters().episodes,
        success_radius_m: params.success_radius_m,
        kinds,
    }
}

/// The goal's cell; the cast saturates, so a goal far outside any arena shares an edge cell.
fn cell(goal: [f32; 2]) -> (i32, i32) {
    let c = |v: f32| (v / GOAL_CELL_M).floor() as i32;
    (c(goal[0]), c(goal[1]))
}

fn planar(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The q-quantile of sorted values by the nearest rank; 0 for none.
fn quantile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    f64::from(sorted[rank.clamp(1, sorted.len()) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic;
    use crate::{LookBackMode, ReplayConfig};
    use lalb_proto::RewardParams;
    use lalb_proto::layout::set_goal;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn buffer(look_back: LookBackMode) -> ReplayBuffer {
        let config = ReplayConfig {
            capacity: 50_000,
            warmup_episodes: 1,
            look_back,
            ..ReplayConfig::default()
        };
        let mut b = ReplayBuffer::new(config, RewardParams::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for id in 0..20 {
            b.ingest(&synthetic::episode(&mut rng, id, 60)).unwrap();
        }
        b
    }

    #[test]
    fn the_kinds_add_up_to_the_counters_and_originals_keep_their_goal() {
        let b = buffer(LookBackMode::Indexed);
        let s = summarise(&b);
        assert_eq!(s.transitions, b.len() as u64);
        assert_eq!(s.episodes, 20);
        let names: Vec<_> = s.kinds.iter().map(|k| k.kind).collect();
        assert_eq!(names, ["original", "look_ahead", "look_back"]);
        for (k, kind) in s.kinds.iter().zip(TransitionKind::ALL) {
            assert_eq!(k.transitions, b.counters().stored(kind), "{}", k.kind);
        }
        let shares: f64 = s.kinds.iter().map(|k| k.share).sum();
        assert!((shares - 1.0).abs() < 1e-9, "{shares}");
        let [original, ahead, back] = &s.kinds[..] else {
            unreachable!()
        };
        assert!(back.transitions > 0, "indexed look-back found no neighbour");
        // Originals aim at the training target, far from the synthetic walk's start.
        assert_eq!(original.own_goal, 1.0);
        assert_eq!(original.reached, 0.0);
        assert_eq!(original.goal_cells, 1, "one training target");
        // The walks cover metres of arena; their positions fill many cells.
        assert!(ahead.goal_cells > 20 && back.goal_cells > 1, "{s:?}");
        assert!(original.goal_distance_median_m > 1.0, "{original:?}");
        // A look-ahead goal is a position reached later in the episode: the next step's position
        // is among them, so some are reached, and none is the training target.
        assert!(ahead.reached > 0.0 && ahead.reached < 1.0, "{ahead:?}");
        assert_eq!(ahead.own_goal, 0.0);
        // The cells only one kind covers are among its cells, and no cell is another's too.
        let kinds = &s.kinds;
        for k in kinds {
            assert!(k.goal_cells_only <= k.goal_cells, "{k:?}");
        }
        let cells_of = |kind: TransitionKind| {
            b.transitions()
                .filter(|t| t.kind == kind)
                .map(|t| cell(t.goal))
                .collect::<HashSet<_>>()
        };
        let [o, a, l] = TransitionKind::ALL.map(cells_of);
        assert_eq!(
            back.goal_cells_only,
            l.iter()
                .filter(|c| !o.contains(c) && !a.contains(c))
                .count() as u64
        );
        for k in &s.kinds {
            assert!(
                k.goal_distance_mean_m >= 0.0 && k.goal_distance_median_m <= k.goal_distance_p90_m,
                "{k:?}"
            );
        }
    }

    #[test]
    fn distances_reached_and_own_goal_are_those_of_each_transition() {
        let b = buffer(LookBackMode::Sampled);
        let s = summarise(&b);
        // Recomputed here, transition by transition, from the observations alone.
        let mut n = 0u64;
        let (mut reached, mut own, mut sum) = (0u64, 0u64, 0.0f64);
        let mut cells = HashSet::new();
        for t in b
            .transitions()
            .filter(|t| t.kind == TransitionKind::LookAhead)
        {
            let p = body_position(&t.obs);
            let q = body_position(&t.next_obs);
            let mut moved = t.obs;
            set_goal(&mut moved, t.goal);
            // The goal the observation would carry is the transition's goal.
            assert!(planar(goal_of(&moved), t.goal) < 1e-4);
            n += 1;
            sum += f64::from((p[0] - t.goal[0]).hypot(p[1] - t.goal[1]));
            let (dx, dy) = (q[0] - t.goal[0], q[1] - t.goal[1]);
            reached += u64::from((dx * dx + dy * dy).sqrt() <= 0.15);
            own += u64::from(goal_of(&t.obs) == t.goal);
            cells.insert((
                (t.goal[0] / 0.25).floor() as i32,
                (t.goal[1] / 0.25).floor() as i32,
            ));
        }
        let ahead = &s.kinds[1];
        assert_eq!(ahead.transitions, n);
        assert!((ahead.goal_distance_mean_m - sum / n as f64).abs() < 1e-6);
        assert_eq!(ahead.reached, reached as f64 / n as f64);
        assert_eq!(ahead.own_goal, own as f64 / n as f64);
        assert_eq!(ahead.goal_cells, cells.len() as u64);
    }

    #[test]
    fn an_empty_buffer_gives_zeros_not_nan() {
        let b = ReplayBuffer::new(ReplayConfig::default(), RewardParams::default()).unwrap();
        let s = summarise(&b);
        assert_eq!(s.transitions, 0);
        for k in &s.kinds {
            assert_eq!(
                (
                    k.share,
                    k.goal_distance_mean_m,
                    k.goal_distance_p90_m,
                    k.reached
                ),
                (0.0, 0.0, 0.0, 0.0)
            );
            assert_eq!((k.transitions, k.goal_cells, k.goal_cells_only), (0, 0, 0));
        }
    }

    #[test]
    fn goal_cells_split_at_cell_edges() {
        assert_eq!(cell([0.0, 0.0]), (0, 0));
        assert_eq!(cell([0.249, -0.001]), (0, -1));
        assert_eq!(cell([-1.02, 3.5]), (-5, 14));
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0];
        assert_eq!(quantile(&v, 0.5), 5.0);
        assert_eq!(quantile(&v, 0.9), 9.0);
        assert_eq!(quantile(&v[..1], 0.9), 1.0);
    }
}
