//! The real `lalb` binary as separate processes on loopback: a replay server, a learner and two
//! actors, watched through their Prometheus endpoints and stopped with SIGTERM; and the
//! embedded `lalb train`, stopped the same way and resumed.

mod common;
use common::{
    Proc, certs, copy_dir, default_sim_digest, free_port, metric, refused, scrape, sigterm_all,
    small_config, spawn, temp_dir, wait_until,
};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A run as deployed, one process per role on loopback: the replay server as the router of
/// mutual-TLS clients under the run's access control, the learner and two actors, every role
/// with its credential of the run's CA and its metrics endpoint. The run trains in a layout
/// file, which `eval --cluster` must give the actors as it is.
struct Processes {
    dir: PathBuf,
    config: String,
    arena: PathBuf,
    certs: PathBuf,
    router: String,
    run_id: String,
    /// Metrics ports: replay, learner, actor 0, actor 1, and one for another actor.
    ports: Vec<u16>,
    run_dir: PathBuf,
    replay: Proc,
    learner: Proc,
    actor0: Proc,
    actor1: Proc,
}

impl Processes {
    /// Starts run `name`'s processes and waits until the buffer grows, the learner updates and
    /// both actors run published policies, and again after that.
    fn start(name: &str) -> Processes {
        let dir = temp_dir(&format!("cluster-{name}"));
        let run_id = format!("cluster-{}-{name}", std::process::id());
        let config = small_config(&dir, &run_id);
        let arena = dir.join("arena.toml");
        std::fs::write(&arena, "name = \"arena\"\nextends = \"train\"\n").unwrap();
        let text = std::fs::read_to_string(&config).unwrap();
        let with_env = format!("[train]\nenv = {:?}\n", arena.to_str().unwrap());
        std::fs::write(&config, text.replacen("[train]\n", &with_env, 1)).unwrap();
        let config = config.to_str().unwrap().to_owned();
        let certs = certs(&dir, 3);
        let router = format!("tls/127.0.0.1:{}", free_port());
        let ports: Vec<u16> = (0..5).map(|_| free_port()).collect();
        let run_dir = dir.join("run");
        let replay = spawn(
            "replay",
            &dir,
            &[
                "replay",
                "--config",
                &config,
                "--mode",
                "router",
                "--listen",
                &router,
                "--credentials",
                certs.join("replay").to_str().unwrap(),
                "--metrics",
                &format!("127.0.0.1:{}", ports[0]),
                "--run-dir",
                run_dir.to_str().unwrap(),
            ],
        );
        wait_until(Duration::from_secs(60), &[&replay], || {
            scrape(ports[0]).is_some()
        });
        let client = |name: &str, role: &str, credential: &str, port: u16, extra: &[&str]| {
            client(
                &dir,
                name,
                role,
                &config,
                &router,
                &certs.join(credential),
                port,
                extra,
            )
        };
        let learner = client(
            "learner",
            "learner",
            "learner",
            ports[1],
            &["--run-dir", run_dir.to_str().unwrap()],
        );
        let actor0 = client("actor0", "actor", "actor-0", ports[2], &["--id", "0"]);
        let actor1 = client("actor1", "actor", "actor-1", ports[3], &["--id", "1"]);
        let p = Processes {
            dir,
            config,
            arena,
            certs,
            router,
            run_id,
            ports,
            run_dir,
            replay,
            learner,
            actor0,
            actor1,
        };
        let all = p.all();
        wait_until(Duration::from_secs(240), &all, || {
            p.get(0, "lalb_replay_transitions") > 0.0
                && p.get(1, "lalb_learner_updates_total") >= 30.0
                && p.get(2, "lalb_actor_policy_version") > 0.0
                && p.get(3, "lalb_actor_policy_version") > 0.0
        });
        let (t0, v0, v1) = (
            p.get(0, "lalb_replay_transitions"),
            p.get(2, "lalb_actor_policy_version"),
            p.get(3, "lalb_actor_policy_version"),
        );
        wait_until(Duration::from_secs(240), &all, || {
            p.get(0, "lalb_replay_transitions") > t0
                && p.get(2, "lalb_actor_policy_version") > v0
                && p.get(3, "lalb_actor_policy_version") > v1
        });
        p
    }

    fn all(&self) -> [&Proc; 4] {
        [&self.replay, &self.learner, &self.actor0, &self.actor1]
    }

