//! Who may join a run over a network, and what each member may do there.
//!
//! Every role that listens or connects holds a credential made by `lalb certs`: a certificate
//! of the run's CA and its private key. Zenoh's TLS transport checks both ends against the CA
//! (mutual TLS), so nobody without a credential of the run gets a session. The replay server
//! is the router every other role connects to as a client, and it enforces the access control
//! below by each certificate's common name, default deny. Same-process traffic (the embedded
//! `lalb train`) is not on a network and is not filtered.
//!
//! | credential | common name | may |
//! |---|---|---|
//! | replay | `replay` | be the router (it holds the listening certificate) |
//! | learner | `learner` | publish `policy`, answer `policy/latest`, query `sample` |
//! | actor | `actor` | deliver episodes as any actor id, ask `admit` and `actor-id`, take the policy, answer evaluations; admitted only where no `actor-N` exists |
//! | actor-N | `actor-N` | the same, as actor id N only |
//! | eval | `eval` | ask the actors for evaluations, see which actors are alive |
//!
//! Each role declares liveliness tokens only under its own role's key.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::{LazyLock, Mutex};

use prometheus::{IntCounterVec, IntGauge, Opts, Registry};
use serde::{Deserialize, Serialize};

use crate::NetError;

type Result<T, E = NetError> = std::result::Result<T, E>;

/// The roles that join a run over a network, each with its own kind of credential.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetRole {
    /// The replay server: the run's router, where the access control is enforced.
    Replay,
    Learner,
    Actor,
    /// `lalb eval --cluster`.
    Eval,
}

impl NetRole {
    pub fn as_str(self) -> &'static str {
        match self {
            NetRole::Replay => "replay",
            NetRole::Learner => "learner",
            NetRole::Actor => "actor",
            NetRole::Eval => "eval",
        }
    }

    /// The command that runs as this role, for error messages.
    fn command(self) -> &'static str {
        match self {
            NetRole::Replay => "lalb replay (or lalb train --listen)",
            NetRole::Learner => "lalb learner",
            NetRole::Actor => "lalb actor",
            NetRole::Eval => "lalb eval --cluster",
        }
    }
}

/// The credential file's name in each credential directory.
pub const CREDENTIAL_FILE: &str = "credential.toml";
pub const CA_CERT: &str = "ca.crt";
pub const CERT: &str = "cert.pem";
pub const KEY: &str = "key.pem";

/// What `credential.toml` says of the credential beside it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CredentialInfo {
    /// The certificate's common name, which the router's access control goes by.
    pub name: String,
    pub role: NetRole,
    /// The one actor id an `actor-N` credential may act as; none: any (the shared `actor`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_id: Option<u32>,
    /// The replay server's only: the per-actor credentials `actor-0` .. `actor-(n-1)` that
    /// exist, whose common names its access control admits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_credentials: Option<u32>,
    /// The day the certificate stops being valid (UTC, midnight), as `lalb certs` issued it.
    pub expires: String,
    /// The same, in seconds since 1970 (UTC).
    pub expires_unix: u64,
}

/// A credential directory, checked: the files are there and the private key is the owner's
/// alone.
#[derive(Clone, Debug)]
pub struct Credential {
    pub dir: PathBuf,
    pub info: CredentialInfo,
}

impl Credential {
    pub fn ca(&self) -> PathBuf {
        self.dir.join(CA_CERT)
    }
    pub fn cert(&self) -> PathBuf {
        self.dir.join(CERT)
    }
    pub fn key(&self) -> PathBuf {
        self.dir.join(KEY)
    }

