//! `lalb sim` and `lalb bench`: one episode, its top view, the simulator config and layouts, and the benches' figures.

use crate::common::{lalb, lalb_json, lalb_ok, stderr};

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
    std::fs::write(&copy, include_str!("../../configs/envs/train.toml")).unwrap();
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
