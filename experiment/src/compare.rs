//! The evaluated runs of two variants side by side, a baseline (say HER) and a
//! candidate (say LALB-HER), each over seeds, with what tells a lead from seed noise: in how
//! many seed pairs the candidate leads, Welch's t with its two-sided p, the targets each
//! variant reaches that the other misses, and about how many runs a variant would make a lead
//! of the measured size significant. `lalb compare` prints it; `lalb experiment ablation` writes the same comparison for
//! HER against LALB-HER into its report.
//!
//! A run's evaluation is what `lalb eval --out DIR` wrote (`eval.json`, `eval.csv`); only
//! complete evaluations of one target set, in one environment, are compared. With
//! `--training-window` the runs' training success over a window of env steps (their
//! `metrics.csv`) is compared the same way: how fast each learned, beside where it ended.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

use lalb_run::RunDir;

use crate::ExperimentError as Error;

type Result<T, E = Error> = std::result::Result<T, E>;

/// A window of a run's env steps, `from` included, `to` not.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EnvStepWindow {
    pub from: u64,
    pub to: u64,
}

impl std::str::FromStr for EnvStepWindow {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: give the window as FROM..TO in env steps, e.g. 20000..40000");
        let (from, to) = s.split_once("..").ok_or_else(bad)?;
        let (from, to) = (
            from.trim().parse::<u64>().map_err(|_| bad())?,
            to.trim().parse::<u64>().map_err(|_| bad())?,
        );
        if from >= to {
            return Err(format!("{s:?}: FROM must be below TO"));
        }
        Ok(Self { from, to })
    }
}

/// One run's complete evaluation on a target set.
pub struct Evaluated {
    /// The evaluation directory (holding eval.json and eval.csv).
    dir: PathBuf,
    env: String,
    /// The layout's fingerprint (`null` in evaluations written before it was recorded).
    env_digest: Option<String>,
    /// The simulator settings' fingerprint and the start-heading jitter, as one text (`None`
    /// in evaluations written before they were recorded).
    settings: Option<String>,
    /// The step limit of its episodes (`max_steps_limit`): rates under different limits are
    /// not one measure.
    max_steps_limit: u64,
    success_rate: f64,
    avg_steps: Option<f64>,
    max_steps: Option<u64>,
    /// Each target's place as eval.csv writes it, in the set's order.
    targets: Vec<String>,
    reached: Vec<bool>,
}

impl Evaluated {
    /// `load` of each directory, in order.
    pub fn load_all(dirs: &[PathBuf]) -> Result<Vec<Self>> {
        dirs.iter().map(|d| Self::load(d)).collect()
    }

    /// Reads `dir/eval.json` and `dir/eval.csv`, or the same under `dir/eval/` (a run
    /// directory evaluated with `--out RUN/eval`). Refused, naming the file: no evaluation, an
    /// incomplete one, or a CSV that disagrees with its JSON.
    pub fn load(dir: &Path) -> Result<Self> {
        let eval_dir = if dir.join("eval.json").is_file() {
            dir.to_path_buf()
        } else {
            dir.join("eval")
        };
        let json_path = eval_dir.join("eval.json");
        if !json_path.is_file() {
            return Err(Error::NoEvaluation {
                dir: dir.to_owned(),
            });
        }
        let report = lalb_eval::EvalRecord::read(&json_path)?;
        let (targets, answered) = (report.targets as u64, report.answered);
        if !report.complete {
            return Err(Error::Incomplete {
                path: json_path,
                answered,
                targets,
            });
        }
        let success_rate = report.success_rate;

        let csv_path = eval_dir.join("eval.csv");
        let csv = std::fs::read_to_string(&csv_path)
            .map_err(lalb_run::FileError::with("reading", &csv_path))?;
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let column = |name: &str| column_of(&header, name, &csv_path, "an eval.csv");
        let (x, y, outcome) = (column("x")?, column("y")?, column("outcome")?);
        let mut places = Vec::new();
        let mut reached = Vec::new();
        for (i, line) in lines.enumerate() {
            let cols: Vec<&str> = line.split(',').collect();
            let [Some(cx), Some(cy), Some(co)] = [x, y, outcome].map(|c| cols.get(c)) else {
                return Err(Error::ShortLine {
                    path: csv_path,
                    line: i + 2,
                });
            };
            places.push(format!("{cx},{cy}"));
            reached.push(*co == "reached");
        }
        let reached_count = reached.iter().filter(|&&r| r).count() as u64;
        let csv_rate = reached_count as f64 / places.len().max(1) as f64;
        if places.len() as u64 != targets
            || reached_count != report.reached as u64
            || (csv_rate - success_rate).abs() > 1e-9
        {
            return Err(Error::Disagrees {
                csv: csv_path,
                csv_targets: places.len(),
                csv_reached: reached_count,
                json: json_path,
                targets,
                reached: report.reached,
                success_rate,
            });
        }
        Ok(Self {
            dir: eval_dir,
            env: report.env,
            env_digest: report.env_digest,
            settings: report.settings.map(|s| s.to_string()),
            max_steps_limit: u64::from(report.max_steps_limit),
            success_rate,
            avg_steps: report.avg_steps,
            max_steps: report.max_steps.map(u64::from),
            targets: places,
            reached,
        })
    }
}

