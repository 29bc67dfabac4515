//! deploy/: the compose file, Prometheus's scrape config and the Grafana dashboard agree with
//! each other and with the code, without Docker: these checks catch what a change to the CLI,
//! a port or a metric name would break in the deployment. tests/compose.rs runs the stack.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use serde_yaml::Value;

fn read(path: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn yaml(path: &str) -> Value {
    let mut v: Value = serde_yaml::from_str(&read(path)).unwrap_or_else(|e| panic!("{path}: {e}"));
    v.apply_merge().unwrap();
    v
}

/// The compose file's services that run the `lalb` image, with their command lines as lists.
fn lalb_services() -> BTreeMap<String, Vec<String>> {
    let compose = yaml("deploy/docker-compose.yml");
    let services = compose["services"].as_mapping().expect("services");
    services
        .iter()
        .filter(|(_, s)| s["image"].as_str() == Some("lalb:latest"))
        .filter(|(_, s)| s["entrypoint"].is_null())
        .map(|(name, s)| {
            let command: Vec<String> = s["command"]
                .as_sequence()
                .unwrap_or_else(|| panic!("{name:?} has no command list"))
                .iter()
                .map(|a| {
                    // Compose substitutes ${VAR:-default}; the check takes the default.
                    let a = a.as_str().expect("string arguments").to_owned();
                    match (a.find("${"), a.find(":-"), a.find('}')) {
                        (Some(i), Some(j), Some(k)) if i < j && j < k => {
                            format!("{}{}{}", &a[..i], &a[j + 2..k], &a[k + 1..])
                        }
                        _ => a,
                    }
                })
                .collect();
            (name.as_str().unwrap().to_owned(), command)
        })
        .collect()
}

fn flag<'a>(command: &'a [String], name: &str) -> Option<&'a str> {
    let prefix = format!("--{name}=");
    command.iter().find_map(|a| a.strip_prefix(&prefix))
}

