//! The command line's side of the network (`lalb_net`): the Zenoh flags every role takes, and
//! logging.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
pub use lalb_net::process::shutdown_on_signals;
pub use lalb_net::zenoh_error;
use lalb_net::{Exposure, Mode, NetRole, SessionOptions, security};

/// `--mode`: `lalb_net::Mode` as a flag's value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// A peer: connects directly to the endpoints given and to peers it learns of.
    Peer,
    /// A client of a router (a `zenohd`, or `lalb replay --mode router`).
    Client,
    /// A router that others connect to as clients.
    Router,
}

/// How a process joins Zenoh.
#[derive(Args, Clone, Debug)]
pub struct ZenohArgs {
    /// Zenoh mode [default: peer, or the --zenoh-config file's].
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config file; --mode, --connect and --listen override its fields.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Seconds to wait for the --connect endpoints before giving up with an error
    /// [default: 10].
    #[arg(long, allow_hyphen_values = true)]
    pub connect_timeout_s: Option<f64>,
    /// This role's credential directory, made by `lalb certs` (e.g. certs/actor): mutual TLS
    /// with the run's CA; endpoints are then tls/HOST:PORT.
    #[arg(long)]
    pub credentials: Option<PathBuf>,
    /// Listen or connect without credentials: no authentication, no encryption, no access
    /// control, so anyone who reaches an endpoint is a full member of the run.
    #[arg(long, conflicts_with = "credentials")]
    pub insecure: bool,
}

impl ZenohArgs {
    /// The session these flags ask for.
    pub fn options(&self) -> SessionOptions {
        SessionOptions {
            mode: self.mode.map(|m| match m {
                ModeArg::Peer => Mode::Peer,
                ModeArg::Client => Mode::Client,
                ModeArg::Router => Mode::Router,
            }),
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            zenoh_config: self.zenoh_config.clone(),
            connect_timeout_s: self.connect_timeout_s,
            credentials: self.credentials.clone(),
            insecure: self.insecure,
        }
    }

    /// The flags given, by name (a command that opens no session refuses them).
    pub fn given_flags(&self) -> Vec<&'static str> {
        [
            ("--mode", self.mode.is_some()),
            ("--connect", !self.connect.is_empty()),
            ("--listen", !self.listen.is_empty()),
            ("--zenoh-config", self.zenoh_config.is_some()),
            ("--connect-timeout-s", self.connect_timeout_s.is_some()),
            ("--credentials", self.credentials.is_some()),
            ("--insecure", self.insecure),
        ]
        .into_iter()
        .filter_map(|(flag, given)| given.then_some(flag))
        .collect()
    }
}

/// Opens `role`'s session for run `run` as the flags say (`lalb_net::open_session`).
pub async fn open_session(
    args: &ZenohArgs,
    role: NetRole,
    run: &str,
) -> Result<(zenoh::Session, Exposure)> {
    Ok(lalb_net::open_session(&args.options(), role, run).await?)
}

/// Logs to stderr through `tracing`; `RUST_LOG` filters (default: info for lalb, warn else).
pub fn init_logging() {
    use tracing_subscriber::EnvFilter;
    use tracing_subscriber::prelude::*;
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("warn,zenoh::api::handlers=off,zenoh::net::routing::dispatcher::queries=error,lalb=info,lalb_actor=info,lalb_replay=info,lalb_learner=info"));
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_filter(filter);
    // The access control's refusals, counted and logged once per sender whatever RUST_LOG says.
    let denials = security::DenialLayer::new().with_filter(security::DenialLayer::filter());
    let _ = tracing_subscriber::registry()
        .with(log)
        .with(denials)
        .try_init();
}