/// The place of column `name` in a CSV header; refused, naming the file, where it has none
/// (the file is then not `what`).
fn column_of(header: &[&str], name: &str, path: &Path, what: &'static str) -> Result<usize> {
    header
        .iter()
        .position(|h| *h == name)
        .ok_or_else(|| Error::NoColumn {
            path: path.to_owned(),
            name: name.to_owned(),
            what,
        })
}

/// How often one run's training episodes reached their goal over a window of env steps.
#[derive(Debug, Serialize)]
pub struct Trained {
    /// The run's metrics.csv.
    metrics: PathBuf,
    /// The episodes the demonstrator did not drive (the random warm-up's included) that
    /// ended within the window, and those of them that reached their goal.
    episodes: usize,
    reached: usize,
    success_rate: f64,
}

impl Trained {
    /// Reads the metrics.csv of the run `dir` names (a run directory, or its evaluation
    /// directory `RUN/eval`), counting the episodes the demonstrator did not drive whose env
    /// steps at their end lie in `window`. Refused, naming the file: none there, a run that
    /// stopped before the window's end, or no such episode.
    pub fn load(dir: &Path, window: EnvStepWindow) -> Result<Self> {
        let run = match dir.parent() {
            Some(parent) if !RunDir::csv_path(dir).is_file() && dir.join("eval.json").is_file() => {
                parent
            }
            _ => dir,
        };
        let path = RunDir::csv_path(run);
        let text = std::fs::read_to_string(&path).map_err(lalb_run::FileError::with(
            "reading each run's training episodes from",
            &path,
        ))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let column = |name: &str| column_of(&header, name, &path, "a run's metrics.csv");
        let (steps, outcome, demo) = (
            column("env_steps")?,
            column("outcome")?,
            column("demonstration")?,
        );
        let (mut episodes, mut reached, mut last) = (0, 0, 0);
        let rows: Vec<&str> = lines.collect();
        for (i, line) in rows.iter().enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            // A line cut by a crash (short, or its last field empty) can only be the last.
            if f.len() != header.len() || !matches!(f[demo], "0" | "1") {
                if i + 1 == rows.len() {
                    break;
                }
                return Err(Error::BadMetricsRow {
                    path,
                    line: i + 2,
                    columns: f.len(),
                    demonstration: f.get(demo).copied().unwrap_or("").to_owned(),
                    expected: header.len(),
                });
            }
            let at: u64 = f[steps].parse().map_err(|_| Error::NotACount {
                path: path.clone(),
                line: i + 2,
                field: f[steps].to_owned(),
            })?;
            last = last.max(at);
            if f[demo] != "1" && (window.from..window.to).contains(&at) {
                episodes += 1;
                reached += usize::from(f[outcome] == "reached");
            }
        }
        // A run stopped short would have only the early part of the window counted.
        if last < window.to {
            return Err(Error::ShortRun {
                path,
                last,
                to: window.to,
            });
        }
        if episodes == 0 {
            return Err(Error::NoEpisodeInWindow {
                metrics: path,
                window,
            });
        }
        Ok(Self {
            metrics: path,
            episodes,
            reached,
            success_rate: reached as f64 / episodes as f64,
        })
    }
}

