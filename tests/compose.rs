//! deploy/ for real: the compose stack built and run as containers, each role on its own host
//! of the compose network, with the real Prometheus scraping them. Each test starts its own
//! project (fresh volumes), one at a time, and takes it down at the end.
//!
//! Where no Docker daemon answers, each test says so and passes without running. Where one
//! does, the images build on deploy/base-image.sh's local base images if they exist, else on
//! the public ones (pulled where a registry is reachable); the `lalb` image takes the binary
//! this test was built with (LALB_BUILD=prebuilt).
//!
//! `cargo test --release --test compose -- --nocapture` runs only these (about 6 minutes) and
//! prints what each fault cost; their names begin with `stack_`, so `-- --skip stack_` leaves
//! them out.

mod common;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// One stack at a time: two would share 2 cores and the `lalb:latest` tag.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run(cmd: &mut Command) -> Output {
    let shown = format!("{cmd:?}");
    cmd.stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("{shown}: {e}"))
}

fn ok(cmd: &mut Command) -> String {
    let shown = format!("{cmd:?}");
    let o = run(cmd);
    assert!(
        o.status.success(),
        "{shown} failed ({}):\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn docker(args: &[&str]) -> Command {
    let mut c = Command::new("docker");
    c.args(args);
    c
}

fn image_present(name: &str) -> bool {
    run(&mut docker(&["image", "inspect", name]))
        .status
        .success()
}

/// The images the stack builds on: the local ones of deploy/base-image.sh where present.
fn base_images() -> [(&'static str, String); 3] {
    let (debian, prometheus) = ("lalb-base/debian:bookworm", "lalb-base/prometheus:bookworm");
    let local = image_present(debian) && image_present(prometheus);
    let pick = |l: &str, public: &str| if local { l } else { public }.to_owned();
    [
        ("BUILDER_IMAGE", pick(debian, "debian:bookworm-slim")),
        ("BASE_IMAGE", pick(debian, "debian:bookworm-slim")),
        (
            "PROMETHEUS_IMAGE",
            pick(prometheus, "prom/prometheus:v2.53.0"),
        ),
    ]
}

/// `docker compose` where the plugin is installed, else the standalone `docker-compose`.
fn compose_tool() -> Vec<String> {
    for tool in [&["docker", "compose"][..], &["docker-compose"][..]] {
        let mut c = Command::new(tool[0]);
        c.args(&tool[1..]).arg("version");
        if c.output().is_ok_and(|o| o.status.success()) {
            return tool.iter().map(|s| s.to_string()).collect();
        }
    }
    panic!("a Docker daemon answers but neither `docker compose` nor `docker-compose` runs")
}

/// The binary under test into the build context, and the `lalb` image built from it, once
/// per test process.
fn build_image(tool: &[String], env: &[(&str, String)]) {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let dir = repo().join("deploy/prebuilt");
        std::fs::create_dir_all(&dir).unwrap();
        let tmp = dir.join(format!(".lalb.{}", std::process::id()));
        // As deploy/prebuilt.sh does: without the line tables, a fraction of the size.
        let strip = Command::new("objcopy")
            .arg("--strip-debug")
            .arg(env!("CARGO_BIN_EXE_lalb"))
            .arg(&tmp)
            .status();
        if !strip.is_ok_and(|s| s.success()) {
            std::fs::copy(env!("CARGO_BIN_EXE_lalb"), &tmp).unwrap();
        }
        std::fs::rename(&tmp, dir.join("lalb")).unwrap();
        let start = Instant::now();
        let mut c = Command::new(&tool[0]);
        c.args(&tool[1..])
            .args(["-f", "deploy/docker-compose.yml", "-p", "lalb-test-build"])
            .args(["build", "replay"])
            .current_dir(repo())
            .envs(env.iter().map(|(k, v)| (*k, v.as_str())));
        ok(&mut c);
        eprintln!(
            "built lalb:latest in {:.1} s",
            start.elapsed().as_secs_f64()
        );
    });
}

