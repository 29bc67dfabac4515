//! Who may join a run, and what each credential may do there: the real binaries as a secure
//! cluster on loopback, attacked with a Zenoh client written by someone else (the Python
//! package eclipse-zenoh, of the zenoh crate's version, installed into a virtual environment
//! under the target directory by `python()` below), while the run trains.

mod common;
use common::{
    Proc, certs, free_port, lalb, metric, refused, scrape, small_config, spawn, temp_dir,
    wait_until,
};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;

/// The zenoh crate's version in Cargo.lock: the Python client must speak the same protocol.
fn zenoh_version() -> String {
    let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock")).unwrap();
    let at = lock
        .find("name = \"zenoh\"\n")
        .expect("zenoh in Cargo.lock");
    let version = lock[at..].lines().nth(1).unwrap();
    version
        .trim_start_matches("version = \"")
        .trim_end_matches('"')
        .to_owned()
}

/// A Python with eclipse-zenoh of the zenoh crate's version, made once per target directory.
fn python() -> PathBuf {
    static MADE: Mutex<()> = Mutex::new(());
    let _one_at_a_time = MADE.lock().unwrap_or_else(|e| e.into_inner());
    let version = zenoh_version();
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("zenoh-python-{version}"));
    let python = venv.join("bin/python");
    let ready = |python: &Path| {
        Command::new(python)
            .args(["-c", "import zenoh"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&python) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .expect("python3 runs");
        assert!(made.success(), "python3 -m venv {}", venv.display());
        let o = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", &format!("eclipse-zenoh=={version}")])
            .output()
            .expect("pip runs");
        assert!(
            o.status.success(),
            "pip install eclipse-zenoh=={version}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(ready(&python), "eclipse-zenoh does not import");
    }
    python
}

/// Runs one attack of tests/security/attacker.py and returns what it saw.
fn attack(
    python: &Path,
    what: &str,
    endpoint: &str,
    run: &str,
    credential: Option<&Path>,
) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/security/attacker.py");
    let mut cmd = Command::new(python);
    cmd.args([script, what, endpoint, run]);
    if let Some(c) = credential {
        cmd.arg(c);
    }
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "attacker.py {what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let out = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(out.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("attacker.py {what} printed {out:?}: {e}"))
}

/// The episodes attack stored nothing, as actor 0 or as actor 1.
fn assert_none_delivered(seen: &serde_json::Value) {
    assert_eq!(
        (&seen["as_0"]["ok"], &seen["as_1"]["ok"]),
        (&0.into(), &0.into()),
        "{seen}"
    );
}