    /// Loads `dir` as `role`'s credential.
    pub fn load(dir: &Path, role: NetRole) -> Result<Self> {
        let file = dir.join(CREDENTIAL_FILE);
        if !file.is_file() {
            let hint = if dir.join(role.as_str()).join(CREDENTIAL_FILE).is_file() {
                format!(
                    "; {} is a directory of credentials, give its {role} one: --credentials {}",
                    dir.display(),
                    dir.join(role.as_str()).display(),
                    role = role.as_str()
                )
            } else {
                "; make the run's credentials with `lalb certs --out DIR`".to_owned()
            };
            return Err(NetError::credential(
                dir,
                format!("no {CREDENTIAL_FILE} there{hint}"),
            ));
        }
        let text = std::fs::read_to_string(&file)
            .map_err(|e| NetError::credential(dir, format!("reading {}: {e}", file.display())))?;
        let info: CredentialInfo = toml::from_str(&text).map_err(|e| {
            NetError::credential(
                dir,
                format!(
                    "{}: {}",
                    file.display(),
                    lalb_proto::text::clip_long_lines(&e.to_string())
                ),
            )
        })?;
        if info.role != role {
            return Err(NetError::credential(
                dir,
                format!(
                    "this is the {} credential {:?}; {} needs a {} credential",
                    info.role.as_str(),
                    info.name,
                    role.command(),
                    role.as_str()
                ),
            ));
        }
        let credential = Self {
            dir: dir.to_owned(),
            info,
        };
        for path in [credential.ca(), credential.cert(), credential.key()] {
            if !path.is_file() {
                return Err(NetError::credential(
                    dir,
                    format!(
                        "{} is missing; make it again with `lalb certs`",
                        path.display()
                    ),
                ));
            }
        }
        check_private(&credential.key())?;
        // Whoever may change the CA's certificate or the credential decides who is trusted.
        for path in [dir.to_owned(), credential.ca(), credential.cert(), file] {
            check_unchangeable(&path)?;
        }
        if credential.info.expires_unix <= unix_now() {
            return Err(NetError::credential(
                dir,
                format!(
                    "the certificate of {:?} expired at {}; renew it with `lalb certs --out DIR --renew`",
                    credential.info.name, credential.info.expires
                ),
            ));
        }
        Ok(credential)
    }
}

/// Seconds since 1970, UTC.
pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Refuses a file or directory that others than its owner may change.
fn check_unchangeable(path: &Path) -> Result<()> {
    check_mode(
        path,
        0o022,
        "others than its owner may change it",
        "chmod go-w",
    )
}

/// Refuses a private key that others than its owner may read or write, as ssh does.
fn check_private(path: &Path) -> Result<()> {
    check_mode(
        path,
        0o077,
        "the private key may be read by others",
        "chmod 600",
    )
}

/// Refuses `path` if its mode has any of the `forbidden` bits: `what` they allow, and the
/// command that takes them away.
fn check_mode(path: &Path, forbidden: u32, what: &'static str, fix: &'static str) -> Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .map_err(NetError::file("reading the permissions of", path))?
            .permissions()
            .mode();
        if mode & forbidden != 0 {
            return Err(NetError::Permissions {
                path: path.to_owned(),
                what,
                mode: mode & 0o777,
                fix,
            });
        }
    }
    #[cfg(not(unix))]
    let _ = (path, forbidden, what, fix);
    Ok(())
}

/// How a process is on the network.
#[derive(Clone, Debug)]
pub enum Exposure {
    /// No endpoint: nothing outside the process reaches it.
    Local,
    /// Mutual TLS with this credential (and, for the router, the run's access control).
    Secure(Credential),
    /// `--insecure`: endpoints without authentication or access control.
    Insecure,
}

impl Exposure {
    pub fn credential(&self) -> Option<&Credential> {
        match self {
            Exposure::Secure(c) => Some(c),
            _ => None,
        }
    }
}

