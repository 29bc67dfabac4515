//! What joining a run over a network can refuse or fail at. Each message names the flag, the
//! file or the endpoint and the offending value, and says what to give instead.

use std::path::PathBuf;

/// A third party's error (rcgen, rustls' PEM reader, webpki, Zenoh) kept as the cause.
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A file or directory that could not be read or written: `action` says which.
    #[error("{action} {}: {source}", path.display())]
    File {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A `--credentials` directory that is not a usable credential of the role.
    #[error("--credentials {}: {problem}", dir.display())]
    Credential { dir: PathBuf, problem: String },
    /// A file others may change, or a private key others may read.
    #[error("{}: {what} (mode {mode:o}); `{fix} {}`", path.display(), path.display())]
    Permissions {
        path: PathBuf,
        what: &'static str,
        mode: u32,
        fix: &'static str,
    },
    /// A key, a certificate or a CA's certificate that does not read as one; `what` says
    /// which ("not a private key").
    #[error("{}: {what}: {source}", path.display())]
    Pem {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: Cause,
    },
    /// Making a key or a certificate failed; `what` says which.
    #[error("{what}: {source}")]
    Issue {
        what: String,
        #[source]
        source: rcgen::Error,
    },
    /// A flag's value that cannot be used: `{flag} {value}: {reason}`.
    #[error("{flag} {value}: {reason}")]
    Flag {
        flag: &'static str,
        value: String,
        reason: String,
    },
    #[error("zenoh config {key} = {json}: {source}")]
    ZenohKey {
        key: String,
        json: String,
        #[source]
        source: Cause,
    },
    #[error("zenoh config file {}: {source}", path.display())]
    ZenohFile {
        path: PathBuf,
        #[source]
        source: Cause,
    },
    /// The session did not open; `what` says which session and with what settings.
    #[error("opening the {what}: {source}")]
    Open {
        what: String,
        #[source]
        source: Cause,
    },
    /// Endpoints a session would open to the network without credentials or `--insecure`.
    #[error(
        "{endpoints}: this {role} would be on the network without credentials, open to anyone \
         who reaches it; give --credentials DIR (made by `lalb certs --out DIR`), or --insecure \
         to run unauthenticated"
    )]
    Unauthenticated {
        endpoints: String,
        role: &'static str,
    },
    #[error("binding the metrics address {addr}: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    /// What a role process needs besides Zenoh: its runtime, or its metrics registry.
    #[error("{what}: {reason}")]
    Process { what: &'static str, reason: String },
    #[error(transparent)]
    Write(#[from] lalb_envelope::EnvelopeError),
    #[error("writing a credential file: {0}")]
    Toml(#[from] toml::ser::Error),
    /// A session with credentials whose settings would bypass them.
    #[error("{0}")]
    Bypass(String),
}

impl NetError {
    pub(crate) fn file(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::File {
            action,
            path,
            source,
        }
    }

    pub(crate) fn flag(
        flag: &'static str,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Self::Flag {
            flag,
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    pub(crate) fn credential(dir: &std::path::Path, problem: impl Into<String>) -> Self {
        Self::Credential {
            dir: dir.to_owned(),
            problem: problem.into(),
        }
    }
}
