//! The policy an actor runs: the actor network's weights as the learner publishes them, and a
//! plain forward pass over them (no tensor library, no autodiff: a few µs per observation).

use serde::{Deserialize, Serialize};

use crate::features::NetworkInput;
use crate::layout::{ACTION_DIM, OBS_DIM, Obs};

/// Largest hidden width a message may carry.
pub const MAX_WIDTH: usize = 1024;
/// Most hidden layers a message may carry (with `MAX_WIDTH`, a message stays under 17 MB).
pub const MAX_HIDDEN_LAYERS: usize = 4;

/// Which algorithm trained the policy; it decides how the actor explores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Stochastic: a = tanh(mean + std · ε), ε ~ N(0, 1); greedy a = tanh(mean).
    Sac,
    /// Deterministic: a = tanh(mean), plus Gaussian exploration noise, clipped to [-1, 1].
    Td3,
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Self::Sac => "sac",
            Self::Td3 => "td3",
        }
    }
}

/// A fully connected layer, y = x · W + b, W stored row-major as `inputs × outputs`
/// (burn's `Linear` layout).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    pub inputs: u32,
    pub outputs: u32,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The actor network: ReLU hidden layers, then a mean head and (SAC) a log-std head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    pub run_id: String,
    /// Which start of the learner published it: larger for every later start, so with the
    /// version it names a policy across learner restarts (see [`PolicyId`]).
    pub learner_incarnation: u64,
    /// Increases with every publication of one learner start (0 is never published: it means
    /// "random"). A resumed learner counts again from its checkpoint's optimiser steps.
    pub policy_version: u64,
    /// Optimiser steps the learner had taken when it exported these weights.
    pub opt_steps: u64,
    pub algorithm: Algorithm,
    /// What the first layer reads: the observation, or the features computed from it.
    pub input: NetworkInput,
    pub hidden: Vec<Dense>,
    pub mean: Dense,
    /// SAC's log-std head; absent for TD3.
    pub log_std: Option<Dense>,
    /// The clamp applied to the log-std head's output.
    pub log_std_min: f32,
    pub log_std_max: f32,
}

/// Why policy weights are refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("network layer {layer} is {inputs} → {outputs}, expected {expected_inputs} inputs")]
    Chain {
        layer: String,
        inputs: u32,
        outputs: u32,
        expected_inputs: u32,
    },
    #[error("network layer {layer} has {outputs} outputs, expected {expected}")]
    Outputs {
        layer: String,
        outputs: u32,
        expected: usize,
    },
    #[error("network layer {layer} has {found} {what}, expected {expected}")]
    Length {
        layer: String,
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("network layer {layer} has a non-finite {what} {value} at index {index}")]
    NonFinite {
        layer: String,
        what: &'static str,
        index: usize,
        value: f32,
    },
    #[error("policy has {found} hidden layers, at most {MAX_HIDDEN_LAYERS} allowed")]
    Depth { found: usize },
    #[error("network layer {layer} is {width} wide, at most {MAX_WIDTH} allowed")]
    Width { layer: String, width: u32 },
    #[error("policy {algorithm:?} {reason}")]
    Heads {
        algorithm: Algorithm,
        reason: &'static str,
    },
    #[error("policy log-std clamp [{min}, {max}] is not a finite interval")]
    LogStdRange { min: f32, max: f32 },
    #[error(
        "policy run id is {len} bytes long, more than {}",
        crate::episode::MAX_NAME_LEN
    )]
    NameTooLong { len: usize },
}

