//! `lalb train --sync`: Algorithm 1 on one thread, deterministic for a seed.

use crate::common::{lalb, lalb_ok, stderr, temp_dir};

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
pub(crate) fn seeded_rows(run: &std::path::Path) -> Vec<Vec<String>> {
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
pub(crate) fn train_sync(
    config: &std::path::Path,
    episodes: u32,
    run: &std::path::Path,
    extra: &[&str],
) {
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
pub(crate) fn small_run(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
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
