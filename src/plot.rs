//! `lalb plot curve`: the learning curve of one or more runs, the mean return of each episode
//! and the 100 before it (the paper's Figure 8), as SVG or PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use crate::render::{Frame, Rgb, Shape, write_picture};
use crate::run_dir::RunDir;

#[derive(Args)]
pub struct PlotArgs {
    #[command(subcommand)]
    command: PlotCommand,
}

#[derive(Subcommand)]
enum PlotCommand {
    /// Mean return of each episode and the 100 before it, one line per run.
    Curve {
        /// Run directories (their metrics.csv) or metrics CSV files.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Output picture, .svg or .png.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        /// Episodes averaged: each point is the mean of its episode and this many before it.
        #[arg(long, default_value_t = 100)]
        window: usize,
    },
    /// One greedy evaluation episode's path over the arena (the paper's Figures 3, 4, 6, 7).
    Episode {
        /// A run directory or a checkpoint file; given more than once, the checkpoints act as
        /// the ensemble of `lalb eval`, their critics choosing each action.
        #[arg(long, required = true)]
        checkpoint: Vec<PathBuf>,
        /// Candidate actions per checkpoint at each env step, as for `lalb eval`.
        #[arg(long, default_value_t = 1)]
        candidates: usize,
        /// Environment: a built-in layout or a layout file.
        #[arg(long, default_value = "train")]
        env: String,
        /// The target X,Y; default: the layout's training target.
        #[arg(long, value_parser = crate::sim_cmd::parse_goal, allow_hyphen_values = true)]
        target: Option<[f32; 2]>,
        /// Reset seed (the start heading).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 500)]
        max_steps: u32,
        /// Output picture, .svg or .png.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
}

/// The episode returns of a run's metrics CSV, in episode order.
pub fn read_returns(run: &Path) -> Result<Vec<f64>> {
    let path = if run.is_dir() {
        RunDir::csv_path(run)
    } else {
        run.to_owned()
    };
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading the metrics CSV {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let Some(col) = header.iter().position(|h| *h == "return") else {
        bail!("{}: no \"return\" column in its header", path.display());
    };
    // Demonstrations (the gait's episodes) are not the policy's: left out of its curve.
    let demo_col = header.iter().position(|h| *h == "demonstration");
    let mut returns = Vec::new();
    let rows: Vec<&str> = lines.collect();
    for (i, line) in rows.iter().enumerate() {
        // A last row with fewer columns than the header was cut short by a killed run (a
        // resume sets it aside too): not an episode.
        if i + 1 == rows.len() && line.split(',').count() < header.len() {
            eprintln!(
                "lalb plot: {} line {}: fewer columns than its header (a row cut short), left out",
                path.display(),
                i + 2
            );
            continue;
        }
        if demo_col.is_some_and(|c| line.split(',').nth(c) == Some("1")) {
            continue;
        }
        let Some(field) = line.split(',').nth(col) else {
            bail!(
                "{} line {}: missing the return column",
                path.display(),
                i + 2
            );
        };
        let value = field.parse::<f64>().with_context(|| {
            format!(
                "{} line {}: return {field:?} is not a number",
                path.display(),
                i + 2
            )
        })?;
        if !value.is_finite() {
            bail!(
                "{} line {}: return {field:?} is not a finite number",
                path.display(),
                i + 2
            );
        }
        returns.push(value);
    }
    if returns.is_empty() {
        bail!("{}: no episodes yet", path.display());
    }
    Ok(returns)
}

/// The mean of each value and the `window` before it, each summed afresh so that one huge
/// value does not leave its rounding in the means after it.
pub fn trailing_mean(values: &[f64], window: usize) -> Vec<f64> {
    (0..values.len())
        .map(|i| {
            let w = &values[i.saturating_sub(window)..=i];
            let n = w.len() as f64;
            match w.iter().sum::<f64>() {
                sum if sum.is_finite() => sum / n,
                // Finite values near f64::MAX overflow their sum, not their mean.
                _ => w.iter().map(|v| v / n).sum(),
            }
        })
        .collect()
}

/// About five round tick values covering [lo, hi]; none for a range that is not finite or
/// too narrow to tell from its ends.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(lo.is_finite() && hi.is_finite() && span.is_finite()) || span <= 0.0 {
        return Vec::new();
    }
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    // Counted by index, so a step lost in the ends' rounding cannot loop for ever; values
    // that rounding makes equal are one tick.
    let first = (lo / step).ceil();
    let count = ((hi + 1e-9 * span) / step).floor() - first + 1.0;
    let mut out: Vec<f64> = (0..count.clamp(0.0, 20.0) as i64)
        .map(|i| (first + i as f64) * step)
        .collect();
    out.dedup();
    out
}

