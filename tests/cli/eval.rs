//! `lalb eval`: the Table 4 row of a checkpoint, an ensemble or a controller, and `lalb plot
//! episode`'s path of one. The runs are trained once for the module; each test writes its
//! evaluations under names of its own.

use std::path::PathBuf;
use std::sync::OnceLock;

use crate::common::{default_sim_digest, lalb, lalb_json, lalb_ok, stderr, temp_dir};
use crate::train_sync::{small_run, train_sync};

/// Two runs of two episodes each, one whose learner keeps an average of the actor's weights,
/// and a set of six targets.
struct Runs {
    dir: PathBuf,
    config: PathBuf,
    run: PathBuf,
    averaged_run: PathBuf,
    targets: PathBuf,
}

fn runs() -> &'static Runs {
    static RUNS: OnceLock<Runs> = OnceLock::new();
    RUNS.get_or_init(|| {
        let dir = temp_dir("cli-eval");
        let (config, run) = small_run(&dir);
        let targets = dir.join("t.csv");
        lalb_ok(&[
            "targets",
            "generate",
            "--env",
            "train",
            "--count",
            "6",
            "-o",
            targets.to_str().unwrap(),
        ]);
        let averaging = dir.join("averaging.toml");
        let text = std::fs::read_to_string(&config).unwrap();
        std::fs::write(&averaging, format!("{text}policy_average = 0.01\n")).unwrap();
        let averaged_run = dir.join("averaged-run");
        train_sync(&averaging, 2, &averaged_run, &[]);
        Runs {
            dir,
            config,
            run,
            averaged_run,
            targets,
        }
    })
}