/// A compose project of deploy/docker-compose.yml, taken down (volumes too) when dropped.
struct Stack {
    tool: Vec<String>,
    project: String,
    env: Vec<(&'static str, String)>,
    prometheus_port: u16,
    _one: MutexGuard<'static, ()>,
}

impl Stack {
    /// Starts the stack with `actors` actors on configs/quick.toml, or says why it cannot
    /// run here and returns None.
    fn up(name: &str, actors: usize) -> Option<Stack> {
        let one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let info = Command::new("docker").arg("info").output();
        if !info.as_ref().is_ok_and(|o| o.status.success()) {
            eprintln!(
                "SKIPPED {name}: no Docker daemon answers `docker info` ({}); tests/compose.rs runs the stack where one does",
                match &info {
                    Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_owned(),
                    Err(e) => e.to_string(),
                }
            );
            return None;
        }
        let tool = compose_tool();
        let prometheus_port = common::free_port();
        let mut env: Vec<(&'static str, String)> = base_images().into();
        env.extend([
            ("LALB_BUILD", "prebuilt".to_owned()),
            ("LALB_CONFIG", "quick.toml".to_owned()),
            ("LALB_ACTORS", actors.to_string()),
            ("PROMETHEUS_PORT", prometheus_port.to_string()),
        ]);
        build_image(&tool, &env);
        let stack = Stack {
            tool,
            project: format!("lalb-test-{name}-{}", std::process::id()),
            env,
            prometheus_port,
            _one: one,
        };
        stack.compose(&["up", "-d"]);
        Some(stack)
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.tool[0]);
        c.args(&self.tool[1..])
            .args(["-f", "deploy/docker-compose.yml", "-p", &self.project])
            .args(args)
            .current_dir(repo())
            .envs(self.env.iter().map(|(k, v)| (*k, v.as_str())));
        c
    }

    fn compose(&self, args: &[&str]) -> String {
        ok(&mut self.command(args))
    }

    /// The ids of a service's containers.
    fn containers(&self, service: &str) -> Vec<String> {
        self.compose(&["ps", "-q", service])
            .lines()
            .map(str::to_owned)
            .collect()
    }

    fn container(&self, service: &str) -> String {
        let ids = self.containers(service);
        assert_eq!(ids.len(), 1, "{service}: containers {ids:?}");
        ids[0].clone()
    }

    /// The value of one unlabelled metric (or the sum of a family) of a container; `None`
    /// while it does not answer.
    fn value(&self, container: &str, name: &str) -> Option<f64> {
        self.metrics(container).map(|m| metric(&m, name, &[]))
    }

    /// A container's /metrics, read inside it (`None` while it does not answer).
    fn metrics(&self, container: &str) -> Option<String> {
        let o = run(&mut docker(&[
            "exec",
            container,
            "curl",
            "-sf",
            "--max-time",
            "2",
            "http://127.0.0.1:9464/metrics",
        ]));
        o.status
            .success()
            .then(|| String::from_utf8_lossy(&o.stdout).into_owned())
    }

    fn logs(&self, service: &str) -> String {
        let o = run(&mut self.command(&["logs", "--no-color", service]));
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
    }

    /// An instant PromQL query against the stack's Prometheus: the result vector.
    fn promql(&self, expr: &str) -> Result<Vec<serde_json::Value>, String> {
        let body = http_get(
            self.prometheus_port,
            &format!("/api/v1/query?query={}", percent_encode(expr)),
        )?;
        let v: serde_json::Value =
            serde_json::from_str(&body).map_err(|e| format!("{e}: {body}"))?;
        if v["status"] != "success" {
            return Err(format!("{expr}: {body}"));
        }
        Ok(v["data"]["result"].as_array().cloned().unwrap_or_default())
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for service in ["replay", "learner", "actor"] {
                let logs = self.logs(service);
                let tail: Vec<&str> = logs.lines().rev().take(15).collect();
                eprintln!("--- {service} (last lines)");
                for line in tail.iter().rev() {
                    eprintln!("{line}");
                }
            }
        }
        let _ = run(&mut self.command(&["down", "-v", "-t", "20", "--remove-orphans"]));
    }
}