/// Two variants' training success over one window of env steps, run by run and paired by
/// seed as their evaluations are.
#[derive(Serialize)]
pub struct TrainingComparison {
    window: EnvStepWindow,
    baseline: Vec<Trained>,
    candidate: Vec<Trained>,
    baseline_mean: f64,
    baseline_sd: Option<f64>,
    candidate_mean: f64,
    candidate_sd: Option<f64>,
    mean_difference: f64,
    /// Candidate minus baseline, pair by pair.
    differences: Vec<f64>,
    welch: Option<TTest>,
    paired: Option<TTest>,
}

impl TrainingComparison {
    pub fn new(
        window: EnvStepWindow,
        baseline: Vec<Trained>,
        candidate: Vec<Trained>,
    ) -> Result<Self> {
        // Two evaluations of one run (RUN/eval and RUN/eval2) would be one training as two.
        let all: Vec<&Trained> = baseline.iter().chain(&candidate).collect();
        if let Some((i, t)) = all
            .iter()
            .enumerate()
            .find(|(i, t)| all[..*i].iter().any(|o| same_dir(&o.metrics, &t.metrics)))
        {
            return Err(Error::TrainedTwice {
                path: t.metrics.clone(),
                run: i + 1,
                of: all.len(),
            });
        }
        let rates = |runs: &[Trained]| runs.iter().map(|t| t.success_rate).collect::<Vec<_>>();
        let (b, c) = (rates(&baseline), rates(&candidate));
        let differences: Vec<f64> = b.iter().zip(&c).map(|(b, c)| c - b).collect();
        let ((baseline_mean, baseline_sd), (candidate_mean, candidate_sd)) =
            (mean_sd(&b), mean_sd(&c));
        Ok(Self {
            window,
            welch: welch(&b, &c),
            paired: paired_t(&differences),
            baseline,
            candidate,
            baseline_mean,
            baseline_sd,
            candidate_mean,
            candidate_sd,
            mean_difference: candidate_mean - baseline_mean,
            differences,
        })
    }

    fn markdown(&self, [bn, cn]: &[String; 2], heading: &str, md: &mut String) {
        let pct = |v: f64| format!("{:.1} %", 100.0 * v);
        let _ = writeln!(
            md,
            "\n{heading} Training episodes reaching their goal, {}–{} env steps\n\n\
             The episodes whose row in each run's metrics.csv has env steps from {} up to, not \
             including, {} (exploring, the random warm-up's included; demonstrations left \
             out).\n\n\
             | pair | {bn} (episodes) | {cn} (episodes) | {cn} − {bn}, points |\n|---|---|---|---|",
            self.window.from, self.window.to, self.window.from, self.window.to
        );
        let cell = |t: Option<&Trained>| {
            t.map_or("—".to_owned(), |t| {
                format!("{} ({})", pct(t.success_rate), t.episodes)
            })
        };
        for i in 0..self.baseline.len().max(self.candidate.len()) {
            let diff = self
                .differences
                .get(i)
                .map_or("—".to_owned(), |&d| points(d));
            let _ = writeln!(
                md,
                "| {} | {} | {} | {diff} |",
                i + 1,
                cell(self.baseline.get(i)),
                cell(self.candidate.get(i))
            );
        }
        let ahead = |f: fn(&f64) -> bool| self.differences.iter().filter(|d| f(d)).count();
        let _ = writeln!(
            md,
            "\n{cn} {} against {bn} {}: {} points on average; {cn} ahead in {} of {} pairs, {bn} in {}.",
            spread(self.candidate_mean, self.candidate_sd, self.candidate.len()),
            spread(self.baseline_mean, self.baseline_sd, self.baseline.len()),
            points(self.mean_difference),
            ahead(|d| *d > 0.0),
            self.differences.len(),
            ahead(|d| *d < 0.0)
        );
        write_tests(md, self.welch.as_ref(), self.paired.as_ref());
    }
}

/// A difference of rates in points, with a true minus sign.
fn points(v: f64) -> String {
    format!("{:+.1}", 100.0 * v).replace('-', "−")
}

/// A variant's mean rate, its spread and how many runs.
fn spread(mean: f64, sd: Option<f64>, runs: usize) -> String {
    match sd {
        Some(sd) => format!("{:.1} % ± {:.1} ({runs} runs)", 100.0 * mean, 100.0 * sd),
        None => format!("{:.1} % ({runs} run)", 100.0 * mean),
    }
}

