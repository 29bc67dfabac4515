//! What comparing runs can refuse. Each message names the file or the run and the offending
//! value, and says what to give instead.

use std::path::PathBuf;

use crate::EnvStepWindow;

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    File(#[from] lalb_run::FileError),
    /// Boxed: a run's and an evaluation's errors are large, and rare.
    #[error(transparent)]
    Run(Box<lalb_run::RunError>),
    #[error(transparent)]
    Eval(Box<lalb_eval::EvalError>),
    #[error(
        "{}: no evaluation there (neither eval.json nor eval/eval.json); `lalb eval \
         --checkpoint RUN --targets FILE --out RUN/eval` writes one",
        dir.display()
    )]
    NoEvaluation { dir: PathBuf },
    #[error(
        "{}: an incomplete evaluation ({answered} of {targets} targets answered); only complete \
         ones are compared",
        path.display()
    )]
    Incomplete {
        path: PathBuf,
        answered: usize,
        targets: u64,
    },
    /// The file is not `what` (an eval.csv, a run's metrics.csv).
    #[error("{}: no column `{name}` in its header; not {what}", path.display())]
    NoColumn {
        path: PathBuf,
        name: String,
        what: &'static str,
    },
    #[error("{} line {line}: fewer columns than its header", path.display())]
    ShortLine { path: PathBuf, line: usize },
    #[error(
        "{} ({csv_targets} targets, {csv_reached} reached) disagrees with {} ({targets} \
         targets, {reached} reached, success_rate {success_rate})",
        csv.display(), json.display()
    )]
    Disagrees {
        csv: PathBuf,
        csv_targets: usize,
        csv_reached: u64,
        json: PathBuf,
        targets: u64,
        reached: usize,
        success_rate: f64,
    },
    #[error(
        "{} line {line}: {columns} columns and demonstration {demonstration:?}; a row has \
         {expected} columns and demonstration 0 or 1",
        path.display()
    )]
    BadMetricsRow {
        path: PathBuf,
        line: usize,
        columns: usize,
        demonstration: String,
        expected: usize,
    },
    #[error("{} line {line}: env steps {field:?} is not a count", path.display())]
    NotACount {
        path: PathBuf,
        line: usize,
        field: String,
    },
    /// A run stopped short would have only the early part of the window counted.
    #[error(
        "{}: the run recorded only {last} env steps, short of the window's end {to}; give a \
         --training-window that every run has reached",
        path.display()
    )]
    ShortRun { path: PathBuf, last: u64, to: u64 },
    /// A run none of whose policy's episodes ended in the window asked for.
    #[error(
        "{}: no episode of the policy ended from {} up to {} env steps; a wider window may hold \
         some",
        metrics.display(), window.from, window.to
    )]
    NoEpisodeInWindow {
        metrics: PathBuf,
        window: EnvStepWindow,
    },
    /// Two evaluations of one run (RUN/eval and RUN/eval2) would be one training as two.
    #[error(
        "{} is the training of two of the runs compared (run {run} of {of}); each run is one seed",
        path.display()
    )]
    TrainedTwice {
        path: PathBuf,
        run: usize,
        of: usize,
    },
    #[error("no {which} runs to compare")]
    NoRuns { which: &'static str },
    #[error("{name}: {} is given twice (run {run}); each run is one seed", dir.display())]
    GivenTwice {
        name: String,
        dir: PathBuf,
        run: usize,
    },
    #[error(
        "{} was evaluated in `{env}`, {} in `{first_env}`: compare evaluations in one environment",
        dir.display(), first_dir.display()
    )]
    OtherEnv {
        dir: PathBuf,
        env: String,
        first_dir: PathBuf,
        first_env: String,
    },
    #[error(
        "{} and {} were evaluated in different layouts, both called `{env}` (env_digest \
         {first_digest} and {digest}): compare evaluations in one environment",
        first_dir.display(), dir.display()
    )]
    OtherLayout {
        first_dir: PathBuf,
        dir: PathBuf,
        env: String,
        first_digest: String,
        digest: String,
    },
    #[error(
        "{} ran episodes of at most {limit} env steps, {} of at most {first_limit}: compare \
         evaluations under one step limit",
        dir.display(), first_dir.display()
    )]
    OtherStepLimit {
        dir: PathBuf,
        limit: u64,
        first_dir: PathBuf,
        first_limit: u64,
    },
    #[error(
        "{} and {} were evaluated on different target sets ({first_targets} and {targets} \
         targets; target {at} differs): compare evaluations of one set",
        first_dir.display(), dir.display()
    )]
    OtherTargets {
        first_dir: PathBuf,
        dir: PathBuf,
        first_targets: usize,
        targets: usize,
        at: usize,
    },
    #[error("--variants: unknown variant {name:?}; this experiment's are {known}")]
    UnknownVariant { name: String, known: String },
    #[error("--variants: {name:?} is given twice")]
    VariantTwice { name: String },
    #[error("{}: no env_steps_budget; a report.json of lalb train has one", file.display())]
    NoBudget { file: PathBuf },
    #[error("formatting the report: {0}")]
    Format(#[from] std::fmt::Error),
}

impl From<lalb_run::RunError> for ExperimentError {
    fn from(e: lalb_run::RunError) -> Self {
        Self::Run(Box::new(e))
    }
}

impl From<lalb_eval::EvalError> for ExperimentError {
    fn from(e: lalb_eval::EvalError) -> Self {
        Self::Eval(Box::new(e))
    }
}