impl Dense {
    /// Checks that the layer reads `expected_inputs` values, its shapes agree and every value is
    /// finite; `layer` names it in the error.
    pub fn check(&self, layer: String, expected_inputs: u32) -> Result<(), PolicyError> {
        if self.inputs != expected_inputs {
            return Err(PolicyError::Chain {
                layer,
                inputs: self.inputs,
                outputs: self.outputs,
                expected_inputs,
            });
        }
        if self.outputs as usize > MAX_WIDTH || self.outputs == 0 {
            return Err(PolicyError::Width {
                layer,
                width: self.outputs,
            });
        }
        let (i, o) = (self.inputs as usize, self.outputs as usize);
        for (what, expected, values) in
            [("weights", i * o, &self.weights), ("biases", o, &self.bias)]
        {
            if values.len() != expected {
                return Err(PolicyError::Length {
                    layer,
                    what,
                    expected,
                    found: values.len(),
                });
            }
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(PolicyError::NonFinite {
                    layer,
                    what,
                    index,
                    value,
                });
            }
        }
        Ok(())
    }

    /// y = x · W + b, accumulated row by row of W (an axpy per input, which vectorises).
    #[inline]
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        let o = self.outputs as usize;
        y[..o].copy_from_slice(&self.bias);
        for (xi, row) in x.iter().zip(self.weights.chunks_exact(o)) {
            for (yj, wij) in y[..o].iter_mut().zip(row) {
                *yj += xi * wij;
            }
        }
    }
}

/// A policy's identity in a run: the learner start that published it, then its version. A
/// later start's policy is newer than any of an earlier start, whatever their versions: a
/// learner resumed from an older checkpoint publishes versions an actor has seen before.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PolicyId {
    pub learner_incarnation: u64,
    pub policy_version: u64,
}

impl std::fmt::Display for PolicyId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "version {} of learner start {}",
            self.policy_version, self.learner_incarnation
        )
    }
}

impl PolicyWeights {
    pub fn id(&self) -> PolicyId {
        PolicyId {
            learner_incarnation: self.learner_incarnation,
            policy_version: self.policy_version,
        }
    }

    /// Checks the chain of shapes, the heads the algorithm needs, finiteness and size limits.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.run_id.len() > crate::episode::MAX_NAME_LEN {
            return Err(PolicyError::NameTooLong {
                len: self.run_id.len(),
            });
        }
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            return Err(PolicyError::Depth {
                found: self.hidden.len(),
            });
        }
        let mut inputs = self.input.dim(OBS_DIM) as u32;
        for (i, layer) in self.hidden.iter().enumerate() {
            layer.check(format!("hidden.{i}"), inputs)?;
            inputs = layer.outputs;
        }
        let heads = [
            ("mean", Some(&self.mean)),
            ("log_std", self.log_std.as_ref()),
        ];
        for (name, head) in heads {
            let Some(head) = head else { continue };
            head.check(name.into(), inputs)?;
            if head.outputs as usize != ACTION_DIM {
                return Err(PolicyError::Outputs {
                    layer: name.into(),
                    outputs: head.outputs,
                    expected: ACTION_DIM,
                });
            }
        }
        match (self.algorithm, &self.log_std) {
            (Algorithm::Sac, None) => {
                return Err(PolicyError::Heads {
                    algorithm: self.algorithm,
                    reason: "needs a log-std head",
                });
            }
            (Algorithm::Td3, Some(_)) => {
                return Err(PolicyError::Heads {
                    algorithm: self.algorithm,
                    reason: "has no log-std head",
                });
            }
            _ => {}
        }
        if !(self.log_std_min.is_finite()
            && self.log_std_max.is_finite()
            && self.log_std_min <= self.log_std_max)
        {
            return Err(PolicyError::LogStdRange {
                min: self.log_std_min,
                max: self.log_std_max,
            });
        }
        Ok(())
    }
}

/// Runs the first `width` values of `a` through ReLU `layers`, leaving the result in `a` (`b` is
/// scratch); returns its width. Both buffers must hold the widest layer.
pub fn relu_layers(
    layers: &[Dense],
    a: &mut Vec<f32>,
    b: &mut Vec<f32>,
    mut width: usize,
) -> usize {
    for layer in layers {
        layer.forward(&a[..width], b);
        width = layer.outputs as usize;
        for v in &mut b[..width] {
            *v = v.max(0.0);
        }
        std::mem::swap(a, b);
    }
    width
}

/// The actor network's output for one observation, before squashing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyOutput {
    pub mean: [f32; ACTION_DIM],
    /// Clamped log-std (SAC); zeros for TD3.
    pub log_std: [f32; ACTION_DIM],
}

