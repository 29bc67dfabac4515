//! One greedy evaluation episode (the paper's section 6.3): the policy's deterministic action
//! every env step until the target is reached, a foot leaves the arena, or the step limit.
//! Offline `lalb eval`, `lalb plot episode` and the actors' in-cluster evaluation all run it.

use lalb_proto::policy::fill_standard_normals;
use lalb_proto::{ACTION_DIM, Action, Critics, Goal, Obs, Outcome, Policy};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::sim::{Sim, SimError};

/// How one greedy episode ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GreedyEpisode {
    pub outcome: Outcome,
    /// Env steps run, 1 ..= the simulator's step limit.
    pub steps: u32,
    pub episode_return: f64,
    /// Distance in the x–y plane from the body centre to the goal when the episode ended, m.
    pub final_distance_m: f32,
    /// Where the body centre ended, (x, y) in m: beside a stone, off the arena, near the goal.
    pub final_position: [f32; 2],
    /// Sums of R1 … R6 over the episode: which terms made the return.
    pub term_sums: [f64; 6],
}

/// Runs `goal` greedily from a reset with `seed` (the start heading). Appends the body centre
/// after the reset and after every env step to `path` if given.
pub fn run_greedy(
    sim: &mut Sim,
    policy: &mut Policy,
    goal: Goal,
    seed: u64,
    path: Option<&mut Vec<[f32; 3]>>,
) -> Result<GreedyEpisode, SimError> {
    run_episode(sim, &mut |_, obs| policy.greedy(obs), goal, seed, path)
}

/// Runs `goal` as [`run_greedy`] does, with `act` choosing every action from the simulator and
/// the observation (a policy, or a hand-written controller as a reference).
pub fn run_episode(
    sim: &mut Sim,
    act: &mut dyn FnMut(&Sim, &Obs) -> Action,
    goal: Goal,
    seed: u64,
    mut path: Option<&mut Vec<[f32; 3]>>,
) -> Result<GreedyEpisode, SimError> {
    let mut obs = sim.reset(goal, seed)?;
    let mut episode_return = 0.0;
    let mut term_sums = [0.0f64; 6];
    let mut steps = 0;
    if let Some(p) = path.as_mut() {
        p.push(sim.body_position());
    }
    let outcome = loop {
        let action = act(sim, &obs);
        let s = sim.step(&action)?;
        steps += 1;
        episode_return += f64::from(s.reward);
        let t = s.terms;
        for (sum, r) in term_sums
            .iter_mut()
            .zip([t.r1, t.r2, t.r3, t.r4, t.r5, t.r6])
        {
            *sum += f64::from(r);
        }
        obs = s.obs;
        if let Some(p) = path.as_mut() {
            p.push(sim.body_position());
        }
        if let Some(outcome) = Outcome::of_terminal(s.reached, s.flags.out_of_bounds) {
            break outcome;
        }
        if s.truncated || s.terminal {
            break Outcome::Truncated;
        }
    };
    let p = sim.body_position();
    Ok(GreedyEpisode {
        outcome,
        steps,
        episode_return,
        final_distance_m: (p[0] - goal[0]).hypot(p[1] - goal[1]),
        final_position: [p[0], p[1]],
        term_sums,
    })
}

/// One checkpoint's part of an [`Ensemble`]: its policy, its critics, and the exploration
/// noise of a TD3 policy's drawn candidates.
#[derive(Clone, Debug)]
pub struct Member {
    pub policy: Policy,
    pub critics: Critics,
    pub td3_noise_std: f32,
}

/// Policies whose critics choose the action: at each env step every member proposes its greedy
/// action and `candidates − 1` actions drawn as it explores, and the candidate with the highest
/// sum over the members of min(Q1, Q2) is run. One member with one candidate is its greedy
/// policy. The draws are seeded by [`Ensemble::reset`], so an evaluation is reproducible.
#[derive(Clone, Debug)]
pub struct Ensemble {
    members: Vec<Member>,
    candidates: usize,
    rng: ChaCha8Rng,
    proposals: Vec<Action>,
    noise: [f32; ACTION_DIM],
    /// Env steps at which each member's proposal was run.
    chosen: Vec<u64>,
}

impl Ensemble {
    /// `members` must not be empty, nor `candidates` 0 (the caller's arguments are checked).
    pub fn new(members: Vec<Member>, candidates: usize) -> Self {
        assert!(!members.is_empty() && candidates > 0, "an empty ensemble");
        Self {
            chosen: vec![0; members.len()],
            proposals: Vec::with_capacity(members.len() * candidates),
            members,
            candidates,
            rng: ChaCha8Rng::seed_from_u64(0),
            noise: [0.0; ACTION_DIM],
        }
    }