/// clap parses everything before `--help`, and `--help` then exits 0 without starting the
/// command: a renamed or removed flag fails here.
fn assert_parses(service: &str, args: &[impl AsRef<std::ffi::OsStr> + std::fmt::Debug]) {
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(args)
        .arg("--help")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{service}: lalb {args:?} is refused: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn every_role_of_the_compose_file_is_a_valid_lalb_command_line() {
    let services = lalb_services();
    let roles: Vec<&str> = services.values().map(|c| c[0].as_str()).collect();
    for role in ["replay", "learner", "actor"] {
        assert!(roles.contains(&role), "no {role} service: {services:?}");
    }
    for (name, command) in &services {
        // The configs named exist in the image (COPY configs /configs).
        let config = flag(command, "config").unwrap_or_else(|| panic!("{name}: no --config"));
        let file = config
            .strip_prefix("/configs/")
            .expect("a file of configs/");
        assert!(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("configs")
                .join(file)
                .is_file(),
            "{name}: {config} is not in configs/"
        );
        assert_parses(name, command);
    }
    // The one-off evaluation's shell line: each `lalb` command in it parses too.
    let compose = yaml("deploy/docker-compose.yml");
    let line = compose["services"]["eval"]["command"][0]
        .as_str()
        .expect("eval's line");
    for part in line.split("&&") {
        let words: Vec<&str> = part.split_whitespace().collect();
        assert_eq!(words[0], "lalb", "{part}");
        assert_parses("eval", &words[1..]);
    }
    // Every client connects to the router's TLS endpoint; the actors, one service scaled to
    // any number of containers, take their ids from the replay server.
    let router = &services["replay"];
    assert_eq!(flag(router, "mode"), Some("router"));
    let listen = flag(router, "listen").unwrap();
    assert!(listen.starts_with("tls/"), "{listen}");
    let port = listen.rsplit(':').next().unwrap();
    for (name, command) in services.iter().filter(|(n, _)| *n != "replay") {
        assert_eq!(flag(command, "mode"), Some("client"), "{name}");
        assert_eq!(
            flag(command, "connect"),
            Some(format!("tls/replay:{port}").as_str()),
            "{name}"
        );
        if command[0] == "actor" {
            assert_eq!(flag(command, "id"), Some("auto"), "{name}");
        }
    }
    assert!(
        line.contains(&format!("--connect tls/replay:{port}")),
        "{line}"
    );
}

#[test]
fn every_role_mounts_its_own_credential_and_only_the_certs_service_the_ca() {
    let compose = yaml("deploy/docker-compose.yml");
    let service = |name: &str| &compose["services"][name];
    let mounts = |name: &str| -> Vec<String> {
        service(name)["volumes"]
            .as_sequence()
            .into_iter()
            .flatten()
            .map(|v| v.as_str().unwrap().to_owned())
            .collect()
    };
    // The certs service makes every credential into its role's volume.
    let certs: Vec<String> = service("certs")["entrypoint"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap().to_owned())
        .collect();
    assert_eq!(certs[0], "lalb");
    assert_parses("certs", &certs[1..]);
    assert!(
        certs.contains(&"--router-host=replay".to_owned()),
        "{certs:?}"
    );
    assert!(mounts("certs").contains(&"certs-ca:/certs".to_owned()));
    for (name, role) in [
        ("replay", "replay"),
        ("learner", "learner"),
        ("actor", "actor"),
        ("eval", "eval"),
    ] {
        let volume = format!("certs-{role}");
        assert!(
            mounts("certs").contains(&format!("{volume}:/certs/{role}")),
            "certs does not make {volume}"
        );
        // Each role sees its own credential, read-only, and no other; none sees the CA's key.
        let own: Vec<String> = mounts(name)
            .into_iter()
            .filter(|m| m.starts_with("certs-"))
            .collect();
        assert_eq!(own, [format!("{volume}:/credentials:ro")], "{name}");
        let command = format!("{:?}", service(name)["command"]);
        assert!(command.contains("--credentials"), "{name}: {command}");
    }
}

#[test]
fn prometheus_scrapes_every_role_where_it_serves_its_metrics() {
    let services = lalb_services();
    let prometheus = yaml("deploy/prometheus.yml");
    // Static targets by name, DNS service discovery (every container of a scaled service) by
    // service name and port.
    let mut scraped: Vec<String> = Vec::new();
    for job in prometheus["scrape_configs"].as_sequence().unwrap() {
        for c in job["static_configs"].as_sequence().into_iter().flatten() {
            for t in c["targets"].as_sequence().unwrap() {
                scraped.push(t.as_str().unwrap().to_owned());
            }
        }
        for c in job["dns_sd_configs"].as_sequence().into_iter().flatten() {
            assert_eq!(c["type"].as_str(), Some("A"), "{c:?}");
            let port = c["port"].as_u64().expect("a port");
            for n in c["names"].as_sequence().unwrap() {
                scraped.push(format!("{}:{port}", n.as_str().unwrap()));
            }
        }
    }
    scraped.sort();
    let mut served: Vec<String> = services
        .iter()
        .map(|(name, command)| {
            let addr = flag(command, "metrics").unwrap_or_else(|| panic!("{name}: no --metrics"));
            format!("{name}:{}", addr.rsplit(':').next().unwrap())
        })
        .collect();
    served.sort();
    assert_eq!(scraped, served);
    let datasource = yaml("deploy/grafana/provisioning/datasources/prometheus.yml");
    assert_eq!(
        datasource["datasources"][0]["url"].as_str(),
        Some("http://prometheus:9090")
    );
}

#[test]
fn grafana_is_optional_and_gives_anonymous_visitors_no_more_than_viewing() {
    let compose = yaml("deploy/docker-compose.yml");
    let grafana = &compose["services"]["grafana"];
    // Behind a profile: `docker compose up` needs no Grafana image.
    let profiles = grafana["profiles"].as_sequence().expect("a profile");
    assert!(profiles.iter().any(|p| p.as_str() == Some("grafana")));
    let env = &grafana["environment"];
    if env["GF_AUTH_ANONYMOUS_ENABLED"].as_str() == Some("true") {
        assert_eq!(env["GF_AUTH_ANONYMOUS_ORG_ROLE"].as_str(), Some("Viewer"));
    }
    assert!(
        env["GF_AUTH_DISABLE_LOGIN_FORM"].is_null(),
        "the admin must be able to sign in"
    );
    // Published on the host's loopback only, as Prometheus is.
    for service in ["grafana", "prometheus"] {
        for port in compose["services"][service]["ports"].as_sequence().unwrap() {
            let port = port.as_str().unwrap();
            assert!(port.starts_with("127.0.0.1:"), "{service} publishes {port}");
        }
    }
}

#[test]
fn the_dashboard_shows_only_metrics_the_roles_export() {
    let dashboard: serde_json::Value =
        serde_json::from_str(&read("deploy/grafana/dashboards/lalb.json")).unwrap();
    // Each metric name as the roles register it (a name is a string literal in its role).
    let sources = [
        read("actor/src/service.rs"),
        read("replay-server/src/service.rs"),
        read("learner/src/service.rs"),
    ];
    let registered = |name: &str| {
        let base = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| name.strip_suffix(s))
            .unwrap_or(name);
        sources
            .iter()
            .any(|s| s.contains(&format!("\"{base}\"")) || s.contains(&format!("\"{name}\"")))
    };
    let mut names = 0;
    for panel in dashboard["panels"].as_array().unwrap() {
        for target in panel["targets"].as_array().unwrap() {
            let expr = target["expr"].as_str().unwrap();
            for word in expr.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')) {
                if word.starts_with("lalb_") {
                    names += 1;
                    assert!(
                        registered(word),
                        "{}: {word} is no role's metric",
                        panel["title"]
                    );
                }
            }
        }
    }
    assert!(names >= 20, "only {names} metric references");
}

/// The features of every dependency as `cargo tree` resolves them for `targets`.
fn resolved_features(args: &[&str]) -> BTreeMap<String, String> {
    let o = Command::new(env!("CARGO"))
        .args([
            "tree",
            "--locked",
            "--offline",
            "--prefix",
            "none",
            "-f",
            "{p}|{f}",
        ])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.split_once('|'))
        .filter(|(_, f)| !f.contains("(*)"))
        .map(|(p, f)| {
            (
                p.split(" (").next().unwrap().trim().to_owned(),
                f.to_owned(),
            )
        })
        .collect()
}

#[test]
fn the_binary_and_the_tests_share_one_build_of_every_dependency() {
    // `cargo run --release` builds the `lalb` package's normal dependencies; `cargo test
    // --workspace --release` every member's, with the dev-dependencies. A dependency in both
    // with other features is compiled twice (zenoh and burn among its dependents, many minutes).
    let run = resolved_features(&["-p", "lalb", "-e", "normal,build"]);
    let test = resolved_features(&["--workspace", "-e", "normal,build,dev"]);
    let differ: Vec<String> = run
        .iter()
        .filter(|(p, f)| test.get(*p).is_some_and(|t| t != *f))
        .map(|(p, f)| format!("{p}: [{f}] built, [{}] tested", test[p]))
        .collect();
    assert!(
        differ.is_empty(),
        "pin these features in Cargo.toml's feature-only dependencies:\n{}",
        differ.join("\n")
    );
}
