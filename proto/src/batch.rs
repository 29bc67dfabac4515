//! The minibatch: what the replay server samples and the learner trains on.

use serde::{Deserialize, Serialize};

use crate::layout::{ACTION_DIM, OBS_DIM};

/// Largest minibatch a message may carry, in transitions.
pub const MAX_BATCH_TRANSITIONS: usize = 65_536;

/// `n` transitions in struct-of-arrays layout, row-major: transition `i` is
/// `obs[i * OBS_DIM..]`, `actions[i * ACTION_DIM..]`, `rewards[i]`, `next_obs[i * OBS_DIM..]`,
/// `masks[i]`. The observations already carry each transition's goal in s2.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 0 where the transition ends in a true terminal (goal reached, out of bounds), else 1.
    pub masks: Vec<f32>,
    /// 1 where the action is a demonstration's (the gait's), else 0.
    pub demos: Vec<f32>,
}

/// Why a batch cannot be trained on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    #[error("batch is empty")]
    Empty,
    #[error("batch has {len} transitions, more than the limit of {MAX_BATCH_TRANSITIONS}")]
    TooLarge { len: usize },
    #[error("batch field {field} has {found} values, expected {expected} for {len} transitions")]
    Length {
        field: &'static str,
        len: usize,
        expected: usize,
        found: usize,
    },
    #[error("batch field {field} has a non-finite value {value} at index {index}")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("batch {field} {index} is {value}, expected 0 or 1")]
    Flag {
        field: &'static str,
        index: usize,
        value: f32,
    },
}

impl Batch {
    /// An empty batch with room for `n` transitions.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            obs: Vec::with_capacity(n * OBS_DIM),
            actions: Vec::with_capacity(n * ACTION_DIM),
            rewards: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * OBS_DIM),
            masks: Vec::with_capacity(n),
            demos: Vec::with_capacity(n),
        }
    }

    /// Transitions in the batch (the length of `rewards`).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Empties the batch and keeps its allocations.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.next_obs.clear();
        self.masks.clear();
        self.demos.clear();
    }

    /// Checks shapes, finiteness and that every mask is 0 or 1, for the robot's observation
    /// and action sizes.
    pub fn validate(&self) -> Result<(), BatchError> {
        self.validate_dims(OBS_DIM, ACTION_DIM)
    }

    /// [`Batch::validate`] for other observation and action sizes (a learner trained on
    /// another task).
    pub fn validate_dims(&self, obs_dim: usize, action_dim: usize) -> Result<(), BatchError> {
        let len = self.len();
        if len == 0 {
            return Err(BatchError::Empty);
        }
        if len > MAX_BATCH_TRANSITIONS {
            return Err(BatchError::TooLarge { len });
        }
        let shapes = [
            ("obs", len * obs_dim, self.obs.len()),
            ("actions", len * action_dim, self.actions.len()),
            ("next_obs", len * obs_dim, self.next_obs.len()),
            ("masks", len, self.masks.len()),
            ("demos", len, self.demos.len()),
        ];
        for (field, expected, found) in shapes {
            if expected != found {
                return Err(BatchError::Length {
                    field,
                    len,
                    expected,
                    found,
                });
            }
        }
        let floats: [(&'static str, &[f32]); 4] = [
            ("obs", &self.obs),
            ("actions", &self.actions),
            ("rewards", &self.rewards),
            ("next_obs", &self.next_obs),
        ];
        for (field, values) in floats {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(BatchError::NonFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        for (field, values) in [("mask", &self.masks), ("demo", &self.demos)] {
            if let Some((index, &value)) = values
                .iter()
                .enumerate()
                .find(|(_, m)| **m != 0.0 && **m != 1.0)
            {
                return Err(BatchError::Flag {
                    field,
                    index,
                    value,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize) -> Batch {
        Batch {
            obs: vec![0.5; n * OBS_DIM],
            actions: vec![-0.5; n * ACTION_DIM],
            rewards: vec![1.0; n],
            next_obs: vec![0.25; n * OBS_DIM],
            masks: vec![1.0; n],
            demos: vec![0.0; n],
        }
    }

    #[test]
    fn a_well_formed_batch_passes() {
        batch(3).validate().unwrap();
    }

    #[test]
    fn each_defect_is_named() {
        assert_eq!(Batch::default().validate(), Err(BatchError::Empty));
        let mut b = batch(3);
        b.next_obs.pop();
        let e = b.validate().unwrap_err();
        assert!(
            matches!(
                e,
                BatchError::Length {
                    field: "next_obs",
                    ..
                }
            ),
            "{e}"
        );
        let mut b = batch(3);
        b.rewards[2] = f32::INFINITY;
        assert_eq!(
            b.validate(),
            Err(BatchError::NonFinite {
                field: "rewards",
                index: 2,
                value: f32::INFINITY
            })
        );
        let mut b = batch(3);
        b.masks[1] = 0.5;
        assert!(b.validate().unwrap_err().to_string().contains("0.5"));
    }
}