/// The lines of Welch's and the paired test, or why there is no test.
fn write_tests(md: &mut String, welch: Option<&TTest>, paired: Option<&TTest>) {
    let verdict = |p: f64| {
        if p < 0.05 {
            "significant at the 5 % level"
        } else {
            "not significant at the 5 % level"
        }
    };
    match welch {
        Some(w) => {
            let _ = writeln!(
                md,
                "Welch's t = {:.2} ({:.1} degrees of freedom), two-sided p = {:.3}: {}.",
                w.t,
                w.df,
                w.p,
                verdict(w.p)
            );
        }
        None => {
            let _ = writeln!(
                md,
                "No t test: it needs at least two runs a variant, with some spread."
            );
        }
    }
    if let Some(w) = paired {
        let _ = writeln!(
            md,
            "Paired by seed, t = {:.2} ({} degrees of freedom), two-sided p = {:.3}: {}.",
            w.t,
            w.df,
            w.p,
            verdict(w.p)
        );
    }
}

/// One run's row.
#[derive(Serialize)]
pub struct RunRow {
    evaluation: PathBuf,
    success_rate: f64,
    avg_steps: Option<f64>,
    max_steps: Option<u64>,
}

/// The i-th candidate run against the i-th baseline run.
#[derive(Serialize)]
pub struct Pair {
    /// Candidate's success rate minus the baseline's.
    difference: f64,
    /// Targets the candidate reached and the baseline missed.
    reached_only_by_candidate: usize,
    /// Targets the baseline reached and the candidate missed.
    reached_only_by_baseline: usize,
}

/// A t statistic with its degrees of freedom and two-sided p: Welch's unequal-variances test
/// of the candidate's success rates against the baseline's, or the paired test.
#[derive(Serialize, Debug, PartialEq)]
pub struct TTest {
    t: f64,
    /// Welch–Satterthwaite degrees of freedom (pairs − 1 for the paired test).
    df: f64,
    /// Two-sided p-value from Student's t distribution with `df` degrees of freedom.
    p: f64,
}

#[derive(Serialize)]
pub struct Comparison {
    /// The baseline's and the candidate's names.
    names: [String; 2],
    env: String,
    targets: usize,
    baseline: Vec<RunRow>,
    candidate: Vec<RunRow>,
    /// Mean and sample standard deviation of the success rates over each variant's runs.
    baseline_mean: f64,
    baseline_sd: Option<f64>,
    candidate_mean: f64,
    candidate_sd: Option<f64>,
    /// Candidate mean minus baseline mean.
    mean_difference: f64,
    /// As many pairs as the shorter list has runs.
    pairs: Vec<Pair>,
    candidate_ahead: usize,
    baseline_ahead: usize,
    /// With at least two runs a variant and some spread.
    welch: Option<TTest>,
    /// The paired t test on the seed pairs' differences, with at least two pairs and some
    /// spread in their differences: the test to read when a seed means the same thing in both
    /// variants (same initial weights, same first goals).
    paired: Option<TTest>,
    /// Runs a variant for 80 % power to find a difference of `mean_difference` at a two-sided
    /// 5 % level, by the normal approximation with the pooled standard deviation.
    runs_for_significance: Option<u64>,
    /// With `--training-window`: the runs' training success over that window.
    #[serde(skip_serializing_if = "Option::is_none")]
    training: Option<TrainingComparison>,
    /// What the reader should know beside the figures (runs evaluated under several
    /// simulator settings); said on stderr, not part of the comparison.
    #[serde(skip)]
    notes: Vec<String>,
}

/// Whether two paths name one directory (as written, or once resolved).
fn same_dir(a: &Path, b: &Path) -> bool {
    a == b
        || matches!(
            (std::fs::canonicalize(a), std::fs::canonicalize(b)),
            (Ok(a), Ok(b)) if a == b
        )
}

