//! The actor's memory of the training goals its policy did not reach (`train.failed_goal_*`):
//! a share of the drawn goals is taken near one of them instead of uniformly over the arena, so
//! the episodes, the demonstrations among them, go where the policy fails (behind block 0, by
//! the arena's edges; docs/results/README.md). A goal leaves the memory when the policy reaches
//! it again, or when newer failures push it out.

use std::collections::VecDeque;

use lalb_proto::Goal;
use rand::Rng;

use crate::sim::TargetSampler;

/// Tries to place a goal near a remembered one before taking the remembered goal itself.
const NEAR_TRIES: usize = 32;

/// Where a drawn goal came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GoalSource {
    /// Uniform over the arena.
    Uniform,
    /// Near this remembered failure.
    Failure(Goal),
}

/// Failed goals, oldest first, at most `capacity`.
#[derive(Clone, Debug)]
pub struct FailedGoals {
    goals: VecDeque<Goal>,
    capacity: usize,
    radius_m: f32,
}

impl FailedGoals {
    /// A memory of up to `capacity` goals; drawn goals lie within `radius_m` of a remembered one.
    pub fn new(capacity: usize, radius_m: f32) -> Self {
        Self {
            goals: VecDeque::with_capacity(capacity),
            capacity,
            radius_m,
        }
    }

    pub fn len(&self) -> usize {
        self.goals.len()
    }

    pub fn is_empty(&self) -> bool {
        self.goals.is_empty()
    }

    /// The outcome of a policy episode toward a goal drawn from `source`. A failure toward a
    /// uniform goal is remembered (the oldest forgotten when full); reaching a goal drawn near a
    /// failure forgets that failure. A failure near a remembered one adds nothing: that spot is
    /// held already.
    pub fn record(&mut self, source: GoalSource, goal: Goal, reached: bool) {
        match (source, reached) {
            (GoalSource::Uniform, false) if self.capacity > 0 => {
                if self.goals.len() == self.capacity {
                    self.goals.pop_front();
                }
                self.goals.push_back(goal);
            }
            (GoalSource::Failure(failed), true) => {
                if let Some(i) = self.goals.iter().position(|g| *g == failed) {
                    self.goals.remove(i);
                }
            }
            _ => {}
        }
    }

    /// A goal within the radius of a remembered failure drawn uniformly, usable by `sampler`'s
    /// rules (the remembered goal itself if no nearby point is); `None` when nothing is held.
    pub fn draw(&self, sampler: &TargetSampler, rng: &mut impl Rng) -> Option<(Goal, Goal)> {
        if self.goals.is_empty() {
            return None;
        }
        let failed = self.goals[rng.random_range(0..self.goals.len())];
        for _ in 0..NEAR_TRIES {
            // Uniform over the disc.
            let r = self.radius_m * rng.random::<f32>().sqrt();
            let a = rng.random_range(0.0..std::f32::consts::TAU);
            let (x, y) = (failed[0] + r * a.cos(), failed[1] + r * a.sin());
            if sampler.usable(x, y) {
                return Some(([x, y], failed));
            }
        }
        Some((failed, failed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::EnvLayout;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn failures_are_held_until_reached_and_the_oldest_goes_first() {
        let mut m = FailedGoals::new(2, 0.3);
        m.record(GoalSource::Uniform, [1.0, 1.0], true);
        assert!(m.is_empty(), "a reached uniform goal is not a failure");
        m.record(GoalSource::Uniform, [1.0, 2.0], false);
        m.record(GoalSource::Uniform, [2.0, 2.0], false);
        m.record(GoalSource::Uniform, [3.0, 2.0], false);
        assert_eq!(m.goals, [[2.0, 2.0], [3.0, 2.0]]);
        m.record(GoalSource::Failure([2.0, 2.0]), [2.1, 2.0], false);
        assert_eq!(m.len(), 2, "a failure near a held one adds nothing");
        m.record(GoalSource::Failure([2.0, 2.0]), [2.1, 2.0], true);
        assert_eq!(m.goals, [[3.0, 2.0]]);
        m.record(GoalSource::Failure([9.0, 9.0]), [9.0, 9.0], true);
        assert_eq!(
            m.goals,
            [[3.0, 2.0]],
            "forgetting an unknown goal changes nothing"
        );
    }

    #[test]
    fn a_memory_of_zero_holds_nothing() {
        let mut m = FailedGoals::new(0, 0.3);
        m.record(GoalSource::Uniform, [1.0, 2.0], false);
        assert!(m.is_empty());
        let sampler = TargetSampler::new(&EnvLayout::load("train").unwrap());
        assert!(
            m.draw(&sampler, &mut ChaCha8Rng::seed_from_u64(0))
                .is_none()
        );
    }

    #[test]
    fn drawn_goals_are_usable_and_near_a_held_failure() {
        let layout = EnvLayout::load("train").unwrap();
        let sampler = TargetSampler::new(&layout);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let held: Vec<Goal> = (0..5).map(|_| sampler.sample(&mut rng).unwrap()).collect();
        let mut m = FailedGoals::new(10, 0.3);
        for g in &held {
            m.record(GoalSource::Uniform, *g, false);
        }
        let mut moved = 0;
        for _ in 0..500 {
            let (goal, failed) = m.draw(&sampler, &mut rng).unwrap();
            assert!(held.contains(&failed));
            let d = ((goal[0] - failed[0]).powi(2) + (goal[1] - failed[1]).powi(2)).sqrt();
            assert!(d <= 0.3 + 1e-5, "{goal:?} is {d} m from {failed:?}");
            assert!(sampler.usable(goal[0], goal[1]), "{goal:?}");
            moved += usize::from(d > 0.0);
        }
        assert!(
            moved > 400,
            "only {moved} of 500 drawn goals moved off the failure"
        );
    }
}