/// Sets a session's TLS: the run's CA for both ends, this credential's certificate and key for
/// listening and for connecting, and TLS as the only link protocol.
pub fn tls_settings(credential: &Credential) -> Vec<(&'static str, String)> {
    let path = |p: PathBuf| serde_json::to_string(&p.display().to_string()).unwrap_or_default();
    let mut out = vec![
        ("transport/link/protocols", r#"["tls"]"#.to_owned()),
        (
            "transport/link/tls/root_ca_certificate",
            path(credential.ca()),
        ),
        ("transport/link/tls/enable_mtls", "true".to_owned()),
        // The router's name on the endpoint must be one of its certificate's names.
        (
            "transport/link/tls/verify_name_on_connect",
            "true".to_owned(),
        ),
        // An expired certificate ends its links: a renewed credential takes over at restart.
        (
            "transport/link/tls/close_link_on_expiration",
            "true".to_owned(),
        ),
        (
            "transport/link/tls/connect_certificate",
            path(credential.cert()),
        ),
        (
            "transport/link/tls/connect_private_key",
            path(credential.key()),
        ),
    ];
    if credential.info.role == NetRole::Replay {
        out.push((
            "transport/link/tls/listen_certificate",
            path(credential.cert()),
        ));
        out.push((
            "transport/link/tls/listen_private_key",
            path(credential.key()),
        ));
    }
    out
}

/// The router's access control for run `run`: default deny, each credential's common name
/// allowed what its role does and no more. `actor_credentials`: how many `actor-N` exist.
pub fn access_control(run: &str, actor_credentials: u32) -> serde_json::Value {
    let mut acl = Acl::default();
    let k = |suffix: &str| format!("lalb/{run}/{suffix}");

    let learner = acl.subject("learner", "learner");
    acl.allow(learner, IN, &["put"], &[k("policy")]);
    acl.allow(
        learner,
        IN,
        &["declare_queryable", "reply"],
        &[k("policy/latest")],
    );
    acl.allow(learner, IN, &["query"], &[k("sample")]);
    acl.allow(learner, IN, &["liveliness_token"], &[k("alive/learner/*")]);
    acl.allow(learner, OUT, &["reply"], &[k("sample")]);
    acl.allow(learner, OUT, &["query"], &[k("policy/latest")]);
    // The actors' subscriptions, so that the learner's session sends its puts at all.
    acl.allow(learner, OUT, &["declare_subscriber"], &[k("policy")]);

    let actor_rules = |acl: &mut Acl, subject: usize, id: &str| {
        let episodes = k(&format!("episodes/{id}"));
        let eval = k(&format!("eval/{id}"));
        let mut asks = vec![episodes, k("admit"), k("policy/latest")];
        if id == "*" {
            asks.push(k("actor-id"));
        }
        acl.allow(subject, IN, &["query"], &asks);
        acl.allow(subject, OUT, &["reply"], &asks);
        acl.allow(subject, IN, &["declare_subscriber"], &[k("policy")]);
        acl.allow(subject, OUT, &["put"], &[k("policy")]);
        acl.allow(
            subject,
            IN,
            &["declare_queryable", "reply"],
            std::slice::from_ref(&eval),
        );
        acl.allow(subject, OUT, &["query"], &[eval]);
        acl.allow(
            subject,
            IN,
            &["liveliness_token"],
            &[k(&format!("alive/actor/{id}"))],
        );
        acl.watch_tokens(subject, k("alive/eval-asker/*"));
    };
    // The shared credential may act as any actor id, so it is admitted only where there are
    // no per-actor credentials, each of which may act as its own id alone.
    if actor_credentials == 0 {
        let shared = acl.subject("actor", "actor");
        actor_rules(&mut acl, shared, "*");
    }
    for id in 0..actor_credentials {
        let name = format!("actor-{id}");
        let subject = acl.subject(&name, &name);
        actor_rules(&mut acl, subject, &id.to_string());
    }

    let eval = acl.subject("eval", "eval");
    acl.allow(eval, IN, &["query"], &[k("eval/*")]);
    acl.allow(eval, OUT, &["reply"], &[k("eval/*")]);
    acl.allow(eval, IN, &["liveliness_token"], &[k("alive/eval-asker/*")]);
    acl.watch_tokens(eval, k("alive/actor/*"));
    acl.json()
}

const IN: &str = "ingress";
const OUT: &str = "egress";

/// Zenoh's access-control configuration, built up subject by subject.
#[derive(Default)]
struct Acl {
    subjects: Vec<serde_json::Value>,
    rules: Vec<serde_json::Value>,
    /// The rule ids of each subject, in the order of `subjects`.
    granted: Vec<Vec<String>>,
}

impl Acl {
    fn subject(&mut self, id: &str, common_name: &str) -> usize {
        self.subjects
            .push(serde_json::json!({ "id": id, "cert_common_names": [common_name] }));
        self.granted.push(Vec::new());
        self.subjects.len() - 1
    }

    fn allow(&mut self, subject: usize, flow: &str, messages: &[&str], keys: &[String]) {
        let id = format!("r{}", self.rules.len());
        self.rules.push(serde_json::json!({
            "id": id, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": keys,
        }));
        self.granted[subject].push(id);
    }

    /// Lets `subject` see the liveliness tokens under `key`: subscribe to them and query them,
    /// and be sent them and the answers.
    fn watch_tokens(&mut self, subject: usize, key: String) {
        self.allow(
            subject,
            IN,
            &["declare_liveliness_subscriber", "liveliness_query"],
            std::slice::from_ref(&key),
        );
        self.allow(subject, OUT, &["liveliness_token", "reply"], &[key]);
    }

    fn json(self) -> serde_json::Value {
        let policies: Vec<_> = self
            .subjects
            .iter()
            .zip(&self.granted)
            .map(|(s, rules)| {
                serde_json::json!({ "id": s["id"], "rules": rules, "subjects": [s["id"]] })
            })
            .collect();
        serde_json::json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": self.subjects,
            "policies": policies,
        })
    }
}

