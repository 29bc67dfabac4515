//! Building the [`Episode`] message an actor publishes, one env step at a time, and choosing the
//! action of an env step: shared by the actor service, `lalb train --sync` and evaluation.

use lalb_proto::policy::fill_standard_normals;
use lalb_proto::{ACTION_DIM, Episode, Goal, Obs, Outcome, Policy};
use rand::Rng;

use crate::sim::StepResult;

/// Who made an episode; copied into the message.
#[derive(Clone, Debug)]
pub struct EpisodeMeta {
    pub run_id: String,
    pub actor_id: u32,
    pub episode_id: u64,
    pub policy_version: u64,
    /// The actions are the gait's (a demonstration), not a policy's.
    pub demonstration: bool,
    pub env_id: String,
}

/// An episode being recorded.
#[derive(Clone, Debug)]
pub struct EpisodeRecorder {
    episode: Episode,
    episode_return: f64,
}

impl EpisodeRecorder {
    /// Starts an episode for `goal` from the observation `reset` gave.
    pub fn new(meta: EpisodeMeta, goal: Goal, first_obs: &Obs) -> Self {
        Self {
            episode: Episode {
                run_id: meta.run_id,
                actor_id: meta.actor_id,
                episode_id: meta.episode_id,
                policy_version: meta.policy_version,
                demonstration: meta.demonstration,
                demonstration_from: 0,
                env_id: meta.env_id,
                goal,
                obs: first_obs.to_vec(),
                actions: Vec::new(),
                goal_free_rewards: Vec::new(),
                flags: Vec::new(),
                outcome: Outcome::Truncated,
            },
            episode_return: 0.0,
        }
    }

    /// Records one env step: the action taken and what the simulator returned. Returns whether
    /// the episode is over (a terminal or the step limit).
    pub fn record(&mut self, action: &[f32; ACTION_DIM], step: &StepResult) -> bool {
        let e = &mut self.episode;
        e.actions.extend_from_slice(action);
        e.goal_free_rewards.push(step.goal_free_reward);
        e.flags.push(step.flags);
        e.obs.extend_from_slice(&step.obs);
        self.episode_return += f64::from(step.reward);
        if step.terminal || step.truncated {
            e.outcome = if step.reached {
                Outcome::Reached
            } else if step.flags.out_of_bounds {
                Outcome::OutOfBounds
            } else {
                Outcome::Truncated
            };
            return true;
        }
        false
    }

    /// From the next env step on, the actions are the demonstrator's: it takes over from the
    /// policy (`train.demonstration_takeover_steps`). The episode becomes a demonstration from
    /// that step; the steps before stay the policy's.
    pub fn demonstrate_from_here(&mut self) {
        let e = &mut self.episode;
        if !e.demonstration {
            e.demonstration = true;
            e.demonstration_from = u32::try_from(e.steps()).expect("episode steps fit u32");
        }
    }

    /// Sum of the rewards so far.
    pub fn episode_return(&self) -> f64 {
        self.episode_return
    }

    pub fn steps(&self) -> usize {
        self.episode.steps()
    }

    /// The finished episode.
    pub fn finish(self) -> Episode {
        self.episode
    }
}

/// The action of one env step: uniform in [-1, 1] per leg without a policy (the paper's warm-up,
/// Algorithm 1 line 7), otherwise the policy's exploring action on noise drawn from `rng`.
pub fn explore_action(
    policy: Option<&mut Policy>,
    obs: &Obs,
    rng: &mut impl Rng,
    td3_noise_std: f32,
) -> [f32; ACTION_DIM] {
    match policy {
        Some(p) => {
            let mut noise = [0.0; ACTION_DIM];
            fill_standard_normals(rng, &mut noise);
            p.explore(obs, &noise, td3_noise_std)
        }
        None => std::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
    }
}