/// A validated policy with its scratch space: `forward` allocates nothing.
#[derive(Clone, Debug)]
pub struct Policy {
    weights: PolicyWeights,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Policy {
    pub fn new(weights: PolicyWeights) -> Result<Self, PolicyError> {
        weights.validate()?;
        let width = weights
            .hidden
            .iter()
            .map(|l| l.outputs as usize)
            .max()
            .unwrap_or(0)
            .max(weights.input.dim(OBS_DIM));
        Ok(Self {
            weights,
            a: vec![0.0; width],
            b: vec![0.0; width],
        })
    }

    pub fn weights(&self) -> &PolicyWeights {
        &self.weights
    }

    pub fn algorithm(&self) -> Algorithm {
        self.weights.algorithm
    }

    pub fn policy_version(&self) -> u64 {
        self.weights.policy_version
    }

    /// The network's mean and log-std for one observation.
    pub fn forward(&mut self, obs: &Obs) -> PolicyOutput {
        let w = &self.weights;
        w.input.encode_into(obs, &mut self.a);
        let width = relu_layers(&w.hidden, &mut self.a, &mut self.b, w.input.dim(OBS_DIM));
        let x = &self.a[..width];
        let mut out = PolicyOutput {
            mean: [0.0; ACTION_DIM],
            log_std: [0.0; ACTION_DIM],
        };
        w.mean.forward(x, &mut out.mean);
        if let Some(head) = &w.log_std {
            head.forward(x, &mut out.log_std);
            for v in &mut out.log_std {
                *v = v.clamp(w.log_std_min, w.log_std_max);
            }
        }
        out
    }

    /// The greedy action, tanh(mean): what evaluation runs.
    pub fn greedy(&mut self, obs: &Obs) -> [f32; ACTION_DIM] {
        self.forward(obs).mean.map(f32::tanh)
    }

    /// The exploring action for standard-normal draws `noise`: SAC samples tanh(mean + std·ε);
    /// TD3 adds `td3_noise_std`·ε to tanh(mean) and clips to [-1, 1].
    pub fn explore(
        &mut self,
        obs: &Obs,
        noise: &[f32; ACTION_DIM],
        td3_noise_std: f32,
    ) -> [f32; ACTION_DIM] {
        let out = self.forward(obs);
        let mut a = [0.0; ACTION_DIM];
        for i in 0..ACTION_DIM {
            a[i] = match self.weights.algorithm {
                Algorithm::Sac => (out.mean[i] + out.log_std[i].exp() * noise[i]).tanh(),
                Algorithm::Td3 => (out.mean[i].tanh() + td3_noise_std * noise[i]).clamp(-1.0, 1.0),
            };
        }
        a
    }
}

/// Fills `out` with standard normal draws (Box–Muller, both outputs used): the noise of the
/// updates and of an exploring actor.
pub fn fill_standard_normals(rng: &mut impl rand::Rng, out: &mut [f32]) {
    for pair in out.chunks_mut(2) {
        let u1: f32 = 1.0 - rng.random::<f32>(); // (0, 1]: ln is finite
        let u2: f32 = rng.random();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f32::consts::PI * u2).sin_cos();
        pair[0] = r * c;
        if let Some(second) = pair.get_mut(1) {
            *second = r * s;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn dense(inputs: usize, outputs: usize, seed: u32) -> Dense {
        // A small deterministic pseudo-random fill, scaled like a default initialisation.
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32 - 0.5) * 2.0 / (inputs as f32).sqrt()
        };
        Dense {
            inputs: inputs as u32,
            outputs: outputs as u32,
            weights: (0..inputs * outputs).map(|_| next()).collect(),
            bias: (0..outputs).map(|_| next()).collect(),
        }
    }

    pub(crate) fn sample_weights(algorithm: Algorithm, width: usize) -> PolicyWeights {
        PolicyWeights {
            run_id: "run-1".into(),
            learner_incarnation: 1,
            policy_version: 3,
            opt_steps: 1000,
            algorithm,
            input: NetworkInput::Observation,
            hidden: vec![dense(OBS_DIM, width, 1), dense(width, width, 2)],
            mean: dense(width, ACTION_DIM, 3),
            log_std: (algorithm == Algorithm::Sac).then(|| dense(width, ACTION_DIM, 4)),
            log_std_min: -20.0,
            log_std_max: 2.0,
        }
    }

