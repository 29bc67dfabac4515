//! The episode message: one finished rollout, published once by its actor.

use serde::{Deserialize, Serialize};

use crate::layout::{ACTION_DIM, GOAL_DIM, OBS_DIM, Obs, THREAT_OBSTACLES};
use crate::reward::{GoalFreeTerms, RewardParams, StepFlags};

/// Longest episode a message may carry, in env steps (the paper's episodes have 500).
pub const MAX_EPISODE_STEPS: usize = 10_000;
/// Longest run id, environment id or other name carried in a message, in bytes.
pub const MAX_NAME_LEN: usize = 128;

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// The body centre came within the success radius of the goal (terminal).
    Reached,
    /// A foot tip left the arena (terminal).
    OutOfBounds,
    /// The step limit ended the episode; not a terminal state.
    Truncated,
}

impl Outcome {
    pub const ALL: [Outcome; 3] = [Outcome::Reached, Outcome::OutOfBounds, Outcome::Truncated];

    /// How an episode ends at a terminal step, or `None` where the step is not one. Leaving
    /// the arena wins over reaching the goal in the same env step: the task is to reach the
    /// goal inside the arena, and R1 ends an episode as a failure, so a step that does both
    /// is a failure. Its reward still carries R1 and R5, as the paper sums the terms. The
    /// simulator, the actors' recorder, the replay server's validator and evaluation all
    /// decide by this.
    pub fn of_terminal(reached: bool, out_of_bounds: bool) -> Option<Outcome> {
        match (out_of_bounds, reached) {
            (true, _) => Some(Outcome::OutOfBounds),
            (false, true) => Some(Outcome::Reached),
            (false, false) => None,
        }
    }

    /// The name in CSVs, reports and the `outcome` label of metrics.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Reached => "reached",
            Outcome::OutOfBounds => "out_of_bounds",
            Outcome::Truncated => "truncated",
        }
    }
}

/// One finished episode of T env steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub run_id: String,
    pub actor_id: u32,
    /// Which start of the actor process ran it (a hash of its Zenoh session id; 0 where no
    /// session ran it): its episode ids start again at each start, so the replay server tells
    /// a repeated delivery by actor, incarnation and episode id together.
    pub incarnation: u64,
    pub episode_id: u64,
    /// Version of the policy that chose the actions (0: random actions of the warm-up, or a
    /// demonstration from the reset).
    pub policy_version: u64,
    /// The actions from env step `demonstration_from` on came from the hand-written
    /// demonstrator, not a policy: a demonstration, which the learner may imitate
    /// (`learner.bc_weight`).
    pub demonstration: bool,
    /// The first env step the demonstrator chose (0: all of them; more when it took over from
    /// the policy, `train.demonstration_takeover_steps`). 0 when not a demonstration.
    pub demonstration_from: u32,
    /// Name of the environment layout, e.g. `train`.
    pub env_id: String,
    /// That layout's fingerprint (`EnvLayout::digest`): the replay server refuses episodes of
    /// a layout that is not its run's, even under the run's layout's name.
    pub env_digest: String,
    /// Fingerprint of the simulator's robot, physics and reward settings the episode ran
    /// under (`SimConfig::digest`): what an env step does and what it earns. The replay server
    /// refuses episodes of other settings than its run's, which would train the learner on
    /// another robot or relabel under another reward.
    pub sim_digest: String,
    /// The goal the episode was run for.
    pub goal: [f32; GOAL_DIM],
    /// The T + 1 observations, `OBS_DIM` floats each, made for `goal`.
    pub obs: Vec<f32>,
    /// The T actions, `ACTION_DIM` floats each, in [-1, 1].
    pub actions: Vec<f32>,
    /// Per step: R1 + R2 + R3 + R6, the goal-independent part of the reward.
    pub goal_free_rewards: Vec<f32>,
    /// Per step: the events the reward and terminal flag depend on.
    pub flags: Vec<StepFlags>,
    pub outcome: Outcome,
}

/// Why an episode is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodeError {
    #[error("episode has no steps")]
    Empty,
    #[error("episode has {steps} steps, more than the limit of {limit}")]
    TooLong { steps: usize, limit: usize },
    #[error("episode field {field} has {found} values, expected {expected}")]
    Length {
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("episode field {field} has a non-finite value {value} at index {index}")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("episode action {index} is {value}, outside [-1, 1]")]
    ActionRange { index: usize, value: f32 },
    #[error("episode {field} is {len} bytes long, more than {MAX_NAME_LEN}")]
    NameTooLong { field: &'static str, len: usize },
    #[error(
        "episode goal_free_rewards[{index}] is {value}, which no step with its flags earns \
         (R1 + R2 + R6 = {fixed}, R3 at most {r3_max} either way)"
    )]
    Reward {
        index: usize,
        value: f32,
        fixed: f32,
        r3_max: f32,
    },
    #[error("episode step {step} has {legs} legs on the ground; the robot has 12")]
    LegCount { step: usize, legs: u8 },
    #[error("episode step {step} is out of bounds but is not the last step {last}")]
    EarlyTerminal { step: usize, last: usize },
    #[error(
        "episode outcome {outcome:?} contradicts its last step (out of bounds: {out_of_bounds})"
    )]
    Outcome {
        outcome: Outcome,
        out_of_bounds: bool,
    },
    #[error(
        "episode demonstration_from is {from} but the episode has {steps} steps \
         (demonstration: {demonstration}); it must be 0 unless a demonstration, and below the \
         step count"
    )]
    DemonstrationFrom {
        from: u32,
        steps: usize,
        demonstration: bool,
    },
}

