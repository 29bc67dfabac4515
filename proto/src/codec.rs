//! The versioned wire codec.
//!
//! Every message is `[format version: u16 LE][message kind: u8][bincode 2 payload]`. Decoding
//! checks the size limit before anything else, then the version and the kind, then decodes, then
//! refuses trailing bytes, then validates the message (lengths, finiteness, ranges). Every failure
//! is a typed [`DecodeError`]; nothing panics on hostile input.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::batch::{Batch, BatchError, MAX_BATCH_TRANSITIONS};
use crate::episode::{Episode, EpisodeError, MAX_EPISODE_STEPS};
use crate::eval::{EvalError, EvalReply, EvalRequest, MAX_EVAL_TARGETS, MAX_NAME_LEN};
use crate::layout::{ACTION_DIM, OBS_DIM};
use crate::policy::{MAX_HIDDEN_LAYERS, MAX_WIDTH, PolicyError, PolicyWeights};
use crate::sample::{SampleError, SampleRequest, SampleWait};

/// The wire format version this build speaks. Bump it on any change to a message's layout.
/// 2: episodes say whether they are demonstrations; batches carry which transitions are.
/// 3: policy weights say what their first layer reads (`PolicyWeights::input`).
/// 4: episodes say from which env step the demonstrator drove (`Episode::demonstration_from`).
/// 5: evaluation requests and episodes carry their layout's fingerprint
///    (`EvalRequest::env_digest`, `Episode::env_digest`).
/// 6: episodes carry the fingerprint of their simulator settings (`Episode::sim_digest`).
/// 7: evaluation requests may name the simulator settings they are for
///    (`EvalRequest::sim_digest`), and an actor's acceptance names its own.
/// 8: evaluation requests name their asker's liveliness token (`EvalRequest::asker`), so
///    actors drop what is left of a request whose asker has gone.
/// 9: episodes say which start of their actor process ran them (`Episode::incarnation`), so
///    the replay server stores a delivery repeated after a lost answer once.
/// 10: policy weights say which start of the learner published them
///    (`PolicyWeights::learner_incarnation`), so a resumed learner's policies are taken.
pub const FORMAT_VERSION: u16 = 10;
/// Bytes before the payload: the format version and the message kind.
pub const HEADER_LEN: usize = 3;

/// What a message is; the byte after the format version.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    Episode = 1,
    Batch = 2,
    Policy = 3,
    SampleRequest = 4,
    SampleWait = 5,
    EvalRequest = 6,
    EvalReply = 7,
}

impl MessageKind {
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            1 => Some(Self::Episode),
            2 => Some(Self::Batch),
            3 => Some(Self::Policy),
            4 => Some(Self::SampleRequest),
            5 => Some(Self::SampleWait),
            6 => Some(Self::EvalRequest),
            7 => Some(Self::EvalReply),
            _ => None,
        }
    }
}

/// A message that can cross the wire.
pub trait Message: Serialize + DeserializeOwned {
    const KIND: MessageKind;
    /// Largest encoded size accepted, header included.
    const MAX_BYTES: usize;
    type Invalid: std::error::Error + Into<DecodeError>;
    /// Checks the decoded message for what the type system cannot.
    fn validate(&self) -> Result<(), Self::Invalid>;
}

impl Message for Episode {
    const KIND: MessageKind = MessageKind::Episode;
    // The longest valid episode, with room for names and per-step flags.
    const MAX_BYTES: usize =
        HEADER_LEN + 4096 + MAX_EPISODE_STEPS * (4 * (OBS_DIM + ACTION_DIM + 1) + 4) + 4 * OBS_DIM;
    type Invalid = EpisodeError;
    fn validate(&self) -> Result<(), EpisodeError> {
        Episode::validate(self)
    }
}

impl Message for Batch {
    const KIND: MessageKind = MessageKind::Batch;
    // Length prefixes are at most 10 bytes each under bincode's varint encoding.
    const MAX_BYTES: usize =
        HEADER_LEN + 6 * 10 + MAX_BATCH_TRANSITIONS * 4 * (2 * OBS_DIM + ACTION_DIM + 3);
    type Invalid = BatchError;
    fn validate(&self) -> Result<(), BatchError> {
        Batch::validate(self)
    }
}