impl Comparison {
    /// Compares the candidate's runs with the baseline's; every run must be an evaluation of
    /// the same targets in the same environment.
    pub fn new(
        names: [String; 2],
        baseline: &[Evaluated],
        candidate: &[Evaluated],
    ) -> Result<Self> {
        let Some(first) = baseline.first() else {
            return Err(Error::NoRuns { which: "baseline" });
        };
        if candidate.is_empty() {
            return Err(Error::NoRuns { which: "candidate" });
        }
        // A run twice in one variant would count as two seeds.
        for (name, runs) in names.iter().zip([baseline, candidate]) {
            if let Some((i, e)) = runs
                .iter()
                .enumerate()
                .find(|(i, e)| runs[..*i].iter().any(|o| same_dir(&o.dir, &e.dir)))
            {
                return Err(Error::GivenTwice {
                    name: name.clone(),
                    dir: e.dir.clone(),
                    run: i + 1,
                });
            }
        }
        // Runs trained (and so evaluated) under other robot, physics or reward settings are
        // an ablation of those settings; a difference may come from them, so it is said.
        let mut settings: Vec<(&str, &Path)> = Vec::new();
        for e in baseline.iter().chain(candidate) {
            if let Some(s) = &e.settings
                && settings.iter().all(|(known, _)| known != s)
            {
                settings.push((s, &e.dir));
            }
        }
        let mut notes = Vec::new();
        if settings.len() > 1 {
            let each: Vec<String> = settings
                .iter()
                .map(|(s, dir)| format!("{s} in {}", dir.display()))
                .collect();
            notes.push(format!(
                "these evaluations ran under {} different settings ({}): a difference in success may come from them, not only from the variants",
                settings.len(),
                each.join("; ")
            ));
        }
        for e in baseline.iter().chain(candidate) {
            if e.env != first.env {
                return Err(Error::OtherEnv {
                    dir: e.dir.clone(),
                    env: e.env.clone(),
                    first_dir: first.dir.clone(),
                    first_env: first.env.clone(),
                });
            }
            if let (Some(a), Some(b)) = (&e.env_digest, &first.env_digest)
                && a != b
            {
                return Err(Error::OtherLayout {
                    first_dir: first.dir.clone(),
                    dir: e.dir.clone(),
                    env: e.env.clone(),
                    first_digest: b.clone(),
                    digest: a.clone(),
                });
            }
            if e.max_steps_limit != first.max_steps_limit {
                return Err(Error::OtherStepLimit {
                    dir: e.dir.clone(),
                    limit: e.max_steps_limit,
                    first_dir: first.dir.clone(),
                    first_limit: first.max_steps_limit,
                });
            }
            if let Some(i) = (0..e.targets.len().max(first.targets.len()))
                .find(|&i| e.targets.get(i) != first.targets.get(i))
            {
                return Err(Error::OtherTargets {
                    first_dir: first.dir.clone(),
                    dir: e.dir.clone(),
                    first_targets: first.targets.len(),
                    targets: e.targets.len(),
                    at: i + 1,
                });
            }
        }
        let rates = |runs: &[Evaluated]| runs.iter().map(|e| e.success_rate).collect::<Vec<_>>();
        let (b, c) = (rates(baseline), rates(candidate));
        let rows = |runs: &[Evaluated]| {
            runs.iter()
                .map(|e| RunRow {
                    evaluation: e.dir.clone(),
                    success_rate: e.success_rate,
                    avg_steps: e.avg_steps,
                    max_steps: e.max_steps,
                })
                .collect()
        };
        let pairs: Vec<Pair> = baseline
            .iter()
            .zip(candidate)
            .map(|(b, c)| {
                let only = |x: &Evaluated, y: &Evaluated| {
                    x.reached
                        .iter()
                        .zip(&y.reached)
                        .filter(|&(&r, &s)| r && !s)
                        .count()
                };
                Pair {
                    difference: c.success_rate - b.success_rate,
                    reached_only_by_candidate: only(c, b),
                    reached_only_by_baseline: only(b, c),
                }
            })
            .collect();
        let (baseline_mean, baseline_sd) = mean_sd(&b);
        let (candidate_mean, candidate_sd) = mean_sd(&c);
        let mean_difference = candidate_mean - baseline_mean;
        let runs_for_significance = match (baseline_sd, candidate_sd) {
            (Some(sb), Some(sc)) if mean_difference != 0.0 && sb + sc > 0.0 => {
                // z for a two-sided 5 % level and for 80 % power.
                let z = Normal::standard();
                let (z_alpha, z_power) = (z.inverse_cdf(0.975), z.inverse_cdf(0.8));
                let pooled = ((sb * sb + sc * sc) / 2.0).sqrt();
                let n = 2.0 * ((z_alpha + z_power) * pooled / mean_difference).powi(2);
                Some(n.ceil().max(2.0) as u64)
            }
            _ => None,
        };
        Ok(Self {
            names,
            env: first.env.clone(),
            targets: first.targets.len(),
            baseline: rows(baseline),
            candidate: rows(candidate),
            baseline_mean,
            baseline_sd,
            candidate_mean,
            candidate_sd,
            mean_difference,
            candidate_ahead: pairs.iter().filter(|p| p.difference > 0.0).count(),
            baseline_ahead: pairs.iter().filter(|p| p.difference < 0.0).count(),
            paired: paired_t(&pairs.iter().map(|p| p.difference).collect::<Vec<_>>()),
            pairs,
            welch: welch(&b, &c),
            runs_for_significance,
            training: None,
            notes,
        })
    }