    /// Reseeds the draws of the candidates for the episode with reset seed `seed`.
    pub fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Env steps at which each member's proposal was run, in the members' order.
    pub fn chosen(&self) -> &[u64] {
        &self.chosen
    }

    pub fn act(&mut self, obs: &Obs) -> Action {
        self.proposals.clear();
        for m in &mut self.members {
            self.proposals.push(m.policy.greedy(obs));
            for _ in 1..self.candidates {
                fill_standard_normals(&mut self.rng, &mut self.noise);
                self.proposals
                    .push(m.policy.explore(obs, &self.noise, m.td3_noise_std));
            }
        }
        if self.proposals.len() == 1 {
            self.chosen[0] += 1;
            return self.proposals[0];
        }
        let mut best = (0, f32::NEG_INFINITY);
        for (i, a) in self.proposals.iter().enumerate() {
            let score: f32 = self
                .members
                .iter_mut()
                .map(|m| m.critics.value(obs, a))
                .sum();
            if score > best.1 {
                best = (i, score);
            }
        }
        self.chosen[best.0 / self.candidates] += 1;
        self.proposals[best.0]
    }
}

#[cfg(test)]
mod tests {
    use lalb_proto::{
        Algorithm, CriticNet, CriticWeights, Dense, NetworkInput, OBS_DIM, PolicyWeights,
    };

    use super::*;

    fn dense(inputs: usize, outputs: usize, weights: Vec<f32>, bias: Vec<f32>) -> Dense {
        assert_eq!((weights.len(), bias.len()), (inputs * outputs, outputs));
        Dense {
            inputs: inputs as u32,
            outputs: outputs as u32,
            weights,
            bias,
        }
    }

    /// A TD3 policy whose greedy action is tanh(`mean`) in every joint, whatever it observes.
    fn constant_policy(mean: f32) -> Policy {
        Policy::new(PolicyWeights {
            run_id: "t".into(),
            learner_incarnation: 1,
            policy_version: 1,
            opt_steps: 1,
            algorithm: Algorithm::Td3,
            input: NetworkInput::Observation,
            hidden: Vec::new(),
            mean: dense(
                OBS_DIM,
                ACTION_DIM,
                vec![0.0; OBS_DIM * ACTION_DIM],
                vec![mean; ACTION_DIM],
            ),
            log_std: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap()
    }

    /// Critics that rate an action by `sign` times the sum of its values.
    fn summing_critics(sign: f32) -> Critics {
        let n = OBS_DIM + ACTION_DIM;
        let mut w = vec![0.0; n];
        w[OBS_DIM..].fill(sign);
        let net = CriticNet {
            hidden: Vec::new(),
            out: dense(n, 1, w, vec![0.0]),
        };
        Critics::new(CriticWeights {
            input: NetworkInput::Observation,
            q1: net.clone(),
            q2: net,
        })
        .unwrap()
    }

    fn member(mean: f32, sign: f32, td3_noise_std: f32) -> Member {
        Member {
            policy: constant_policy(mean),
            critics: summing_critics(sign),
            td3_noise_std,
        }
    }

    #[test]
    fn the_critics_choose_the_proposal_they_rate_highest() {
        let obs = [0.0; OBS_DIM];
        let mut e = Ensemble::new(vec![member(-0.5, 1.0, 0.0), member(0.5, 1.0, 0.0)], 1);
        assert_eq!(e.act(&obs), [0.5f32.tanh(); ACTION_DIM]);
        // Critics that prefer small actions choose the first member's; the mean over both
        // members' critics decides: here 1 + (−3) < 0 prefers small actions too.
        let mut e = Ensemble::new(vec![member(-0.5, -3.0, 0.0), member(0.5, 1.0, 0.0)], 1);
        assert_eq!(e.act(&obs), [(-0.5f32).tanh(); ACTION_DIM]);
        e.act(&obs);
        assert_eq!(e.chosen(), [2, 0]);
    }

    #[test]
    fn drawn_candidates_are_rated_and_seeded() {
        let obs = [0.0; OBS_DIM];
        let run = |seed| {
            let mut e = Ensemble::new(vec![member(0.0, 1.0, 0.3)], 8);
            e.reset(seed);
            (0..5).map(|_| e.act(&obs)).collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        // The greedy action sums to 0; of 8 candidates the critics prefer a drawn one whose
        // values sum higher.
        for action in &a {
            assert!(action.iter().sum::<f32>() > 0.0, "{action:?}");
        }
    }
}
