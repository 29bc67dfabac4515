//! Policy messages signed with the learner's credential, checked by actors against the run's
//! CA: defence in depth behind the router's access control. A router that lets a policy through
//! by mistake (a wrong ACL, a stolen actor key) still cannot make an actor run weights that no
//! learner of the run signed.
//!
//! The attachment: the signer's certificate (DER) with its length before it (4 bytes,
//! little-endian), then the signature of the encoded message (ECDSA P-256 with SHA-256, the
//! key type `lalb certs` makes).

use lalb_proto::{PolicySigner, PolicyVerifier, SignatureError};
use rcgen::{KeyPair, SigningKey};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, UnixTime};
use webpki::{EndEntityCert, KeyUsage};

use crate::NetError;
use crate::security::{Credential, Exposure};

/// Whose signature an actor takes: the learner's, and the replay credential's, which is
/// `lalb train --listen`'s, where the learner runs inside the router.
const SIGNERS: [&str; 2] = ["learner", "replay"];

/// What a certificate of the run may be signed with, and a policy message.
static ALGORITHMS: &[&dyn rustls_pki_types::SignatureVerificationAlgorithm] = &[
    webpki::ring::ECDSA_P256_SHA256,
    webpki::ring::ECDSA_P384_SHA384,
    webpki::ring::ED25519,
];

/// The signer of the policies a session publishes: its credential's, where it has one.
pub fn signer(exposure: &Exposure) -> Result<Option<std::sync::Arc<dyn PolicySigner>>, NetError> {
    Ok(match exposure.credential() {
        Some(c) => Some(std::sync::Arc::new(CredentialSigner::load(c)?)),
        None => None,
    })
}

/// Signs with a credential's key; the attachment carries its certificate.
pub struct CredentialSigner {
    certificate: Vec<u8>,
    key: KeyPair,
}

impl std::fmt::Debug for CredentialSigner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CredentialSigner").finish_non_exhaustive()
    }
}

impl CredentialSigner {
    pub fn load(credential: &Credential) -> Result<Self, NetError> {
        let certificate =
            CertificateDer::from_pem_file(credential.cert()).map_err(|e| NetError::Pem {
                path: credential.cert(),
                what: "not a certificate",
                source: e.into(),
            })?;
        let pem = std::fs::read_to_string(credential.key())
            .map_err(NetError::file("reading the key", credential.key()))?;
        let key = KeyPair::from_pem(&pem).map_err(|e| NetError::Pem {
            path: credential.key(),
            what: "not a private key",
            source: e.into(),
        })?;
        Ok(Self {
            certificate: certificate.to_vec(),
            key,
        })
    }
}

impl PolicySigner for CredentialSigner {
    fn sign(&self, message: &[u8]) -> Vec<u8> {
        // Signing fails only without randomness; the actors then refuse the message as
        // unsigned, and the log says why.
        let signature = self.key.sign(message).unwrap_or_else(|e| {
            tracing::error!("signing a policy message: {e}");
            Vec::new()
        });
        let mut out = Vec::with_capacity(4 + self.certificate.len() + signature.len());
        out.extend_from_slice(&(self.certificate.len() as u32).to_le_bytes());
        out.extend_from_slice(&self.certificate);
        out.extend_from_slice(&signature);
        out
    }
}

/// Takes a policy message signed by a learner (or replay) certificate of the run's CA.
pub struct CaVerifier {
    ca: CertificateDer<'static>,
}

impl std::fmt::Debug for CaVerifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaVerifier").finish_non_exhaustive()
    }
}

impl CaVerifier {
    pub fn load(credential: &Credential) -> Result<Self, NetError> {
        let not_ca = |e: Box<dyn std::error::Error + Send + Sync>| NetError::Pem {
            path: credential.ca(),
            what: "not the run's CA certificate",
            source: e,
        };
        let ca = CertificateDer::from_pem_file(credential.ca()).map_err(|e| not_ca(e.into()))?;
        webpki::anchor_from_trusted_cert(&ca).map_err(|e| not_ca(e.into()))?;
        Ok(Self { ca })
    }
}