/// A plain HTTP/1.0 GET on loopback: the body of a 200 answer.
fn http_get(port: u16, path: &str) -> Result<String, String> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).map_err(|e| e.to_string())?;
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").map_err(|e| e.to_string())?;
    let mut answer = String::new();
    s.read_to_string(&mut answer).map_err(|e| e.to_string())?;
    let (head, body) = answer.split_once("\r\n\r\n").ok_or("no HTTP answer")?;
    if !head.starts_with("HTTP/1.1 200") && !head.starts_with("HTTP/1.0 200") {
        return Err(format!("{path}: {head}\n{body}"));
    }
    Ok(body.to_owned())
}

fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// The sum of a metric's series in a /metrics text whose labels include every `label="value"`
/// of `labels`.
fn metric(text: &str, name: &str, labels: &[&str]) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let (series, value) = l.rsplit_once(' ')?;
            let (n, rest) = series.split_once('{').unwrap_or((series, ""));
            (n == name && labels.iter().all(|want| rest.contains(want)))
                .then(|| value.parse::<f64>().ok())
                .flatten()
        })
        .sum()
}

/// Polls `f` every half second until it gives Some, or panics with `what` after `limit`.
fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            start.elapsed() < limit,
            "waited {} s for {what}",
            limit.as_secs()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

const STARTUP: Duration = Duration::from_secs(240);

/// Grafana's dashboard queries, as Prometheus takes them.
fn dashboard_queries() -> Vec<(String, String)> {
    let path = repo().join("deploy/grafana/dashboards/lalb.json");
    let d: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut out = Vec::new();
    for panel in d["panels"].as_array().unwrap() {
        for t in panel["targets"].as_array().into_iter().flatten() {
            let expr = t["expr"]
                .as_str()
                .unwrap()
                .replace("$__rate_interval", "1m");
            out.push((panel["title"].as_str().unwrap().to_owned(), expr));
        }
    }
    out
}

