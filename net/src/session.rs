//! Opening a role's Zenoh session: its mode and endpoints, mutual TLS with the role's
//! credential, the router's access control, and the refusal of an endpoint on the network
//! without credentials.

use std::path::{Path, PathBuf};

use crate::NetError;
use crate::security::{self, Credential, Exposure, NetRole};

type Result<T, E = NetError> = std::result::Result<T, E>;

/// How a session joins Zenoh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// A peer: connects directly to the endpoints given and to peers it learns of.
    Peer,
    /// A client of a router (a `zenohd`, or `lalb replay --mode router`).
    Client,
    /// A router that others connect to as clients.
    Router,
}

/// How a process joins Zenoh: the command line's `--mode`, `--connect`, `--listen`,
/// `--zenoh-config`, `--connect-timeout-s`, `--credentials` and `--insecure`.
#[derive(Clone, Debug, Default)]
pub struct SessionOptions {
    /// Default: peer, or the config file's.
    pub mode: Option<Mode>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config file; the fields above override its own.
    pub zenoh_config: Option<PathBuf>,
    /// Seconds to wait for the `connect` endpoints; default 10.
    pub connect_timeout_s: Option<f64>,
    /// This role's credential directory, made by `lalb certs`.
    pub credentials: Option<PathBuf>,
    /// Listen or connect without credentials.
    pub insecure: bool,
}

/// Refuses an endpoint that is not `<protocol>/<address>` by the flag's name and value,
/// before Zenoh's own parser words it with its source paths.
fn check_endpoints(flag: &'static str, endpoints: &[String]) -> Result<()> {
    for e in endpoints {
        let ok = e
            .split_once('/')
            .is_some_and(|(protocol, address)| !protocol.is_empty() && !address.is_empty());
        if !ok {
            return Err(NetError::flag(
                flag,
                format!("{e:?}"),
                "not a Zenoh endpoint; give <protocol>/<address>, e.g. tcp/127.0.0.1:7447",
            ));
        }
    }
    Ok(())
}

/// A Zenoh error's text without the source location Zenoh appends to each of its messages
/// (`... at /root/.cargo/registry/.../orchestrator.rs:388.`): a user reads the reason, not
/// where in Zenoh it was written.
pub fn zenoh_error(e: impl std::fmt::Display) -> String {
    let text = e.to_string();
    let mut pieces = text.split(" at ");
    let mut out = pieces.next().unwrap_or_default().to_owned();
    for piece in pieces {
        let (token, rest) = piece.split_at(piece.find(char::is_whitespace).unwrap_or(piece.len()));
        // A nested message closes its brackets after the location: `... tcp.rs:61.]`.
        let bare = token.trim_end_matches(['.', ']', ')']);
        let closers: String = token[bare.len()..].chars().filter(|&c| c != '.').collect();
        let location = bare.rsplit_once(':').is_some_and(|(file, line)| {
            file.ends_with(".rs") && !line.is_empty() && line.bytes().all(|b| b.is_ascii_digit())
        });
        if location {
            out.push_str(&closers);
            // The location's own full stop goes with it, but for one between two messages.
            if !rest.is_empty() && !out.ends_with(['.', '!', '?']) {
                out.push('.');
            }
            out.push_str(rest);
        } else {
            out.push_str(" at ");
            out.push_str(piece);
        }
    }
    out
}

fn insert(config: &mut zenoh::Config, key: &str, json: &str) -> Result<()> {
    config
        .insert_json5(key, json)
        .map_err(|source| NetError::ZenohKey {
            key: key.to_owned(),
            json: json.to_owned(),
            source,
        })
}

