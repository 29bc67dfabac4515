//! `lalb compare`: two variants' evaluated runs side by side, seed by seed
//! (`lalb_experiment::compare`), as Markdown or JSON.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use lalb_experiment::{Comparison, EnvStepWindow, Evaluated};

#[derive(Args)]
pub struct CompareArgs {
    /// The baseline's runs in seed order, comma- or space-separated (`--baseline
    /// runs/her-s{1..8}` in bash): run directories evaluated with `lalb eval --out RUN/eval`,
    /// or evaluation directories themselves.
    #[arg(long, value_delimiter = ',', num_args = 1.., required = true)]
    baseline: Vec<PathBuf>,
    /// The candidate's runs in the same seed order: the i-th is paired with the baseline's
    /// i-th.
    #[arg(long, value_delimiter = ',', num_args = 1.., required = true)]
    candidate: Vec<PathBuf>,
    /// The two variants' names in the report: BASELINE,CANDIDATE.
    #[arg(long, value_delimiter = ',', default_value = "baseline,candidate")]
    names: Vec<String>,
    /// Also compare how often each run's training episodes reached their goal over this
    /// window of env steps, FROM..TO: those whose row in its metrics.csv has env steps from
    /// FROM up to, not including, TO (exploring, the random warm-up's included;
    /// demonstrations left out): how fast each variant learns, beside where it ended. Every
    /// run must have reached TO.
    #[arg(long, value_name = "FROM..TO")]
    training_window: Option<EnvStepWindow>,
    /// Print the comparison as JSON instead of Markdown.
    #[arg(long)]
    json: bool,
}

pub fn run(args: CompareArgs) -> Result<()> {
    let [baseline_name, candidate_name] = args.names.as_slice() else {
        bail!(
            "--names {}: give two names, the baseline's and the candidate's, comma-separated",
            args.names.join(",")
        );
    };
    // A name heads a Markdown table column: it must show, and not split the table.
    for name in [baseline_name, candidate_name] {
        if name.trim().is_empty() || name.contains('|') {
            bail!(
                "--names {}: {name:?} cannot head a column; give two non-empty names without `|`",
                args.names.join(",")
            );
        }
    }
    let names = [baseline_name.clone(), candidate_name.clone()];
    let (baseline, candidate) = (
        Evaluated::load_all(&args.baseline)?,
        Evaluated::load_all(&args.candidate)?,
    );
    let mut c = Comparison::new(names, &baseline, &candidate)?;
    for note in c.notes() {
        eprintln!("note: {note}");
    }
    if let Some(window) = args.training_window {
        c.add_training(window, &args.baseline, &args.candidate)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        print!("{}", c.markdown());
    }
    Ok(())
}
