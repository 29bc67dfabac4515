//! Choosing actions with critics: a checkpoint's twin critics with a plain forward pass (no
//! tensor library), and an ensemble of checkpoints whose critics pick, at each env step, among
//! the members' greedy and drawn actions (`lalb eval` with several checkpoints or
//! `--candidates`).

use lalb_learner::critics::{CriticNet, CriticWeights};
use lalb_proto::policy::{PolicyError, fill_standard_normals, relu_layers};
use lalb_proto::{ACTION_DIM, Action, OBS_DIM, Obs, Policy};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Validated critics with their scratch space: `value` allocates nothing.
#[derive(Clone, Debug)]
pub struct Critics {
    weights: CriticWeights,
    input: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Critics {
    pub fn new(weights: CriticWeights) -> Result<Self, PolicyError> {
        weights.validate()?;
        let input = weights.input.dim(OBS_DIM) + ACTION_DIM;
        let width = [&weights.q1, &weights.q2]
            .iter()
            .flat_map(|n| n.hidden.iter().map(|l| l.outputs as usize))
            .max()
            .unwrap_or(0)
            .max(input);
        Ok(Self {
            weights,
            input: vec![0.0; input],
            a: vec![0.0; width],
            b: vec![0.0; width],
        })
    }

    /// min(Q1, Q2) of `action` at `obs`: the value SAC's and TD3's targets use.
    pub fn value(&mut self, obs: &Obs, action: &[f32; ACTION_DIM]) -> f32 {
        let encoded = self.weights.input.dim(OBS_DIM);
        self.weights.input.encode_into(obs, &mut self.input);
        self.input[encoded..].copy_from_slice(action);
        let (q1, q2) = (
            forward(&self.weights.q1, &self.input, &mut self.a, &mut self.b),
            forward(&self.weights.q2, &self.input, &mut self.a, &mut self.b),
        );
        q1.min(q2)
    }
}

fn forward(net: &CriticNet, input: &[f32], a: &mut Vec<f32>, b: &mut Vec<f32>) -> f32 {
    a[..input.len()].copy_from_slice(input);
    let width = relu_layers(&net.hidden, a, b, input.len());
    let mut out = [0.0];
    net.out.forward(&a[..width], &mut out);
    out[0]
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
    use lalb_proto::{Algorithm, Dense, NetworkInput, PolicyWeights};

    use super::*;

    fn dense(inputs: u32, outputs: u32, w: f32) -> Dense {
        Dense {
            inputs,
            outputs,
            weights: vec![w; (inputs * outputs) as usize],
            bias: vec![0.0; outputs as usize],
        }
    }

    fn critics(w1: f32, w2: f32) -> CriticWeights {
        let inputs = (OBS_DIM + ACTION_DIM) as u32;
        let net = |w| CriticNet {
            hidden: vec![dense(inputs, 4, w)],
            out: dense(4, 1, 1.0),
        };
        CriticWeights {
            input: NetworkInput::Observation,
            q1: net(w1),
            q2: net(w2),
        }
    }

    #[test]
    fn the_value_is_the_smaller_critic() {
        let mut c = Critics::new(critics(0.5, 0.25)).unwrap();
        let obs = [1.0; OBS_DIM];
        let action = [1.0; ACTION_DIM];
        // Each hidden unit sums 61 inputs of 1 times w; four of them feed the output.
        let n = (OBS_DIM + ACTION_DIM) as f32;
        assert!((c.value(&obs, &action) - 4.0 * 0.25 * n).abs() < 1e-3);
        // An action of zeros takes the action's share out of every hidden unit.
        let v = c.value(&obs, &[0.0; ACTION_DIM]);
        assert!((v - 4.0 * 0.25 * OBS_DIM as f32).abs() < 1e-3, "{v}");
    }

    #[test]
    fn a_critic_of_the_wrong_shape_is_refused_by_layer() {
        let mut w = critics(0.1, 0.1);
        w.q2.out = dense(4, 2, 1.0);
        let e = Critics::new(w).unwrap_err().to_string();
        assert!(e.contains("q2.out") && e.contains("2 outputs"), "{e}");
        let mut w = critics(0.1, 0.1);
        w.q1.hidden[0].weights[3] = f32::NAN;
        let e = Critics::new(w).unwrap_err().to_string();
        assert!(e.contains("q1.hidden.0") && e.contains("NaN"), "{e}");
    }

    fn dense_of(inputs: usize, outputs: usize, weights: Vec<f32>, bias: Vec<f32>) -> Dense {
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
            mean: dense_of(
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
            out: dense_of(n, 1, w, vec![0.0]),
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
