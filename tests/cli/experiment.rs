//! `lalb experiment`, `lalb compare` and `lalb buffer` on an ablation's runs. One small ablation
//! is trained for the module; each test reads it, or runs it again on a copy of its own.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use crate::common::{copy_dir, lalb, lalb_json, lalb_ok, stderr, temp_dir};

/// The config of every experiment here: short episodes, a small buffer and small networks.
fn small_config(dir: &Path) -> PathBuf {
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[sim]\nmax_env_steps = 30\n\
         [replay]\nwarmup_episodes = 2\ncapacity = 20000\n\
         [replay.rate_limiter]\nlead_episodes = 2.5\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 16\nthreads = 1\n",
    )
    .unwrap();
    config
}

/// `lalb experiment ablation` into `out` to `budget` env steps, `jobs` runs at a time.
fn ablation_into(out: &Path, config: &Path, budget: &str, jobs: &str, extra: &[&str]) -> Output {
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
}

/// The ablation the tests of this module read: trained once, to 150 env steps, two runs at a
/// time. A test that runs it again works on a copy ([`copy_of_ablation`]).
struct Ablation {
    config: PathBuf,
    out: PathBuf,
    /// What `lalb experiment` said.
    stderr: String,
}

fn ablation() -> &'static Ablation {
    static ABLATION: OnceLock<Ablation> = OnceLock::new();
    ABLATION.get_or_init(|| {
        let dir = temp_dir("experiment");
        let config = small_config(&dir);
        let out = dir.join("ablation");
        let o = ablation_into(&out, &config, "150", "2", &[]);
        Ablation {
            stderr: stderr(&o),
            config,
            out,
        }
    })
}

/// The ablation's runs and report copied to a directory of the test's own.
fn copy_of_ablation(name: &str) -> (PathBuf, PathBuf) {
    let a = ablation();
    let dir = temp_dir(name);
    let out = dir.join("ablation");
    copy_dir(&a.out, &out);
    (dir, out)
}

fn report_md(out: &Path) -> String {
    std::fs::read_to_string(out.join("report.md")).unwrap()
}

fn report_json(out: &Path, run: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join(run).join("report.json")).unwrap())
        .unwrap()
}

/// The env steps a run stopped at, by its budget.
fn budget_of(out: &Path, run: &str) -> u64 {
    let r = report_json(out, run);
    assert_eq!(r["stopped_by"], "budget", "{r}");
    r["env_steps"].as_u64().unwrap()
}

/// Each target of a run's evaluation: reached or not.
fn reached(out: &Path, run: &str) -> Vec<bool> {
    std::fs::read_to_string(out.join(run).join("eval/eval.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3) == Some("reached"))
        .collect()
}

fn rate(out: &Path, run: &str) -> f64 {
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(run).join("eval/eval.json")).unwrap(),
    )
    .unwrap();
    r["success_rate"].as_f64().unwrap()
}

/// The runs' directories, and joined by commas as `--baseline` takes them.
fn each(out: &Path, names: &[&str]) -> Vec<String> {
    names
        .iter()
        .map(|n| out.join(n).to_str().unwrap().to_owned())
        .collect()
}

fn runs(out: &Path, names: &[&str]) -> String {
    each(out, names).join(",")
}

/// A run's policy episodes that ended within `steps` env steps, and how many reached.
fn window_of(out: &Path, run: &str, steps: std::ops::Range<u64>) -> (usize, usize) {
    let csv = std::fs::read_to_string(out.join(run).join("metrics.csv")).unwrap();
    let rows: Vec<Vec<String>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_owned).collect())
        .filter(|f: &Vec<String>| f[10] == "0" && steps.contains(&f[2].parse::<u64>().unwrap()))
        .collect();
    let reached = rows.iter().filter(|f| f[5] == "reached").count();
    (rows.len(), reached)
}

const BASELINE: [&str; 2] = ["sac-her-seed0", "td3-her-seed0"];
const CANDIDATE: [&str; 2] = ["sac-lalb-seed0", "td3-lalb-seed0"];

