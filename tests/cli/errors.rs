//! Refusals that name the offending value: flags, files, run directories.

use crate::common::{lalb, stderr, temp_dir};
use crate::train_sync::small_run;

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
            "unexpected argument '--capacity'",
        ),
        (
            &["bench", "replay", "--env", "nope", "--updates", "0"],
            "unexpected argument '--env'",
        ),
        (
            &["bench", "learner", "--steps", "5"],
            "unexpected argument '--steps'",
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
