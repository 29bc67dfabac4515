//! The real `lalb` binary, as a user runs it.

mod common;
use common::{default_sim_digest, lalb, lalb_json, lalb_ok, stderr, temp_dir};

#[test]
fn sim_json_reports_the_episode() {
    let v = lalb_json(&[
        "sim",
        "--env",
        "train",
        "--controller",
        "gait",
        "--goal",
        "0.6,-0.6",
        "--steps",
        "300",
        "--seed",
        "2",
        "--json",
    ]);
    for field in [
        "distance_m",
        "final_xy",
        "reached",
        "return",
        "env_steps_per_s",
        "non_finite",
    ] {
        assert!(v.get(field).is_some(), "missing {field} in {v}");
    }
    assert_eq!(v["reached"], true, "{v}");
    assert_eq!(v["non_finite"], 0);
    let final_xy: Vec<f64> = serde_json::from_value(v["final_xy"].clone()).unwrap();
    assert!(((final_xy[0] - 0.6).powi(2) + (final_xy[1] + 0.6).powi(2)).sqrt() <= 0.15);
    assert!(v["distance_m"].as_f64().unwrap() > 0.5);
}

#[test]
fn sim_renders_a_top_view_in_both_formats() {
    let dir = std::env::temp_dir().join(format!("lalb-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("path.svg");
    let png = dir.join("path.png");
    for out in [&svg, &png] {
        let o = lalb_ok(&[
            "sim",
            "--env",
            "planks",
            "--controller",
            "random",
            "--steps",
            "50",
            "--render",
            out.to_str().unwrap(),
        ]);
        assert!(String::from_utf8_lossy(&o.stdout).contains("top view written"));
    }
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.starts_with("<svg") && text.contains("<polyline"),
        "{text}"
    );
    // The arena, 9 planks, 7 obstacle footprints, the start and the target's centre.
    assert_eq!(text.matches("<polygon").count(), 19);
    for words in [
        "lalb sim: random on planks",
        "x (m)",
        "y (m)",
        "plank (5 cm)",
        "block",
    ] {
        assert!(text.contains(words), "{words:?} missing");
    }
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_gets_a_clear_error_naming_the_value() {
    let cases: &[(&[&str], &str)] = &[
        (&["sim", "--env", "moon"], "unknown environment \"moon\""),
        (
            &["sim", "--goal", "1,abc"],
            "\"abc\" is not a finite number",
        ),
        (
            &["sim", "--goal", "9,9"],
            "goal (9, 9) is outside the arena",
        ),
        (
            &["sim", "--goal", "0.9,0.6", "--steps", "2"],
            "--goal 0.9,0.6: inside",
        ),
        (
            &["sim", "--controller", "dance"],
            "unknown controller \"dance\"",
        ),
        (
            &["sim", "--env", "/nonexistent/layout.toml"],
            "cannot read environment file /nonexistent/layout.toml",
        ),
        (
            &["sim", "--render", "/tmp/x.bmp", "--steps", "2"],
            "must end in .svg or .png",
        ),
        (&["bench", "sim", "--steps", "0"], "--steps 0"),
        (&["bench", "replay", "--episodes", "0"], "--episodes 0"),
        (
            &["bench", "replay", "--capacity", "0"],
            "--capacity 0: at least 10000",
        ),
        (
            &["bench", "replay", "--capacity", "19"],
            "--capacity 19: at least 10000",
        ),
        (
            &["bench", "sim", "--capacity", "7", "--backend", "foo"],
            "--capacity, --backend: not a flag of `lalb bench sim`",
        ),
        (
            &["bench", "replay", "--env", "nope", "--updates", "0"],
            "--env, --updates: not a flag of `lalb bench replay`",
        ),
        (
            &["bench", "learner", "--steps", "5"],
            "--steps: not a flag of `lalb bench learner`",
        ),
        (
            &["sim", "--config", "/nonexistent/sim.toml"],
            "reading config /nonexistent/sim.toml",
        ),
        (
            &["bench", "sim", "--config", "/nonexistent/sim.toml"],
            "reading config /nonexistent/sim.toml",
        ),
        (
            &["train", "--listen", "garbage", "--episodes", "1"],
            "--listen \"garbage\": not a Zenoh endpoint",
        ),
        (
            &["actor", "--connect", "tcp/", "--episodes", "1"],
            "--connect \"tcp/\": not a Zenoh endpoint",
        ),
        (
            &[
                "eval",
                "--checkpoint",
                "run",
                "--targets",
                "x.csv",
                "--config",
                "/nonexistent.toml",
            ],
            "--config /nonexistent.toml: a checkpoint runs with its run directory's config.toml",
        ),
        (
            &["actor", "--connect-timeout-s", "-1", "--episodes", "1"],
            "--connect-timeout-s -1: must be a positive number of seconds",
        ),
        (
            &["actor", "--episodes", "0"],
            "--episodes 0: nothing to run",
        ),
        (
            &["train", "--metrics", "127.0.0.1:99999", "--episodes", "1"],
            "port 99999 is above 65535",
        ),
        (
            &["buffer", "Cargo.toml"],
            "Cargo.toml: a file, not a run directory",
        ),
        (
            &["learner", "--max-opt-steps", "0"],
            "--max-opt-steps 0: nothing to run",
        ),
        // Flags that would be silently ignored are refused with what they conflict with.
        (
            &["train", "--sync", "--actors", "3", "--episodes", "1"],
            "'--sync' cannot be used with '--actors <ACTORS>'",
        ),
        (
            &["train", "--sync", "--metrics", "127.0.0.1:0"],
            "'--sync' cannot be used with '--metrics <METRICS>'",
        ),
        (
            &[
                "eval",
                "--controller",
                "gait",
                "--targets",
                "x.csv",
                "--run-id",
                "r",
            ],
            "--run-id needs --cluster",
        ),
        (
            &[
                "eval",
                "--controller",
                "gait",
                "--targets",
                "x.csv",
                "--zenoh-config",
                "z.json5",
                "--discover-timeout-s",
                "2",
            ],
            "--discover-timeout-s, --zenoh-config need --cluster",
        ),
        (
            &[
                "eval",
                "--controller",
                "gait",
                "--targets",
                "x.csv",
                "--mode",
                "client",
                "--connect-timeout-s",
                "3",
            ],
            "--mode, --connect-timeout-s need --cluster",
        ),
    ];
    for (args, expected) in cases {
        let o = lalb(args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(expected), "{args:?}: {}", stderr(&o));
    }
    // A listen address that is not this machine's: Zenoh's reason, not its source paths.
    let o = lalb(&[
        "train",
        "--listen",
        "tcp/10.255.255.1:7447",
        "--insecure",
        "--episodes",
        "1",
    ]);
    let last = stderr(&o).lines().last().unwrap_or_default().to_owned();
    assert!(
        last.starts_with("error: opening the in-process Zenoh session")
            && last.contains("Cannot assign requested address")
            && !last.contains(".rs:"),
        "{last}"
    );
    // Config files: a parse error quotes no 500 KB line; a bad value names the file.
    let dir = std::env::temp_dir().join(format!("lalb-cli-configs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let long = dir.join("long.toml");
    std::fs::write(&long, format!("x = \"{}\"\n", "a".repeat(500_000))).unwrap();
    for args in [
        vec![
            "train",
            "--config",
            long.to_str().unwrap(),
            "--episodes",
            "1",
        ],
        vec!["sim", "--config", long.to_str().unwrap()],
    ] {
        let o = lalb(&args);
        let err = stderr(&o);
        assert!(
            !o.status.success() && err.len() < 2_000,
            "{args:?}: {} bytes",
            err.len()
        );
        assert!(
            err.contains(long.to_str().unwrap()) && err.contains("more characters"),
            "{err}"
        );
    }
    let sim = dir.join("sim.toml");
    std::fs::write(&sim, "max_env_steps = 0\n").unwrap();
    let o = lalb(&["sim", "--config", sim.to_str().unwrap()]);
    assert!(
        stderr(&o).contains(&format!("config {}: max_env_steps = 0", sim.display())),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_malformed_layout_file_is_refused_with_the_field() {
    let dir = std::env::temp_dir().join(format!("lalb-layout-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A bad field; a built-in's name on a file that differs from it (a layout is known by
    // its name); a base neither built in nor beside the file (the file naming it is said).
    let cases = [
        (
            "bad.toml",
            "extends = \"train\"\n[[planks]]\ncentre = [0.0, -0.8]\nsize = [1.0, 0.2, -0.05]\n",
            "planks[0].size = -0.05: must be positive".to_owned(),
        ),
        (
            "impostor.toml",
            "extends = \"train\"\nname = \"train\"\n[[planks]]\ncentre = [0.0, -0.8]\nsize = [1.0, 0.2, 0.05]\n",
            "name = \"train\": is a built-in layout's name".to_owned(),
        ),
        (
            "orphan.toml",
            "extends = \"nosuch\"\n",
            format!(
                "environment {}: extends = \"nosuch\" is neither a built-in layout (train, planks) nor a file {}",
                dir.join("orphan.toml").display(),
                dir.join("nosuch.toml").display()
            ),
        ),
    ];
    for (name, text, wants) in cases {
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        let o = lalb(&["sim", "--env", file.to_str().unwrap(), "--steps", "2"]);
        assert!(!o.status.success(), "{name} was accepted");
        assert!(stderr(&o).contains(&wants), "{name}: {}", stderr(&o));
    }
    let copy = dir.join("copy.toml");
    std::fs::write(&copy, include_str!("../configs/envs/train.toml")).unwrap();
    lalb_ok(&["sim", "--env", copy.to_str().unwrap(), "--steps", "2"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_config_file_is_applied_and_a_bad_value_named() {
    let dir = std::env::temp_dir().join(format!("lalb-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let slow = dir.join("slow.toml");
    std::fs::write(&slow, "[physics]\ndt_s = 0.020833334\nsubsteps = 4\n").unwrap();
    let v = lalb_json(&[
        "sim",
        "--config",
        slow.to_str().unwrap(),
        "--steps",
        "3",
        "--json",
    ]);
    assert!(
        (v["env_step_s"].as_f64().unwrap() - 4.0 / 48.0).abs() < 1e-6,
        "{v}"
    );
    // A run config where a simulator config belongs: said so.
    let run_config = dir.join("run.toml");
    std::fs::write(&run_config, "[sim]\nmax_env_steps = 30\n").unwrap();
    let o = lalb(&["sim", "--config", run_config.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("unknown field `sim`")
            && stderr(&o).contains("this is a run config; a simulator config (configs/sim.toml)"),
        "{}",
        stderr(&o)
    );
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[robot]\ntravel_m = 0\n").unwrap();
    let o = lalb(&["sim", "--config", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("robot.travel_m = 0"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_sim_reports_env_steps_per_second() {
    let v = lalb_json(&["bench", "sim", "--steps", "300", "--json"]);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0, "{v}");
    let interval = |v: &serde_json::Value| v["env_step_s"].as_f64().unwrap();
    assert!((interval(&v) - 1.0 / 6.0).abs() < 1e-6, "{v}");
    // The speed anchors' interval, from its config file.
    let reference = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bench-reference.toml");
    let v = lalb_json(&[
        "bench", "sim", "--steps", "300", "--json", "--config", reference,
    ]);
    assert!((interval(&v) - 1.0 / 24.0).abs() < 1e-6, "{v}");
}

#[test]
fn bench_replay_reports_ingest_sampling_memory_and_snapshots() {
    let v = lalb_json(&[
        "bench",
        "replay",
        "--capacity",
        "30000",
        "--episodes",
        "3",
        "--json",
    ]);
    for field in [
        "ingest_ms_sampled",
        "ingest_ms_indexed",
        "sample_256_us",
        "sample_256_us_indexed",
        "bytes_per_transition",
        "snapshot_write_ms",
    ] {
        assert!(v[field].as_f64().unwrap() > 0.0, "{field}: {v}");
    }
    assert_eq!((&v["capacity"], &v["threads"]), (&30000.into(), &1.into()));
    // Six settings: two look-back modes at k_h 30, 50 and 200; indexed finds more neighbours.
    let ingest = v["ingest"].as_array().unwrap();
    assert_eq!(ingest.len(), 6);
    let hits = |mode: &str| {
        ingest.iter().find(|f| f["look_back"] == mode).unwrap()["look_back_per_step"]
            .as_f64()
            .unwrap()
    };
    assert!(hits("indexed") > hits("sampled"), "{v}");
    assert!(
        v["bytes_per_transition"].as_f64().unwrap()
            < v["bytes_per_transition_naive"].as_f64().unwrap()
    );
}

#[test]
fn bench_learner_reports_updates_per_second_and_inference() {
    // One optimiser step per setting on burn's flex backend, and `extra` flags.
    let bench = |extra: &[&str]| {
        let base = [
            "bench",
            "learner",
            "--updates",
            "1",
            "--backend",
            "flex",
            "--json",
        ];
        lalb_json(&[&base[..], extra].concat())
    };
    let v = bench(&[]);
    for field in [
        "sac_updates_per_s",
        "td3_updates_per_s",
        "infer_batch1_us",
        "checkpoint_write_ms",
        "checkpoint_mib",
        "checkpoint_load_ms",
    ] {
        assert!(v[field].as_f64().unwrap() > 0.0, "{field}: {v}");
    }
    // Each algorithm at 1 and 2 threads; the headline figures at the default, 2.
    assert_eq!(v["updates"].as_array().unwrap().len(), 4, "{v}");
    assert_eq!(v["threads"], 2, "{v}");
    // One setting only: the other algorithm's headline is null, not a made-up 0.
    let v = bench(&["--threads", "2", "--algorithm", "sac"]);
    let updates = v["updates"].as_array().unwrap();
    assert_eq!(updates.len(), 1, "{v}");
    assert_eq!(
        (&updates[0]["algorithm"], &updates[0]["threads"]),
        (&"sac".into(), &2.into())
    );
    assert!(v["sac_updates_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["td3_updates_per_s"].is_null(), "{v}");
    for (flags, named) in [
        (&["--backend", "tpu"][..], "--backend tpu"),
        (&["--threads", "0"][..], "--threads 0"),
        (&["--algorithm", "ppo"][..], "--algorithm ppo"),
    ] {
        let o = lalb(&[&["bench", "learner"][..], flags].concat());
        assert!(!o.status.success(), "{flags:?}");
        assert!(stderr(&o).contains(named), "{}", stderr(&o));
    }
}

#[test]
fn train_sync_is_deterministic_for_a_seed_and_refuses_bad_configs() {
    let dir = temp_dir("cli-train");
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[train]\nseed = 3\n[sim]\nmax_env_steps = 40\n[replay]\ncapacity = 20000\n\
         warmup_episodes = 1\nseed = 3\n[learner]\nhidden = [16, 16]\nbatch_size = 16\nseed = 3\n",
    )
    .unwrap();
    // The same settings with no seeds: the defaults, or --seed.
    let unseeded = dir.join("unseeded.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    let text: String = text
        .lines()
        .filter(|l| !l.starts_with("seed"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&unseeded, text).unwrap();
    let run = |name: &str, config: &std::path::Path, extra: &[&str]| {
        let out = dir.join(name);
        train_sync(config, 3, &out, extra);
        let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        (csv, seeded_rows(&out))
    };
    let ((a, rows_a), (_, rows_b)) = (run("a", &config, &[]), run("b", &config, &[]));
    assert_eq!(rows_a, rows_b, "two runs of one seed differ");
    // --seed sets the actors', the learner's and the replay server's seeds at once.
    let (_, rows_c) = run("c", &unseeded, &["--seed", "3"]);
    assert_eq!(
        rows_a, rows_c,
        "--seed 3 differs from the three seeds set to 3"
    );
    let (_, rows_d) = run("d", &unseeded, &[]);
    assert_ne!(rows_a, rows_d, "the seed changed nothing");
    let resolved = std::fs::read_to_string(dir.join("c").join("config.toml")).unwrap();
    assert_eq!(resolved.matches("seed = 3").count(), 3, "{resolved}");
    let o = lalb(&[
        "train",
        "--resume",
        dir.join("c").to_str().unwrap(),
        "--seed",
        "4",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--seed"), "{}", stderr(&o));
    let rows: Vec<&str> = a.lines().collect();
    assert_eq!(rows.len(), 4, "{a}");
    assert!(rows[0].starts_with("episode,actor,env_steps,return"), "{a}");
    // Optimiser steps start after the warm-up episode.
    assert!(
        rows[3].split(',').nth(7).unwrap().parse::<u64>().unwrap() > 0,
        "{a}"
    );

    // A misspelt key, settings --sync would ignore, and a budget of nothing: refused before
    // --out is made.
    let never = dir.join("never");
    for (text, episodes, wants) in [
        ("[learner]\nbatch_sise = 16\n", "1", "batch_sise"),
        ("", "0", "--episodes 0 (train.episodes): nothing to run"),
        (
            "[replay.rate_limiter]\nmin_env_steps = 18446744073709551615\n",
            "1",
            "replay.rate_limiter.min_env_steps = 18446744073709551615: must be at most 10000000000",
        ),
        (
            "[replay]\nwarmup_episodes = 18446744073709551615\n",
            "1",
            "replay.warmup_episodes = 18446744073709551615: must be at most 10000000000",
        ),
        (
            "[sim]\nmax_env_steps = 10001\n",
            "1",
            "sim.max_env_steps = 10001: at most 10000",
        ),
        (
            "[learner]\nlr = 1e30\n",
            "1",
            "learner.lr = 1000000000000000000000000000000: must be a learning rate in (0, 1]",
        ),
    ] {
        std::fs::write(&config, text).unwrap();
        let o = lalb(&[
            "train",
            "--sync",
            "--config",
            config.to_str().unwrap(),
            "--episodes",
            episodes,
            "--out",
            never.to_str().unwrap(),
        ]);
        assert!(!o.status.success(), "{text} succeeded");
        assert!(stderr(&o).contains(wants), "{text}: {}", stderr(&o));
        assert!(!never.exists(), "{text} made {}", never.display());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn targets_are_generated_usable_and_bad_lines_are_named() {
    let dir = temp_dir("cli-targets");
    for (name, env) in [("train.csv", "train"), ("planks.json", "planks")] {
        let file = dir.join(name);
        let f = file.to_str().unwrap();
        lalb_ok(&[
            "targets", "generate", "--env", env, "--count", "200", "--seed", "4", "-o", f,
        ]);
        let o = lalb_ok(&["targets", "check", f, "--env", env]);
        assert!(String::from_utf8_lossy(&o.stdout).contains("200 targets"));
    }
    let csv = std::fs::read_to_string(dir.join("train.csv")).unwrap();
    assert!(csv.starts_with("x,y\n"));
    assert_eq!(csv.lines().count(), 201);
    // The same command again rewrites the same set; another draw is refused and the file kept.
    let f = dir.join("train.csv");
    let again = |seed: &str| {
        lalb(&[
            "targets",
            "generate",
            "--env",
            "train",
            "--count",
            "200",
            "--seed",
            seed,
            "-o",
            f.to_str().unwrap(),
        ])
    };
    assert!(again("4").status.success());
    let o = again("5");
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("holds something else"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&f).unwrap(), csv);

    // A target given twice is said (it counts twice in a success rate), not refused.
    let twice = dir.join("twice.csv");
    std::fs::write(&twice, "x,y\n0.5,-0.5\n0.6,-0.6\n0.5,-0.5\n").unwrap();
    let o = lalb_ok(&[
        "targets",
        "check",
        twice.to_str().unwrap(),
        "--env",
        "train",
    ]);
    assert!(
        stderr(&o).contains("note: target 3 (0.5, -0.5) repeats target 1")
            && String::from_utf8_lossy(&o.stdout)
                .contains("3 targets, all usable in train (1 repeated)"),
        "{}",
        stderr(&o)
    );
    // Each bad line: its number and reason. Line 3 is outside the arena, 4 is not a number,
    // 5 misses a column; line 6 is checked against the obstacles too.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n0.5,-0.5\n40,1\nabc,1\n1.0\n-1.0,2.0\n").unwrap();
    let o = lalb(&["targets", "check", bad.to_str().unwrap(), "--env", "train"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    for (line, reason) in [
        ("line 3", "outside the arena"),
        ("line 4", "\"abc\" is not a number"),
        ("line 5", "missing column y"),
    ] {
        assert!(
            err.lines().any(|l| l.contains(line) && l.contains(reason)),
            "{line}: {reason}\n{err}"
        );
    }
    assert!(!err.contains("line 2:"), "{err}");
    assert!(err.contains("bad target(s)"), "{err}");
    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "x,y\n").unwrap();
    let o = lalb(&[
        "targets",
        "check",
        empty.to_str().unwrap(),
        "--env",
        "train",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no targets"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("bad target"), "{}", stderr(&o));
    let o = lalb(&["targets", "check", "/nonexistent/t.csv", "--env", "train"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/t.csv"), "{}", stderr(&o));
    // JSON: an element with a key besides x and y is refused, as a third CSV column is.
    let json = dir.join("extra.json");
    std::fs::write(
        &json,
        r#"[{"x": 0.5, "y": -0.5}, {"x": 0.5, "y": -0.6, "z": 1}]"#,
    )
    .unwrap();
    let o = lalb(&["targets", "check", json.to_str().unwrap(), "--env", "train"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("element 2: unknown key \"z\""),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn train_sync_takes_every_training_option_and_an_env_step_budget() {
    let dir = temp_dir("cli-train-sync-options");
    let config = dir.join("options.toml");
    std::fs::write(
        &config,
        "[train]\nseed = 5\ndemonstration_share = 0.5\ndemonstrator = \"planned\"\n\
         random_goal_share = 1.0\ndemonstration_takeover_steps = 5\n\
         failed_goal_episodes = 0.5\ncollision_takeover_steps = 3\nrandom_action_share = 0.2\n\
         [sim]\nmax_env_steps = 30\n[replay]\ncapacity = 20000\nwarmup_episodes = 1\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 16\nbc_weight = 1.0\n",
    )
    .unwrap();
    let rows = |run: &std::path::Path| seeded_rows(run).split_off(1);
    let (a, b) = (dir.join("a"), dir.join("b"));
    train_sync(&config, 8, &a, &[]);
    train_sync(&config, 8, &b, &[]);
    let rows_a = rows(&a);
    assert_eq!(rows_a, rows(&b), "two runs of one seed differ");
    assert_eq!(rows_a.len(), 8);
    // The demonstrator drove some episodes (the last column) and the policy the others.
    let demonstrations = rows_a.iter().filter(|r| r.last().unwrap() == "1").count();
    assert!(
        (1..8).contains(&demonstrations),
        "{demonstrations} of 8 demonstrations"
    );

    // A budget of env steps ends the run inside an episode, which is dropped.
    let budgeted = dir.join("budgeted");
    train_sync(&config, 1000, &budgeted, &["--env-steps", "100"]);
    let rows_b = rows(&budgeted);
    let lengths: u64 = rows_b.iter().map(|r| r[4].parse::<u64>().unwrap()).sum();
    let last_env_steps: u64 = rows_b.last().unwrap()[2].parse().unwrap();
    assert_eq!(lengths, last_env_steps, "{rows_b:?}");
    assert!(
        (71..=100).contains(&last_env_steps),
        "{last_env_steps} env steps recorded for a budget of 100"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The rows of a run's metrics.csv, header first, each without the wall-clock seconds: every
/// column a seed determines.
fn seeded_rows(run: &std::path::Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let wall = header.iter().position(|&c| c == "wall_s").unwrap();
    csv.lines()
        .map(|l| {
            let mut cols: Vec<String> = l.split(',').map(str::to_owned).collect();
            cols.remove(wall);
            cols
        })
        .collect()
}

/// A run of `episodes` in one process (`lalb train --sync`) with `config` and the `extra`
/// arguments, written to `run`.
fn train_sync(config: &std::path::Path, episodes: u32, run: &std::path::Path, extra: &[&str]) {
    let episodes = episodes.to_string();
    let mut args = vec![
        "train",
        "--sync",
        "--config",
        config.to_str().unwrap(),
        "--episodes",
        &episodes,
        "--out",
        run.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    lalb_ok(&args);
}

/// A small config (`DIR/small.toml`: 30-step episodes, 16-wide networks) and a run of two
/// episodes trained with it (`DIR/run`).
fn small_run(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[sim]\nmax_env_steps = 30\n[replay]\nwarmup_episodes = 1\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 16\n",
    )
    .unwrap();
    let run = dir.join("run");
    train_sync(&config, 2, &run, &[]);
    (config, run)
}

#[test]
fn eval_reports_the_table_row_for_every_target_and_refuses_bad_input() {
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

    // A learner that keeps an average of the actor's weights: its checkpoint runs the average,
    // or with --online-actor the actor; a checkpoint without one refuses --online-actor.
    let averaging = dir.join("averaging.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&averaging, format!("{text}policy_average = 0.01\n")).unwrap();
    let averaged_run = dir.join("averaged-run");
    train_sync(&averaging, 2, &averaged_run, &[]);
    let (averaged, set) = (averaged_run.to_str().unwrap(), targets.to_str().unwrap());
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
    // Critics of another discount rate other returns: such a pair is refused, naming both.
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
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn plot_curve_draws_several_runs_and_names_a_bad_csv() {
    let dir = temp_dir("cli-plot");
    let header = "episode,actor,env_steps,return,length,outcome,policy_version,opt_steps,replay_transitions,wall_s\n";
    for (name, slope) in [("a.csv", 1.0), ("b.csv", -2.0)] {
        let mut csv = header.to_string();
        for e in 0..150 {
            csv += &format!(
                "{e},0,{},{},500,truncated,0,0,0,0.0\n",
                500 * (e + 1),
                slope * e as f64
            );
        }
        std::fs::write(dir.join(name), csv).unwrap();
    }
    let (a, b) = (dir.join("a.csv"), dir.join("b.csv"));
    for out in ["curve.svg", "curve.png"] {
        let out = dir.join(out);
        lalb_ok(&[
            "plot",
            "curve",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]);
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
    }
    let svg = std::fs::read_to_string(dir.join("curve.svg")).unwrap();
    // A title, labelled axes, and a legend naming each run beside its line's colour.
    for words in [
        "Learning curve",
        "mean return",
        "policy episode",
        "\na.csv\n",
        "\nb.csv\n",
    ] {
        assert!(svg.contains(words), "{words:?} missing");
    }
    assert_eq!(
        svg.matches("stroke-width=\"2\" points=").count(),
        2,
        "one curve per run"
    );
    std::fs::write(&b, format!("{header}0,0,500,abc,500,truncated,0,0,0,0.0\n")).unwrap();
    let o = lalb(&[
        "plot",
        "curve",
        b.to_str().unwrap(),
        "-o",
        dir.join("x.png").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("line 2") && stderr(&o).contains("abc"),
        "{}",
        stderr(&o)
    );
    // A return that is not finite is named; one huge return still draws (its flat curve once
    // looped for ever over ticks its rounding could not tell apart).
    let svg_out = dir.join("x.svg");
    for (value, ok) in [("inf", false), ("1e20", true)] {
        std::fs::write(
            &b,
            format!(
                "{header}0,0,500,{value},500,truncated,0,0,0,0.0
"
            ),
        )
        .unwrap();
        let o = lalb(&[
            "plot",
            "curve",
            b.to_str().unwrap(),
            "-o",
            svg_out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.success(), ok, "{value}: {}", stderr(&o));
        if !ok {
            assert!(
                stderr(&o).contains("line 2") && stderr(&o).contains("not a finite number"),
                "{}",
                stderr(&o)
            );
        }
    }
    // A last row cut short by a killed run is left out, said so; returns near f64::MAX draw
    // a curve of finite points.
    let row = |e: u32, value: &str| format!("{e},0,500,{value},500,truncated,0,0,0,0.0\n");
    let cut = format!("{header}{}{}2,0,60,-1\n", row(0, "-5"), row(1, "-7"));
    std::fs::write(&b, cut).unwrap();
    let plot = || {
        lalb(&[
            "plot",
            "curve",
            b.to_str().unwrap(),
            "-o",
            svg_out.to_str().unwrap(),
        ])
    };
    let o = plot();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("line 4: fewer columns than its header (a row cut short), left out"),
        "{}",
        stderr(&o)
    );
    let huge = format!(
        "{header}{}{}{}",
        row(0, "1.7e308"),
        row(1, "1.7e308"),
        row(2, "5")
    );
    std::fs::write(&b, huge).unwrap();
    let o = plot();
    assert!(o.status.success(), "{}", stderr(&o));
    let svg = std::fs::read_to_string(&svg_out).unwrap();
    assert!(!svg.contains("NaN") && !svg.contains("inf"), "{svg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_ablation_runs_reports_skips_what_is_done_and_extends_its_budget() {
    let dir = temp_dir("experiment");
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[sim]\nmax_env_steps = 30\n\
         [replay]\nwarmup_episodes = 2\ncapacity = 20000\n\
         [replay.rate_limiter]\nlead_episodes = 2.5\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 16\nthreads = 1\n",
    )
    .unwrap();
    let out = dir.join("ablation");
    let run_with = |budget: &str, jobs: &str, extra: &[&str]| {
        let args = [
            "experiment",
            "ablation",
            "--out",
            out.to_str().unwrap(),
            "--env-steps",
            budget,
            "--config",
            config.to_str().unwrap(),
            "--eval-max-steps",
            "5",
            "--jobs",
            jobs,
        ];
        lalb_ok(&[&args[..], extra].concat())
    };
    let run = |budget: &str, jobs: &str| run_with(budget, jobs, &[]);
    // Two runs at a time: each one's output goes to its log, the command says where.
    let o = run("150", "2");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for name in ["sac-her", "sac-lalb", "td3-her", "td3-lalb"] {
        let log = out.join(format!("{name}-seed0.log"));
        assert!(
            stderr(&o).contains(&format!("(output in {})", log.display())),
            "{}",
            stderr(&o)
        );
        let log = std::fs::read_to_string(&log).unwrap();
        assert!(
            log.contains("lalb train:") && log.contains("success"),
            "{name}: {log}"
        );
        // Each run's actor threads are its half of the cores less the learner's one thread.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let config =
            std::fs::read_to_string(out.join(format!("{name}-seed0/config.toml"))).unwrap();
        let actors = format!("\nactors = {}\n", (cores / 2).saturating_sub(1).max(1));
        assert!(
            config.contains(&actors),
            "{name}: no {actors:?} in {config}"
        );
    }
    for (variant, paper) in [
        ("SAC+HER", "86.1 %"),
        ("SAC+LALB-HER", "94.2 %"),
        ("TD3+HER", "84.9 %"),
        ("TD3+LALB-HER", "92.7 %"),
    ] {
        let row = report
            .lines()
            .find(|l| l.starts_with(&format!("| {variant} |")))
            .unwrap_or_else(|| panic!("no {variant} row:\n{report}"));
        assert!(row.contains(paper), "{row}");
    }
    let budget_of = |name: &str| {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(name).join("report.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(r["stopped_by"], "budget", "{r}");
        r["env_steps"].as_u64().unwrap()
    };
    assert!(budget_of("sac-lalb-seed0") >= 120);
    // Look-back relabels are counted, and only LALB-HER makes them.
    let look_back_of = |name: &str| {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(name).join("report.json")).unwrap(),
        )
        .unwrap();
        (
            r["stored_look_back"].as_u64().unwrap(),
            r["look_back_per_env_step"].as_f64().unwrap(),
        )
    };
    let (stored, per_step) = look_back_of("sac-lalb-seed0");
    assert!(stored > 0 && per_step > 0.0, "{stored} {per_step}");
    assert_eq!(look_back_of("td3-her-seed0"), (0, 0.0));
    // `lalb buffer` reads the run's replay snapshot: its kinds are the counts the run reported.
    for name in ["sac-lalb-seed0", "td3-her-seed0"] {
        let run_dir = out.join(name);
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("report.json")).unwrap())
                .unwrap();
        let s = lalb_json(&["buffer", run_dir.to_str().unwrap(), "--json"]);
        assert_eq!(s["transitions"], r["replay_transitions"], "{s}");
        let kinds = s["kinds"].as_array().unwrap();
        for (kind, field) in [
            ("original", "stored_original"),
            ("look_ahead", "stored_look_ahead"),
            ("look_back", "stored_look_back"),
        ] {
            let k = kinds.iter().find(|k| k["kind"] == kind).unwrap();
            assert_eq!(k["transitions"], r[field], "{name} {kind}: {s}");
        }
        let original = kinds.iter().find(|k| k["kind"] == "original").unwrap();
        assert_eq!(original["own_goal"], 1.0, "{s}");
        let table =
            String::from_utf8(lalb_ok(&["buffer", run_dir.to_str().unwrap()]).stdout).unwrap();
        assert!(table.contains("| look_back |"), "{table}");
    }
    // Not a run directory, or one without a snapshot: named.
    let missing = dir.join("no-such-run");
    let o = lalb(&["buffer", missing.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no-such-run"), "{}", stderr(&o));
    let bare = dir.join("bare-run");
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::copy(
        out.join("sac-her-seed0").join("config.toml"),
        bare.join("config.toml"),
    )
    .unwrap();
    let o = lalb(&["buffer", bare.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("bare-run") && stderr(&o).contains("replay.snapshot"),
        "{}",
        stderr(&o)
    );
    // A file that is not a snapshot is refused, naming it, and left as it was.
    std::fs::write(bare.join("replay.snapshot"), b"not a snapshot").unwrap();
    let o = lalb(&["buffer", bare.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("replay.snapshot"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(bare.join("replay.snapshot")).unwrap(),
        b"not a snapshot"
    );
    assert!(
        report.contains("look-back relabels per env step"),
        "{report}"
    );
    for name in ["SAC", "TD3"] {
        assert!(
            report.contains(&format!("## LALB-HER against HER, {name}"))
                && report.contains(&format!("{name}+LALB-HER − {name}+HER, points")),
            "{report}"
        );
    }
    // `lalb compare` on the ablation's runs: its rates are the evaluations', its per-target
    // counts the CSVs'.
    let reached = |run: &str| -> Vec<bool> {
        std::fs::read_to_string(out.join(run).join("eval/eval.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(3) == Some("reached"))
            .collect()
    };
    let rate = |run: &str| {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(run).join("eval/eval.json")).unwrap(),
        )
        .unwrap();
        r["success_rate"].as_f64().unwrap()
    };
    let each = |names: &[&str]| {
        names
            .iter()
            .map(|n| out.join(n).to_str().unwrap().to_owned())
            .collect::<Vec<_>>()
    };
    let runs = |names: &[&str]| each(names).join(",");
    let (baseline, candidate) = (
        ["sac-her-seed0", "td3-her-seed0"],
        ["sac-lalb-seed0", "td3-lalb-seed0"],
    );
    let c = lalb_json(&[
        "compare",
        "--baseline",
        &runs(&baseline),
        "--candidate",
        &runs(&candidate),
        "--names",
        "HER,LALB-HER",
        "--json",
    ]);
    assert_eq!(c["names"], serde_json::json!(["HER", "LALB-HER"]), "{c}");
    // The runs given space-separated, as `RUN-s{1..8}` expands in a shell: the same.
    let mut spaced = vec!["compare".to_owned(), "--baseline".to_owned()];
    spaced.extend(each(&baseline));
    spaced.push("--candidate".to_owned());
    spaced.extend(each(&candidate));
    spaced.extend(["--names", "HER,LALB-HER", "--json"].map(str::to_owned));
    let spaced: Vec<&str> = spaced.iter().map(String::as_str).collect();
    assert_eq!(lalb_json(&spaced), c);
    for (i, (b, k)) in baseline.iter().zip(candidate).enumerate() {
        assert_eq!(c["baseline"][i]["success_rate"], rate(b), "{c}");
        assert_eq!(c["candidate"][i]["success_rate"], rate(k), "{c}");
        let (rb, rk) = (reached(b), reached(k));
        let only = |x: &[bool], y: &[bool]| x.iter().zip(y).filter(|&(&p, &q)| p && !q).count();
        assert_eq!(
            c["pairs"][i]["reached_only_by_candidate"],
            only(&rk, &rb),
            "{c}"
        );
        assert_eq!(
            c["pairs"][i]["reached_only_by_baseline"],
            only(&rb, &rk),
            "{c}"
        );
    }
    // Their training success over a window of env steps: each run's policy episodes that
    // ended in it, from its metrics.csv.
    let window_of = |run: &str, steps: std::ops::Range<u64>| {
        let csv = std::fs::read_to_string(out.join(run).join("metrics.csv")).unwrap();
        let rows: Vec<Vec<String>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_owned).collect())
            .filter(|f: &Vec<String>| f[10] == "0" && steps.contains(&f[2].parse::<u64>().unwrap()))
            .collect();
        let reached = rows.iter().filter(|f| f[5] == "reached").count();
        (rows.len(), reached)
    };
    let window = |run: &str| window_of(run, 0..100);
    // The report has the same over the budget's second half, for each algorithm.
    assert_eq!(
        report
            .matches("### Training episodes reaching their goal, 75–150 env steps")
            .count(),
        2,
        "{report}"
    );
    for (her, lalb) in baseline.iter().zip(candidate) {
        let cell = |run: &str| {
            let (episodes, reached) = window_of(run, 75..150);
            format!(
                "{:.1} % ({episodes})",
                100.0 * reached as f64 / episodes as f64
            )
        };
        let row = format!("| 1 | {} | {} |", cell(her), cell(lalb));
        assert!(report.contains(&row), "no {row:?} in\n{report}");
    }
    let (all_baseline, all_candidate) = (runs(&baseline), runs(&candidate));
    let windowed = |window: &'static str| {
        let pairs = ["--baseline", &all_baseline, "--candidate", &all_candidate];
        [&["compare"][..], &pairs, &["--training-window", window]].concat()
    };
    let t = lalb_json(&[&windowed("0..100")[..], &["--json"]].concat());
    for (i, (b, k)) in baseline.iter().zip(candidate).enumerate() {
        for (side, run) in [("baseline", b), ("candidate", &k)] {
            let row = &t["training"][side][i];
            assert_eq!(
                (&row["episodes"], &row["reached"]),
                (&window(run).0.into(), &window(run).1.into()),
                "{run}: {t}"
            );
        }
    }
    let table = String::from_utf8(lalb_ok(&windowed("0..100")).stdout).unwrap();
    assert!(
        table.contains("## Training episodes reaching their goal, 0–100 env steps"),
        "{table}"
    );
    assert!(c.get("training").is_none(), "{c}");
    let o = lalb(&windowed("5000..6000"));
    assert!(
        !o.status.success() && stderr(&o).contains("short of the window's end 6000"),
        "{}",
        stderr(&o)
    );
    let mean = |names: &[&str]| names.iter().map(|n| rate(n)).sum::<f64>() / 2.0;
    let difference = c["mean_difference"].as_f64().unwrap();
    assert!(
        (difference - (mean(&candidate) - mean(&baseline))).abs() < 1e-12,
        "{c}"
    );
    let table = String::from_utf8(
        lalb_ok(&[
            "compare",
            "--baseline",
            &runs(&baseline[..1]),
            "--candidate",
            &runs(&candidate[..1]),
        ])
        .stdout,
    )
    .unwrap();
    assert!(
        table.contains("| 1 |") && table.contains("No t test: it needs at least two runs"),
        "{table}"
    );
    // Evaluations with known outcomes (the real files, outcomes rewritten): targets first..=last
    // reached, every other truncated. SciPy gives the statistics: `ttest_ind([.2, .4], [.1, .2],
    // equal_var=False)` t 1.3416407864998738, df 1.4705882352941175, p 0.3498855927709403;
    // `ttest_rel([.2, .4], [.1, .2])` t 3, p 0.20483276469913342.
    let source = out.join("sac-her-seed0/eval");
    let forge = |name: &str, reached: std::ops::RangeInclusive<usize>| {
        let d = dir.join("forged").join(name).join("eval");
        std::fs::create_dir_all(&d).unwrap();
        let csv = std::fs::read_to_string(source.join("eval.csv")).unwrap();
        let mut lines = vec![csv.lines().next().unwrap().to_owned()];
        for (i, line) in csv.lines().skip(1).enumerate() {
            let mut cols: Vec<&str> = line.split(',').collect();
            cols[3] = if reached.contains(&(i + 1)) {
                "reached"
            } else {
                "truncated"
            };
            lines.push(cols.join(","));
        }
        std::fs::write(d.join("eval.csv"), lines.join("\n") + "\n").unwrap();
        let mut r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(source.join("eval.json")).unwrap())
                .unwrap();
        let count = reached.count();
        r["reached"] = count.into();
        r["success_rate"] = (count as f64 / 100.0).into();
        std::fs::write(d.join("eval.json"), r.to_string()).unwrap();
        d.parent().unwrap().to_str().unwrap().to_owned()
    };
    let (b1, b2, c1, c2) = (
        forge("b1", 1..=10),
        forge("b2", 1..=20),
        forge("c1", 6..=25),
        forge("c2", 1..=40),
    );
    let c = lalb_json(&[
        "compare",
        "--baseline",
        &format!("{b1},{b2}"),
        "--candidate",
        &format!("{c1},{c2}"),
        "--json",
    ]);
    let close = |v: &serde_json::Value, x: f64| (v.as_f64().unwrap() - x).abs() < 1e-9;
    assert!(close(&c["welch"]["t"], 1.341_640_786_499_873_8), "{c}");
    assert!(close(&c["welch"]["df"], 1.470_588_235_294_117_5), "{c}");
    assert!(close(&c["welch"]["p"], 0.349_885_592_770_940_3), "{c}");
    assert!(
        close(&c["paired"]["t"], 3.0) && close(&c["paired"]["p"], 0.204_832_764_699_133_42),
        "{c}"
    );
    assert_eq!(c["pairs"][0]["reached_only_by_candidate"], 15, "{c}");
    assert_eq!(c["pairs"][0]["reached_only_by_baseline"], 5, "{c}");
    assert_eq!(c["pairs"][1]["reached_only_by_candidate"], 20, "{c}");
    assert_eq!(c["pairs"][1]["reached_only_by_baseline"], 0, "{c}");
    assert_eq!(
        (&c["candidate_ahead"], &c["baseline_ahead"]),
        (&2.into(), &0.into()),
        "{c}"
    );
    // 2 (1.96 + 0.84)² σ² / δ² with σ² = (0.005 + 0.02) / 2 and δ = 0.15: 8.7, so 9.
    assert_eq!(c["runs_for_significance"], 9, "{c}");
    let table = String::from_utf8(
        lalb_ok(&[
            "compare",
            "--baseline",
            &format!("{b1},{b2}"),
            "--candidate",
            &format!("{c1},{c2}"),
            "--names",
            "HER,LALB-HER",
        ])
        .stdout,
    )
    .unwrap();
    for line in [
        "| 1 | 10.0 %",
        "| +10.0 | 15 / 5 |",
        "LALB-HER 30.0 % ± 14.1 (2 runs) against HER 15.0 % ± 7.1 (2 runs) on 100 targets",
        "LALB-HER ahead in 2 of 2 pairs, HER in 0.",
        "reaches 35 targets that HER misses and misses 5 that HER reaches.",
        "Welch's t = 1.34 (1.5 degrees of freedom), two-sided p = 0.350: not significant",
        "Paired by seed, t = 3.00 (1 degrees of freedom), two-sided p = 0.205",
        "About 9 runs a variant",
    ] {
        assert!(table.contains(line), "no {line:?} in\n{table}");
    }
    // Refused, each naming what is wrong: a forged evaluation whose JSON does not match its
    // CSV, one that timed out half-answered, a directory without an evaluation, not two names,
    // another target set.
    let refused = |args: &[&str], wants: &[&str]| {
        let o = lalb(&[&["compare"], args].concat());
        assert!(!o.status.success(), "{args:?} succeeded");
        for w in wants {
            assert!(
                stderr(&o).contains(w),
                "{args:?}: no {w:?} in {}",
                stderr(&o)
            );
        }
    };
    let d = dir.join("forged/b1/eval");
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("eval.json")).unwrap()).unwrap();
    r["reached"] = 11.into();
    std::fs::write(d.join("eval.json"), r.to_string()).unwrap();
    let one_pair = ["--baseline", &b1, "--candidate", &c1];
    refused(
        &one_pair,
        &["b1/eval/eval.csv (100 targets, 10 reached) disagrees"],
    );
    r["reached"] = 10.into();
    r["complete"] = false.into();
    r["answered"] = 60.into();
    std::fs::write(d.join("eval.json"), r.to_string()).unwrap();
    refused(
        &one_pair,
        &["an incomplete evaluation (60 of 100 targets answered)"],
    );
    let (baseline, candidate) = (runs(&baseline), runs(&candidate));
    let missing = missing.to_str().unwrap();
    refused(
        &["--baseline", missing, "--candidate", &candidate],
        &["no-such-run", "no evaluation"],
    );
    refused(
        &[
            "--baseline",
            &baseline,
            "--candidate",
            &candidate,
            "--names",
            "HER",
        ],
        &["--names HER"],
    );
    refused(
        &[
            "--baseline",
            &baseline,
            "--candidate",
            &candidate,
            "--names",
            "HER,LALB|HER",
        ],
        &["\"LALB|HER\" cannot head a column"],
    );
    // The same set under another step limit is another measure.
    let limit = dir.join("other-limit");
    std::fs::create_dir_all(&limit).unwrap();
    std::fs::copy(source.join("eval.csv"), limit.join("eval.csv")).unwrap();
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(source.join("eval.json")).unwrap()).unwrap();
    r["max_steps_limit"] = 6.into();
    std::fs::write(limit.join("eval.json"), r.to_string()).unwrap();
    refused(
        &[
            "--baseline",
            limit.to_str().unwrap(),
            "--candidate",
            &candidate,
        ],
        &[
            "ran episodes of at most 5 env steps",
            "other-limit of at most 6",
        ],
    );
    // The first target moved: another set.
    let other = dir.join("other-set");
    std::fs::create_dir_all(&other).unwrap();
    let csv = std::fs::read_to_string(source.join("eval.csv")).unwrap();
    let mut rows: Vec<String> = csv.lines().map(str::to_owned).collect();
    let mut first: Vec<&str> = rows[1].split(',').collect();
    let moved = format!("{}1", first[1]);
    first[1] = &moved;
    rows[1] = first.join(",");
    std::fs::write(other.join("eval.csv"), rows.join("\n") + "\n").unwrap();
    std::fs::copy(source.join("eval.json"), other.join("eval.json")).unwrap();
    refused(
        &[
            "--baseline",
            other.to_str().unwrap(),
            "--candidate",
            &candidate,
        ],
        &["different target sets", "target 1 differs"],
    );
    // The same set in another layout of the same name (env_digest), a success rate its CSV
    // does not bear out, and a run given twice as two seeds.
    let forged_json = |name: &str, key: &str, value: serde_json::Value| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::copy(source.join("eval.csv"), d.join("eval.csv")).unwrap();
        let mut r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(source.join("eval.json")).unwrap())
                .unwrap();
        assert!(r[key] != value, "{key} is {value} already");
        r[key] = value;
        std::fs::write(d.join("eval.json"), r.to_string()).unwrap();
        d.to_str().unwrap().to_owned()
    };
    let moved_stone = forged_json("other-layout", "env_digest", "0123456789abcdef".into());
    refused(
        &["--baseline", &moved_stone, "--candidate", &candidate],
        &["different layouts, both called `train`"],
    );
    let inflated = forged_json("inflated", "success_rate", 0.9.into());
    refused(
        &["--baseline", &inflated, "--candidate", &candidate],
        &["disagrees", "success_rate 0.9"],
    );
    // Runs of other simulator settings (a reward ablation) are compared, with a note.
    let moon = forged_json("other-settings", "sim_digest", "0123456789abcdef".into());
    let o = lalb(&["compare", "--baseline", &moon, "--candidate", &candidate]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("ran under 2 different settings")
            && stderr(&o).contains("simulator settings 0123456789abcdef"),
        "{}",
        stderr(&o)
    );
    let twice = format!("{candidate},{candidate}");
    refused(
        &["--baseline", &baseline, "--candidate", &twice],
        &["candidate: ", "is given twice"],
    );
    // Again with the same budget: every run is done and skipped.
    let o = run("150", "1");
    assert_eq!(
        stderr(&o).matches("done, skipped").count(),
        4,
        "{}",
        stderr(&o)
    );
    // SAC's variants alone: their runs skipped, the report of them only, TD3's runs left.
    let o = run_with("150", "1", &["--variants", "sac-lalb,sac-her"]);
    assert_eq!(
        stderr(&o).matches("done, skipped").count(),
        2,
        "{}",
        stderr(&o)
    );
    let sac_only = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        sac_only.contains("| SAC+HER |")
            && sac_only.contains("| SAC+LALB-HER |")
            && sac_only.contains("## LALB-HER against HER, SAC")
            && sac_only.contains("Only the variants sac-her, sac-lalb (--variants)")
            && !sac_only.contains("| TD3"),
        "{sac_only}"
    );
    assert!(out.join("td3-lalb-seed0/eval/eval.json").is_file());
    // Refused before any run starts, saying `says`, the report left as it was.
    let refused_before_any_run = |args: &[&str], says: &str| {
        let before = std::fs::read_to_string(out.join("report.md")).unwrap();
        let common = ["experiment", "ablation", "--out", out.to_str().unwrap()];
        let o = lalb(&[&common[..], args].concat());
        assert!(
            !o.status.success()
                && stderr(&o).contains(says)
                && stderr(&o).contains("no run was started"),
            "{args:?}: no {says:?} in {}",
            stderr(&o)
        );
        assert_eq!(
            std::fs::read_to_string(out.join("report.md")).unwrap(),
            before
        );
    };
    // Runs trained in `train` are not an experiment in `planks`.
    refused_before_any_run(
        &["--env-steps", "150", "--env", "planks"],
        "sac-her-seed0 trained in `train`",
    );
    // Another target set of the same size: every run is evaluated again on it, none trained.
    let other_set = dir.join("other-targets.csv");
    lalb_ok(&[
        "targets",
        "generate",
        "--env",
        "train",
        "--count",
        "100",
        "--seed",
        "2",
        "-o",
        other_set.to_str().unwrap(),
    ]);
    let o = run_with("150", "2", &["--targets", other_set.to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(err.matches("evaluating").count(), 4, "{err}");
    assert!(
        !err.contains("training") && !err.contains("resuming"),
        "{err}"
    );
    let first_target = |csv: &str| {
        let row = csv.lines().nth(1).unwrap().to_owned();
        row.split(',').take(3).collect::<Vec<_>>().join(",")
    };
    let set_text = std::fs::read_to_string(&other_set).unwrap();
    assert_eq!(
        first_target(&std::fs::read_to_string(out.join("td3-lalb-seed0/eval/eval.csv")).unwrap()),
        format!("1,{}", set_text.lines().nth(1).unwrap())
    );
    // A larger budget resumes every run, from its checkpoint, and evaluates it again.
    let o = run("300", "2");
    assert_eq!(stderr(&o).matches("resuming").count(), 4, "{}", stderr(&o));
    assert!(budget_of("td3-her-seed0") >= 270);
    let csv = std::fs::read_to_string(out.join("td3-her-seed0/metrics.csv")).unwrap();
    assert!(csv.lines().next().unwrap().ends_with(",demonstration"));
    // Back to the smaller budget: the runs trained to 300 are not 150-step runs.
    let csv = std::fs::read_to_string(out.join("sac-her-seed0/metrics.csv")).unwrap();
    let steps = csv.lines().last().unwrap().split(',').nth(2).unwrap();
    refused_before_any_run(
        &["--env-steps", "150", "--config", config.to_str().unwrap()],
        &format!(
            "sac-her-seed0 was trained to a budget of 300 env steps ({}; {steps} on record), \
             more than --env-steps 150",
            out.join("sac-her-seed0/report.json").display()
        ),
    );
    // A budget shorter than an episode: no episode ends in its second half, and the report
    // says so instead of comparing the training episodes.
    let short = dir.join("short");
    lalb_ok(&[
        "experiment",
        "ablation",
        "--out",
        short.to_str().unwrap(),
        "--env-steps",
        "20",
        "--config",
        config.to_str().unwrap(),
        "--eval-max-steps",
        "5",
        "--variants",
        "sac-her,sac-lalb",
    ]);
    let report = std::fs::read_to_string(short.join("report.md")).unwrap();
    assert!(
        report.contains("No comparison of the training episodes over the budget's second half")
            && report.contains("no episode of the policy ended from 10 up to 20 env steps")
            && !report.contains("### Training episodes"),
        "{report}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_experiment_given_bad_arguments_or_a_bad_target_set_names_them_and_starts_no_run() {
    let dir = temp_dir("experiment-bad-targets");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n0.5,-0.5\n99,99\n").unwrap();
    let out = dir.join("ablation");
    let experiment = |args: &[&str]| {
        let common = ["experiment", "ablation", "--out", out.to_str().unwrap()];
        lalb(&[&common[..], &["--env-steps", "50"], args].concat())
    };
    for (args, wants) in [
        (["--jobs", "0"], "--jobs 0"),
        (["--seeds", "1,2,1"], "seed 1 is given twice"),
        (["--eval-max-steps", "0"], "--eval-max-steps 0"),
        (["--env", "moon"], "unknown environment \"moon\""),
        (
            ["--variants", "sac-her,dqn-her"],
            "unknown variant \"dqn-her\"; this experiment's are sac-her, sac-lalb, td3-her, td3-lalb",
        ),
        (
            ["--variants", "sac-her,sac-her"],
            "\"sac-her\" is given twice",
        ),
    ] {
        let o = experiment(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(wants), "{args:?}: {}", stderr(&o));
        assert!(!out.exists(), "{args:?} made {}", out.display());
    }
    let o = experiment(&["--targets", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("line 3") && err.contains("outside the arena"),
        "{err}"
    );
    assert!(
        err.contains("1 bad target(s)") && err.contains("no run was started"),
        "{err}"
    );
    assert!(!out.exists(), "a refused target set made {}", out.display());
    // An --out that is a file is named as such, and left as it was.
    let o = lalb(&[
        "experiment",
        "ablation",
        "--out",
        bad.to_str().unwrap(),
        "--env-steps",
        "50",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("bad.csv: not a directory"),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        std::fs::read_to_string(&bad).unwrap(),
        "x,y\n0.5,-0.5\n99,99\n"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_directory_without_a_config_is_refused_as_a_run_directory_by_name() {
    let dir = temp_dir("bare-run-dir");
    let path = dir.to_str().unwrap();
    for args in [vec!["buffer", path], vec!["train", "--resume", path]] {
        let o = lalb(&args);
        assert!(
            !o.status.success(),
            "{args:?} succeeded on a bare directory"
        );
        let err = stderr(&o);
        assert!(
            err.contains(path)
                && err.contains("no config.toml there, so it is not a run directory"),
            "{args:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_role_refuses_to_write_over_a_run_without_resume_and_checks_what_it_resumes() {
    let dir = temp_dir("role-run-dir");
    let (config, run) = small_run(&dir);
    let checkpoint = run.join("checkpoints/learner.ckpt");
    let trained = std::fs::read(&checkpoint).unwrap();
    // A replay snapshot of another run, to be kept as it is.
    let snapshot = run.join("replay.snapshot");
    std::fs::write(&snapshot, b"stands for a stored replay buffer").unwrap();
    let (c, r) = (config.to_str().unwrap(), run.to_str().unwrap());
    // Every refusal comes before the Zenoh session opens: no network is touched.
    for (args, wants) in [
        (
            vec!["learner", "--config", c, "--run-dir", r],
            "holds a learner checkpoint",
        ),
        (
            vec!["replay", "--config", c, "--run-dir", r],
            "holds a replay snapshot",
        ),
        (
            vec!["replay", "--config", c, "--run-dir", c],
            "not a directory",
        ),
        (
            vec!["learner", "--config", c, "--run-dir", c],
            "not a directory",
        ),
    ] {
        let o = lalb(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(wants), "{args:?}: {}", stderr(&o));
    }
    // Resumed with a config of other networks than the checkpoint's: refused by name.
    let wider = dir.join("wider.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&wider, text.replace("[16, 16]", "[32, 32]")).unwrap();
    let args = [
        "learner",
        "--config",
        wider.to_str().unwrap(),
        "--run-dir",
        r,
        "--resume",
    ];
    let o = lalb(&args);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("learner.hidden = [16,16] in the checkpoint, [32,32] in"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&checkpoint).unwrap(), trained);
    assert_eq!(
        std::fs::read(&snapshot).unwrap(),
        b"stands for a stored replay buffer"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