    /// What the reader should know beside the figures, one sentence each.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Adds the runs' training success over `window`, from the run directories `baseline`
    /// and `candidate` name (or their evaluation directories), in the order of their
    /// evaluations; left as it was when a run cannot give it.
    pub fn add_training(
        &mut self,
        window: EnvStepWindow,
        baseline: &[PathBuf],
        candidate: &[PathBuf],
    ) -> Result<()> {
        let trained = |dirs: &[PathBuf]| {
            dirs.iter()
                .map(|d| Trained::load(d, window))
                .collect::<Result<Vec<_>>>()
        };
        self.training = Some(TrainingComparison::new(
            window,
            trained(baseline)?,
            trained(candidate)?,
        )?);
        Ok(())
    }

    /// The comparison as Markdown: a table of the seed pairs, then the summary, then the
    /// training section if there is one.
    pub fn markdown(&self) -> String {
        self.markdown_under("##")
    }

    /// As `markdown`, its training section headed by `heading` (`##`, or `###` beneath a
    /// heading of the caller's).
    pub fn markdown_under(&self, heading: &str) -> String {
        let [bn, cn] = &self.names;
        let pct = |v: f64| format!("{:.1} %", 100.0 * v);
        let steps = |r: &RunRow| {
            let avg = r.avg_steps.map_or("—".to_owned(), |a| format!("{a:.1}"));
            let max = r.max_steps.map_or("—".to_owned(), |m| m.to_string());
            format!("{avg} / {max}")
        };
        let mut md = String::new();
        let _ = writeln!(
            md,
            "| pair | {bn} (avg / max steps) | {cn} (avg / max steps) | {cn} − {bn}, points | reached only by {cn} / only by {bn} |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|");
        let n = self.baseline.len().max(self.candidate.len());
        for i in 0..n {
            let cell = |r: Option<&RunRow>| {
                r.map_or("—".to_owned(), |r| {
                    format!("{} ({})", pct(r.success_rate), steps(r))
                })
            };
            let (diff, only) =
                self.pairs
                    .get(i)
                    .map_or(("—".to_owned(), "—".to_owned()), |p| {
                        (
                            points(p.difference),
                            format!(
                                "{} / {}",
                                p.reached_only_by_candidate, p.reached_only_by_baseline
                            ),
                        )
                    });
            let _ = writeln!(
                md,
                "| {} | {} | {} | {diff} | {only} |",
                i + 1,
                cell(self.baseline.get(i)),
                cell(self.candidate.get(i))
            );
        }
        let _ = writeln!(
            md,
            "\n{cn} {} against {bn} {} on {} targets in `{}`: {} points on average; {cn} ahead in \
             {} of {} pairs, {bn} in {}.",
            spread(self.candidate_mean, self.candidate_sd, self.candidate.len()),
            spread(self.baseline_mean, self.baseline_sd, self.baseline.len()),
            self.targets,
            self.env,
            points(self.mean_difference),
            self.candidate_ahead,
            self.pairs.len(),
            self.baseline_ahead
        );
        let (only_c, only_b) = self.pairs.iter().fold((0, 0), |(c, b), p| {
            (
                c + p.reached_only_by_candidate,
                b + p.reached_only_by_baseline,
            )
        });
        let _ = writeln!(
            md,
            "Summed over the pairs, {cn} reaches {only_c} targets that {bn} misses and misses \
             {only_b} that {bn} reaches."
        );
        write_tests(&mut md, self.welch.as_ref(), self.paired.as_ref());
        if let Some(n) = self.runs_for_significance {
            let _ = writeln!(
                md,
                "About {n} runs a variant would find a difference of this size at the 5 % level \
                 with 80 % power (normal approximation, the pooled spread)."
            );
        }
        if let Some(t) = &self.training {
            t.markdown(&self.names, heading, &mut md);
        }
        md
    }
}

