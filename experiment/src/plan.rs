//! The paper's comparisons as sets of variants: each a name, a label, the paper's figure and
//! what it changes in the base run config.

use lalb_proto::Algorithm;
use lalb_replay::LookBackMode;
use lalb_run::RunConfig;

use crate::ExperimentError;

/// One run of an experiment: a name and what it changes in the base config.
pub struct Variant {
    pub name: String,
    pub label: String,
    /// The paper's figure for this variant, as printed in the report.
    pub paper: String,
    pub apply: Box<dyn Fn(&mut RunConfig) + Send + Sync>,
}

/// SAC/TD3 × HER/LALB-HER, the paper's Table 5, with its success rates.
pub fn ablation() -> Vec<Variant> {
    let paper = |a: Algorithm, lb: LookBackMode| match (a, lb) {
        (Algorithm::Sac, LookBackMode::Off) => "86.1 %",
        (Algorithm::Sac, _) => "94.2 %",
        (Algorithm::Td3, LookBackMode::Off) => "84.9 %",
        (Algorithm::Td3, _) => "92.7 %",
    };
    let mut v = Vec::new();
    for (algorithm, a) in [(Algorithm::Sac, "sac"), (Algorithm::Td3, "td3")] {
        for (look_back, h) in [(LookBackMode::Off, "her"), (LookBackMode::Sampled, "lalb")] {
            v.push(Variant {
                name: format!("{a}-{h}"),
                label: format!(
                    "{}+{}",
                    a.to_uppercase(),
                    if h == "her" { "HER" } else { "LALB-HER" }
                ),
                paper: paper(algorithm, look_back).to_owned(),
                apply: Box::new(move |c: &mut RunConfig| {
                    c.learner.algorithm = algorithm;
                    c.replay.look_back = look_back;
                }),
            });
        }
    }
    v
}

/// k in {5, 10, 15} × k_h in {30, 40, 50} with SAC+LALB-HER, the paper's Table 3, with its
/// training times.
pub fn grid() -> Vec<Variant> {
    // Table 3: training time in hours, mean ± sd.
    let paper = |k: usize, kh: usize| match (k, kh) {
        (5, 30) => "35.37 ± 0.55 h",
        (10, 30) => "32.67 ± 1.24 h",
        (15, 30) => "42.13 ± 1.06 h",
        (5, 40) => "43.07 ± 1.29 h",
        (10, 40) => "38.31 ± 0.61 h",
        (15, 40) => "49.66 ± 0.59 h",
        (5, 50) => "52.93 ± 1.63 h",
        (10, 50) => "46.77 ± 1.15 h",
        _ => "61.33 ± 1.16 h",
    };
    let mut v = Vec::new();
    for kh in [30, 40, 50] {
        for k in [5, 10, 15] {
            v.push(Variant {
                name: format!("k{k}-kh{kh}"),
                label: format!("({k}, {kh})"),
                paper: paper(k, kh).to_owned(),
                apply: Box::new(move |c: &mut RunConfig| {
                    c.learner.algorithm = Algorithm::Sac;
                    c.replay.look_back = LookBackMode::Sampled;
                    c.replay.look_ahead_goals = k;
                    c.replay.look_back_goals = k;
                    c.replay.look_back_probes = kh;
                }),
            });
        }
    }
    v
}

/// The variants named by `--variants`, in the experiment's order; all of them when none is.
pub fn chosen(all: Vec<Variant>, names: &[String]) -> Result<Vec<Variant>, ExperimentError> {
    if names.is_empty() {
        return Ok(all);
    }
    for (i, name) in names.iter().enumerate() {
        if !all.iter().any(|v| v.name == *name) {
            let known: Vec<&str> = all.iter().map(|v| v.name.as_str()).collect();
            return Err(ExperimentError::UnknownVariant {
                name: name.clone(),
                known: known.join(", "),
            });
        }
        if names[..i].contains(name) {
            return Err(ExperimentError::VariantTwice { name: name.clone() });
        }
    }
    Ok(all
        .into_iter()
        .filter(|v| names.contains(&v.name))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_are_chosen_by_name_in_the_experiments_order() {
        let names = |v: Vec<Variant>| v.into_iter().map(|v| v.name).collect::<Vec<_>>();
        let pick = |s: &[&str]| s.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(names(chosen(grid(), &[]).unwrap()).len(), 9);
        assert_eq!(
            names(chosen(grid(), &pick(&["k10-kh50", "k10-kh30"])).unwrap()),
            ["k10-kh30", "k10-kh50"]
        );
        let err = chosen(grid(), &pick(&["k10-kh60"]))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("\"k10-kh60\"") && err.contains("k15-kh50"),
            "{err}"
        );
    }
}
