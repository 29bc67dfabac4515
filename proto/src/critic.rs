//! The twin critics of a checkpoint with a plain forward pass (no tensor library), for
//! evaluation that lets the critics choose among candidate actions (`lalb eval` with several
//! checkpoints or `--candidates`). Training never reads these: the learner's critics are burn's.

use crate::features::NetworkInput;
use crate::layout::{ACTION_DIM, OBS_DIM, Obs};
use crate::policy::{Dense, PolicyError, relu_layers};

/// One critic: ReLU hidden layers, then one output, reading the network input and the action.
#[derive(Clone, Debug, PartialEq)]
pub struct CriticNet {
    pub hidden: Vec<Dense>,
    pub out: Dense,
}

/// Both critics of a learner, and what their first layers read besides the action.
#[derive(Clone, Debug, PartialEq)]
pub struct CriticWeights {
    pub input: NetworkInput,
    pub q1: CriticNet,
    pub q2: CriticNet,
}

impl CriticWeights {
    /// Checks the chain of shapes of both critics (network input and action in, one value out)
    /// and that every weight is finite.
    pub fn validate(&self) -> Result<(), PolicyError> {
        for (name, net) in [("q1", &self.q1), ("q2", &self.q2)] {
            let mut inputs = (self.input.dim(OBS_DIM) + ACTION_DIM) as u32;
            for (i, layer) in net.hidden.iter().enumerate() {
                layer.check(format!("{name}.hidden.{i}"), inputs)?;
                inputs = layer.outputs;
            }
            net.out.check(format!("{name}.out"), inputs)?;
            if net.out.outputs != 1 {
                return Err(PolicyError::Outputs {
                    layer: format!("{name}.out"),
                    outputs: net.out.outputs,
                    expected: 1,
                });
            }
        }
        Ok(())
    }
}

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

#[cfg(test)]
mod tests {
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
}
