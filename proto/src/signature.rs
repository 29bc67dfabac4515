//! Who made a policy message. Behind the router's access control, the learner signs each policy
//! message it sends with the key of its credential; the signature travels as the message's
//! Zenoh attachment, and an actor checks it before it takes the weights. What the attachment
//! holds is the signer's and the verifier's business: the roles see these two traits only.

/// Signs encoded policy messages: the returned bytes go out as the message's attachment.
pub trait PolicySigner: Send + Sync + std::fmt::Debug {
    fn sign(&self, message: &[u8]) -> Vec<u8>;
}

/// Checks the attachment of an encoded policy message.
pub trait PolicyVerifier: Send + Sync + std::fmt::Debug {
    fn verify(&self, message: &[u8], attachment: Option<&[u8]>) -> Result<(), SignatureError>;
}

/// Why a policy message's signature was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{detail}")]
pub struct SignatureError {
    /// One of [`SignatureError::REASONS`], a metric label.
    pub reason: &'static str,
    pub detail: String,
}

impl SignatureError {
    /// "unsigned": no attachment; "signer": not signed by a learner of the run's CA;
    /// "signature": the signature does not match the message.
    pub const REASONS: [&'static str; 3] = ["unsigned", "signer", "signature"];

    pub fn new(reason: &'static str, detail: impl Into<String>) -> Self {
        debug_assert!(Self::REASONS.contains(&reason));
        Self {
            reason,
            detail: detail.into(),
        }
    }
}