/// The widest first layer a policy can have: the features or the raw observation.
const WIDEST_INPUT: usize = if crate::features::FEATURE_DIM > OBS_DIM {
    crate::features::FEATURE_DIM
} else {
    OBS_DIM
};

impl Message for PolicyWeights {
    const KIND: MessageKind = MessageKind::Policy;
    // The widest, deepest network allowed, with its two heads and room for names.
    const MAX_BYTES: usize = HEADER_LEN
        + 4096
        + 4 * (MAX_WIDTH * (WIDEST_INPUT + 1)
            + MAX_HIDDEN_LAYERS * MAX_WIDTH * (MAX_WIDTH + 1)
            + 2 * ACTION_DIM * (MAX_WIDTH + 1));
    type Invalid = PolicyError;
    fn validate(&self) -> Result<(), PolicyError> {
        PolicyWeights::validate(self)
    }
}

impl Message for SampleRequest {
    const KIND: MessageKind = MessageKind::SampleRequest;
    const MAX_BYTES: usize = HEADER_LEN + 16;
    type Invalid = SampleError;
    fn validate(&self) -> Result<(), SampleError> {
        SampleRequest::validate(self)
    }
}

impl Message for SampleWait {
    const KIND: MessageKind = MessageKind::SampleWait;
    const MAX_BYTES: usize = HEADER_LEN + 32 + crate::sample::MAX_REASON_LEN;
    type Invalid = SampleError;
    fn validate(&self) -> Result<(), SampleError> {
        SampleWait::validate(self)
    }
}

impl Message for EvalRequest {
    const KIND: MessageKind = MessageKind::EvalRequest;
    // Five names (the simulator settings' fingerprint behind its option tag, with the
    // jitter; the asker's id), the fixed fields, and every target's index and goal at their
    // widest.
    const MAX_BYTES: usize =
        HEADER_LEN + 5 * (10 + MAX_NAME_LEN) + 1 + 4 + 48 + MAX_EVAL_TARGETS * 16;
    type Invalid = EvalError;
    fn validate(&self) -> Result<(), EvalError> {
        EvalRequest::validate(self)
    }
}

impl Message for EvalReply {
    const KIND: MessageKind = MessageKind::EvalReply;
    const MAX_BYTES: usize = HEADER_LEN + 80;
    type Invalid = EvalError;
    fn validate(&self) -> Result<(), EvalError> {
        EvalReply::validate(self)
    }
}

/// Why bytes were not accepted as a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("message truncated: {len} bytes")]
    Truncated { len: usize },
    #[error("message is {len} bytes, over the limit of {limit}")]
    Oversize { len: usize, limit: usize },
    #[error("message format version {found}, this build speaks {expected}")]
    Version { found: u16, expected: u16 },
    #[error("message kind {found}, expected {expected:?}")]
    Kind { found: u8, expected: MessageKind },
    #[error("message payload malformed: {0}")]
    Malformed(String),
    #[error("message has {extra} bytes after its payload")]
    TrailingBytes { extra: usize },
    #[error("invalid episode: {0}")]
    Episode(#[from] EpisodeError),
    #[error("invalid batch: {0}")]
    Batch(#[from] BatchError),
    #[error("invalid policy: {0}")]
    Policy(#[from] PolicyError),
    #[error("invalid sample message: {0}")]
    Sample(#[from] SampleError),
    #[error("invalid evaluation message: {0}")]
    Eval(#[from] EvalError),
}

impl DecodeError {
    /// Every [`reason`](Self::reason), so a rejection counter can show each at 0 before the
    /// first rejection (a dashboard's query then has a series to read).
    pub const REASONS: [&'static str; 6] = [
        "truncated",
        "oversize",
        "version",
        "kind",
        "malformed",
        "invalid",
    ];

    /// A short, fixed name for the failure: the `reason` label of rejection counters.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::Truncated { .. } => "truncated",
            DecodeError::Oversize { .. } => "oversize",
            DecodeError::Version { .. } => "version",
            DecodeError::Kind { .. } => "kind",
            DecodeError::Malformed(_) | DecodeError::TrailingBytes { .. } => "malformed",
            DecodeError::Episode(_)
            | DecodeError::Batch(_)
            | DecodeError::Policy(_)
            | DecodeError::Sample(_)
            | DecodeError::Eval(_) => "invalid",
        }
    }
}

fn bincode_config() -> impl bincode::config::Config {
    // The limit bounds what a length prefix can make the decoder allocate.
    bincode::config::standard().with_limit::<{ 64 << 20 }>()
}

/// Encodes a message with its header. Encoding a value that fails its own validation is allowed
/// (tests build bad messages this way); the receiver refuses it.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(1024);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.push(M::KIND as u8);
    bincode::serde::encode_into_std_write(message, &mut out, bincode_config())
        .expect("encoding into a Vec cannot fail");
    out
}

/// Decodes and validates a message.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    if bytes.len() > M::MAX_BYTES {
        return Err(DecodeError::Oversize {
            len: bytes.len(),
            limit: M::MAX_BYTES,
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated { len: bytes.len() });
    }
    let version = u16::from_le_bytes([bytes[0], bytes[1]]);
    if version != FORMAT_VERSION {
        return Err(DecodeError::Version {
            found: version,
            expected: FORMAT_VERSION,
        });
    }
    if MessageKind::from_byte(bytes[2]) != Some(M::KIND) {
        return Err(DecodeError::Kind {
            found: bytes[2],
            expected: M::KIND,
        });
    }
    let payload = &bytes[HEADER_LEN..];
    let (message, used): (M, usize) = bincode::serde::decode_from_slice(payload, bincode_config())
        .map_err(|e| match e {
            bincode::error::DecodeError::UnexpectedEnd { .. } => {
                DecodeError::Truncated { len: bytes.len() }
            }
            other => DecodeError::Malformed(other.to_string()),
        })?;
    if used != payload.len() {
        return Err(DecodeError::TrailingBytes {
            extra: payload.len() - used,
        });
    }
    message.validate().map_err(Into::into)?;
    Ok(message)
}