impl PolicyVerifier for CaVerifier {
    fn verify(&self, message: &[u8], attachment: Option<&[u8]>) -> Result<(), SignatureError> {
        let signed = |detail: &str| SignatureError::new("signature", detail);
        let attachment = attachment
            .filter(|a| !a.is_empty())
            .ok_or_else(|| SignatureError::new("unsigned", "no signature attached"))?;
        let (length, rest) = attachment
            .split_first_chunk::<4>()
            .ok_or_else(|| signed("the attachment is shorter than its header"))?;
        let length = u32::from_le_bytes(*length) as usize;
        if length > rest.len() {
            return Err(signed("the attachment is shorter than its certificate"));
        }
        let (certificate, signature) = rest.split_at(length);
        let signer = |detail: String| SignatureError::new("signer", detail);
        let der = CertificateDer::from(certificate);
        let cert = EndEntityCert::try_from(&der)
            .map_err(|e| signer(format!("the signer's certificate does not parse: {e}")))?;
        let anchor = webpki::anchor_from_trusted_cert(&self.ca).expect("checked at load");
        cert.verify_for_usage(
            ALGORITHMS,
            &[anchor],
            &[],
            UnixTime::now(),
            KeyUsage::client_auth(),
            None,
            None,
        )
        .map_err(|e| {
            signer(format!(
                "the signer's certificate is not of the run's CA: {e}"
            ))
        })?;
        let name = common_name(certificate).unwrap_or_default();
        if !SIGNERS.contains(&name.as_str()) {
            return Err(signer(format!(
                "signed by {name:?}; only the learner signs policies"
            )));
        }
        if ALGORITHMS
            .iter()
            .any(|alg| cert.verify_signature(*alg, message, signature).is_ok())
        {
            Ok(())
        } else {
            Err(signed(&format!(
                "the signature of {name:?} does not match the message"
            )))
        }
    }
}

/// The subject's common name of a certificate (DER).
fn common_name(der: &[u8]) -> Option<String> {
    let (_, cert) = x509_parser::parse_x509_certificate(der).ok()?;
    let name = cert.subject().iter_common_name().next()?;
    name.as_str().ok().map(str::to_owned)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::security::NetRole;

    fn credentials(actors: u32) -> std::path::PathBuf {
        static MADE: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("lalb-signature-{}-{n}", std::process::id()));
        crate::certs::make_for_tests(&dir, actors).unwrap();
        dir
    }

    #[test]
    fn only_a_learner_of_the_run_signs_a_policy() {
        let dir = credentials(0);
        let other = credentials(0);
        let load = |dir: &std::path::Path, name: &str, role| {
            Credential::load(&dir.join(name), role).unwrap()
        };
        let learner = CredentialSigner::load(&load(&dir, "learner", NetRole::Learner)).unwrap();
        let actor = CredentialSigner::load(&load(&dir, "actor", NetRole::Actor)).unwrap();
        let outsider = CredentialSigner::load(&load(&other, "learner", NetRole::Learner)).unwrap();
        let verifier = CaVerifier::load(&load(&dir, "actor", NetRole::Actor)).unwrap();
        let message = b"encoded policy weights".as_slice();
        let reason = |m: &[u8], a: Option<&[u8]>| verifier.verify(m, a).err().map(|e| e.reason);

        let signed = learner.sign(message);
        assert_eq!(reason(message, Some(&signed)), None);
        assert_eq!(reason(b"other weights", Some(&signed)), Some("signature"));
        assert_eq!(reason(message, None), Some("unsigned"));
        assert_eq!(reason(message, Some(&[])), Some("unsigned"));
        assert_eq!(reason(message, Some(&signed[..3])), Some("signature"));
        assert_eq!(reason(message, Some(&signed[..40])), Some("signature"));
        assert_eq!(reason(message, Some(&actor.sign(message))), Some("signer"));
        assert_eq!(
            reason(message, Some(&outsider.sign(message))),
            Some("signer")
        );
        let mut flipped = signed.clone();
        *flipped.last_mut().unwrap() ^= 1;
        assert_eq!(reason(message, Some(&flipped)), Some("signature"));
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&other);
    }
}
