//! The contract between lalb processes: the observation and action layouts, the reward and the
//! goal relabelling it implies, the messages that cross the wire and their versioned codec.
//!
//! Every process links this crate, so an actor, the replay server and the learner agree on what
//! a transition means by construction.

pub mod batch;
pub mod codec;
pub mod digest;
pub mod episode;
pub mod eval;
pub mod features;
pub mod keys;
pub mod layout;
pub mod policy;
pub mod reward;
pub mod sample;
pub mod signature;
pub mod text;

pub use batch::{Batch, BatchError};
pub use codec::{DecodeError, FORMAT_VERSION, Message, MessageKind, decode, encode, peek_version};
pub use episode::{Episode, EpisodeError, Outcome};
pub use eval::{
    EvalError, EvalReply, EvalRequest, EvalSettings, EvalTarget, EvalTargetResult, TargetEpisode,
};
pub use features::{FEATURE_DIM, NetworkInput};
pub use layout::{
    ACTION_DIM, Action, GOAL_DIM, Goal, JOINTS, LEGS, OBS_DIM, Obs, THREAT_OBSTACLES,
};
pub use policy::{Algorithm, Dense, Policy, PolicyError, PolicyId, PolicyOutput, PolicyWeights};
pub use reward::{
    GoalFreeTerms, GoalReward, GoalTerms, Relabelled, RewardParams, StepFlags, goal_reward, relabel,
};
pub use sample::{SampleError, SampleRequest, SampleWait};
pub use signature::{PolicySigner, PolicyVerifier, SignatureError};