/// Where Zenoh's access control says what it decided, at trace level.
const ACL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

/// Messages the router's access control refused, by message kind and the run key they were
/// for; and whether this process runs `--insecure`. Process-wide, as the log they come from.
pub struct SecurityMetrics {
    pub denied: IntCounterVec,
    pub insecure: IntGauge,
}

pub static METRICS: LazyLock<SecurityMetrics> = LazyLock::new(|| {
    SecurityMetrics {
    denied: IntCounterVec::new(
        Opts::new(
            "lalb_access_denied_total",
            "Messages the router's access control refused, by message kind, flow (ingress: from the sender) and the run key they were for",
        ),
        &["message", "flow", "key"],
    )
    .expect("a valid metric"),
    insecure: IntGauge::new(
        "lalb_insecure",
        "1 while this process is on the network without authentication (--insecure)",
    )
    .expect("a valid metric"),
}
});

/// Puts the process-wide security metrics in `registry`.
pub fn register(registry: &Registry) -> prometheus::Result<()> {
    registry.register(Box::new(METRICS.denied.clone()))?;
    registry.register(Box::new(METRICS.insecure.clone()))
}

/// One refusal by the access control, as Zenoh words it:
/// `<zid> on <subject> is unauthorized to <Message> (<flow>) on <key>`, or with `Using cached
/// result:` before it and no subject.
#[derive(Debug, PartialEq, Eq)]
struct Denial<'a> {
    sender: &'a str,
    /// `put`, `declare_subscriber`, ... (`other` for one this build does not know).
    message: &'static str,
    /// `ingress` (from the sender to the router) or `egress` (from the router to it).
    flow: &'static str,
    key: &'a str,
}

fn parse_denial(text: &str) -> Option<Denial<'_>> {
    let text = text.strip_prefix("Using cached result: ").unwrap_or(text);
    let (who, rest) = text.split_once(" is unauthorized to ")?;
    let (action, key) = rest.split_once(" on ")?;
    let (name, flow) = action.rsplit_once(" (")?;
    let flow = match flow.trim_end_matches(')') {
        "ingress" => "ingress",
        "egress" => "egress",
        _ => "other",
    };
    let name = name.replace("Declare/Undeclare ", "Declare ");
    let message = match name.as_str() {
        "Put" => "put",
        "Delete" => "delete",
        "Query" => "query",
        "Reply" => "reply",
        "Declare Subscriber" => "declare_subscriber",
        "Declare Queryable" => "declare_queryable",
        "Liveliness Token" | "Declare Liveliness Token" => "liveliness_token",
        "Liveliness Query" => "liveliness_query",
        "Declare Liveliness Subscriber" => "declare_liveliness_subscriber",
        "Session" => "session",
        _ => "other",
    };
    let sender = who.split(" on ").next().unwrap_or(who);
    Some(Denial {
        sender,
        message,
        flow,
        key,
    })
}

/// The label for a refused key: its place in the run's key space (`policy`, `episodes`,
/// `alive/actor`, ...), never the key itself, so a sender cannot make labels without end.
fn key_label(key: &str) -> &'static str {
    const KNOWN: [&str; 9] = [
        "policy/latest",
        "policy",
        "episodes",
        "sample",
        "admit",
        "actor-id",
        "eval",
        "alive",
        "",
    ];
    let mut chunks = key.splitn(4, '/');
    let (Some("lalb"), Some(_run), Some(rest)) = (chunks.next(), chunks.next(), chunks.next())
    else {
        return "other";
    };
    let rest = match chunks.next() {
        Some(tail) => format!("{rest}/{tail}"),
        None => rest.to_owned(),
    };
    KNOWN
        .into_iter()
        .find(|k| !k.is_empty() && (rest == *k || rest.starts_with(&format!("{k}/"))))
        .unwrap_or("other")
}

