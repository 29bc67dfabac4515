//! Faults of the real binaries as processes on loopback, and what each loses: a learner
//! killed and resumed from an older checkpoint, two learners publishing at once, and `lalb
//! train` killed before its first checkpoint and snapshot.

mod common;
use common::{
    Proc, certs, free_port, metric, scrape, sigterm_all, small_config, spawn, temp_dir, wait_until,
};

use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// `kill -9`: no signal handler runs, nothing is written on the way out.
fn kill9(p: &mut Proc) {
    p.child.kill().unwrap();
    p.child.wait().unwrap();
}

/// The optimiser steps a learner's log says it resumed at.
fn resumed_at(p: &Proc) -> Option<f64> {
    let log = p.log();
    let line = log.lines().find(|l| l.contains("learner resumed from"))?;
    line.split_whitespace()
        .find_map(|w| w.strip_prefix("opt_steps="))?
        .parse()
        .ok()
}

fn learner(
    name: &str,
    dir: &Path,
    config: &str,
    router: &str,
    metrics: &str,
    run_dir: &Path,
) -> Proc {
    let credentials = dir.join("certs/learner");
    let mut args = vec!["learner", "--config", config, "--mode", "client"];
    args.extend(["--connect", router, "--metrics", metrics]);
    args.extend(["--credentials", credentials.to_str().unwrap()]);
    args.extend(["--run-dir", run_dir.to_str().unwrap()]);
    if run_dir.join("checkpoints/learner.ckpt").exists() {
        args.push("--resume");
    }
    spawn(name, dir, &args)
}