#[test]
fn stack_trains_scales_is_scraped_and_evaluates() {
    let Some(stack) = Stack::up("trains", 2) else {
        return;
    };
    let t0 = Instant::now();
    let learner = stack.container("learner");
    // Training: optimiser steps rise, each actor takes newer policy versions.
    let first = wait_for("the learner's first 100 optimiser steps", STARTUP, || {
        let m = stack.metrics(&learner)?;
        (metric(&m, "lalb_learner_updates_total", &[]) >= 100.0).then_some(m)
    });
    eprintln!("training after {:.0} s", t0.elapsed().as_secs_f64());
    let steps = metric(&first, "lalb_learner_updates_total", &[]);
    let actors = stack.containers("actor");
    assert_eq!(actors.len(), 2, "{actors:?}");
    let versions: Vec<f64> = actors
        .iter()
        .map(|a| {
            wait_for("an actor's first policy", STARTUP, || {
                let v = metric(&stack.metrics(a)?, "lalb_actor_policy_version", &[]);
                (v > 0.0).then_some(v)
            })
        })
        .collect();
    wait_for(
        "more optimiser steps and newer policies on every actor",
        STARTUP,
        || {
            let now = metric(&stack.metrics(&learner)?, "lalb_learner_updates_total", &[]);
            let newer = actors.iter().zip(&versions).all(|(a, v)| {
                stack
                    .metrics(a)
                    .is_some_and(|m| metric(&m, "lalb_actor_policy_version", &[]) > *v)
            });
            (now > steps + 200.0 && newer).then_some(())
        },
    );
    // Every actor's episodes are stored, each actor under its own id.
    let replay = stack.container("replay");
    let stored = |ids: &[&str]| {
        let m = stack.metrics(&replay)?;
        ids.iter()
            .all(|id| {
                metric(
                    &m,
                    "lalb_replay_actor_episodes_stored_total",
                    &[&format!("actor=\"{id}\"")],
                ) >= 1.0
            })
            .then_some(())
    };
    wait_for("episodes of actors 0 and 1 stored", STARTUP, || {
        stored(&["0", "1"])
    });

    // One more actor, no file edited: the next id, and Prometheus finds it.
    stack.compose(&["up", "-d", "--no-recreate", "--scale", "actor=3"]);
    wait_for("episodes of a third actor, id 2", STARTUP, || {
        stored(&["0", "1", "2"])
    });
    wait_for("Prometheus scraping three actors", STARTUP, || {
        let r = stack.promql("count(up{job=\"actor\"} == 1)").ok()?;
        (r.first()?["value"][1].as_str()? == "3").then_some(())
    });
    for job in ["replay", "learner"] {
        wait_for(&format!("Prometheus scraping the {job}"), STARTUP, || {
            let r = stack.promql(&format!("up{{job=\"{job}\"}} == 1")).ok()?;
            (r.len() == 1).then_some(())
        });
    }

    // The one-off evaluation through the running actors prints the Table 4 row.
    let eval = stack.compose(&["run", "--rm", "eval"]);
    assert!(
        eval.contains("| targets | success | avg steps | max steps |"),
        "no Table 4 row:\n{eval}"
    );
    let row = eval
        .lines()
        .find(|l| l.starts_with("| 100 |"))
        .unwrap_or_else(|| panic!("no row of 100 targets:\n{eval}"));
    eprintln!("eval: {row}");

    // Secure by default: every role holds a credential, the router refused none of the run's
    // own messages, and a container of the compose network without one gets no session.
    for c in actors.iter().chain([&replay, &learner]) {
        assert_eq!(stack.value(c, "lalb_insecure"), Some(0.0), "{c}");
    }
    let m = stack.metrics(&replay).unwrap();
    assert_eq!(metric(&m, "lalb_access_denied_total", &[]), 0.0, "{m}");
    let outsider = run(&mut stack.command(&[
        "run",
        "--rm",
        "--no-deps",
        "actor",
        "actor",
        "--mode=client",
        "--connect=tcp/replay:7447",
        "--insecure",
        "--connect-timeout-s=5",
        "--episodes=1",
    ]));
    let said = String::from_utf8_lossy(&outsider.stderr);
    assert!(!outsider.status.success(), "an outsider joined: {said}");
    assert!(said.contains("tcp/replay:7447"), "{said}");

    // Every panel of the dashboard: its query parses and Prometheus has data for it. Rates
    // need two scrapes within their window; the evaluation above fed its panel.
    let queries = dashboard_queries();
    assert!(queries.len() >= 30, "{} queries", queries.len());
    let mut missing: BTreeMap<String, String> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        missing.clear();
        for (title, expr) in &queries {
            match stack.promql(expr) {
                Ok(r) if !r.is_empty() => {}
                Ok(_) => {
                    missing.insert(expr.clone(), format!("{title}: no data"));
                }
                Err(e) => panic!("{title}: Prometheus refuses {expr}: {e}"),
            }
        }
        if missing.is_empty() || Instant::now() > deadline {
            break;
        }
        std::thread::sleep(Duration::from_secs(5));
    }
    assert!(missing.is_empty(), "panels without data: {missing:#?}");
}