const COLOURS: [Rgb; 6] = [
    Rgb(20, 110, 200),
    Rgb(220, 120, 0),
    Rgb(40, 150, 60),
    Rgb(200, 30, 40),
    Rgb(120, 70, 170),
    Rgb(90, 90, 90),
];

pub fn run(args: PlotArgs) -> Result<()> {
    match args.command {
        PlotCommand::Curve { runs, out, window } => curve(&runs, &out, window),
        PlotCommand::Episode {
            checkpoint,
            candidates,
            env,
            target,
            seed,
            max_steps,
            out,
        } => episode(&checkpoint, candidates, &env, target, seed, max_steps, &out),
    }
}

fn episode(
    checkpoints: &[PathBuf],
    candidates: usize,
    env: &str,
    target: Option<[f32; 2]>,
    seed: u64,
    max_steps: u32,
    out: &Path,
) -> Result<()> {
    use lalb_actor::sim::{EnvLayout, Sim, TargetSampler};
    let layout = EnvLayout::load(env)?;
    let goal = target.unwrap_or(layout.target);
    if let Err(p) = TargetSampler::new(&layout).check(goal[0], goal[1]) {
        bail!("--target {},{}: {p}", goal[0], goal[1]);
    }
    if max_steps == 0 {
        bail!("--max-steps 0: must be at least 1 env step");
    }
    let mut path = Vec::new();
    let r = if let ([checkpoint], 1) = (checkpoints, candidates) {
        let (learner, mut sim_config, _) = crate::eval::load(checkpoint)?;
        sim_config.max_env_steps = max_steps;
        let mut policy =
            lalb_proto::Policy::new(learner.export_policy("plot", learner.opt_steps()))?;
        let mut sim = Sim::new(sim_config, layout.clone())?;
        lalb_actor::evaluate::run_greedy(&mut sim, &mut policy, goal, seed, Some(&mut path))?
    } else {
        let mut loaded = crate::eval::load_ensemble(checkpoints, false, candidates)?;
        loaded.sim.max_env_steps = max_steps;
        let mut sim = Sim::new(loaded.sim, layout.clone())?;
        let ensemble = &mut loaded.ensemble;
        ensemble.reset(seed);
        let mut act = |_: &Sim, obs: &lalb_proto::Obs| ensemble.act(obs);
        lalb_actor::evaluate::run_episode(&mut sim, &mut act, goal, seed, Some(&mut path))?
    };
    crate::render::top_view(&layout, &[(&path, goal, r.outcome)], out)?;
    let t = r.term_sums;
    println!(
        "target ({}, {}): {} after {} env steps, return {:.0} (R1 {:.0}, R2 {:.0}, R3 {:.0}, R4 {:.0}, R5 {:.0}, R6 {:.0}), {:.2} m from it at the end; path in {}",
        goal[0],
        goal[1],
        r.outcome.name(),
        r.steps,
        r.episode_return,
        t[0],
        t[1],
        t[2],
        t[3],
        t[4],
        t[5],
        r.final_distance_m,
        out.display()
    );
    Ok(())
}