#[test]
fn a_resumed_learner_s_policies_replace_those_of_its_earlier_start() {
    let dir = temp_dir("faults-learner");
    let config = small_config(&dir, &format!("faults-{}", std::process::id()));
    // Checkpoints only at a clean stop, so a killed learner resumes from the one before.
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        text.replacen("[service]\n", "[service]\ncheckpoint_interval_s = 1e6\n", 1),
    )
    .unwrap();
    let config = config.to_str().unwrap();
    let certs = certs(&dir, 0);
    let cred = |name: &str| certs.join(name).to_str().unwrap().to_owned();
    let router = format!("tls/127.0.0.1:{}", free_port());
    let ports: Vec<u16> = (0..4).map(|_| free_port()).collect();
    let m = |i: usize| format!("127.0.0.1:{}", ports[i]);
    let run_dir = dir.join("run");
    let replay = spawn(
        "replay",
        &dir,
        &[
            "replay",
            "--config",
            config,
            "--mode",
            "router",
            "--listen",
            &router,
            "--credentials",
            &cred("replay"),
            "--metrics",
            &m(0),
        ],
    );
    wait_until(Duration::from_secs(60), &[&replay], || {
        scrape(ports[0]).is_some()
    });
    let actor = spawn(
        "actor",
        &dir,
        &[
            "actor",
            "--config",
            config,
            "--mode",
            "client",
            "--connect",
            &router,
            "--credentials",
            &cred("actor"),
            "--metrics",
            &m(2),
            "--id",
            "0",
        ],
    );
    let get = |i: usize, name: &str| scrape(ports[i]).map_or(-1.0, |t| metric(&t, name));

    // The first start trains a while and stops cleanly: its checkpoint is at S optimiser steps.
    let mut first = learner("learner1", &dir, config, &router, &m(1), &run_dir);
    wait_until(Duration::from_secs(240), &[&replay, &actor, &first], || {
        get(1, "lalb_learner_updates_total") >= 30.0 && get(2, "lalb_actor_policy_version") > 0.0
    });
    first.sigterm();
    assert!(
        first.wait(Duration::from_secs(60)).success(),
        "{}",
        first.log()
    );
    drop(first);

    // The second start resumes from S, trains past it, and is killed: its progress is lost.
    let mut second = learner("learner2", &dir, config, &router, &m(1), &run_dir);
    wait_until(Duration::from_secs(60), &[&second], || {
        get(1, "lalb_learner_incarnation") > 0.0
    });
    let checkpointed = resumed_at(&second).expect("the second start resumed");
    let second_start = get(1, "lalb_learner_incarnation");
    wait_until(
        Duration::from_secs(240),
        &[&replay, &actor, &second],
        || {
            get(2, "lalb_actor_policy_version") >= checkpointed + 300.0
                && get(2, "lalb_actor_policy_incarnation") == second_start
        },
    );
    kill9(&mut second);
    let held = get(2, "lalb_actor_policy_version");
    assert!(held >= checkpointed + 300.0, "{held} after {checkpointed}");

    // The third start resumes from S again: its versions are below those the actor holds,
    // and the actor takes them anyway, as a later start's.
    let third = learner("learner3", &dir, config, &router, &m(1), &run_dir);
    wait_until(Duration::from_secs(60), &[&third], || {
        get(1, "lalb_learner_incarnation") > second_start
    });
    let third_start = get(1, "lalb_learner_incarnation");
    assert_eq!(resumed_at(&third), Some(checkpointed));
    wait_until(Duration::from_secs(120), &[&replay, &actor, &third], || {
        get(2, "lalb_actor_policy_incarnation") == third_start
    });
    let taken = get(2, "lalb_actor_policy_version");
    assert!(
        taken < held,
        "the actor ran version {taken} of the third start, not below the {held} it held"
    );
    let stale = "lalb_actor_policies_rejected_total{reason=\"stale\"}";
    assert_eq!(get(2, stale), 0.0, "no replaced learner was publishing");
    // The lag reads versions of one start, not the difference across two.
    assert!(get(2, "lalb_actor_policy_lag_versions") < 1000.0);

    // A fourth start while the third still publishes (two learners after a network split):
    // the actor follows the newer start and counts the older one's publications as stale.
    let fourth = learner("learner4", &dir, config, &router, &m(3), &run_dir);
    wait_until(Duration::from_secs(60), &[&fourth], || {
        get(3, "lalb_learner_incarnation") > third_start
    });
    let fourth_start = get(3, "lalb_learner_incarnation");
    wait_until(
        Duration::from_secs(120),
        &[&replay, &actor, &third, &fourth],
        || get(2, "lalb_actor_policy_incarnation") == fourth_start && get(2, stale) > 0.0,
    );
    assert!(
        actor.log().contains("older than the held"),
        "the stale publication is not logged:\n{}",
        actor.log()
    );
    sigterm_all(&mut [actor, third, fourth, replay]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_killed_before_its_first_snapshot_resumes_counting_only_what_it_holds() {
    let dir = temp_dir("faults-train");
    let config = small_config(&dir, "faults-train");
    // Checkpoints and snapshots only at a clean stop: a kill loses the buffer whole.
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        text.replacen(
            "[service]\n",
            "[service]\ncheckpoint_interval_s = 1e6\nsnapshot_interval_s = 0\n",
            1,
        ),
    )
    .unwrap();
    let out = dir.join("run");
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
        ],
    );
    let rows = |file: &str| {
        std::fs::read_to_string(out.join(file)).map_or(0, |t| t.lines().count().saturating_sub(1))
    };
    wait_until(Duration::from_secs(240), &[&train], || {
        rows("metrics.csv") >= 4
    });
    kill9(&mut train);
    let recorded = rows("metrics.csv");
    assert!(!out.join("replay.snapshot").exists());

    // The resume holds no episode: every row moves aside, and the run counts from 0.
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args([
            "train",
            "--resume",
            out.to_str().unwrap(),
            "--episodes",
            "3",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("the replay snapshot holds 0 episodes")
            && err.contains(&format!("the {recorded} recorded after it")),
        "{err}"
    );
    assert_eq!(rows("metrics-not-restored.csv"), recorded);
    assert_eq!(rows("metrics.csv"), 3);
    // The report's env steps are the stored episodes': the CSV's, and the snapshot's.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let last_env_steps: u64 = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(2)
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        report["env_steps"].as_u64(),
        Some(last_env_steps),
        "{report}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(["buffer", out.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let snapshot: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(snapshot["episodes"].as_u64(), Some(3), "{snapshot}");
    // One original transition per env step stored.
    assert_eq!(snapshot["kinds"][0]["kind"], "original", "{snapshot}");
    assert_eq!(
        snapshot["kinds"][0]["transitions"].as_u64(),
        Some(last_env_steps),
        "{snapshot}"
    );
    // A replay server restored from that snapshot carries its totals on, not from 0.
    let port = free_port();
    let metrics_at = format!("127.0.0.1:{port}");
    let mut replay = spawn(
        "replay",
        &dir,
        &[
            "replay",
            "--config",
            out.join("config.toml").to_str().unwrap(),
            "--run-dir",
            out.to_str().unwrap(),
            "--resume",
            "--metrics",
            &metrics_at,
        ],
    );
    wait_until(Duration::from_secs(60), &[&replay], || {
        scrape(port).is_some()
    });
    let text = scrape(port).unwrap();
    assert_eq!(metric(&text, "lalb_replay_episodes_stored_total"), 3.0);
    assert_eq!(
        metric(&text, "lalb_replay_env_steps_stored_total"),
        last_env_steps as f64
    );
    replay.sigterm();
    assert!(
        replay.wait(Duration::from_secs(60)).success(),
        "{}",
        replay.log()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