/// The format version of an encoded message, if it has a header; lets a receiver count
/// messages of another version apart from garbage.
pub fn peek_version(bytes: &[u8]) -> Option<u16> {
    (bytes.len() >= 2).then(|| u16::from_le_bytes([bytes[0], bytes[1]]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::tests::sample_episode;

    #[test]
    fn round_trip_is_exact() {
        let e = sample_episode(500);
        let bytes = encode(&e);
        assert_eq!(decode::<Episode>(&bytes).unwrap(), e);
        assert_eq!(peek_version(&bytes), Some(FORMAT_VERSION));
    }

    #[test]
    fn every_prefix_is_refused_as_truncated() {
        let bytes = encode(&sample_episode(3));
        for len in 0..bytes.len() {
            match decode::<Episode>(&bytes[..len]) {
                Err(DecodeError::Truncated { .. }) => {}
                other => panic!("prefix of {len} bytes gave {other:?}"),
            }
        }
    }

    #[test]
    fn wrong_version_and_kind_are_named() {
        let mut bytes = encode(&sample_episode(3));
        bytes[0] = 99;
        assert_eq!(
            decode::<Episode>(&bytes),
            Err(DecodeError::Version {
                found: 99,
                expected: FORMAT_VERSION
            })
        );
        let mut bytes = encode(&sample_episode(3));
        bytes[2] = 77;
        assert!(matches!(
            decode::<Episode>(&bytes),
            Err(DecodeError::Kind { found: 77, .. })
        ));
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let mut e = sample_episode(3);
        e.actions.truncate(20);
        let err = decode::<Episode>(&encode(&e)).unwrap_err();
        assert_eq!(
            err,
            DecodeError::Episode(EpisodeError::Length {
                field: "actions",
                expected: 36,
                found: 20
            })
        );
        assert!(err.to_string().contains("actions"), "{err}");
    }

    #[test]
    fn nan_is_refused_with_its_place() {
        let mut e = sample_episode(3);
        e.obs[60] = f32::NAN;
        match decode::<Episode>(&encode(&e)) {
            Err(DecodeError::Episode(EpisodeError::NonFinite {
                field: "obs",
                index: 60,
                ..
            })) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn oversize_is_refused_before_decoding() {
        let bytes = vec![0u8; Episode::MAX_BYTES + 1];
        assert!(matches!(
            decode::<Episode>(&bytes),
            Err(DecodeError::Oversize { .. })
        ));
        // A valid message over the step limit is refused too, by validation.
        let e = sample_episode(MAX_EPISODE_STEPS + 1);
        let bytes = encode(&e);
        assert!(bytes.len() <= Episode::MAX_BYTES);
        assert!(matches!(
            decode::<Episode>(&bytes),
            Err(DecodeError::Episode(EpisodeError::TooLong { .. }))
        ));
    }

    #[test]
    fn trailing_bytes_and_garbage_are_refused() {
        let mut bytes = encode(&sample_episode(2));
        bytes.push(0);
        assert_eq!(
            decode::<Episode>(&bytes),
            Err(DecodeError::TrailingBytes { extra: 1 })
        );
        let mut garbage = encode(&sample_episode(2))[..HEADER_LEN].to_vec();
        garbage.extend([0xff; 64]);
        assert!(decode::<Episode>(&garbage).is_err());
    }

    #[test]
    fn a_batch_round_trips_and_an_episode_is_not_a_batch() {
        let b = Batch {
            obs: vec![0.5; 2 * OBS_DIM],
            actions: vec![-0.5; 2 * ACTION_DIM],
            rewards: vec![1.0, -20.0],
            next_obs: vec![0.25; 2 * OBS_DIM],
            masks: vec![1.0, 0.0],
            demos: vec![0.0, 1.0],
        };
        let bytes = encode(&b);
        assert_eq!(decode::<Batch>(&bytes).unwrap(), b);
        let full = Batch {
            obs: vec![0.0; MAX_BATCH_TRANSITIONS * OBS_DIM],
            actions: vec![0.0; MAX_BATCH_TRANSITIONS * ACTION_DIM],
            rewards: vec![0.0; MAX_BATCH_TRANSITIONS],
            next_obs: vec![0.0; MAX_BATCH_TRANSITIONS * OBS_DIM],
            masks: vec![0.0; MAX_BATCH_TRANSITIONS],
            demos: vec![1.0; MAX_BATCH_TRANSITIONS],
        };
        assert!(encode(&full).len() <= Batch::MAX_BYTES);
        assert!(matches!(
            decode::<Batch>(&encode(&sample_episode(2))),
            Err(DecodeError::Kind { found: 1, .. })
        ));
        let mut bad = b.clone();
        bad.masks[0] = 2.0;
        assert!(matches!(
            decode::<Batch>(&encode(&bad)),
            Err(DecodeError::Batch(BatchError::Flag {
                field: "mask",
                index: 0,
                ..
            }))
        ));
        let mut bad = b.clone();
        bad.demos[1] = 0.5;
        assert!(matches!(
            decode::<Batch>(&encode(&bad)),
            Err(DecodeError::Batch(BatchError::Flag {
                field: "demo",
                index: 1,
                ..
            }))
        ));
    }

    #[test]
    fn sample_messages_round_trip_and_sizes_are_checked() {
        let r = SampleRequest { batch_size: 256 };
        assert_eq!(decode::<SampleRequest>(&encode(&r)).unwrap(), r);
        let w = SampleWait {
            reason: "warm-up".into(),
            env_steps_needed: u64::MAX,
            transitions: u64::MAX,
        };
        assert_eq!(decode::<SampleWait>(&encode(&w)).unwrap(), w);
        for bad in [0, MAX_BATCH_TRANSITIONS as u32 + 1] {
            let err =
                decode::<SampleRequest>(&encode(&SampleRequest { batch_size: bad })).unwrap_err();
            assert_eq!(err, DecodeError::Sample(SampleError::BatchSize(bad)));
            assert_eq!(err.reason(), "invalid");
        }
        assert_eq!(
            decode::<SampleWait>(&[1]).unwrap_err().reason(),
            "truncated"
        );
    }

    #[test]
    fn policy_weights_round_trip_exactly() {
        use crate::policy::{Algorithm, tests::sample_weights};
        for algorithm in [Algorithm::Sac, Algorithm::Td3] {
            let w = sample_weights(algorithm, 256);
            let bytes = encode(&w);
            assert!(bytes.len() <= PolicyWeights::MAX_BYTES);
            assert_eq!(decode::<PolicyWeights>(&bytes).unwrap(), w);
        }
        let mut bad = sample_weights(Algorithm::Sac, 8);
        bad.hidden[0].bias.pop();
        assert!(matches!(
            decode::<PolicyWeights>(&encode(&bad)),
            Err(DecodeError::Policy(PolicyError::Length { .. }))
        ));
    }
}