    /// A metric of process `i` (by [`Processes::ports`]), 0 while it does not answer.
    fn get(&self, i: usize, name: &str) -> f64 {
        scrape(self.ports[i]).map_or(0.0, |t| metric(&t, name))
    }

    /// `lalb eval --cluster` of `targets` in run `run` with the evaluation credential, in the
    /// run's layout file unless `extra` gives an --env.
    fn eval_args(&self, run: &str, targets: &Path, extra: &[&str]) -> Vec<String> {
        let credential = self.certs.join("eval");
        let mut args = vec![
            "eval",
            "--cluster",
            "--mode",
            "client",
            "--connect",
            &self.router,
            "--credentials",
            credential.to_str().unwrap(),
            "--run-id",
            run,
            "--targets",
            targets.to_str().unwrap(),
        ];
        if !extra.contains(&"--env") {
            args.extend(["--env", self.arena.to_str().unwrap()]);
        }
        args.extend_from_slice(extra);
        args.into_iter().map(str::to_owned).collect()
    }

    fn eval_in(&self, run: &str, targets: &Path, extra: &[&str]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args(self.eval_args(run, targets, extra))
            .output()
            .unwrap()
    }

    /// `lalb eval --cluster` of `targets` in this run.
    fn eval(&self, targets: &Path, extra: &[&str]) -> std::process::Output {
        self.eval_in(&self.run_id, targets, extra)
    }