fn curve(runs: &[PathBuf], out: &Path, window: usize) -> Result<()> {
    let curves: Vec<(String, Vec<f64>)> = runs
        .iter()
        .map(|r| {
            let name = r.file_name().map_or_else(
                || r.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok((name, trailing_mean(&read_returns(r)?, window)))
        })
        .collect::<Result<_>>()?;
    let (width, height) = (900u32, 520u32);
    let (left, right, bottom, top) = (90.0f32, 20.0f32, 60.0f32, 30.0f32);
    let episodes = curves
        .iter()
        .map(|(_, c)| c.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let lo = curves
        .iter()
        .flat_map(|(_, c)| c)
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = curves
        .iter()
        .flat_map(|(_, c)| c)
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    // A flat curve gets a band round it, wide enough to show at its magnitude.
    let (lo, hi) = if hi - lo < 1.0 {
        let pad = (0.05 * hi.abs().max(lo.abs())).max(1.0);
        (lo - pad, hi + pad)
    } else {
        (lo, hi)
    };
    let plot_w = width as f32 - left - right;
    let plot_h = height as f32 - top - bottom;
    // World = pixels from the bottom-left corner of the picture, y up.
    let x_of = |e: f64| left + (e / (episodes - 1) as f64) as f32 * plot_w;
    let y_of = |v: f64| bottom + ((v - lo) / (hi - lo)) as f32 * plot_h;
    let ink = Rgb(40, 40, 40);
    let grid = Rgb(225, 225, 225);
    let mut shapes = Vec::new();
    let label = |at: [f32; 2], text: String, centred: bool| Shape::Text {
        at,
        text,
        size_px: 14.0,
        centred,
        colour: ink,
    };
    for t in ticks(lo, hi) {
        let y = y_of(t);
        shapes.push(Shape::Polyline {
            points: vec![[left, y], [left + plot_w, y]],
            stroke: grid,
            width_m: 1.0,
        });
        shapes.push(label([8.0, y - 5.0], format!("{t:.0}"), false));
    }
    for t in ticks(0.0, (episodes - 1) as f64) {
        let x = x_of(t);
        shapes.push(Shape::Polyline {
            points: vec![[x, bottom], [x, bottom + plot_h]],
            stroke: grid,
            width_m: 1.0,
        });
        shapes.push(label([x, bottom - 22.0], format!("{t:.0}"), true));
    }
    shapes.push(Shape::Polyline {
        points: vec![
            [left, bottom + plot_h],
            [left, bottom],
            [left + plot_w, bottom],
        ],
        stroke: ink,
        width_m: 1.5,
    });
    shapes.push(label([left + plot_w / 2.0, 12.0], "episode".into(), true));
    shapes.push(label(
        [left, bottom + plot_h + 10.0],
        format!("mean return of each episode and the {window} before it"),
        false,
    ));
    for (i, (_, curve)) in curves.iter().enumerate() {
        shapes.push(Shape::Polyline {
            points: curve
                .iter()
                .enumerate()
                .map(|(e, v)| [x_of(e as f64), y_of(*v)])
                .collect(),
            stroke: COLOURS[i % COLOURS.len()],
            width_m: 2.0,
        });
    }
    // The legend, on a white box in the top right corner so the curves do not cross its
    // names: a sample line and the run's name per run, the box as wide as the longest name
    // (about 9 px a character at 14 px).
    let longest = curves
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(0);
    let (legend_w, top_y) = (50.0 + 9.0 * longest as f32, bottom + plot_h - 6.0);
    let legend_x = left + plot_w - legend_w - 8.0;
    let legend_bottom = top_y - 20.0 * curves.len() as f32 - 8.0;
    shapes.push(Shape::Polygon {
        points: vec![
            [legend_x, legend_bottom],
            [legend_x + legend_w, legend_bottom],
            [legend_x + legend_w, top_y],
            [legend_x, top_y],
        ],
        fill: Rgb(255, 255, 255),
        stroke: Some(grid),
    });
    for (i, (name, _)) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let y = top_y - 20.0 * (i as f32 + 1.0);
        shapes.push(Shape::Polyline {
            points: vec![[legend_x + 8.0, y + 5.0], [legend_x + 38.0, y + 5.0]],
            stroke: colour,
            width_m: 3.0,
        });
        shapes.push(Shape::Text {
            at: [legend_x + 46.0, y],
            text: name.clone(),
            size_px: 14.0,
            centred: false,
            colour: ink,
        });
    }
    let frame = Frame {
        x0: 0.0,
        y1: height as f32,
        scale: 1.0,
        margin: 0.0,
    };
    write_picture(&shapes, &frame, width, height, out)?;
    eprintln!(
        "{} run(s), up to {episodes} episodes, written to {}",
        curves.len(),
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailing_mean_is_the_episode_and_the_window_before_it() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(trailing_mean(&v, 2), vec![1.0, 1.5, 2.0, 3.0, 4.0]);
        assert_eq!(trailing_mean(&v, 100), vec![1.0, 1.5, 2.0, 2.5, 3.0]);
        assert_eq!(trailing_mean(&v, 0), v.to_vec());
    }

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 100.0), vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        let t = ticks(-6853.0, -55.0);
        assert!(
            t.len() >= 3 && t.iter().all(|v| (-6853.0..=-55.0).contains(v)),
            "{t:?}"
        );
        // Ends too close for their magnitude, or not finite: no ticks, and no endless loop.
        assert_eq!(ticks(1e20, 1e20), Vec::<f64>::new());
        let t = ticks(1e20, 1e20 + 16384.0);
        assert!(t.windows(2).all(|w| w[0] < w[1]), "{t:?}");
        assert_eq!(ticks(0.0, f64::INFINITY), Vec::<f64>::new());
        let t = ticks(1e20, 1.1e20);
        assert!((5..=6).contains(&t.len()), "{t:?}");
    }

    #[test]
    fn a_huge_return_leaves_no_rounding_in_the_means_after_it() {
        let v = [1e20, -1341.0, -1341.0];
        assert_eq!(trailing_mean(&v, 1)[2], -1341.0);
        // Returns near f64::MAX: their sum overflows, their mean does not.
        let huge = [1.7e308, 1.7e308, 5.0];
        assert_eq!(trailing_mean(&huge, 100)[1], 1.7e308);
        assert!(trailing_mean(&huge, 100).iter().all(|m| m.is_finite()));
    }
}
