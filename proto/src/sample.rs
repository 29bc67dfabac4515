//! The learner's side of the replay server's sample queryable: a request for a minibatch, and
//! the rate limiter's answer when there is none to give yet.

use serde::{Deserialize, Serialize};

use crate::batch::MAX_BATCH_TRANSITIONS;

/// Asks the replay server for one uniformly sampled minibatch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleRequest {
    /// Transitions wanted, 1 ..= [`MAX_BATCH_TRANSITIONS`].
    pub batch_size: u32,
}

/// The replay server's error reply when its rate limiter holds sampling back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleWait {
    /// The limiter's reason, for logs.
    pub reason: String,
    /// Env steps the actors must still store before this request could be answered.
    pub env_steps_needed: u64,
    /// Transitions the buffer holds now.
    pub transitions: u64,
}

/// Why a sample request or a wait reply is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("sample request for {0} transitions; it must be 1 ..= {MAX_BATCH_TRANSITIONS}")]
    BatchSize(u32),
    #[error("sample wait reason of {0} bytes, over the limit of {MAX_REASON_LEN}")]
    Reason(usize),
}

/// Longest reason a wait reply may carry, in bytes.
pub const MAX_REASON_LEN: usize = 512;

impl SampleRequest {
    pub fn validate(&self) -> Result<(), SampleError> {
        if self.batch_size == 0 || self.batch_size as usize > MAX_BATCH_TRANSITIONS {
            return Err(SampleError::BatchSize(self.batch_size));
        }
        Ok(())
    }
}

impl SampleWait {
    pub fn validate(&self) -> Result<(), SampleError> {
        if self.reason.len() > MAX_REASON_LEN {
            return Err(SampleError::Reason(self.reason.len()));
        }
        Ok(())
    }
}