#[test]
fn eval_writes_the_table_row_and_a_row_per_target() {
    let Runs {
        dir, run, targets, ..
    } = runs();
    let out = dir.join("eval");
    let v = lalb_json(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--targets",
        targets.to_str().unwrap(),
        "--env",
        "train",
        "--max-steps",
        "20",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(v["targets"], 6, "{v}");
    let rate = v["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate), "{v}");
    assert!(
        v.get("avg_steps").is_some() && v.get("max_steps").is_some(),
        "{v}"
    );
    let csv = std::fs::read_to_string(out.join("eval.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "{csv}");
    let reached = csv.lines().filter(|l| l.contains(",reached,")).count();
    assert_eq!(reached as f64 / 6.0, rate, "{csv}");
    assert_eq!(v["complete"], true, "{v}");
    assert_eq!(v["answered"], 6, "{v}");
    assert_eq!(v["source"], "checkpoint", "{v}");
    assert_eq!(v["averaged_policy"], false, "{v}");
    // The run's simulator settings are the built-in ones (its config sets only the step limit).
    assert_eq!(v["sim_digest"], default_sim_digest(), "{v}");
    for l in csv.lines().skip(1) {
        let cols: Vec<&str> = l.split(',').collect();
        let steps: u32 = cols[4].parse().unwrap();
        assert!((1..=20).contains(&steps), "{l}");
        // The success radius is 0.15 m: a reached target ends nearer, any other farther.
        let distance: f32 = cols[6].parse().unwrap();
        assert_eq!(cols[3] == "reached", distance <= 0.15, "{l}");
        // The final position is where that distance was measured from.
        let at = |c: usize| cols[c].parse::<f32>().unwrap();
        let from_goal = (at(7) - at(1)).hypot(at(8) - at(2));
        assert!((from_goal - distance).abs() < 1e-4, "{l}");
    }
    assert!(out.join("targets.png").is_file() && out.join("eval.json").is_file());
    let digest = v["targets_digest"].as_str().unwrap();
    assert!(
        digest.len() == 16 && digest.chars().all(|c| c.is_ascii_hexdigit()),
        "{v}"
    );
}

#[test]
fn an_out_that_cannot_take_the_results_is_refused_before_any_target_runs() {
    let Runs {
        dir, run, targets, ..
    } = runs();
    // An --out that cannot take the results is refused before any target runs.
    let blocked = dir.join("blocked");
    std::fs::create_dir_all(blocked.join("eval.csv")).unwrap();
    let o = lalb(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--targets",
        targets.to_str().unwrap(),
        "--out",
        blocked.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("eval.csv is a directory") && stderr(&o).contains("nothing was run"),
        "{}",
        stderr(&o)
    );
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn an_averaging_learners_checkpoint_runs_the_average_or_with_online_actor_the_actor() {
    let Runs {
        dir, run, targets, ..
    } = runs();
    // A learner that keeps an average of the actor's weights: its checkpoint runs the average,
    // or with --online-actor the actor; a checkpoint without one refuses --online-actor.
    let averaged = runs().averaged_run.to_str().unwrap();
    let set = targets.to_str().unwrap();
    let quick = ["--targets", set, "--max-steps", "5"];
    let v = lalb_json(&[&["eval", "--checkpoint", averaged, "--json"][..], &quick].concat());
    assert_eq!(v["averaged_policy"], true, "{v}");
    let online = ["eval", "--checkpoint", averaged, "--json", "--online-actor"];
    let v = lalb_json(&[&online[..], &quick].concat());
    assert_eq!(
        (&v["averaged_policy"], &v["answered"]),
        (&false.into(), &6.into()),
        "{v}"
    );
    let refused = [
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--online-actor",
    ];
    let o = lalb(&[&refused[..], &quick].concat());
    assert!(!o.status.success());
    assert!(stderr(&o).contains("policy_average = 0"), "{}", stderr(&o));
    // A refused evaluation leaves no empty --out directory behind it.
    let unused = dir.join("unused");
    let nested = unused.join("a/b");
    let o = lalb(&[&refused[..], &quick, &["--out", nested.to_str().unwrap()]].concat());
    assert!(!o.status.success() && !unused.exists(), "{}", stderr(&o));
}

#[test]
fn a_checkpoint_given_twice_as_an_ensemble_evaluates_as_the_checkpoint_itself() {
    let Runs { dir, targets, .. } = runs();
    let averaged = runs().averaged_run.to_str().unwrap();
    let set = targets.to_str().unwrap();
    let quick = ["--targets", set, "--max-steps", "5"];
    // Several checkpoints as an ensemble whose critics choose each action: a checkpoint twice
    // proposes the same action twice, so the first is taken and the row is the checkpoint's own.
    let single = dir.join("single");
    let single_args = [
        "eval",
        "--checkpoint",
        averaged,
        "--out",
        single.to_str().unwrap(),
    ];
    lalb_ok(&[&single_args[..], &quick].concat());
    let twice = dir.join("twice");
    let twice_args = [
        "eval",
        "--checkpoint",
        averaged,
        "--checkpoint",
        averaged,
        "--json",
        "--out",
        twice.to_str().unwrap(),
    ];
    let v = lalb_json(&[&twice_args[..], &quick].concat());
    assert_eq!(
        v["ensemble"]["chosen_share"],
        serde_json::json!([1.0, 0.0]),
        "{v}"
    );
    let rows = |d: &std::path::Path| std::fs::read_to_string(d.join("eval.csv")).unwrap();
    assert_eq!(rows(&single), rows(&twice));
}

#[test]
fn an_ensemble_with_drawn_candidates_answers_every_target_and_repeats_its_rows() {
    let Runs {
        dir, run, targets, ..
    } = runs();
    let averaged = runs().averaged_run.to_str().unwrap();
    let set = targets.to_str().unwrap();
    let quick = ["--targets", set, "--max-steps", "5"];
    let rows = |d: &std::path::Path| std::fs::read_to_string(d.join("eval.csv")).unwrap();
    // Two runs, and drawn candidates: every target answered, the shares sum to 1, and the
    // draws are seeded, so the same command gives the same rows.
    let pair = [
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--checkpoint",
        averaged,
        "--candidates",
        "3",
        "--json",
    ];
    let mut outs = Vec::new();
    for k in 0..2 {
        let out = dir.join(format!("pair-{k}"));
        let v = lalb_json(&[&pair[..], &["--out", out.to_str().unwrap()], &quick].concat());
        assert_eq!(
            (&v["answered"], &v["complete"]),
            (&6.into(), &true.into()),
            "{v}"
        );
        let e = &v["ensemble"];
        assert_eq!(
            (&e["candidates"], e["checkpoints"].as_array().unwrap().len()),
            (&3.into(), 2),
            "{v}"
        );
        let shares: f64 = e["chosen_share"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_f64().unwrap())
            .sum();
        assert!((shares - 1.0).abs() < 1e-9, "{v}");
        outs.push(rows(&out));
    }
    assert_eq!(outs[0], outs[1]);
    let o = lalb(
        &[
            &["eval", "--checkpoint", averaged, "--candidates", "0"][..],
            &quick,
        ]
        .concat(),
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--candidates 0"), "{}", stderr(&o));
    let o = lalb(
        &[
            &["eval", "--checkpoint", averaged, "--candidates", "1025"][..],
            &quick,
        ]
        .concat(),
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--candidates 1025: at most 1024"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn checkpoints_whose_critics_value_returns_otherwise_are_refused_as_an_ensemble() {
    let Runs { dir, targets, .. } = runs();
    let averaged = runs().averaged_run.to_str().unwrap();
    let set = targets.to_str().unwrap();
    let quick = ["--targets", set, "--max-steps", "5"];
    // Critics of another discount rate other returns: such a pair is refused, naming both.
    let text = std::fs::read_to_string(&runs().config).unwrap();
    let discounted = dir.join("discounted.toml");
    std::fs::write(&discounted, format!("{text}gamma = 0.9\n")).unwrap();
    let discounted_run = dir.join("discounted-run");
    train_sync(&discounted, 2, &discounted_run, &[]);
    let mixed = [
        "eval",
        "--checkpoint",
        averaged,
        "--checkpoint",
        discounted_run.to_str().unwrap(),
    ];
    let o = lalb(&[&mixed[..], &quick].concat());
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("gamma 0.9") && stderr(&o).contains("discounted-run"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_gait_and_the_planner_give_reference_rows_under_the_settings_they_ran() {
    let Runs { dir, run, .. } = runs();
    // The hand-written gait as the reference row: targets 0.67-0.72 m from the start, clear of
    // the obstacles, take it 5-20 env steps (measured).
    let near = dir.join("near.csv");
    std::fs::write(&near, "x,y\n0.6,-0.4\n-0.6,-0.3\n0.7,0.0\n").unwrap();
    let v = lalb_json(&[
        "eval",
        "--controller",
        "gait",
        "--targets",
        near.to_str().unwrap(),
        "--max-steps",
        "40",
        "--json",
    ]);
    assert_eq!(
        (&v["source"], &v["targets"]),
        (&"gait".into(), &3.into()),
        "{v}"
    );
    assert!(v["reached"].as_u64().unwrap() >= 2, "{v}");
    assert_eq!(v["sim_digest"], default_sim_digest(), "{v}");
    assert_eq!(v["start_yaw_jitter_deg"], 180.0, "{v}");
    // The same under a run config's weaker gravity: the report names the settings it ran under.
    let moon = dir.join("moon.toml");
    std::fs::write(&moon, "[sim.physics]\ngravity_m_per_s2 = 1.62\n").unwrap();
    let m = lalb_json(&[
        "eval",
        "--controller",
        "gait",
        "--config",
        moon.to_str().unwrap(),
        "--targets",
        near.to_str().unwrap(),
        "--max-steps",
        "40",
        "--json",
    ]);
    let digest = m["sim_digest"].as_str().unwrap();
    assert!(digest.len() == 16 && digest != default_sim_digest(), "{m}");
    // The demonstrator, on targets behind block 0 that the gait's local steering cannot reach
    // (actor/tests/sim.rs): at most 52 env steps round the block (measured).
    let behind = dir.join("behind.csv");
    std::fs::write(&behind, "x,y\n0.3,2.4\n0.5,3.0\n0.84,4.22\n").unwrap();
    let v = lalb_json(&[
        "eval",
        "--controller",
        "planned",
        "--targets",
        behind.to_str().unwrap(),
        "--max-steps",
        "150",
        "--json",
    ]);
    assert_eq!(
        (&v["source"], &v["reached"]),
        (&"planned".into(), &3.into()),
        "{v}"
    );
    let o = lalb(&[
        "eval",
        "--controller",
        "gait",
        "--checkpoint",
        run.to_str().unwrap(),
        "--targets",
        near.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--checkpoint"), "{}", stderr(&o));
}

#[test]
fn a_missing_checkpoint_a_directory_without_one_and_a_bad_target_set_are_named() {
    let Runs {
        dir, run, targets, ..
    } = runs();
    // A missing checkpoint and a bad target set are named; nothing is reported as run.
    let o = lalb(&[
        "eval",
        "--checkpoint",
        "/nonexistent/run",
        "--targets",
        targets.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/run"), "{}", stderr(&o));
    // A directory that is no run: named with what it lacks.
    let o = lalb(&[
        "eval",
        "--checkpoint",
        dir.to_str().unwrap(),
        "--targets",
        targets.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("holds no checkpoint") && stderr(&o).contains("learner.ckpt"),
        "{}",
        stderr(&o)
    );
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n99,99\n").unwrap();
    let o = lalb(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--targets",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("line 2") && stderr(&o).contains("nothing was run"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn plot_episode_draws_a_greedy_path_and_an_ensembles() {
    let Runs { dir, run, .. } = runs();
    let averaged = runs().averaged_run.to_str().unwrap();
    // One greedy episode's path over the arena.
    let picture = dir.join("episode.svg");
    let o = lalb_ok(&[
        "plot",
        "episode",
        "--checkpoint",
        run.to_str().unwrap(),
        "--target=0.5,-0.5",
        "--max-steps",
        "10",
        "-o",
        picture.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("after"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(
        std::fs::read_to_string(&picture)
            .unwrap()
            .contains("<polyline")
    );
    // An ensemble's episode: a checkpoint given twice draws the checkpoint's own path; a pair
    // draws one too, and --candidates 0 is refused.
    let ensemble_picture = dir.join("ensemble.svg");
    let ensemble = |checkpoints: &[&str], extra: &[&str]| {
        let mut a = vec!["plot", "episode", "--target=0.5,-0.5", "--max-steps", "10"];
        for c in checkpoints {
            a.extend(["--checkpoint", c]);
        }
        a.extend(["-o", ensemble_picture.to_str().unwrap()]);
        a.extend(extra);
        lalb(&a)
    };
    let r = run.to_str().unwrap();
    assert!(ensemble(&[r, r], &[]).status.success());
    assert_eq!(
        std::fs::read_to_string(&picture).unwrap(),
        std::fs::read_to_string(&ensemble_picture).unwrap()
    );
    assert!(
        ensemble(&[r, averaged], &["--candidates", "2"])
            .status
            .success()
    );
    let o = ensemble(&[r], &["--candidates", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--candidates 0"), "{}", stderr(&o));
    let o = lalb(&[
        "plot",
        "episode",
        "--checkpoint",
        run.to_str().unwrap(),
        "--target",
        "40,1",
        "-o",
        picture.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("outside the arena"), "{}", stderr(&o));
}
