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
    /// Which start of the actor process (`Episode::incarnation`).
    pub incarnation: u64,
    pub episode_id: u64,
    pub policy_version: u64,
    /// The actions are the gait's (a demonstration), not a policy's.
    pub demonstration: bool,
    /// The layout's name and fingerprint (`EnvLayout::digest`).
    pub env_id: String,
    pub env_digest: String,
    /// The simulator settings' fingerprint (`SimConfig::digest`).
    pub sim_digest: String,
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
                incarnation: meta.incarnation,
                episode_id: meta.episode_id,
                policy_version: meta.policy_version,
                demonstration: meta.demonstration,
                demonstration_from: 0,
                env_id: meta.env_id,
                env_digest: meta.env_digest,
                sim_digest: meta.sim_digest,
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
            e.outcome = Outcome::of_terminal(step.reached, step.flags.out_of_bounds)
                .unwrap_or(Outcome::Truncated);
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

/// One env step's exploring action, and whether a uniform action took the policy's place in
/// it (`random_action_share`; never in the warm-up, which has no policy to replace).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explored {
    pub action: [f32; ACTION_DIM],
    pub replaced_policy: bool,
}

/// The action of one env step: uniform in [-1, 1] per leg without a policy (the paper's warm-up,
/// Algorithm 1 line 7), otherwise the policy's exploring action on noise drawn from `rng`, or,
/// at a share `random_action_share` of the env steps, a uniform one (DDPG + HER's random
/// actions). At a share of 0 nothing more is drawn, so such runs keep their random stream.
pub fn explore_action(
    policy: Option<&mut Policy>,
    obs: &Obs,
    rng: &mut impl Rng,
    td3_noise_std: f32,
    random_action_share: f64,
) -> Explored {
    let replaced_policy =
        policy.is_some() && random_action_share > 0.0 && rng.random::<f64>() < random_action_share;
    let action = match policy.filter(|_| !replaced_policy) {
        Some(p) => {
            let mut noise = [0.0; ACTION_DIM];
            fill_standard_normals(rng, &mut noise);
            p.explore(obs, &noise, td3_noise_std)
        }
        None => std::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
    };
    Explored {
        action,
        replaced_policy,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lalb_proto::{Algorithm, Dense, NetworkInput, OBS_DIM, PolicyWeights};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A TD3 policy whose every output is 0: with no noise its action is all zeros, so any
    /// other action was drawn uniformly.
    fn still_policy() -> Policy {
        let zeros = |inputs: usize, outputs: usize| Dense {
            inputs: inputs as u32,
            outputs: outputs as u32,
            weights: vec![0.0; inputs * outputs],
            bias: vec![0.0; outputs],
        };
        Policy::new(PolicyWeights {
            run_id: "test".into(),
            learner_incarnation: 1,
            policy_version: 1,
            opt_steps: 1,
            algorithm: Algorithm::Td3,
            input: NetworkInput::Observation,
            hidden: vec![zeros(OBS_DIM, 8)],
            mean: zeros(8, ACTION_DIM),
            log_std: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap()
    }

    #[test]
    fn a_share_of_the_policy_steps_takes_uniform_actions() {
        let (mut policy, obs) = (still_policy(), [0.1; OBS_DIM]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let steps = 20_000;
        let random = (0..steps)
            .filter(|_| {
                let e = explore_action(Some(&mut policy), &obs, &mut rng, 0.0, 0.3);
                assert!(e.action.iter().all(|v| (-1.0..=1.0).contains(v)), "{e:?}");
                // The still policy's action is all zeros, so a replaced one is any other.
                assert_eq!(e.replaced_policy, e.action != [0.0; ACTION_DIM], "{e:?}");
                e.replaced_policy
            })
            .count();
        let share = random as f64 / steps as f64;
        // Within 4.3 standard deviations of 0.3 for a binomial share over 20,000 draws.
        assert!((share - 0.3).abs() < 0.014, "{share}");
    }

    #[test]
    fn at_a_share_of_0_the_policy_acts_and_the_random_stream_is_kept() {
        let (mut policy, obs) = (still_policy(), [0.1; OBS_DIM]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut before = rng.clone();
        for _ in 0..100 {
            let e = explore_action(Some(&mut policy), &obs, &mut rng, 0.0, 0.0);
            assert_eq!((e.action, e.replaced_policy), ([0.0; ACTION_DIM], false));
            // What the actors drew before the share existed: the noise only.
            fill_standard_normals(&mut before, &mut [0.0; ACTION_DIM]);
        }
        assert_eq!(rng.random::<u64>(), before.random::<u64>());
        // Without a policy (the warm-up) every action is uniform, whatever the share, and none
        // replaces a policy's.
        for share in [0.0, 1.0] {
            let e = explore_action(None, &obs, &mut rng, 0.0, share);
            assert_ne!(e.action, [0.0; ACTION_DIM]);
            assert!(!e.replaced_policy);
        }
    }
}