impl Episode {
    /// Env steps in the episode (T).
    pub fn steps(&self) -> usize {
        self.goal_free_rewards.len()
    }

    /// Observation `t` of the T + 1 (panics if `t > T`; call on a validated episode).
    pub fn obs(&self, t: usize) -> &Obs {
        self.obs[t * OBS_DIM..(t + 1) * OBS_DIM]
            .try_into()
            .expect("slice of OBS_DIM floats")
    }

    /// Whether action `t` is the demonstrator's.
    pub fn demonstrated(&self, t: usize) -> bool {
        self.demonstration && t >= self.demonstration_from as usize
    }

    /// Action `t` of the T.
    pub fn action(&self, t: usize) -> &[f32; ACTION_DIM] {
        self.actions[t * ACTION_DIM..(t + 1) * ACTION_DIM]
            .try_into()
            .expect("slice of ACTION_DIM floats")
    }

    /// The episode's return for its own goal: the sum of the rewards the simulator gave, each
    /// recomputed by [`goal_reward`](crate::reward::goal_reward) (bit-identical per step).
    pub fn episode_return(&self, params: &crate::reward::RewardParams) -> f64 {
        (0..self.steps())
            .map(|t| {
                let r = crate::reward::goal_reward(
                    params,
                    self.obs(t),
                    self.obs(t + 1),
                    self.goal_free_rewards[t],
                    self.flags[t],
                    self.goal,
                );
                f64::from(r.reward)
            })
            .sum()
    }

    /// Refuses a goal-free reward that the reward `params` cannot give a step with its flags:
    /// R1, R2 and R6 follow from the flags, and R3 is a difference of potentials, at most
    /// [`THREAT_OBSTACLES`] times ρ·|M| either way. Call after [`Episode::validate`].
    pub fn check_rewards(&self, params: &RewardParams) -> Result<(), EpisodeError> {
        let r3_max = THREAT_OBSTACLES as f32
            * params.obstacle_influence_m
            * params.obstacle_gain_per_m.abs();
        // Room for the rounding of a sum of four f32 terms.
        let slack = 1e-3 + 1e-5 * r3_max;
        for (index, (&value, &flags)) in self.goal_free_rewards.iter().zip(&self.flags).enumerate()
        {
            // With no obstacles R3 is 0: the terms the flags fix.
            let fixed = GoalFreeTerms::compute(params, flags, [0.0; 3], [0.0; 3], &[]).sum();
            if (value - fixed).abs() > r3_max + slack {
                return Err(EpisodeError::Reward {
                    index,
                    value,
                    fixed,
                    r3_max,
                });
            }
        }
        Ok(())
    }

