//! A lalb process on the network: who may join a run and what each member may do there
//! ([`security`]: credentials, TLS settings, the router's access control, denials counted),
//! the run's certificate authority and credentials ([`certs`]), policies signed by the learner
//! and checked by the actors ([`policy_signature`]), opening a role's Zenoh session
//! ([`session`]), and the process's other edges: `/metrics` over HTTP and the shutdown signal
//! of Ctrl-C and SIGTERM ([`process`]).

pub mod certs;
pub mod error;
pub mod policy_signature;
pub mod process;
pub mod security;
pub mod session;

pub use error::NetError;
pub use security::{Credential, Exposure, NetRole};
pub use session::{Mode, SessionOptions, open_local_session, open_session, zenoh_error};