    /// `lalb eval --cluster` of `targets` with `config` giving the run id and the environment.
    fn eval_with_config(&self, targets: &Path, config: &str) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args([
                "eval",
                "--cluster",
                "--mode",
                "client",
                "--connect",
                &self.router,
                "--credentials",
                self.certs.join("eval").to_str().unwrap(),
            ])
            .args(["--targets", targets.to_str().unwrap(), "--max-steps", "10"])
            .args(["--config", config, "--json"])
            .output()
            .unwrap()
    }

    /// `n` targets drawn with seed 4, in a file of the run's directory.
    fn set(&self, n: usize) -> PathBuf {
        let path = self.dir.join(format!("t{n}.csv"));
        let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args([
                "targets",
                "generate",
                "--env",
                "train",
                "--count",
                &n.to_string(),
            ])
            .args(["--seed", "4", "-o", path.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        path
    }
}

/// A client role of the run: `role` with `credential`, its metrics on `port`.
#[allow(clippy::too_many_arguments)]
fn client(
    dir: &Path,
    name: &str,
    role: &str,
    config: &str,
    router: &str,
    credential: &Path,
    port: u16,
    extra: &[&str],
) -> Proc {
    let metrics = format!("127.0.0.1:{port}");
    let mut args = vec![
        role,
        "--config",
        config,
        "--mode",
        "client",
        "--connect",
        router,
        "--credentials",
        credential.to_str().unwrap(),
        "--metrics",
        &metrics,
    ];
    args.extend_from_slice(extra);
    spawn(name, dir, &args)
}

#[test]
fn the_roles_as_processes_train_under_credentials_and_stop_on_sigterm() {
    let p = Processes::start("sigterm");
    let text = scrape(p.ports[0]).unwrap();
    assert!(metric(&text, "lalb_replay_samples_total") > 0.0, "{text}");
    assert!(
        text.contains("lalb_replay_transitions_stored_total{kind=\"look_ahead\"}"),
        "{text}"
    );
    // SIGTERM stops every process with exit code 0, leaving a checkpoint and a snapshot.
    let Processes {
        dir,
        run_dir,
        replay,
        learner,
        actor0,
        actor1,
        ..
    } = p;
    sigterm_all(&mut [actor0, actor1, learner, replay]);
    assert!(run_dir.join("checkpoints/learner.ckpt").is_file());
    assert!(run_dir.join("replay.snapshot").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_target_set_injected_into_the_running_cluster_is_answered_by_both_actors() {
    let p = Processes::start("eval");
    // Both actors run a share with their current policy and every target is answered.
    let t8 = p.set(8);
    let eval_dir = p.dir.join("eval");
    let o = p.eval(
        &t8,
        &[
            "--max-steps",
            "10",
            "--json",
            "--out",
            eval_dir.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["source"], "cluster", "{report}");
    assert_eq!(report["env"], "arena", "{report}");
    assert_eq!(report["complete"], true, "{report}");
    assert_eq!(report["answered"], 8, "{report}");
    assert_eq!(report["actors"], serde_json::json!([0, 1]), "{report}");
    // The actors' simulator settings are the built-in ones (the config sets the step limit).
    assert_eq!(report["sim_digest"], default_sim_digest(), "{report}");
    assert!(
        report["policy_versions"][0].as_u64().unwrap() > 0,
        "{report}"
    );
    let csv = std::fs::read_to_string(eval_dir.join("eval.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 8, "{csv}");
    for row in &rows {
        let cols: Vec<&str> = row.split(',').collect();
        let steps: u32 = cols[4].parse().unwrap();
        assert!((1..=10).contains(&steps), "{row}");
        assert!(cols[10] == "0" || cols[10] == "1", "{row}");
        // The actors' final position is where the final distance was measured from.
        let at = |c: usize| cols[c].parse::<f32>().unwrap();
        let from_goal = (at(7) - at(1)).hypot(at(8) - at(2));
        assert!((from_goal - at(6)).abs() < 1e-4, "{row}");
    }
    let reached = rows.iter().filter(|r| r.contains(",reached,")).count();
    assert_eq!(report["reached"], reached, "{report}");

    let _ = std::fs::remove_dir_all(&p.dir);
}

#[test]
fn a_set_whose_asker_is_killed_is_dropped_by_the_actors_while_training_goes_on() {
    let p = Processes::start("asker");
    // Its liveliness token goes with its session, with no goodbye: both actors drop the set at
    // their next target, not run it on for nobody until its timeout of 300 s.
    let t400 = p.set(400);
    let targets_run = |i: usize| p.get(i, "lalb_actor_eval_targets_total");
    let gone = |i: usize| {
        p.get(
            i,
            "lalb_actor_eval_requests_abandoned_total{reason=\"asker_gone\"}",
        )
    };
    let before = [targets_run(2), targets_run(3)];
    assert_eq!([gone(2), gone(3)], [0.0, 0.0]);
    let asker_args = p.eval_args(&p.run_id, &t400, &["--timeout-s", "300"]);
    let mut asker = spawn(
        "asker",
        &p.dir,
        &asker_args.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    wait_until(Duration::from_secs(120), &[&asker], || {
        asker.log().contains("sending 400 targets")
    });
    wait_until(Duration::from_secs(120), &p.all(), || {
        targets_run(2) > before[0] && targets_run(3) > before[1]
    });
    // Training goes on while the actors evaluate (service.eval_share): their episodes and the
    // learner's optimiser steps keep rising, and so does the evaluation.
    let progress = || {
        [
            p.get(2, "lalb_actor_episodes_total") + p.get(3, "lalb_actor_episodes_total"),
            p.get(1, "lalb_learner_updates_total"),
            targets_run(2) + targets_run(3),
        ]
    };
    let during = progress();
    wait_until(Duration::from_secs(60), &p.all(), || {
        let now = progress();
        (0..3).all(|i| now[i] > during[i])
    });
    asker.child.kill().unwrap();
    asker.wait(Duration::from_secs(10));
    wait_until(Duration::from_secs(30), &p.all(), || {
        gone(2) >= 1.0 && gone(3) >= 1.0
    });
    // Dropped, not run on: nothing more is run once both have given it up.
    let ran = [targets_run(2), targets_run(3)];
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(
        [targets_run(2), targets_run(3)],
        ran,
        "run on after the asker went"
    );
    assert!(ran[0] - before[0] + ran[1] - before[1] < 400.0, "{ran:?}");

    let _ = std::fs::remove_dir_all(&p.dir);
}

#[test]
fn a_set_the_actors_cannot_finish_within_its_timeout_is_reported_incomplete() {
    let p = Processes::start("timeout");
    // The row covers only the answered targets and the exit code says it failed.
    let t60 = p.set(60);
    let o = p.eval(&t60, &["--max-steps", "40", "--timeout-s", "0.3", "--json"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    // On a loaded machine no target may be answered in 0.3 s: that is an error of its own.
    assert!(
        err.contains("incomplete") || err.contains("was evaluated: "),
        "{err}"
    );
    if let Ok(report) = serde_json::from_slice::<serde_json::Value>(&o.stdout) {
        assert_eq!(report["complete"], false, "{report}");
        assert!(report["answered"].as_u64().unwrap() < 60, "{report}");
    }
    let _ = std::fs::remove_dir_all(&p.dir);
}

#[test]
fn a_cluster_evaluation_over_the_limits_or_of_another_layout_or_run_is_refused_by_name() {
    let p = Processes::start("refused");
    let t8 = p.set(8);
    // A request over the actors' limits is refused by the setting's name.
    let o = p.eval(&t8, &["--max-steps", "5000"]);
    refused(&o, &["service.eval_max_env_steps = 2000"]);
    // Another environment is refused by the actors, by name; another run has no actors.
    let o = p.eval(&t8, &["--env", "planks", "--max-steps", "10"]);
    refused(&o, &["\"planks\""]);
    // A layout of the actors' name that is not theirs (a file edited on one machine) is
    // refused by its fingerprint.
    let edited = p.dir.join("edited").join("arena.toml");
    std::fs::create_dir_all(edited.parent().unwrap()).unwrap();
    std::fs::write(
        &edited,
        "name = \"arena\"\nextends = \"train\"\ntarget = [-1.0, 3.4]\n",
    )
    .unwrap();
    let o = p.eval(
        &t8,
        &["--env", edited.to_str().unwrap(), "--max-steps", "10"],
    );
    refused(&o, &["the same name, another layout"]);
    let start = Instant::now();
    let o = p.eval_in("nobody", &t8, &["--discover-timeout-s", "1"]);
    refused(&o, &["no actors of run \"nobody\""]);
    assert!(
        start.elapsed() < Duration::from_secs(20),
        "{:?}",
        start.elapsed()
    );
    let _ = std::fs::remove_dir_all(&p.dir);
}

#[test]
fn an_actor_of_other_simulator_settings_is_left_out_of_a_cluster_evaluation() {
    let p = Processes::start("settings");
    let t8 = p.set(8);
    let moon = p.dir.join("moon.toml");
    let moon_text = std::fs::read_to_string(&p.config).unwrap();
    std::fs::write(
        &moon,
        format!("{moon_text}[sim.physics]\ngravity_m_per_s2 = 1.62\n"),
    )
    .unwrap();
    let actor2 = client(
        &p.dir,
        "actor2",
        "actor",
        moon.to_str().unwrap(),
        &p.router,
        &p.certs.join("actor-2"),
        p.ports[4],
        &["--id", "2"],
    );
    wait_until(
        Duration::from_secs(120),
        &[&p.replay, &p.learner, &p.actor0, &p.actor1, &actor2],
        || p.get(4, "lalb_actor_policy_version") > 0.0,
    );
    let o = p.eval(&t8, &["--max-steps", "10"]);
    refused(
        &o,
        &["different simulator settings", "actor 2 under ", "--config"],
    );
    // --config gives the run id and the environment as well (the layout file).
    let o = p.eval_with_config(&t8, &p.config);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["env"], "arena", "{report}");
    assert_eq!(
        (&report["complete"], &report["answered"]),
        (&true.into(), &8.into()),
        "{report}"
    );
    assert_eq!(report["actors"], serde_json::json!([0, 1]), "{report}");
    assert_eq!(report["sim_digest"], default_sim_digest(), "{report}");
    assert_eq!(report["start_yaw_jitter_deg"], 180.0, "{report}");
    let problems = report["problems"].to_string();
    assert!(
        problems.contains("actor 2 refused") && problems.contains("simulator settings"),
        "{report}"
    );
    // A config of another start-heading jitter (which the fingerprint leaves out) is run by
    // none of them, each refusal saying why.
    let fixed = p.dir.join("fixed-heading.toml");
    std::fs::write(
        &fixed,
        std::fs::read_to_string(&p.config)
            .unwrap()
            .replace("[sim]\n", "[sim]\nstart_yaw_jitter_deg = 0.0\n"),
    )
    .unwrap();
    let o = p.eval_with_config(&t8, fixed.to_str().unwrap());
    refused(&o, &["no target of", "actor 0 refused", "within ±0°"]);

    let _ = std::fs::remove_dir_all(&p.dir);
}

#[test]
fn an_unreachable_endpoint_is_a_clear_error_within_its_timeout() {
    let port = free_port(); // nothing listens there
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let start = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args([
            "actor",
            "--mode",
            "client",
            "--connect",
            &endpoint,
            "--connect-timeout-s",
            "2",
            "--insecure",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&endpoint), "{err}");
    assert!(
        start.elapsed() < Duration::from_secs(30),
        "{:?}",
        start.elapsed()
    );
}

#[test]
fn a_zenoh_config_file_sets_the_mode_unless_mode_is_given_and_a_bad_one_is_named() {
    let dir = temp_dir("zenoh-config");
    let targets = dir.join("targets.csv");
    let generated = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args([
            "targets", "generate", "--env", "train", "--count", "2", "--seed", "1",
        ])
        .arg("-o")
        .arg(&targets)
        .output()
        .unwrap();
    assert!(generated.status.success(), "{generated:?}");
    let port = free_port(); // nothing listens there
    let client = dir.join("client.json5");
    // The file connects: without credentials that takes --insecure.
    std::fs::write(
        &client,
        format!(
            "{{ mode: \"client\", scouting: {{ multicast: {{ enabled: false }} }}, \
             connect: {{ endpoints: [\"tcp/127.0.0.1:{port}\"], timeout_ms: 1000 }} }}"
        ),
    )
    .unwrap();
    let bad = dir.join("bad.json5");
    std::fs::write(&bad, "{ mode: \"clent\" }").unwrap();
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--cluster", "--env", "train", "--targets"];
        args.push(targets.to_str().unwrap());
        args.extend(["--discover-timeout-s", "1", "--insecure"]);
        args.extend(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args(&args)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let file = client.to_str().unwrap();
    // The file's mode stands: a client with no router there cannot open its session.
    let err = eval(&["--zenoh-config", file]);
    assert!(
        err.contains("mode client") && err.contains(file) && err.contains(&port.to_string()),
        "{err}"
    );
    // --mode overrides it: a peer opens alone, and finds no actors.
    let err = eval(&["--zenoh-config", file, "--mode", "peer"]);
    assert!(err.contains("no actors of run"), "{err}");
    assert!(err.contains("(--zenoh-config"), "{err}");
    // A malformed file is named with Zenoh's reason, not Zenoh's source paths.
    let err = eval(&["--zenoh-config", bad.to_str().unwrap()]);
    assert!(
        err.contains(bad.to_str().unwrap()) && err.contains("clent"),
        "{err}"
    );
    assert!(!err.contains(".rs:"), "{err}");
}

/// The embedded run the tests below read: trained past its warm-up with an outsider actor of
/// another config at its `--listen` endpoint, then stopped by SIGTERM. A test that writes into
/// the run works on a copy ([`copy_of_stopped_run`]).
struct StoppedRun {
    config: PathBuf,
    out: PathBuf,
    log: String,
    /// Its report.json.
    report: serde_json::Value,
    /// Rows of its metrics CSV.
    rows: usize,
}

fn csv_rows(out: &Path) -> usize {
    std::fs::read_to_string(out.join("metrics.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

fn stopped_run() -> &'static StoppedRun {
    static RUN: OnceLock<StoppedRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = temp_dir("train");
        let config = small_config(&dir, "embedded");
        let out = dir.join("run");
        let certs = certs(&dir, 0);
        let endpoint = format!("tls/127.0.0.1:{}", free_port());
        let mut train = spawn(
            "train",
            &dir,
            &[
                "train",
                "--config",
                config.to_str().unwrap(),
                "--episodes",
                "100000",
                "--out",
                out.to_str().unwrap(),
                "--listen",
                &endpoint,
                "--credentials",
                certs.join("replay").to_str().unwrap(),
            ],
        );
        let rows = || csv_rows(&out);
        // Past the warm-up, so the learner has updated and published.
        wait_until(Duration::from_secs(240), &[&train], || rows() >= 8);
        // An actor of another config (a weaker gravity) joins the run at its --listen endpoint:
        // the replay server refuses its episodes, and the run's record counts none of them.
        let moon = dir.join("moon.toml");
        let small = std::fs::read_to_string(&config).unwrap();
        std::fs::write(
            &moon,
            format!("{small}[sim.physics]\ngravity_m_per_s2 = 1.62\n"),
        )
        .unwrap();
        let outsider = Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args(["actor", "--config", moon.to_str().unwrap(), "--id", "7"])
            .args(["--episodes", "3", "--connect", &endpoint, "--credentials"])
            .arg(certs.join("actor"))
            .output()
            .unwrap();
        assert!(outsider.status.success(), "{outsider:?}");
        let rows_then = rows();
        wait_until(Duration::from_secs(60), &[&train], || {
            rows() >= rows_then + 2
        });
        train.sigterm();
        let status = train.wait(Duration::from_secs(60));
        assert!(
            status.success(),
            "train exited with {status}:\n{}",
            train.log()
        );
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
                .unwrap();
        StoppedRun {
            log: train.log(),
            rows: rows(),
            config,
            out,
            report,
        }
    })
}

/// The stopped run copied to a directory of the test's own.
fn copy_of_stopped_run(name: &str) -> (PathBuf, PathBuf) {
    let dir = temp_dir(name);
    let out = dir.join("run");
    copy_dir(&stopped_run().out, &out);
    (dir, out)
}

/// What a refused command must leave as it was.
const RUN_FILES: [&str; 6] = [
    "metrics.csv",
    "config.toml",
    "checkpoints/learner.ckpt",
    "checkpoints/learner.incarnation",
    "replay.snapshot",
    "report.json",
];

fn contents(out: &Path) -> Vec<Vec<u8>> {
    RUN_FILES
        .iter()
        .map(|f| std::fs::read(out.join(f)).unwrap())
        .collect()
}

/// `lalb train --resume OUT` fails, saying `wants`.
fn refused_resume(out: &Path, wants: &str) {
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(["train", "--resume", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains(wants), "{err}");
}

#[test]
fn embedded_train_stopped_by_sigterm_leaves_its_run_directory_and_no_outsiders_rows() {
    let StoppedRun {
        out,
        log,
        report,
        rows,
        ..
    } = stopped_run();
    assert_eq!(report["stopped_by"], "signal", "{report}");
    assert!(report["opt_steps"].as_u64().unwrap() > 0, "{report}");
    // train.failed_goal_share is off by default: no episode aimed near a failure.
    assert_eq!(report["failed_goal_episodes"].as_u64(), Some(0), "{report}");
    assert!(out.join("checkpoints/learner.ckpt").is_file());
    assert!(out.join("replay.snapshot").is_file());
    assert!(out.join("config.toml").is_file());
    assert_eq!(
        report["episodes"].as_u64().unwrap() as usize,
        *rows,
        "{report}"
    );
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let actor = csv
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "actor")
        .expect("an actor column");
    let outsiders = csv
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(actor) == Some("7"))
        .count();
    assert_eq!(
        outsiders, 0,
        "the other config's episodes were recorded:\n{csv}"
    );
    assert!(
        log.contains("episode of simulator settings"),
        "no refusal logged:\n{log}"
    );
}

#[test]
fn a_new_run_into_a_run_directory_or_a_resume_in_another_environment_is_refused() {
    let (dir, out) = copy_of_stopped_run("train-refused");
    let config = &stopped_run().config;
    let kept = contents(&out);
    for (args, wants) in [
        (
            vec![
                "train",
                "--config",
                config.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            "already holds a run (config.toml, metrics.csv, checkpoints/learner.ckpt",
        ),
        (
            vec![
                "train",
                "--resume",
                out.to_str().unwrap(),
                "--env",
                "planks",
            ],
            "trains in `train`",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(wants),
            "{args:?}: {err}"
        );
        assert!(contents(&out) == kept, "{args:?} changed the run directory");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resume_under_a_config_of_other_networks_is_refused() {
    let (dir, out) = copy_of_stopped_run("train-other-networks");
    let kept = contents(&out);
    let config_text = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config_text.contains("algorithm = \"sac\""), "{config_text}");
    let edited = config_text.replace("algorithm = \"sac\"", "algorithm = \"td3\"");
    std::fs::write(out.join("config.toml"), edited).unwrap();
    refused_resume(
        &out,
        "learner.algorithm = \"sac\" in the checkpoint, \"td3\" in config.toml",
    );
    std::fs::write(out.join("config.toml"), &config_text).unwrap();
    assert!(
        contents(&out) == kept,
        "the refused resume changed the run directory"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resume_without_its_metrics_csv_is_refused_not_restarted() {
    let (dir, out) = copy_of_stopped_run("train-no-csv");
    let csv_path = out.join("metrics.csv");
    std::fs::remove_file(&csv_path).unwrap();
    refused_resume(
        &out,
        "metrics.csv is missing, but the replay snapshot holds",
    );
    assert!(!csv_path.exists(), "the refused resume wrote a metrics CSV");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resume_in_a_layout_edited_since_the_run_started_is_refused() {
    let (dir, out) = copy_of_stopped_run("train-edited-layout");
    let kept = contents(&out);
    let digest_path = out.join("env-digest");
    let digest = std::fs::read_to_string(&digest_path).unwrap();
    assert_eq!(digest.trim().len(), 16, "{digest}");
    std::fs::write(&digest_path, "0123456789abcdef\n").unwrap();
    refused_resume(
        &out,
        "is not the layout the run started in (fingerprint 0123456789abcdef",
    );
    assert!(
        contents(&out) == kept,
        "the refused resume changed the run directory"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resume_from_a_snapshot_cut_short_is_refused_before_anything_is_written() {
    let (dir, out) = copy_of_stopped_run("train-cut-snapshot");
    // A full disk, a copy stopped half-way: the checkpoint, the CSV and the learner's
    // incarnation stay as they were.
    let snapshot = out.join("replay.snapshot");
    let whole = std::fs::read(&snapshot).unwrap();
    std::fs::write(&snapshot, &whole[..whole.len() / 2]).unwrap();
    let cut = contents(&out);
    refused_resume(&out, "restoring the replay buffer from");
    assert!(
        contents(&out) == cut,
        "the resume refused for its snapshot changed the run directory"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resume_sets_aside_the_rows_its_snapshot_lacks_and_runs_their_episodes_again() {
    let (dir, out) = copy_of_stopped_run("train-resumed");
    let StoppedRun { report, rows, .. } = stopped_run();
    let before = *rows;
    let rows = || csv_rows(&out);
    let config_text = std::fs::read_to_string(out.join("config.toml")).unwrap();
    // A run killed between snapshots has CSV rows whose episodes its snapshot lacks: two
    // such rows, copies of the last with more optimiser steps than the checkpoint's.
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    let ckpt_opt_steps = report["opt_steps"].as_u64().unwrap();
    let mut ahead = String::new();
    for k in 1..=2u64 {
        let mut f = last.clone();
        let (episode, opt) = (
            (before as u64 + k - 1).to_string(),
            (ckpt_opt_steps + 100 * k).to_string(),
        );
        f[0] = &episode;
        f[7] = &opt;
        ahead += &(f.join(",") + "\n");
    }
    std::fs::write(out.join("metrics.csv"), csv.clone() + &ahead).unwrap();
    // As a run directory written before [train] env: the resume says it assumes `train`.
    let without_env: String = config_text
        .lines()
        .filter(|l| !l.starts_with("env = "))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(without_env, config_text, "no env key in {config_text}");
    std::fs::write(out.join("config.toml"), without_env).unwrap();

    // Resume with a budget of two more episodes: the two rows the snapshot lacks are set
    // aside, not counted, and their episodes run again.
    let total = (before + 2).to_string();
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args([
            "train",
            "--resume",
            out.to_str().unwrap(),
            "--episodes",
            &total,
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("the replay snapshot holds {before} episodes"))
            && err.contains("the 2 recorded after it"),
        "{err}"
    );
    assert!(err.contains("records no [train] env"), "{err}");
    // An unchanged [learner] matches its checkpoint: no setting is said to be overridden.
    assert!(!err.contains("keeps its checkpoint's settings"), "{err}");
    assert_eq!(
        std::fs::read_to_string(out.join("metrics-not-restored.csv")).unwrap(),
        format!("{}\n{ahead}", csv.lines().next().unwrap())
    );
    assert_eq!(rows(), before + 2);
    assert!(
        std::fs::read_to_string(out.join("metrics.csv"))
            .unwrap()
            .starts_with(&csv),
        "the rows before the checkpoint stay as they were"
    );
    let resumed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(resumed["stopped_by"], "budget", "{resumed}");
    assert!(
        resumed["opt_steps"].as_u64() >= report["opt_steps"].as_u64(),
        "{resumed} after {report}"
    );
    // The CSV's optimiser steps go on from the checkpoint's, never back to zero.
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let opt_steps: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(7).unwrap().parse().unwrap())
        .collect();
    assert!(opt_steps.windows(2).all(|w| w[0] <= w[1]), "{csv}");
    let _ = std::fs::remove_dir_all(&dir);
}