/// Opens `role`'s session for run `run`. Multicast scouting is off unless a config file turns
/// it on: endpoints are explicit, which is what works across Docker networks and keeps tests on
/// loopback. With `--credentials` the session is mutual TLS, a client of the router (or, for
/// the replay server, the router itself, enforcing the run's access control); an endpoint
/// without them takes `--insecure`.
pub async fn open_session(
    args: &SessionOptions,
    role: NetRole,
    run: &str,
) -> Result<(zenoh::Session, Exposure)> {
    let mut config = match &args.zenoh_config {
        Some(path) => zenoh::Config::from_file(path).map_err(|source| NetError::ZenohFile {
            path: path.to_owned(),
            source,
        })?,
        None => {
            let mut c = zenoh::Config::default();
            insert(&mut c, "scouting/multicast/enabled", "false")?;
            c
        }
    };
    let credential = args
        .credentials
        .as_deref()
        .map(|dir| Credential::load(dir, role))
        .transpose()?;
    // With a credential the mode is the role's: the router enforces the access control, and
    // only links to it are filtered, so nobody may be a peer.
    let secure_mode = match role {
        NetRole::Replay => Mode::Router,
        _ => Mode::Client,
    };
    if credential.is_some()
        && let Some(mode) = args.mode
        && mode != secure_mode
    {
        return Err(NetError::flag(
            "--mode",
            mode_name(mode),
            format!(
                "with --credentials the {} is a {}; leave --mode out",
                role.as_str(),
                mode_name(secure_mode)
            ),
        ));
    }
    // A config file's mode stands unless --mode is given.
    let mode = match &credential {
        Some(_) => Some(secure_mode),
        None => args
            .mode
            .or(args.zenoh_config.is_none().then_some(Mode::Peer)),
    };
    if let Some(mode) = mode {
        insert(&mut config, "mode", &format!("\"{}\"", mode_name(mode)))?;
    }
    let connect_timeout_s = args.connect_timeout_s.unwrap_or(10.0);
    if !(connect_timeout_s.is_finite() && connect_timeout_s > 0.0) {
        return Err(NetError::flag(
            "--connect-timeout-s",
            connect_timeout_s,
            "must be a positive number of seconds",
        ));
    }
    check_endpoints("--connect", &args.connect)?;
    check_endpoints("--listen", &args.listen)?;
    if !args.connect.is_empty() {
        let endpoints = json_strings(&args.connect);
        insert(&mut config, "connect/endpoints", &endpoints)?;
        let ms = (connect_timeout_s * 1000.0) as i64;
        insert(&mut config, "connect/timeout_ms", &ms.to_string())?;
        insert(&mut config, "connect/exit_on_failure", "true")?;
    }
    // Zenoh listens on all interfaces by default (peers on any port, routers on 7447): here
    // only where --listen says, unless a config file says otherwise.
    if !args.listen.is_empty() || args.zenoh_config.is_none() {
        insert(&mut config, "listen/endpoints", &json_strings(&args.listen))?;
    }
    let exposure = expose(&mut config, credential, args.insecure, role, run)?;
    // Zenoh's default mode is peer; the file may leave it unset.
    let mode = config
        .get_json("mode")
        .ok()
        .map(|m| m.trim_matches('"').to_owned())
        .filter(|m| m != "null")
        .unwrap_or_else(|| "peer".into());
    // Whichever of the session's settings were given, so the error says what was tried.
    let mut tried = vec![format!("mode {mode}")];
    if let Some(path) = &args.zenoh_config {
        tried.push(format!("--zenoh-config {}", path.display()));
    }
    if let Some(c) = exposure.credential() {
        tried.push(format!("as {} ({})", c.info.name, c.dir.display()));
    }
    if !args.connect.is_empty() {
        tried.push(format!(
            "connecting to {} within {connect_timeout_s} s",
            args.connect.join(", ")
        ));
    }
    if !args.listen.is_empty() {
        tried.push(format!("listening on {}", args.listen.join(", ")));
    }
    let session = zenoh::open(config).await.map_err(|source| NetError::Open {
        what: format!("Zenoh session ({})", tried.join("; ")),
        source,
    })?;
    Ok((session, exposure))
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Peer => "peer",
        Mode::Client => "client",
        Mode::Router => "router",
    }
}