/// Mean and sample standard deviation (`None` below two values).
pub fn mean_sd(xs: &[f64]) -> (f64, Option<f64>) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let sd = (xs.len() > 1)
        .then(|| (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    (mean, sd)
}

/// Welch's t test of `b`'s mean against `a`'s (positive when `b` is larger); `None` below two
/// values in either, or with no spread in both.
pub fn welch(a: &[f64], b: &[f64]) -> Option<TTest> {
    let (ma, sa) = mean_sd(a);
    let (mb, sb) = mean_sd(b);
    let (va, vb) = (sa? * sa? / a.len() as f64, sb? * sb? / b.len() as f64);
    if va + vb == 0.0 {
        return None;
    }
    let t = (mb - ma) / (va + vb).sqrt();
    let df =
        (va + vb).powi(2) / (va * va / (a.len() as f64 - 1.0) + vb * vb / (b.len() as f64 - 1.0));
    Some(TTest {
        t,
        df,
        p: student_t_two_sided_p(t, df),
    })
}

/// The paired t test of differences against zero; `None` below two differences or with no
/// spread in them.
pub fn paired_t(differences: &[f64]) -> Option<TTest> {
    let (mean, sd) = mean_sd(differences);
    let sd = sd.filter(|&sd| sd > 0.0)?;
    let t = mean / (sd / (differences.len() as f64).sqrt());
    let df = differences.len() as f64 - 1.0;
    Some(TTest {
        t,
        df,
        p: student_t_two_sided_p(t, df),
    })
}

/// P(|T| ≥ |t|) for Student's t with `df` degrees of freedom, by statrs (its survival
/// function keeps the small p of a large t).
fn student_t_two_sided_p(t: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => (2.0 * dist.sf(t.abs())).min(1.0),
        Err(_) => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_training_window_counts_the_policys_episodes_that_ended_in_it() {
        assert_eq!(
            "20000..40000".parse::<EnvStepWindow>(),
            Ok(EnvStepWindow {
                from: 20000,
                to: 40000
            })
        );
        for (bad, says) in [
            ("40000..20000", "FROM must be below TO"),
            ("5..5", "FROM must be below TO"),
            ("20000-40000", "give the window as FROM..TO"),
            ("..40000", "give the window as FROM..TO"),
        ] {
            let err = bad.parse::<EnvStepWindow>().unwrap_err();
            assert!(err.contains(bad) && err.contains(says), "{err}");
        }
        let dir = std::env::temp_dir().join(format!("lalb-window-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("eval")).unwrap();
        std::fs::write(dir.join("eval/eval.json"), "{}").unwrap();
        // Episodes ending at 10, 20, ..., 100 env steps; every third a demonstration (reached,
        // never counted), every other policy episode reached; the last line cut by a crash.
        let mut csv = format!("{}\n", lalb_run::CSV_HEADER);
        for i in 1..=10u64 {
            let demo = u8::from(i % 3 == 0);
            let outcome = if demo == 1 || i % 2 == 0 {
                "reached"
            } else {
                "truncated"
            };
            csv.push_str(&format!(
                "{i},0,{},-1.0,10,{outcome},1,1,1,1.0,{demo}\n",
                10 * i
            ));
        }
        csv.push_str("11,0,110,-1");
        std::fs::write(dir.join("metrics.csv"), csv).unwrap();
        let window = |from, to| EnvStepWindow { from, to };
        // 30..80: episodes 3 (a demonstration), 4, 5, 6 (a demonstration), 7.
        for d in [dir.clone(), dir.join("eval")] {
            let t = Trained::load(&d, window(30, 80)).unwrap();
            assert_eq!((t.episodes, t.reached), (3, 1), "{}", d.display());
        }
        // A window past the run's end, or one no policy episode ended in, is refused.
        let refused = |from, to| {
            Trained::load(&dir, window(from, to))
                .unwrap_err()
                .to_string()
        };
        let err = refused(200, 300);
        assert!(
            err.contains("metrics.csv")
                && err.contains("recorded only 100 env steps, short of the window's end 300"),
            "{err}"
        );
        let err = refused(85, 90);
        assert!(
            err.contains("no episode of the policy ended from 85 up to 90"),
            "{err}"
        );
        // A run evaluated into itself (`lalb eval --out RUN`) is read from its own directory.
        std::fs::write(dir.join("eval.json"), "{}").unwrap();
        assert_eq!(Trained::load(&dir, window(30, 80)).unwrap().episodes, 3);
        // A row cut in the middle of the file is refused, by line.
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        std::fs::write(
            dir.join("metrics.csv"),
            text.replacen(",10,reached,1,1,1,1.0,0\n", ",10,reached,1,1,1,1.0,\n", 1),
        )
        .unwrap();
        let err = refused(30, 80);
        assert!(
            err.contains("line 3: 11 columns and demonstration \"\""),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn student_t_p_values_match_the_closed_forms_and_the_tables() {
        for t in [0.0_f64, 0.3, 1.0, 2.5, 7.0, -1.7] {
            // One degree of freedom is Cauchy's distribution: p = 1 − (2/π) atan|t|.
            let cauchy = 1.0 - 2.0 / std::f64::consts::PI * f64::atan(t.abs());
            assert!(
                (student_t_two_sided_p(t, 1.0) - cauchy).abs() < 1e-10,
                "t {t}"
            );
            // Two: p = 1 − |t| / sqrt(t² + 2).
            let two = 1.0 - t.abs() / (t * t + 2.0).sqrt();
            assert!((student_t_two_sided_p(t, 2.0) - two).abs() < 1e-10, "t {t}");
        }
        // Tables: t_{0.975} is 2.228139 at 10 degrees of freedom and 1.959964 at infinity.
        assert!((student_t_two_sided_p(2.228_139, 10.0) - 0.05).abs() < 1e-6);
        assert!((student_t_two_sided_p(1.959_964, 1e7) - 0.05).abs() < 1e-5);
    }

    #[test]
    fn welch_and_paired_t_match_scipy_and_need_two_runs_with_spread() {
        // Means 2.5 and 5, variances 5/3 and 20/3: t = 2.5 / sqrt(25/12) = √3,
        // df = (25/12)² / ((5/12)²/3 + (20/12)²/3) = 75/17.
        let w = welch(&[1.0, 2.0, 3.0, 4.0], &[2.0, 4.0, 6.0, 8.0]).unwrap();
        assert!((w.t - 3f64.sqrt()).abs() < 1e-12, "{w:?}");
        assert!((w.df - 75.0 / 17.0).abs() < 1e-12, "{w:?}");
        // SciPy's `ttest_ind(b, a, equal_var=False)` gives p = 0.15158050484530375.
        assert!((w.p - 0.151_580_504_845_303_75).abs() < 1e-9, "{w:?}");
        assert_eq!(welch(&[0.5], &[0.4, 0.6]), None);
        assert_eq!(welch(&[0.5, 0.5], &[0.6, 0.6]), None);
        // SciPy's `ttest_rel([2, 4, 7, 8], [1, 2, 3, 4])`: t = 11/3, p = 0.03508151471548191.
        let p = paired_t(&[1.0, 2.0, 4.0, 4.0]).unwrap();
        assert!((p.t - 11.0 / 3.0).abs() < 1e-12 && p.df == 3.0, "{p:?}");
        assert!((p.p - 0.035_081_514_715_481_91).abs() < 1e-9, "{p:?}");
        assert_eq!(paired_t(&[0.1]), None);
        assert_eq!(paired_t(&[0.1, 0.1]), None);
        let reversed = welch(&[2.0, 4.0, 6.0, 8.0], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((reversed.t + w.t).abs() < 1e-12 && (reversed.p - w.p).abs() < 1e-12);
    }
}
