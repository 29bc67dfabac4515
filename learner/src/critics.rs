//! The learner's twin critics as plain weights, for evaluation that lets the critics choose
//! among candidate actions (`lalb eval` with several checkpoints or `--candidates`, whose
//! forward pass is `lalb_eval::critics`). Training never reads these: its critics are burn's.

use lalb_proto::features::NetworkInput;
use lalb_proto::layout::{ACTION_DIM, OBS_DIM};
use lalb_proto::policy::{Dense, PolicyError};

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
