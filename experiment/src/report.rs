//! The Markdown report of `lalb experiment`: each variant's runs beside the paper's figure, and
//! for the ablation each algorithm's LALB-HER against its HER, seed by seed.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::compare::mean_sd;
use crate::plan::{Variant, ablation, grid};
use crate::{Comparison, EnvStepWindow, Evaluated, ExperimentError};

type Result<T, E = ExperimentError> = std::result::Result<T, E>;

/// What every run of an experiment shares, as the report's first paragraph says it.
pub struct Shared {
    /// Where the runs are: `OUT/<variant>-seed<seed>`.
    pub out: PathBuf,
    /// Env steps each run trains for.
    pub env_steps: u64,
    pub seeds: Vec<u64>,
    /// The environment's name.
    pub env: String,
    /// The target set every run is evaluated on.
    pub targets: PathBuf,
    /// Step limit of an evaluation episode.
    pub eval_max_steps: u32,
}

/// What one finished run measured.
pub struct Measured {
    pub env_steps: u64,
    pub opt_steps: u64,
    pub wall_s: f64,
    /// Wall seconds until the training episodes' success over the last 100 first reached the
    /// threshold (grid only).
    pub time_to_threshold_s: Option<f64>,
    pub success_rate: f64,
    pub avg_steps: Option<f64>,
    pub max_steps: Option<u64>,
    /// Look-back relabels per env step, from the run's report.json (absent in runs written
    /// before it was reported).
    pub look_back_per_env_step: Option<f64>,
}

/// The Markdown report of an experiment: the variants' rows beside the paper's figures
/// (`threshold`: the grid's, with the time to learn; none: the ablation's, with each
/// algorithm's LALB-HER set against its HER by `Comparison`), and what the reader should know
/// beside it (the comparisons' notes).
pub fn markdown(
    common: &Shared,
    title: &str,
    threshold: Option<f64>,
    variants: &[Variant],
    rows: &[(&Variant, u64, &Measured)],
) -> Result<(String, Vec<String>)> {
    let mut md = String::new();
    let mut notes = Vec::new();
    writeln!(md, "# {title}\n")?;
    writeln!(
        md,
        "Each run: {} env steps on `{}`, seeds {:?}, evaluated greedily on `{}` (episodes of at most {} env steps). \
         Runs in `{}`; run the same `lalb experiment` command again to resume or extend.\n",
        common.env_steps,
        common.env,
        common.seeds,
        common.targets.display(),
        common.eval_max_steps,
        common.out.display()
    )?;
    let every = match threshold {
        None => ablation().len(),
        Some(_) => grid().len(),
    };
    if variants.len() < every {
        let names: Vec<&str> = variants.iter().map(|v| v.name.as_str()).collect();
        writeln!(md, "Only the variants {} (--variants).\n", names.join(", "))?;
    }
    let pct = |v: f64| format!("{:.1} %", 100.0 * v);
    let hours = |s: f64| {
        if s < 3600.0 {
            format!("{:.1} min", s / 60.0)
        } else {
            format!("{:.2} h", s / 3600.0)
        }
    };
    match threshold {
        None => {
            writeln!(
                md,
                "| variant | paper (Table 5, 2000 targets) | runs | success | avg steps | max steps | look-back relabels per env step | env steps | optimiser steps | wall |"
            )?;
            writeln!(md, "|---|---|---|---|---|---|---|---|---|---|")?;
        }
        Some(t) => {
            writeln!(
                md,
                "Time to learn: wall time until the success of the last 100 training episodes reached {:.0} %.\n",
                100.0 * t
            )?;
            writeln!(
                md,
                "| (k, k_h) | paper training time (Table 3) | runs | time to learn | success | avg steps | max steps | look-back relabels per env step | env steps | optimiser steps | wall |"
            )?;
            writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
        }
    }
    for v in variants {
        let mine: Vec<&Measured> = rows
            .iter()
            .filter(|(rv, _, _)| std::ptr::eq(*rv, v))
            .map(|(_, _, m)| *m)
            .collect();
        if mine.is_empty() {
            continue;
        }
        let rates: Vec<f64> = mine.iter().map(|m| m.success_rate).collect();
        let success = match mean_sd(&rates) {
            (mean, Some(sd)) => format!("{} ± {:.1}", pct(mean), 100.0 * sd),
            (mean, None) => pct(mean),
        };
        let avg: Vec<f64> = mine.iter().filter_map(|m| m.avg_steps).collect();
        let avg = if avg.is_empty() {
            "—".to_owned()
        } else {
            format!("{:.1}", mean_sd(&avg).0)
        };
        let max = mine
            .iter()
            .filter_map(|m| m.max_steps)
            .max()
            .map_or("—".to_owned(), |m| m.to_string());
        let sum =
            |f: fn(&Measured) -> f64| mine.iter().map(|m| f(m)).sum::<f64>() / mine.len() as f64;
        let look_back: Vec<f64> = mine
            .iter()
            .filter_map(|m| m.look_back_per_env_step)
            .collect();
        let look_back = if look_back.len() == mine.len() {
            format!("{:.2}", mean_sd(&look_back).0)
        } else {
            "—".to_owned()
        };
        let tail = format!(
            "{look_back} | {:.0} | {:.0} | {}",
            sum(|m| m.env_steps as f64),
            sum(|m| m.opt_steps as f64),
            hours(sum(|m| m.wall_s))
        );
        match threshold {
            None => writeln!(
                md,
                "| {} | {} | {} | {success} | {avg} | {max} | {tail} |",
                v.label,
                v.paper,
                mine.len()
            )?,
            Some(_) => {
                let reached: Vec<f64> = mine.iter().filter_map(|m| m.time_to_threshold_s).collect();
                let time = if reached.len() == mine.len() {
                    hours(mean_sd(&reached).0)
                } else {
                    format!(
                        "not reached in {} of {}",
                        mine.len() - reached.len(),
                        mine.len()
                    )
                };
                writeln!(
                    md,
                    "| {} | {} | {} | {time} | {success} | {avg} | {max} | {tail} |",
                    v.label,
                    v.paper,
                    mine.len()
                )?
            }
        }
    }
    if threshold.is_none() {
        // Each algorithm's LALB-HER runs against its HER runs, paired by seed: the seeds both
        // have finished, in the order given (with --jobs, one may be ahead of the other).
        for (a, name) in [("sac", "SAC"), ("td3", "TD3")] {
            let (her, lalb) = (format!("{a}-her"), format!("{a}-lalb"));
            let seeds = seeds_of_both(rows, &common.seeds, [&her, &lalb]);
            if seeds.is_empty() {
                continue;
            }
            let dirs = |variant: &str| -> Vec<PathBuf> {
                seeds
                    .iter()
                    .map(|seed| common.out.join(format!("{variant}-seed{seed}")))
                    .collect()
            };
            let (her, lalb) = (dirs(&her), dirs(&lalb));
            let names = [format!("{name}+HER"), format!("{name}+LALB-HER")];
            let evaluated = Evaluated::load_all;
            let mut c = Comparison::new(names, &evaluated(&her)?, &evaluated(&lalb)?)?;
            notes.extend(c.notes().iter().cloned());
            // How fast each learns: its training episodes over the budget's second half. A
            // budget too short for an episode to end there has no such section, and says why.
            let window = EnvStepWindow {
                from: common.env_steps / 2,
                to: common.env_steps,
            };
            let no_training = match c.add_training(window, &her, &lalb) {
                Ok(()) => None,
                Err(ExperimentError::NoEpisodeInWindow { metrics, window }) => {
                    Some((metrics, window))
                }
                Err(e) => return Err(e),
            };
            writeln!(
                md,
                "\n## LALB-HER against HER, {name}\n\n{}",
                c.markdown_under("###")
            )?;
            if let Some((metrics, window)) = no_training {
                writeln!(
                    md,
                    "\nNo comparison of the training episodes over the budget's second half: in \
                     {}, no episode of the policy ended from {} up to {} env steps.",
                    metrics.display(),
                    window.from,
                    window.to
                )?;
            }
        }
    }
    Ok((md, notes))
}