/// A run of `source`'s evaluation with known outcomes: targets `reached` reached, every other
/// truncated (the real files, outcomes rewritten), in `dir/forged/NAME`.
fn forge(
    dir: &Path,
    source: &Path,
    name: &str,
    reached: std::ops::RangeInclusive<usize>,
) -> String {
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
        serde_json::from_str(&std::fs::read_to_string(source.join("eval.json")).unwrap()).unwrap();
    let count = reached.count();
    r["reached"] = count.into();
    r["success_rate"] = (count as f64 / 100.0).into();
    std::fs::write(d.join("eval.json"), r.to_string()).unwrap();
    d.parent().unwrap().to_str().unwrap().to_owned()
}

/// `lalb compare ARGS` fails, saying each of `wants`.
fn compare_refused(args: &[&str], wants: &[&str]) {
    let o = lalb(&[&["compare"], args].concat());
    assert!(!o.status.success(), "{args:?} succeeded");
    for w in wants {
        assert!(
            stderr(&o).contains(w),
            "{args:?}: no {w:?} in {}",
            stderr(&o)
        );
    }
}

/// `lalb experiment ablation --out OUT ARGS` is refused before any run starts, saying `says`,
/// the report left as it was.
fn refused_before_any_run(out: &Path, args: &[&str], says: &str) {
    let before = report_md(out);
    let common = ["experiment", "ablation", "--out", out.to_str().unwrap()];
    let o = lalb(&[&common[..], args].concat());
    assert!(
        !o.status.success()
            && stderr(&o).contains(says)
            && stderr(&o).contains("no run was started"),
        "{args:?}: no {says:?} in {}",
        stderr(&o)
    );
    assert_eq!(report_md(out), before);
}