/// The number a log line gives a field (`opt_steps=123`).
fn field(line: &str, key: &str) -> Option<u64> {
    let at = line.find(&format!("{key}="))? + key.len() + 1;
    let digits: String = line[at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    digits.parse().ok()
}

/// The opt steps of the learner's log lines `msg` ("checkpoint written", "learner resumed").
fn logged_opt_steps(logs: &str, msg: &str) -> Vec<u64> {
    logs.lines()
        .filter(|l| l.contains(msg))
        .filter_map(|l| field(l, "opt_steps"))
        .collect()
}

#[test]
fn stack_a_crashed_learner_restarts_and_resumes_from_its_checkpoint() {
    let Some(stack) = Stack::up("learner-kill", 2) else {
        return;
    };
    let learner = stack.container("learner");
    let actors = stack.containers("actor");
    wait_for("a learner checkpoint", STARTUP, || {
        let m = stack.metrics(&learner)?;
        (metric(&m, "lalb_learner_checkpoints_total", &[]) >= 1.0).then_some(())
    });
    let before = stack.value(&learner, "lalb_learner_updates_total").unwrap();
    let first_start = stack.value(&learner, "lalb_learner_incarnation").unwrap();
    crash(&learner);
    let killed = Instant::now();
    let checkpointed = *logged_opt_steps(&stack.logs("learner"), "checkpoint written")
        .last()
        .expect("a checkpoint logged");

    // It restarts by itself (the restart policy) and resumes from the checkpoint.
    let resumed = wait_for("the learner resumed", STARTUP, || {
        logged_opt_steps(&stack.logs("learner"), "learner resumed")
            .first()
            .copied()
    });
    let restarted = killed.elapsed();
    assert!(
        resumed >= checkpointed,
        "resumed at {resumed} optimiser steps, below the last checkpoint's {checkpointed}"
    );
    let training = wait_for("optimiser steps after the restart", STARTUP, || {
        let m = stack.metrics(&learner)?;
        (metric(&m, "lalb_learner_updates_total", &[]) > 0.0).then_some(killed.elapsed())
    });
    // Every actor runs the restarted learner's policies, though their versions count again
    // from the checkpoint's, below those the actors held.
    let second_start = wait_for("the restarted learner's incarnation", STARTUP, || {
        stack
            .value(&learner, "lalb_learner_incarnation")
            .filter(|&i| i > first_start)
    });
    let taken = wait_for(
        "every actor on the restarted learner's policy",
        STARTUP,
        || {
            actors
                .iter()
                .all(|a| stack.value(a, "lalb_actor_policy_incarnation") == Some(second_start))
                .then(|| killed.elapsed())
        },
    );
    for a in &actors {
        let m = stack.metrics(a).unwrap();
        assert_eq!(
            metric(
                &m,
                "lalb_actor_policies_rejected_total",
                &["reason=\"stale\""]
            ),
            0.0,
            "{a}"
        );
    }
    eprintln!(
        "learner kill: at {before} optimiser steps, resumed from {resumed} ({} lost), running again after {:.1} s, training after {:.1} s, every actor on its policies after {:.1} s",
        before - resumed as f64,
        restarted.as_secs_f64(),
        training.as_secs_f64(),
        taken.as_secs_f64()
    );
}

#[test]
fn stack_down_then_up_resumes_from_the_volume() {
    let Some(stack) = Stack::up("down-up", 1) else {
        return;
    };
    let learner = stack.container("learner");
    let replay = stack.container("replay");
    wait_for("a checkpoint and a snapshot", STARTUP, || {
        let l = stack.metrics(&learner)?;
        let r = stack.metrics(&replay)?;
        (metric(&l, "lalb_learner_checkpoints_total", &[]) >= 1.0
            && metric(&r, "lalb_replay_snapshots_total", &[]) >= 1.0)
            .then_some(())
    });
    // Stopped first, so the learner's last words can be read; `down` keeps the named volumes
    // (only `down -v` removes them).
    stack.compose(&["stop", "-t", "60"]);
    let stopped_at = *logged_opt_steps(&stack.logs("learner"), "learner stopped")
        .last()
        .expect("the learner logs its stop");
    stack.compose(&["down"]);
    let downed = Instant::now();
    stack.compose(&["up", "-d"]);
    let learner = stack.container("learner");
    let replay = stack.container("replay");
    let resumed = wait_for("the learner resumed", STARTUP, || {
        logged_opt_steps(&stack.logs("learner"), "learner resumed")
            .first()
            .copied()
    });
    let logs = stack.logs("replay");
    assert!(
        logs.contains("replay buffer restored from"),
        "the replay server did not restore its snapshot:\n{logs}"
    );
    let transitions = wait_for("the restored buffer's size", STARTUP, || {
        let m = stack.metrics(&replay)?;
        Some(metric(&m, "lalb_replay_transitions", &[]))
    });
    assert!(transitions > 0.0);
    wait_for("training again", STARTUP, || {
        let m = stack.metrics(&learner)?;
        (metric(&m, "lalb_learner_updates_total", &[]) > 0.0).then_some(())
    });
    eprintln!(
        "down/up: stopped at {stopped_at} optimiser steps, resumed from {resumed}, {transitions} transitions restored, training again {:.1} s after up",
        downed.elapsed().as_secs_f64()
    );
    assert_eq!(
        resumed, stopped_at,
        "the final checkpoint is the one resumed"
    );
}

/// SIGKILL to a container's process from the host: a crash, which the restart policy answers
/// by starting the container again. (`docker kill` is a stop by hand to the engine, after which
/// the policy leaves the container stopped.)
fn crash(container: &str) {
    let pid = ok(&mut docker(&["inspect", "-f", "{{.State.Pid}}", container]));
    let pid = pid.trim();
    assert!(pid != "0", "{container} is not running");
    ok(Command::new("kill").args(["-KILL", pid]));
}

/// The docker-reported restart count and start time of a container.
fn started(container: &str) -> String {
    ok(&mut docker(&[
        "inspect",
        "-f",
        "{{.RestartCount}} {{.State.StartedAt}}",
        container,
    ]))
    .trim()
    .to_owned()
}

/// The id the replay server gave an actor container (its log says).
fn actor_id(container: &str) -> u32 {
    let o = run(&mut docker(&["logs", container]));
    let logs =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    let line = logs
        .lines()
        .find(|l| l.contains("actor id from the replay server"))
        .unwrap_or_else(|| panic!("{container} logged no actor id:\n{logs}"));
    field(line, "id").expect("an id= field") as u32
}

/// The `episodes=` field of the replay server's last "replay buffer restored" log line.
fn restored_episodes(logs: &str) -> Option<u64> {
    let line = logs
        .lines()
        .rev()
        .find(|l| l.contains("replay buffer restored"))?;
    field(line, "episodes")
}

/// Every episode an actor finished is delivered, dropped (by reason) or waiting in its outbox.
/// One scrape can catch one episode between being counted finished and entering the outbox.
fn assert_accounted(m: &str, who: &str) {
    let finished = metric(m, "lalb_actor_episodes_total", &[]);
    let delivered = metric(m, "lalb_actor_episodes_delivered_total", &[]);
    let dropped = metric(m, "lalb_actor_episodes_dropped_total", &[]);
    let waiting = metric(m, "lalb_actor_outbox_episodes", &[]);
    let gap = finished - (delivered + dropped + waiting);
    assert!(
        (0.0..=1.0).contains(&gap),
        "{who}: {finished} episodes finished, {delivered} delivered, {dropped} dropped, {waiting} waiting"
    );
}

#[test]
fn stack_a_crashed_router_comes_back_with_its_snapshot_and_the_others_reconnect() {
    let Some(stack) = Stack::up("router-kill", 2) else {
        return;
    };
    let (replay, learner) = (stack.container("replay"), stack.container("learner"));
    let actors = stack.containers("actor");
    wait_for("a replay snapshot and training", STARTUP, || {
        let r = stack.metrics(&replay)?;
        let l = stack.metrics(&learner)?;
        (metric(&r, "lalb_replay_snapshots_total", &[]) >= 1.0
            && metric(&l, "lalb_learner_updates_total", &[]) >= 100.0)
            .then_some(())
    });
    let others: Vec<(String, String)> = actors
        .iter()
        .chain([&learner])
        .map(|c| (c.clone(), started(c)))
        .collect();
    let stored_before = stack
        .value(&replay, "lalb_replay_episodes_stored_total")
        .unwrap();
    let updates_before = stack.value(&learner, "lalb_learner_updates_total").unwrap();
    let delivered_before: Vec<f64> = actors
        .iter()
        .map(|a| {
            stack
                .value(a, "lalb_actor_episodes_delivered_total")
                .unwrap()
        })
        .collect();
    crash(&replay);
    let killed = Instant::now();
    let restored = wait_for("the replay server restored its snapshot", STARTUP, || {
        restored_episodes(&stack.logs("replay"))
    });
    let back = killed.elapsed();
    // The learner and the actors were not restarted: they reconnected.
    wait_for("training and deliveries again", STARTUP, || {
        let l = stack.metrics(&learner)?;
        let delivering = actors.iter().zip(&delivered_before).all(|(a, d)| {
            stack.metrics(a).is_some_and(|m| {
                metric(&m, "lalb_actor_episodes_delivered_total", &[]) > *d
                    && metric(&m, "lalb_actor_outbox_episodes", &[]) == 0.0
            })
        });
        (metric(&l, "lalb_learner_updates_total", &[]) > updates_before + 50.0 && delivering)
            .then_some(())
    });
    let recovered = killed.elapsed();
    for (c, before) in &others {
        assert_eq!(&started(c), before, "{c} was restarted");
    }
    let mut dropped = 0.0;
    for (i, a) in actors.iter().enumerate() {
        let m = stack.metrics(a).unwrap();
        assert_accounted(&m, &format!("actor container {i}"));
        dropped += metric(&m, "lalb_actor_episodes_dropped_total", &[]);
    }
    assert_eq!(dropped, 0.0, "episodes dropped");
    let repeats = stack
        .value(&replay, "lalb_replay_episodes_repeated_total")
        .unwrap();
    assert!(
        restored as f64 <= stored_before,
        "{restored} restored, {stored_before} stored"
    );
    eprintln!(
        "router kill: {stored_before} episodes stored, {restored} restored ({} stored after the last snapshot lost), back after {:.1} s, actors delivering and the learner training after {:.1} s, {repeats} repeats stored once",
        stored_before - restored as f64,
        back.as_secs_f64(),
        recovered.as_secs_f64()
    );
}

#[test]
fn stack_an_actor_cut_off_for_30_s_rejoins_and_loses_nothing() {
    let Some(stack) = Stack::up("cut-off", 2) else {
        return;
    };
    let (replay, learner) = (stack.container("replay"), stack.container("learner"));
    let actor = stack.containers("actor")[0].clone();
    wait_for("the actor trained on a policy", STARTUP, || {
        let m = stack.metrics(&actor)?;
        (metric(&m, "lalb_actor_policy_version", &[]) > 0.0
            && metric(&m, "lalb_actor_episodes_delivered_total", &[]) >= 2.0)
            .then_some(())
    });
    let network = format!("{}_default", stack.project);
    let before = started(&actor);
    let disconnect = || ok(&mut docker(&["network", "disconnect", &network, &actor]));
    // Back with the service's name, so the compose network's DNS (and Prometheus) finds it.
    let reconnect = || {
        ok(&mut docker(&[
            "network", "connect", "--alias", "actor", &network, &actor,
        ]))
    };
    // Cut in the middle of an episode (its env steps rising), so the actor finishes one while
    // it cannot deliver it. Between episodes it mostly waits for the rate limiter, and an
    // episode can end between the last scrape and the cut: then no episode finishes while cut
    // off, and the cut is made again, at most `CUTS` times.
    const CUTS: usize = 5;
    let steps = |m: &str| metric(m, "lalb_actor_env_steps_total", &[]);
    let finished = |m: &str| metric(m, "lalb_actor_episodes_total", &[]);
    let mut cuts = 0;
    let (cut, version_at_cut, finished_at_cut) = loop {
        cuts += 1;
        let m = wait_for("the actor in the middle of an episode", STARTUP, || {
            let a = steps(&stack.metrics(&actor)?);
            let m = stack.metrics(&actor)?;
            (steps(&m) > a).then_some(m)
        });
        disconnect();
        let cut = Instant::now();
        let finished_at_cut = finished(&m);
        let one_finished = || {
            stack
                .metrics(&actor)
                .is_some_and(|m| finished(&m) > finished_at_cut)
        };
        while !one_finished() && cut.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(500));
        }
        if one_finished() || cuts == CUTS {
            break (
                cut,
                metric(&m, "lalb_actor_policy_version", &[]),
                finished_at_cut,
            );
        }
        reconnect();
        wait_for("the actor delivering again after a cut", STARTUP, || {
            let m = stack.metrics(&actor)?;
            (metric(&m, "lalb_actor_outbox_episodes", &[]) == 0.0 && finished(&m) > finished_at_cut)
                .then_some(())
        });
    };
    let mut waiting = 0.0f64;
    while cut.elapsed() < Duration::from_secs(30) {
        if let Some(m) = stack.metrics(&actor) {
            waiting = waiting.max(metric(&m, "lalb_actor_outbox_episodes", &[]));
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    let during = stack.metrics(&actor).unwrap();
    let delivered_cut = metric(&during, "lalb_actor_episodes_delivered_total", &[]);
    let finished_cut = finished(&during) - finished_at_cut;
    assert!(
        finished_cut >= 1.0 && waiting >= 1.0,
        "cut off ({cuts} cuts), the actor finished {finished_cut} episodes and held at most {waiting}"
    );
    reconnect();
    let reconnected = Instant::now();
    let newest = || {
        stack
            .value(&learner, "lalb_learner_policy_version")
            .unwrap()
    };
    wait_for(
        "the actor delivering again, on newer weights",
        STARTUP,
        || {
            let m = stack.metrics(&actor)?;
            (metric(&m, "lalb_actor_outbox_episodes", &[]) == 0.0
                && metric(&m, "lalb_actor_episodes_delivered_total", &[]) > delivered_cut
                && metric(&m, "lalb_actor_policy_version", &[]) > version_at_cut)
                .then_some(())
        },
    );
    let rejoined = reconnected.elapsed();
    assert_eq!(started(&actor), before, "the actor was restarted");
    let m = stack.metrics(&actor).unwrap();
    assert_accounted(&m, "the cut-off actor");
    let dropped = metric(&m, "lalb_actor_episodes_dropped_total", &[]);
    assert_eq!(dropped, 0.0, "episodes dropped");
    // Stored once each: what the replay server stored of this actor's is what the actor was
    // answered for, but for repeats (answered, not stored again) and one episode in flight.
    let delivered = metric(&m, "lalb_actor_episodes_delivered_total", &[]);
    let r = stack.metrics(&replay).unwrap();
    let id = actor_id(&actor);
    let stored = metric(
        &r,
        "lalb_replay_actor_episodes_stored_total",
        &[&format!("actor=\"{id}\"")],
    );
    let repeats = metric(&r, "lalb_replay_episodes_repeated_total", &[]);
    assert!(
        stored <= delivered + 1.0 && delivered <= stored + repeats,
        "actor {id}: {delivered} delivered, {stored} stored, {repeats} repeats"
    );
    eprintln!(
        "actor cut off 30 s ({cuts} cuts): {finished_cut} episodes finished while cut off, at most {waiting} waited, delivered {delivered} in all, rejoined {:.1} s after reconnecting (newest policy version {}), {repeats} repeats stored once, none dropped",
        rejoined.as_secs_f64(),
        newest()
    );
}