/// The seeds, in the order given, that both variants (by name) have among `rows`.
pub fn seeds_of_both(
    rows: &[(&Variant, u64, &Measured)],
    seeds: &[u64],
    names: [&str; 2],
) -> Vec<u64> {
    let done = |name: &str, seed: u64| rows.iter().any(|(v, s, _)| v.name == name && *s == seed);
    seeds
        .iter()
        .copied()
        .filter(|&s| names.iter().all(|n| done(n, s)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_pairs_only_the_seeds_both_variants_have_finished() {
        let variants = ablation();
        let [sac_her, sac_lalb, td3_her, _] = &variants[..] else {
            panic!("four variants")
        };
        let m = Measured {
            env_steps: 1,
            opt_steps: 1,
            wall_s: 1.0,
            time_to_threshold_s: None,
            success_rate: 0.5,
            avg_steps: None,
            max_steps: None,
            look_back_per_env_step: None,
        };
        // With --jobs, LALB-HER's seed 2 finished before HER's; TD3's runs do not count.
        let rows = [
            (sac_her, 3, &m),
            (sac_lalb, 1, &m),
            (sac_lalb, 2, &m),
            (sac_her, 1, &m),
            (td3_her, 2, &m),
            (sac_lalb, 3, &m),
        ];
        let names = ["sac-her", "sac-lalb"];
        assert_eq!(seeds_of_both(&rows, &[3, 1, 2], names), [3, 1]);
        assert_eq!(seeds_of_both(&rows, &[2], names), Vec::<u64>::new());
        assert_eq!(seeds_of_both(&rows, &[1, 2], ["sac-lalb", "td3-her"]), [2]);
    }
}