    /// Checks lengths, finiteness, ranges and that the flags agree with the outcome.
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let t = self.steps();
        if t == 0 {
            return Err(EpisodeError::Empty);
        }
        if t > MAX_EPISODE_STEPS {
            return Err(EpisodeError::TooLong {
                steps: t,
                limit: MAX_EPISODE_STEPS,
            });
        }
        for (field, len) in [
            ("run_id", self.run_id.len()),
            ("env_id", self.env_id.len()),
            ("env_digest", self.env_digest.len()),
            ("sim_digest", self.sim_digest.len()),
        ] {
            if len > MAX_NAME_LEN {
                return Err(EpisodeError::NameTooLong { field, len });
            }
        }
        let lengths = [
            ("obs", (t + 1) * OBS_DIM, self.obs.len()),
            ("actions", t * ACTION_DIM, self.actions.len()),
            ("flags", t, self.flags.len()),
        ];
        for (field, expected, found) in lengths {
            if expected != found {
                return Err(EpisodeError::Length {
                    field,
                    expected,
                    found,
                });
            }
        }
        let floats: [(&'static str, &[f32]); 4] = [
            ("goal", &self.goal),
            ("obs", &self.obs),
            ("actions", &self.actions),
            ("goal_free_rewards", &self.goal_free_rewards),
        ];
        for (field, values) in floats {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EpisodeError::NonFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        if let Some((index, &value)) = self.actions.iter().enumerate().find(|(_, a)| a.abs() > 1.0)
        {
            return Err(EpisodeError::ActionRange { index, value });
        }
        let last = t - 1;
        for (step, f) in self.flags.iter().enumerate() {
            if f.legs_on_ground as usize > crate::layout::LEGS {
                return Err(EpisodeError::LegCount {
                    step,
                    legs: f.legs_on_ground,
                });
            }
            if f.out_of_bounds && step != last {
                return Err(EpisodeError::EarlyTerminal { step, last });
            }
        }
        let from = self.demonstration_from;
        if (!self.demonstration && from != 0) || from as usize >= t {
            return Err(EpisodeError::DemonstrationFrom {
                from,
                steps: t,
                demonstration: self.demonstration,
            });
        }
        let out_of_bounds = self.flags[last].out_of_bounds;
        if out_of_bounds != (self.outcome == Outcome::OutOfBounds) {
            return Err(EpisodeError::Outcome {
                outcome: self.outcome,
                out_of_bounds,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid episode of `t` steps with recognisable values.
    pub(crate) fn sample_episode(t: usize) -> Episode {
        Episode {
            run_id: "run-1".into(),
            actor_id: 3,
            incarnation: 0x5eed,
            episode_id: 42,
            policy_version: 7,
            demonstration: false,
            demonstration_from: 0,
            env_id: "train".into(),
            env_digest: "0318c388745526a4".into(),
            sim_digest: "5d2c1e0a9b8f7364".into(),
            goal: [-1.02, 3.5],
            obs: (0..(t + 1) * OBS_DIM).map(|i| i as f32 * 1e-3).collect(),
            actions: (0..t * ACTION_DIM)
                .map(|i| ((i % 21) as f32 - 10.0) / 10.0)
                .collect(),
            goal_free_rewards: (0..t).map(|i| -(i as f32)).collect(),
            flags: (0..t)
                .map(|i| StepFlags {
                    out_of_bounds: false,
                    collision: i % 5 == 0,
                    legs_on_ground: 3,
                })
                .collect(),
            outcome: Outcome::Truncated,
        }
    }

    #[test]
    fn a_sample_episode_is_valid() {
        sample_episode(5).validate().unwrap();
    }

    #[test]
    fn a_reward_no_step_earns_is_refused() {
        let params = RewardParams::default();
        sample_episode(5).check_rewards(&params).unwrap();
        // 7 obstacles, ρ = 1 m, M = -100: R3 is within ±700, the rest follows from the flags.
        let mut e = sample_episode(5);
        e.goal_free_rewards[2] = 1000.0;
        assert!(matches!(
            e.check_rewards(&params),
            Err(EpisodeError::Reward {
                index: 2,
                value: 1000.0,
                fixed: 0.0,
                r3_max: 700.0
            })
        ));
        let mut e = sample_episode(5);
        e.goal_free_rewards[1] = 699.0;
        e.check_rewards(&params).unwrap();
        // A collision's R6 is fixed: R3 cannot make up for more than 700 below it.
        let collision = GoalFreeTerms::compute(&params, e.flags[0], [0.0; 3], [0.0; 3], &[]).sum();
        e.goal_free_rewards[0] = collision - 701.0;
        assert!(matches!(
            e.check_rewards(&params),
            Err(EpisodeError::Reward { index: 0, .. })
        ));
        let message = e.check_rewards(&params).unwrap_err().to_string();
        assert!(message.contains("goal_free_rewards[0]"), "{message}");
    }

    #[test]
    fn each_defect_gets_its_own_error() {
        let mut e = sample_episode(4);
        e.obs.pop();
        assert!(matches!(
            e.validate(),
            Err(EpisodeError::Length { field: "obs", .. })
        ));

        let mut e = sample_episode(4);
        e.actions[7] = f32::INFINITY;
        assert!(matches!(
            e.validate(),
            Err(EpisodeError::NonFinite {
                field: "actions",
                index: 7,
                ..
            })
        ));

        let mut e = sample_episode(4);
        e.actions[2] = 1.5;
        assert_eq!(
            e.validate(),
            Err(EpisodeError::ActionRange {
                index: 2,
                value: 1.5
            })
        );

        let mut e = sample_episode(4);
        e.flags[1].out_of_bounds = true;
        assert_eq!(
            e.validate(),
            Err(EpisodeError::EarlyTerminal { step: 1, last: 3 })
        );

        let mut e = sample_episode(4);
        e.outcome = Outcome::OutOfBounds;
        assert!(matches!(e.validate(), Err(EpisodeError::Outcome { .. })));

        let mut e = sample_episode(4);
        e.flags[0].legs_on_ground = 13;
        assert!(matches!(
            e.validate(),
            Err(EpisodeError::LegCount { step: 0, legs: 13 })
        ));

        // A demonstration taken over at step 3 of 4 is valid, and only step 3 is demonstrated.
        let mut e = sample_episode(4);
        (e.demonstration, e.demonstration_from) = (true, 3);
        e.validate().unwrap();
        assert_eq!(
            (0..4).map(|t| e.demonstrated(t)).collect::<Vec<_>>(),
            [false, false, false, true]
        );
        for (demonstration, from) in [(true, 4), (false, 1)] {
            let mut e = sample_episode(4);
            (e.demonstration, e.demonstration_from) = (demonstration, from);
            assert_eq!(
                e.validate(),
                Err(EpisodeError::DemonstrationFrom {
                    from,
                    steps: 4,
                    demonstration
                })
            );
        }

        let e = Episode {
            goal_free_rewards: vec![],
            flags: vec![],
            actions: vec![],
            ..sample_episode(1)
        };
        assert_eq!(e.validate(), Err(EpisodeError::Empty));
    }
}