/// A `tracing` layer that turns the access control's refusals into
/// `lalb_access_denied_total` and one warning per sender, message kind and key.
pub struct DenialLayer {
    warned: Mutex<HashSet<(String, String, String)>>,
}

impl DenialLayer {
    pub fn new() -> Self {
        Self {
            warned: Mutex::new(HashSet::new()),
        }
    }

    /// The filter this layer needs: the access control's own trace events only.
    pub fn filter() -> tracing_subscriber::filter::Targets {
        tracing_subscriber::filter::Targets::new().with_target(ACL_TARGET, tracing::Level::TRACE)
    }

    fn denied(&self, text: &str) {
        let Some(d) = parse_denial(text) else {
            return;
        };
        let key = key_label(d.key);
        METRICS
            .denied
            .with_label_values(&[d.message, d.flow, key])
            .inc();
        // Bounded: a flood of new senders stops the warnings, never the counting.
        let mut warned = self.warned.lock().unwrap_or_else(|e| e.into_inner());
        if warned.len() < 10_000
            && warned.insert((d.sender.to_owned(), d.message.to_owned(), key.to_owned()))
        {
            let (verb, whom) = match d.flow {
                "egress" => ("to", "for"),
                _ => ("from", "of"),
            };
            if d.message == "session" {
                tracing::warn!(
                    target: "lalb::security",
                    "access control refuses all that Zenoh session {} sends: its certificate names no credential this router admits (counted once in lalb_access_denied_total{{message=\"session\"}})",
                    d.sender
                );
                return;
            }
            tracing::warn!(
                target: "lalb::security",
                "access control refused {} on {} {verb} Zenoh session {} (further refusals {whom} it are counted in lalb_access_denied_total, not logged)",
                d.message,
                d.key,
                d.sender
            );
        }
    }
}

impl Default for DenialLayer {
    fn default() -> Self {
        Self::new()
    }
}

/// The kinds of message Zenoh decides ahead for a key expression it caches.
const CACHED_DECISIONS: u32 = 9;