    /// The forward pass written out with f64 sums, to compare against.
    fn reference(w: &PolicyWeights, obs: &Obs) -> Vec<f64> {
        let layer = |l: &Dense, x: &[f64], relu: bool| -> Vec<f64> {
            (0..l.outputs as usize)
                .map(|o| {
                    let s: f64 = l.bias[o] as f64
                        + x.iter()
                            .enumerate()
                            .map(|(i, xi)| xi * l.weights[i * l.outputs as usize + o] as f64)
                            .sum::<f64>();
                    if relu { s.max(0.0) } else { s }
                })
                .collect()
        };
        let input = w.input.encode_rows(obs, OBS_DIM);
        let mut x: Vec<f64> = input.iter().map(|&v| v as f64).collect();
        for l in &w.hidden {
            x = layer(l, &x, true);
        }
        layer(&w.mean, &x, false)
    }

    #[test]
    fn a_later_learner_start_is_newer_whatever_its_version() {
        let id = |learner_incarnation, policy_version| PolicyId {
            learner_incarnation,
            policy_version,
        };
        // Resumed from an older checkpoint: 29,550 of start 2 replaces 31,650 of start 1.
        assert!(id(2, 29_550) > id(1, 31_650));
        assert!(id(2, 29_560) > id(2, 29_550));
        assert_eq!(sample_weights(Algorithm::Sac, 8).id(), id(1, 3));
        assert_eq!(id(7, 12).to_string(), "version 12 of learner start 7");
    }

    #[test]
    fn forward_matches_a_direct_computation() {
        let w = sample_weights(Algorithm::Sac, 64);
        let mut policy = Policy::new(w.clone()).unwrap();
        let obs: Obs = std::array::from_fn(|i| (i as f32 * 0.37).sin());
        let out = policy.forward(&obs);
        for (a, b) in out.mean.iter().zip(reference(&w, &obs)) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
        let greedy = policy.greedy(&obs);
        assert_eq!(greedy, out.mean.map(f32::tanh));
        // With zero noise SAC explores at tanh(mean); TD3's noise is clipped into [-1, 1].
        assert_eq!(policy.explore(&obs, &[0.0; ACTION_DIM], 0.1), greedy);
        let mut td3 = Policy::new(sample_weights(Algorithm::Td3, 64)).unwrap();
        let a = td3.explore(&obs, &[30.0; ACTION_DIM], 0.1);
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn a_policy_on_features_reads_them() {
        let mut w = sample_weights(Algorithm::Sac, 32);
        w.input = NetworkInput::Features;
        // A first layer sized for the observation does not fit the features.
        let e = Policy::new(w.clone()).unwrap_err();
        assert!(e.to_string().contains("expected 82 inputs"), "{e}");
        w.hidden[0] = dense(crate::FEATURE_DIM, 32, 1);
        let mut policy = Policy::new(w.clone()).unwrap();
        let obs: Obs = std::array::from_fn(|i| (i as f32 * 0.37).sin());
        let out = policy.forward(&obs);
        for (a, b) in out.mean.iter().zip(reference(&w, &obs)) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn malformed_weights_are_refused_by_layer() {
        let mut w = sample_weights(Algorithm::Sac, 32);
        w.hidden[1].inputs = 31;
        let e = Policy::new(w).unwrap_err();
        assert!(e.to_string().contains("hidden.1"), "{e}");
        let mut w = sample_weights(Algorithm::Sac, 32);
        w.mean.weights[5] = f32::NAN;
        assert!(matches!(
            w.validate(),
            Err(PolicyError::NonFinite { index: 5, .. })
        ));
        let mut w = sample_weights(Algorithm::Sac, 32);
        w.log_std = None;
        assert!(matches!(w.validate(), Err(PolicyError::Heads { .. })));
        let mut w = sample_weights(Algorithm::Td3, 32);
        w.mean = dense(32, 11, 9);
        assert!(w.validate().unwrap_err().to_string().contains("11 outputs"));
    }
}