/// The value of one labelled sample.
fn labelled(text: &str, name: &str, labels: &[(&str, &str)]) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(&format!("{name}{{")))
        .filter(|l| {
            labels
                .iter()
                .all(|(k, v)| l.contains(&format!("{k}=\"{v}\"")))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

#[test]
fn lalb_certs_makes_a_private_credential_for_each_role() {
    let dir = temp_dir("security-certs-made");
    let certs = certs(&dir, 2);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: &str| {
            std::fs::metadata(certs.join(p))
                .unwrap()
                .permissions()
                .mode()
                & 0o777
        };
        assert_eq!(mode("ca.key"), 0o600);
        assert_eq!(mode("actor-1/key.pem"), 0o600);
        assert_eq!(mode("learner"), 0o700);
    }
    for name in ["replay", "learner", "actor", "actor-0", "actor-1", "eval"] {
        for file in ["ca.crt", "cert.pem", "key.pem", "credential.toml"] {
            assert!(certs.join(name).join(file).is_file(), "{name}/{file}");
        }
    }
    let replay = std::fs::read_to_string(certs.join("replay/credential.toml")).unwrap();
    assert!(replay.contains("actor_credentials = 2"), "{replay}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lalb_certs_again_keeps_every_credential_and_makes_only_the_new_actors() {
    let dir = temp_dir("security-certs-again");
    let certs = certs(&dir, 2);
    let path = |p: &str| certs.join(p).to_str().unwrap().to_owned();
    // More actors: only theirs made, and the router admits them.
    let cert = std::fs::read(certs.join("learner/cert.pem")).unwrap();
    let o = lalb(&["certs", "--out", &path(""), "--actors", "3"]);
    assert!(o.status.success(), "{o:?}");
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("1 credential(s) made"), "{said}");
    assert_eq!(std::fs::read(certs.join("learner/cert.pem")).unwrap(), cert);
    let replay = std::fs::read_to_string(certs.join("replay/credential.toml")).unwrap();
    assert!(replay.contains("actor_credentials = 3"), "{replay}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lalb_certs_renew_makes_new_certificates_and_keys_under_the_same_ca() {
    let dir = temp_dir("security-certs-renew");
    let certs = certs(&dir, 2);
    let path = |p: &str| certs.join(p).to_str().unwrap().to_owned();
    let cert = std::fs::read(certs.join("learner/cert.pem")).unwrap();
    let ca = std::fs::read(certs.join("ca.crt")).unwrap();
    let o = lalb(&["certs", "--out", &path(""), "--renew"]);
    assert!(o.status.success(), "{o:?}");
    assert_ne!(std::fs::read(certs.join("learner/cert.pem")).unwrap(), cert);
    assert_eq!(std::fs::read(certs.join("ca.crt")).unwrap(), ca);
    assert_eq!(std::fs::read(certs.join("learner/ca.crt")).unwrap(), ca);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lalb_certs_names_bad_input() {
    let dir = temp_dir("security-certs-bad");
    let certs = certs(&dir, 2);
    let path = |p: &str| certs.join(p).to_str().unwrap().to_owned();
    refused(
        &lalb(&["certs", "--out", &path(""), "--actors", "20000"]),
        &["--actors 20000"],
    );
    refused(
        &lalb(&["certs", "--out", &path(""), "--days", "0"]),
        &["--days 0"],
    );
    refused(
        &lalb(&["certs", "--out", &path(""), "--router-host", "a b"]),
        &["--router-host \"a b\""],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_role_goes_on_the_network_without_credentials_unless_insecure() {
    let dir = temp_dir("security-no-credentials");
    let tcp = format!("tcp/127.0.0.1:{}", free_port());
    refused(
        &lalb(&[
            "actor",
            "--mode",
            "client",
            "--connect",
            &tcp,
            "--episodes",
            "1",
        ]),
        &[
            &tcp,
            "without credentials",
            "--credentials DIR",
            "--insecure",
        ],
    );
    refused(
        &lalb(&["replay", "--mode", "router", "--listen", &tcp]),
        &[&tcp, "without credentials"],
    );
    refused(
        &lalb(&["train", "--listen", &tcp, "--episodes", "1"]),
        &[&tcp, "without credentials"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn each_role_takes_its_own_credential_tls_endpoints_only_and_its_own_mode() {
    let dir = temp_dir("security-own-credential");
    let certs = certs(&dir, 2);
    let path = |p: &str| certs.join(p).to_str().unwrap().to_owned();
    let tls = format!("tls/127.0.0.1:{}", free_port());
    let tcp = format!("tcp/127.0.0.1:{}", free_port());
    refused(
        &lalb(&[
            "learner",
            "--connect",
            &tls,
            "--credentials",
            &path("actor"),
        ]),
        &[
            "actor credential \"actor\"",
            "lalb learner needs a learner credential",
        ],
    );
    refused(
        &lalb(&["actor", "--connect", &tls, "--credentials", &path("")]),
        &["give its actor one", &path("actor")],
    );
    refused(
        &lalb(&["replay", "--listen", &tcp, "--credentials", &path("replay")]),
        &[&tcp, "every endpoint is TLS", "tls/127.0.0.1"],
    );
    // An endpoint's options would override the credential's TLS settings.
    let weakened = format!("{tls}#enable_mtls=false");
    refused(
        &lalb(&[
            "replay",
            "--listen",
            &weakened,
            "--credentials",
            &path("replay"),
        ]),
        &[&weakened, "no #options"],
    );
    refused(
        &lalb(&[
            "actor",
            "--mode",
            "peer",
            "--connect",
            &tls,
            "--credentials",
            &path("actor"),
        ]),
        &["--mode peer", "the actor is a client"],
    );
    refused(
        &lalb(&[
            "actor",
            "--connect",
            &tls,
            "--credentials",
            &path("actor-1"),
            "--id",
            "0",
        ]),
        &["--id 0", "actor-1 may act as actor 1 only"],
    );
    refused(
        &lalb(&[
            "actor",
            "--connect",
            &tls,
            "--credentials",
            &path("actor"),
            "--insecure",
        ]),
        &["--insecure", "--credentials"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[cfg(unix)]
#[test]
fn a_credential_others_may_change_or_read_is_refused() {
    let dir = temp_dir("security-permissions");
    let certs = certs(&dir, 2);
    let path = |p: &str| certs.join(p).to_str().unwrap().to_owned();
    let tls = format!("tls/127.0.0.1:{}", free_port());
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // Whoever may change the CA's certificate chooses whom the role trusts.
        let ca = certs.join("learner/ca.crt");
        std::fs::set_permissions(&ca, std::fs::Permissions::from_mode(0o666)).unwrap();
        refused(
            &lalb(&[
                "learner",
                "--connect",
                &tls,
                "--credentials",
                &path("learner"),
            ]),
            &[
                "ca.crt",
                "others than its owner may change it",
                "chmod go-w",
            ],
        );
        std::fs::set_permissions(&ca, std::fs::Permissions::from_mode(0o644)).unwrap();
        let key = certs.join("eval/key.pem");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        refused(
            &lalb(&["actor", "--connect", &tls, "--credentials", &path("eval")]),
            &["eval credential"],
        );
        let targets = dir.join("t2.csv");
        let t = targets.to_str().unwrap();
        let o = lalb(&[
            "targets", "generate", "--env", "train", "--count", "2", "-o", t,
        ]);
        assert!(o.status.success(), "{o:?}");
        let o = lalb(
            &[
                "eval",
                "--cluster",
                "--connect",
                &tls,
                "--credentials",
                &path("eval"),
            ]
            .iter()
            .copied()
            .chain(["--env", "train", "--targets", t])
            .collect::<Vec<_>>(),
        );
        refused(&o, &["key.pem", "may be read by others", "chmod 600"]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_insecure_role_says_so_in_its_log_and_its_metrics() {
    let dir = temp_dir("security-insecure");
    let tcp = format!("tcp/127.0.0.1:{}", free_port());
    let metrics = free_port();
    let at = format!("127.0.0.1:{metrics}");
    let insecure = spawn(
        "insecure-replay",
        &dir,
        &[
            "replay",
            "--mode",
            "router",
            "--listen",
            &tcp,
            "--insecure",
            "--metrics",
            &at,
        ],
    );
    wait_until(Duration::from_secs(30), &[&insecure], || {
        scrape(metrics).is_some_and(|t| metric(&t, "lalb_insecure") == 1.0)
    });
    assert!(
        insecure.log().contains("without authentication"),
        "{}",
        insecure.log()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A secure run of the real binaries on loopback: the replay server as the TLS router, the
/// learner, and two actors each with its own credential (the credential is the id: actor 0
/// with `--id auto`, actor 1 with no --id), trained until both actors run published policies.
struct Secured {
    dir: PathBuf,
    run: String,
    config: String,
    credentials: PathBuf,
    router: String,
    /// Metrics ports: replay, learner, actor 0, actor 1.
    ports: Vec<u16>,
    replay: Proc,
    learner: Proc,
    actor0: Proc,
    actor1: Proc,
    /// Updates, stored episodes and actor 0's policy version when the attacks began.
    before: [f64; 3],
}

impl Secured {
    fn start(name: &str) -> Secured {
        let dir = temp_dir(&format!("security-{name}"));
        let run = format!("secure-{}-{name}", std::process::id());
        let config = small_config(&dir, &run).to_str().unwrap().to_owned();
        let credentials = certs(&dir, 2);
        let router = format!("tls/127.0.0.1:{}", free_port());
        let ports: Vec<u16> = (0..4).map(|_| free_port()).collect();
        let role = |name: &str, role: &str, credential: &str, port: u16, extra: &[&str]| {
            let credential = credentials.join(credential);
            let metrics = format!("127.0.0.1:{port}");
            let mut args = vec![role, "--config", &config, "--credentials"];
            args.push(credential.to_str().unwrap());
            args.extend(["--metrics", &metrics]);
            args.extend(extra);
            spawn(name, &dir, &args)
        };
        let replay = role(
            "replay",
            "replay",
            "replay",
            ports[0],
            &["--listen", &router],
        );
        wait_until(Duration::from_secs(60), &[&replay], || {
            scrape(ports[0]).is_some()
        });
        let learner = role(
            "learner",
            "learner",
            "learner",
            ports[1],
            &["--connect", &router],
        );
        let actor0 = role(
            "actor0",
            "actor",
            "actor-0",
            ports[2],
            &["--connect", &router, "--id", "auto"],
        );
        let actor1 = role(
            "actor1",
            "actor",
            "actor-1",
            ports[3],
            &["--connect", &router],
        );
        let mut s = Secured {
            dir,
            run,
            config,
            credentials,
            router,
            ports,
            replay,
            learner,
            actor0,
            actor1,
            before: [0.0; 3],
        };
        wait_until(Duration::from_secs(240), &s.all(), || {
            s.get(1, "lalb_learner_updates_total") >= 30.0
                && s.get(2, "lalb_actor_policy_version") > 0.0
                && s.get(3, "lalb_actor_policy_version") > 0.0
        });
        s.before = [
            s.get(1, "lalb_learner_updates_total"),
            s.get(0, "lalb_replay_episodes_stored_total"),
            s.get(2, "lalb_actor_policy_version"),
        ];
        s
    }

    fn all(&self) -> [&Proc; 4] {
        [&self.replay, &self.learner, &self.actor0, &self.actor1]
    }

    fn get(&self, i: usize, name: &str) -> f64 {
        scrape(self.ports[i]).map_or(0.0, |t| metric(&t, name))
    }

    fn cred(&self, name: &str) -> PathBuf {
        self.credentials.join(name)
    }

    /// Runs attack `what` of attacker.py on the router with credential `name`.
    fn attack(&self, what: &str, name: &str) -> serde_json::Value {
        attack(
            &python(),
            what,
            &self.router,
            &self.run,
            Some(&self.cred(name)),
        )
    }

    /// Messages the router's access control denied, by message and key.
    fn denied(&self, message: &str, key: &str) -> f64 {
        scrape(self.ports[0]).map_or(0.0, |t| {
            labelled(
                &t,
                "lalb_access_denied_total",
                &[("message", message), ("key", key)],
            )
        })
    }

    /// Training went on through the attack: more updates, more stored episodes, a newer
    /// policy at actor 0; and the replay server logged the refusals.
    fn trains_on(&self) {
        let [updates, stored, version] = self.before;
        wait_until(Duration::from_secs(120), &self.all(), || {
            self.get(1, "lalb_learner_updates_total") > updates + 30.0
                && self.get(0, "lalb_replay_episodes_stored_total") > stored
                && self.get(2, "lalb_actor_policy_version") > version
        });
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn the_access_control_denies_the_runs_own_roles_nothing() {
    let s = Secured::start("own-roles");
    let legit = scrape(s.ports[0]).unwrap();
    assert_eq!(
        labelled(&legit, "lalb_access_denied_total", &[]),
        0.0,
        "{legit}"
    );
    for i in [2, 3] {
        assert_eq!(s.get(i, "lalb_actor_policies_rejected_total"), 0.0);
    }
    s.trains_on();
}

#[test]
fn nobody_without_a_credential_of_the_runs_ca_gets_a_session() {
    let s = Secured::start("outsiders");
    // No certificate, plain TCP to the TLS port, a certificate of another CA.
    let other = certs(&temp_dir("security-other-ca"), 0);
    for (how, endpoint, credential) in [
        ("no certificate", s.router.clone(), None),
        ("plain TCP", s.router.replace("tls/", "tcp/"), None),
        ("another CA", s.router.clone(), Some(other.join("actor"))),
    ] {
        let seen = attack(
            &python(),
            "connect",
            &endpoint,
            &s.run,
            credential.as_deref(),
        );
        assert_eq!(seen["connected"], false, "{how}: {seen}");
    }
    s.trains_on();
}

#[test]
fn an_actor_credential_cannot_publish_a_policy_nor_answer_for_the_latest_one() {
    let s = Secured::start("policy");
    let seen = s.attack("policy", "actor-0");
    assert_eq!(seen["connected"], true, "{seen}");
    wait_until(Duration::from_secs(10), &s.all(), || {
        s.denied("put", "policy") >= 20.0
    });
    assert!(s.denied("declare_queryable", "policy/latest") >= 1.0);
    // No forged weights reached an actor (each would have been counted as malformed).
    for i in [2, 3] {
        assert_eq!(s.get(i, "lalb_actor_policies_rejected_total"), 0.0);
    }
    let log = s.replay.log();
    assert!(log.contains("access control refused"), "{log}");
    // One warning per sender, message and key, however many were refused.
    let warnings = log.matches("refused put on lalb/").count();
    assert_eq!(warnings, 1, "{log}");
    s.trains_on();
}

#[test]
fn the_learner_credential_cannot_deliver_episodes_as_any_actor() {
    let s = Secured::start("learner-episodes");
    let seen = s.attack("episodes", "learner");
    assert_none_delivered(&seen);
    assert!(s.denied("query", "episodes") >= 50.0);
    assert_eq!(s.get(0, "lalb_replay_rejected_messages_total"), 0.0);
    s.trains_on();
}

#[test]
fn an_actor_credential_delivers_as_its_own_actor_only_and_what_it_delivers_is_checked() {
    let s = Secured::start("actor-episodes");
    // Not as another actor id; as its own, made-up bytes: refused, counted, nothing stored.
    let seen = s.attack("episodes", "actor-0");
    assert_eq!(seen["as_1"]["ok"], 0, "{seen}");
    assert_eq!(
        (&seen["as_0"]["ok"], &seen["as_0"]["err"]),
        (&0.into(), &25.into()),
        "{seen}"
    );
    // Only actor 0's deliveries on its own key reached the replay server's code.
    wait_until(Duration::from_secs(10), &s.all(), || {
        s.get(0, "lalb_replay_rejected_messages_total") >= 25.0
    });
    assert_eq!(s.get(0, "lalb_replay_rejected_messages_total"), 25.0);
    s.trains_on();
}

#[test]
fn the_shared_actor_credential_is_not_admitted_beside_per_actor_ones() {
    let s = Secured::start("shared-actor");
    // It could act as any actor.
    let seen = s.attack("episodes", "actor");
    assert_none_delivered(&seen);
    assert_eq!(s.denied("session", "other"), 1.0);
    s.trains_on();
}

#[test]
fn only_the_learner_may_sample_minibatches() {
    let s = Secured::start("sample");
    let seen = s.attack("sample", "actor-1");
    assert_eq!(
        (&seen["sample"]["ok"], &seen["sample"]["bytes"]),
        (&0.into(), &0.into()),
        "{seen}"
    );
    assert!(s.denied("query", "sample") >= 20.0);
    s.trains_on();
}

#[test]
fn only_the_evaluation_credential_may_ask_actors_for_evaluations() {
    let s = Secured::start("eval");
    let seen = s.attack("eval", "learner");
    assert_eq!(seen["eval"]["ok"], 0, "{seen}");
    assert!(s.denied("query", "eval") >= 5.0);
    s.trains_on();
}

#[test]
fn nobody_sees_the_runs_traffic() {
    let s = Secured::start("snoop");
    let seen = s.attack("snoop", "eval");
    assert_eq!(seen["samples"], 0, "{seen}");
    assert_eq!(seen["tokens"], serde_json::json!([]), "{seen}");
    assert!(s.denied("declare_subscriber", "other") >= 1.0);
    s.trains_on();
}

#[test]
fn a_fake_actor_gets_no_share_of_an_evaluation() {
    let s = Secured::start("fake-actor");
    // A liveliness token and an evaluation queryable of actor 99: every target is answered by
    // the run's two actors.
    let targets = s.dir.join("t6.csv");
    let o = lalb(
        &[
            "targets", "generate", "--env", "train", "--count", "6", "--seed", "2", "-o",
        ]
        .iter()
        .copied()
        .chain([targets.to_str().unwrap()])
        .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{o:?}");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/security/attacker.py");
    let mut fake = Command::new(python())
        .args([script, "fake-actor", &s.router, &s.run])
        .arg(s.cred("actor-0"))
        .arg("12")
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_until(Duration::from_secs(10), &s.all(), || {
        s.denied("liveliness_token", "alive") >= 1.0
    });
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(["eval", "--cluster", "--connect", &s.router, "--credentials"])
        .arg(s.cred("eval"))
        .args([
            "--config",
            &s.config,
            "--targets",
            targets.to_str().unwrap(),
        ])
        .args(["--max-steps", "10", "--json"])
        .output()
        .unwrap();
    let _ = fake.wait();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["actors"], serde_json::json!([0, 1]), "{report}");
    assert_eq!(
        (&report["complete"], &report["answered"]),
        (&true.into(), &6.into()),
        "{report}"
    );
    assert!(s.denied("declare_queryable", "eval") >= 1.0);
    s.trains_on();
}

#[test]
fn a_credential_edited_to_claim_another_role_is_judged_by_its_certificate() {
    let s = Secured::start("impostor");
    // Our own binary with the learner's certificate and a credential.toml saying actor: the
    // learner's may not deliver episodes or take the actors' admission.
    let forged = s.dir.join("forged-actor");
    std::fs::create_dir_all(&forged).unwrap();
    for f in ["ca.crt", "cert.pem", "key.pem"] {
        std::fs::copy(s.cred("learner").join(f), forged.join(f)).unwrap();
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(
            forged.join("key.pem"),
            std::fs::Permissions::from_mode(0o600),
        )
        .unwrap();
    }
    let info = std::fs::read_to_string(s.cred("learner").join("credential.toml")).unwrap();
    std::fs::write(
        forged.join("credential.toml"),
        info.replace("role = \"learner\"", "role = \"actor\""),
    )
    .unwrap();
    let admits = s.denied("query", "admit");
    let impostor = spawn(
        "impostor",
        &s.dir,
        &[
            "actor",
            "--config",
            &s.config,
            "--connect",
            &s.router,
            "--id",
            "5",
            "--credentials",
        ]
        .iter()
        .copied()
        .chain([forged.to_str().unwrap()])
        .collect::<Vec<_>>(),
    );
    wait_until(Duration::from_secs(30), &[&impostor], || {
        s.denied("query", "admit") > admits
    });
    drop(impostor);
    let by_actor = scrape(s.ports[0]).unwrap();
    assert_eq!(
        labelled(
            &by_actor,
            "lalb_replay_episodes_stored_by_actor_total",
            &[("actor", "5")]
        ),
        0.0
    );
    s.trains_on();
}