/// Every endpoint `config` listens on or connects to, in whichever mode.
fn endpoints(config: &zenoh::Config) -> Vec<String> {
    fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(a) => a.iter().for_each(|v| strings(v, out)),
            serde_json::Value::Object(o) => o.values().for_each(|v| strings(v, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    for key in ["listen/endpoints", "connect/endpoints"] {
        if let Some(v) = config
            .get_json(key)
            .ok()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
        {
            strings(&v, &mut out);
        }
    }
    out
}

/// Puts the credential's TLS (and, for the router, the run's access control) into `config`;
/// without a credential, refuses endpoints unless `insecure`.
fn expose(
    config: &mut zenoh::Config,
    credential: Option<Credential>,
    insecure: bool,
    role: NetRole,
    run: &str,
) -> Result<Exposure> {
    let mut endpoints = endpoints(config);
    // Multicast scouting (only a --zenoh-config file turns it on) finds peers with no endpoint.
    let scouting = config
        .get_json("scouting/multicast/enabled")
        .is_ok_and(|v| v == "true");
    let Some(credential) = credential else {
        if scouting {
            endpoints.push("multicast scouting".to_owned());
        }
        if endpoints.is_empty() {
            return Ok(Exposure::Local);
        }
        if !insecure {
            return Err(NetError::Unauthenticated {
                endpoints: endpoints.join(", "),
                role: role.as_str(),
            });
        }
        tracing::warn!(
            "--insecure: {} without authentication or access control; anyone who reaches it may feed the run episodes, weights and targets",
            endpoints.join(", ")
        );
        security::METRICS.insecure.set(1);
        return Ok(Exposure::Insecure);
    };
    if scouting {
        return Err(NetError::Bypass(
            "the Zenoh config turns multicast scouting on: with --credentials the router is reached at its endpoint only; set scouting/multicast/enabled to false".to_owned(),
        ));
    }
    // Options after `#` would override the TLS settings of the credential for that link.
    if let Some(e) = endpoints.iter().find(|e| e.contains('#')) {
        return Err(NetError::Bypass(format!(
            "{e}: with --credentials an endpoint takes no #options (they would override its TLS settings); give tls/HOST:PORT"
        )));
    }
    if let Some(plain) = endpoints.iter().find(|e| !e.starts_with("tls/")) {
        return Err(NetError::Bypass(format!(
            "{plain}: with --credentials every endpoint is TLS: tls/{}",
            plain.split_once('/').map_or(plain.as_str(), |(_, a)| a)
        )));
    }
    for (key, value) in security::tls_settings(&credential) {
        insert(config, key, &value)?;
    }
    if role == NetRole::Replay {
        let actors = credential.info.actor_credentials.unwrap_or(0);
        let acl = security::access_control(run, actors);
        insert(config, "access_control", &acl.to_string())?;
    }
    Ok(Exposure::Secure(credential))
}

/// `lalb train`'s one session, where the roles talk through Zenoh's local routing. With no
/// `listen` endpoint it reaches nothing outside this process; with some, other sessions (`lalb
/// eval --cluster`, more actors) can connect to it there: to the run's router with the replay
/// credential, or to a peer with `insecure`.
pub async fn open_local_session(
    listen: &[String],
    credentials: Option<&Path>,
    insecure: bool,
    run: &str,
) -> Result<(zenoh::Session, Exposure)> {
    check_endpoints("--listen", listen)?;
    let mut c = zenoh::Config::default();
    insert(&mut c, "scouting/multicast/enabled", "false")?;
    insert(&mut c, "listen/endpoints", &json_strings(listen))?;
    let credential = credentials
        .map(|dir| Credential::load(dir, NetRole::Replay))
        .transpose()?;
    let mode = if credential.is_some() {
        "router"
    } else {
        "peer"
    };
    insert(&mut c, "mode", &format!("\"{mode}\""))?;
    let exposure = expose(&mut c, credential, insecure, NetRole::Replay, run)?;
    let session = zenoh::open(c).await.map_err(|source| NetError::Open {
        what: format!("in-process Zenoh session (listen {listen:?})"),
        source,
    })?;
    Ok((session, exposure))
}

/// A list of strings as JSON, as Zenoh's config takes endpoints.
fn json_strings(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

#[cfg(test)]
mod tests {
    use super::zenoh_error;

    #[test]
    fn zenoh_errors_lose_their_source_locations_only() {
        let open = "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout! at \
                    /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-1.10.2/src/net/runtime/orchestrator.rs:388.";
        assert_eq!(
            zenoh_error(open),
            "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout!"
        );
        let nested = "bad mode at zenoh-config/src/lib.rs:1484. while reading at line 3";
        assert_eq!(zenoh_error(nested), "bad mode. while reading at line 3");
        let bracketed = "Can not create a new TCP listener bound to tcp/10.0.0.1:7447: \
                         [10.0.0.1:7447: Cannot assign requested address (os error 99) at \
                         /root/.cargo/registry/src/x/zenoh-link-commons-1.10.2/src/tcp.rs:61.]";
        assert_eq!(
            zenoh_error(bracketed),
            "Can not create a new TCP listener bound to tcp/10.0.0.1:7447: [10.0.0.1:7447: \
             Cannot assign requested address (os error 99)]"
        );
        let plain = "no router at tcp/127.0.0.1:7447";
        assert_eq!(zenoh_error(plain), plain);
    }
}