thread_local! {
    /// Decision events still to come of the caching on this thread.
    static AHEAD: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for DenialLayer {
    fn on_event(
        &self,
        event: &tracing::Event<'_>,
        _ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        struct Message(String);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" {
                    use std::fmt::Write;
                    let _ = write!(self.0, "{value:?}");
                }
            }
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        let text = message.0;
        // A session whose certificate names no role: Zenoh refuses all it sends without a
        // decision event per message, so it is counted once, as a session.
        if let Some((sender, _)) = text.split_once(" did not match any configured ACL subject") {
            self.denied(&format!(
                "{sender} is unauthorized to Session (ingress) on any key"
            ));
            return;
        }
        // When a key expression is first seen, Zenoh works out every kind of message for it
        // ahead, one decision event each: those are no messages refused.
        if text.contains("caching permissions for") {
            AHEAD.set(CACHED_DECISIONS);
            return;
        }
        let decision = text.contains(" authorized to ")
            || text.contains(" unauthorized to ")
            || text.contains("authorization error");
        if decision && !text.starts_with("Using cached result") && AHEAD.get() > 0 {
            AHEAD.set(AHEAD.get() - 1);
            return;
        }
        if text.contains(" is unauthorized to ") {
            self.denied(&text);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn denials_parse_as_zenoh_words_them() {
        let d = parse_denial(
            "a1b2 on Interface(lo)+CertCommonName(actor)+Transport(Tls)+a1b2 is unauthorized to \
             Put (ingress) on lalb/r/policy",
        )
        .unwrap();
        assert_eq!(
            d,
            Denial {
                sender: "a1b2",
                message: "put",
                flow: "ingress",
                key: "lalb/r/policy"
            }
        );
        let cached = parse_denial(
            "Using cached result: a1b2 is unauthorized to Declare Liveliness Subscriber (egress) on lalb/r/alive/actor/*",
        )
        .unwrap();
        assert_eq!(
            (cached.sender, cached.message, cached.flow),
            ("a1b2", "declare_liveliness_subscriber", "egress")
        );
        let declare = parse_denial(
            "a1b2 on x is unauthorized to Declare/Undeclare Liveliness Token (ingress) on lalb/r/alive/actor/9",
        )
        .unwrap();
        assert_eq!(declare.message, "liveliness_token");
        let session = parse_denial("a1b2 is unauthorized to Session (ingress) on any key").unwrap();
        assert_eq!(
            (session.message, key_label(session.key)),
            ("session", "other")
        );
        assert!(
            parse_denial("a1b2 on x is authorized to Put (ingress) on lalb/r/policy").is_none()
        );
    }

    #[test]
    fn refused_keys_are_labelled_by_their_place_not_their_text() {
        assert_eq!(key_label("lalb/r/policy"), "policy");
        assert_eq!(key_label("lalb/r/policy/latest"), "policy/latest");
        assert_eq!(key_label("lalb/r/episodes/7"), "episodes");
        assert_eq!(key_label("lalb/r/alive/actor/99"), "alive");
        assert_eq!(key_label("lalb/r/eval/3"), "eval");
        assert_eq!(key_label("lalb/r/made-up-key-1234"), "other");
        assert_eq!(key_label("elsewhere/x"), "other");
        assert_eq!(key_label("lalb/**"), "other");
    }

    /// The subjects' common names of an access control, in order.
    fn subjects(acl: &serde_json::Value) -> Vec<String> {
        acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["cert_common_names"][0].as_str().unwrap().to_owned())
            .collect()
    }

    /// Which keys `subject` may send `message` on, flowing in to the router.
    fn grants(acl: &serde_json::Value, subject: &str, message: &str) -> Vec<String> {
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == subject)
            .unwrap();
        let ids: Vec<_> = policy["rules"].as_array().unwrap().iter().collect();
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| ids.contains(&&r["id"]))
            .filter(|r| r["flows"][0] == IN)
            .filter(|r| {
                r["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|m| m == message)
            })
            .flat_map(|r| r["key_exprs"].as_array().unwrap().clone())
            .map(|k| k.as_str().unwrap().to_owned())
            .collect()
    }

    #[test]
    fn each_credential_is_granted_its_own_keys_only() {
        let acl = access_control("r", 0);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(subjects(&acl), ["learner", "actor", "eval"]);
        let grants = |subject: &str, message: &str| grants(&acl, subject, message);
        assert_eq!(grants("learner", "put"), ["lalb/r/policy"]);
        assert_eq!(grants("actor", "put"), Vec::<String>::new());
        assert_eq!(grants("eval", "put"), Vec::<String>::new());
        assert_eq!(grants("learner", "query"), ["lalb/r/sample"]);
        assert!(!grants("actor", "query").contains(&"lalb/r/sample".to_owned()));
        assert!(grants("actor", "query").contains(&"lalb/r/episodes/*".to_owned()));
        assert!(grants("actor", "query").contains(&"lalb/r/actor-id".to_owned()));
        assert_eq!(grants("eval", "query"), ["lalb/r/eval/*"]);
        assert_eq!(
            grants("eval", "liveliness_token"),
            ["lalb/r/alive/eval-asker/*"]
        );
        assert_eq!(grants("actor", "declare_queryable"), ["lalb/r/eval/*"]);
        assert_eq!(grants("eval", "declare_queryable"), Vec::<String>::new());
    }

    #[test]
    fn per_actor_credentials_replace_the_shared_one() {
        let acl = access_control("r", 2);
        assert_eq!(subjects(&acl), ["learner", "actor-0", "actor-1", "eval"]);
        let grants = |subject: &str, message: &str| grants(&acl, subject, message);
        let asks = grants("actor-1", "query");
        assert!(asks.contains(&"lalb/r/episodes/1".to_owned()), "{asks:?}");
        assert!(
            !asks
                .iter()
                .any(|k| k.contains("episodes/0") || k.contains("actor-id"))
        );
        assert_eq!(
            grants("actor-0", "liveliness_token"),
            ["lalb/r/alive/actor/0"]
        );
        assert_eq!(grants("actor-0", "declare_queryable"), ["lalb/r/eval/0"]);
    }
}