#[test]
fn ablation_runs_side_by_side_log_to_their_files_on_their_share_of_the_cores() {
    let a = ablation();
    let out = &a.out;
    for name in ["sac-her", "sac-lalb", "td3-her", "td3-lalb"] {
        let log = out.join(format!("{name}-seed0.log"));
        assert!(
            a.stderr.contains(&format!("(output in {})", log.display())),
            "{}",
            a.stderr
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
    assert!(budget_of(out, "sac-lalb-seed0") >= 120);
}

#[test]
fn the_ablation_report_sets_the_papers_rates_beside_ours_and_lalb_her_against_her() {
    let report = report_md(&ablation().out);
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
}

#[test]
fn only_lalb_her_runs_store_look_back_relabels() {
    let out = &ablation().out;
    let look_back_of = |name: &str| {
        let r = report_json(out, name);
        (
            r["stored_look_back"].as_u64().unwrap(),
            r["look_back_per_env_step"].as_f64().unwrap(),
        )
    };
    let (stored, per_step) = look_back_of("sac-lalb-seed0");
    assert!(stored > 0 && per_step > 0.0, "{stored} {per_step}");
    assert_eq!(look_back_of("td3-her-seed0"), (0, 0.0));
}

#[test]
fn lalb_buffer_counts_a_runs_snapshot_by_kind_and_names_a_missing_or_foreign_one() {
    let out = &ablation().out;
    let dir = temp_dir("buffer");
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
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn lalb_compare_pairs_the_ablations_runs_seed_by_seed() {
    // `lalb compare` on the ablation's runs: its rates are the evaluations', its per-target
    // counts the CSVs'.
    let out = &ablation().out;
    let reached = |run: &str| reached(out, run);
    let rate = |run: &str| rate(out, run);
    let each = |names: &[&str]| each(out, names);
    let runs = |names: &[&str]| runs(out, names);
    let (baseline, candidate) = (BASELINE, CANDIDATE);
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
}

#[test]
fn training_success_over_a_window_of_env_steps_is_counted_from_each_runs_csv() {
    let out = &ablation().out;
    let report = report_md(out);
    let (baseline, candidate) = (BASELINE, CANDIDATE);
    let runs = |names: &[&str]| runs(out, names);
    let c = lalb_json(&[
        "compare",
        "--baseline",
        &runs(&baseline),
        "--candidate",
        &runs(&candidate),
        "--json",
    ]);
    // Their training success over a window of env steps: each run's policy episodes that
    // ended in it, from its metrics.csv.
    let window_of = |run: &str, steps: std::ops::Range<u64>| window_of(out, run, steps);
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
}

#[test]
fn lalb_compare_gives_scipys_statistics_on_known_outcomes() {
    // Evaluations with known outcomes (the real files, outcomes rewritten): targets first..=last
    // reached, every other truncated. SciPy gives the statistics: `ttest_ind([.2, .4], [.1, .2],
    // equal_var=False)` t 1.3416407864998738, df 1.4705882352941175, p 0.3498855927709403;
    // `ttest_rel([.2, .4], [.1, .2])` t 3, p 0.20483276469913342.
    let a = ablation();
    let source = a.out.join("sac-her-seed0/eval");
    let dir = temp_dir("compare-known-outcomes");
    let forge = |name: &str, reached| forge(&dir, &source, name, reached);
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
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn lalb_compare_refuses_evaluations_that_measure_different_things_naming_them() {
    let out = &ablation().out;
    let source = out.join("sac-her-seed0/eval");
    let dir = temp_dir("compare-refusals");
    let (b1, c1) = (
        forge(&dir, &source, "b1", 1..=10),
        forge(&dir, &source, "c1", 6..=25),
    );
    // Refused, each naming what is wrong: a forged evaluation whose JSON does not match its
    // CSV, one that timed out half-answered, a directory without an evaluation, not two names,
    // another target set.
    let refused = compare_refused;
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
    let (baseline, candidate) = (runs(out, &BASELINE), runs(out, &CANDIDATE));
    let missing = dir.join("no-such-run");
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
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn running_the_ablation_again_skips_what_is_done_and_reports_the_variants_asked_for() {
    let a = ablation();
    let (dir, out) = copy_of_ablation("experiment-again");
    let o = ablation_into(&out, &a.config, "150", "1", &[]);
    assert_eq!(
        stderr(&o).matches("done, skipped").count(),
        4,
        "{}",
        stderr(&o)
    );
    // SAC's variants alone: their runs skipped, the report of them only, TD3's runs left.
    let o = ablation_into(
        &out,
        &a.config,
        "150",
        "1",
        &["--variants", "sac-lalb,sac-her"],
    );
    assert_eq!(
        stderr(&o).matches("done, skipped").count(),
        2,
        "{}",
        stderr(&o)
    );
    let sac_only = report_md(&out);
    assert!(
        sac_only.contains("| SAC+HER |")
            && sac_only.contains("| SAC+LALB-HER |")
            && sac_only.contains("## LALB-HER against HER, SAC")
            && sac_only.contains("Only the variants sac-her, sac-lalb (--variants)")
            && !sac_only.contains("| TD3"),
        "{sac_only}"
    );
    assert!(out.join("td3-lalb-seed0/eval/eval.json").is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn runs_trained_in_one_environment_are_not_an_experiment_in_another() {
    refused_before_any_run(
        &ablation().out,
        &["--env-steps", "150", "--env", "planks"],
        "sac-her-seed0 trained in `train`",
    );
}

#[test]
fn another_target_set_evaluates_every_run_again_and_trains_none() {
    let a = ablation();
    let (dir, out) = copy_of_ablation("experiment-other-targets");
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
    let o = ablation_into(
        &out,
        &a.config,
        "150",
        "2",
        &["--targets", other_set.to_str().unwrap()],
    );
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
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_larger_budget_resumes_every_run_and_the_smaller_one_is_then_refused() {
    let a = ablation();
    let (dir, out) = copy_of_ablation("experiment-larger-budget");
    let o = ablation_into(&out, &a.config, "300", "2", &[]);
    assert_eq!(stderr(&o).matches("resuming").count(), 4, "{}", stderr(&o));
    assert!(budget_of(&out, "td3-her-seed0") >= 270);
    let csv = std::fs::read_to_string(out.join("td3-her-seed0/metrics.csv")).unwrap();
    assert!(csv.lines().next().unwrap().ends_with(",demonstration"));
    // Back to the smaller budget: the runs trained to 300 are not 150-step runs.
    let csv = std::fs::read_to_string(out.join("sac-her-seed0/metrics.csv")).unwrap();
    let steps = csv.lines().last().unwrap().split(',').nth(2).unwrap();
    refused_before_any_run(
        &out,
        &["--env-steps", "150", "--config", a.config.to_str().unwrap()],
        &format!(
            "sac-her-seed0 was trained to a budget of 300 env steps ({}; {steps} on record), \
             more than --env-steps 150",
            out.join("sac-her-seed0/report.json").display()
        ),
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_budget_shorter_than_an_episode_reports_no_comparison_of_training_episodes() {
    let dir = temp_dir("experiment-short");
    let config = small_config(&dir);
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
