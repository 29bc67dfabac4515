//! `lalb sim`: one episode with a hand-written controller.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::rollout::run_episode;
use lalb_actor::sim::{EnvLayout, Sim, SimConfig, SimError};
use lalb_proto::{Goal, Outcome};
use serde::Serialize;

#[derive(Args)]
pub struct SimArgs {
    /// Environment: a built-in layout (train, planks) or a path to a layout .toml file.
    #[arg(long, default_value = "train")]
    env: String,
    /// Controller: random (uniform leg commands), gait (rolls toward the goal, steering off
    /// near obstacles) or planned (the gait along a route planned round the obstacles).
    #[arg(long, default_value = "gait")]
    controller: ControllerKind,
    /// Goal as X,Y in metres; default: the layout's training target.
    #[arg(long, value_parser = parse_goal, allow_hyphen_values = true)]
    goal: Option<Goal>,
    /// Env steps to run at most (the episode also ends at a terminal or the step limit).
    #[arg(long, default_value_t = 500)]
    steps: u32,
    /// Seed of the start heading and of the random controller.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write a top view of the arena and the robot's path to this .svg or .png file.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Simulator config (TOML, the layout of configs/sim.toml); default: the built-in defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object instead of the text summary.
    #[arg(long)]
    json: bool,
}

/// The simulator config from a file, or the defaults.
pub fn load_sim_config(path: Option<&std::path::Path>) -> Result<SimConfig> {
    match path {
        None => Ok(SimConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading config {}", p.display()))?;
            // A parse error names the file itself; a bad value is named with it here.
            SimConfig::from_toml(&text, &p.display().to_string()).map_err(|e| match e {
                SimError::Config {
                    field,
                    value,
                    reason,
                } => anyhow::anyhow!("config {}: {field} = {value}: {reason}", p.display()),
                e => e.into(),
            })
        }
    }
}

pub fn parse_goal(s: &str) -> Result<Goal, String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [x, y] = parts.as_slice() else {
        return Err(format!("goal {s:?} must be X,Y"));
    };
    let num = |t: &str| -> Result<f32, String> {
        t.trim()
            .parse::<f32>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("goal coordinate {t:?} is not a finite number"))
    };
    Ok([num(x)?, num(y)?])
}

#[derive(Serialize)]
struct Summary {
    env: String,
    controller: &'static str,
    seed: u64,
    goal: Goal,
    env_steps: u32,
    distance_m: f32,
    displacement_m: f32,
    final_xy: [f32; 2],
    reached: bool,
    outcome: &'static str,
    #[serde(rename = "return")]
    episode_return: f32,
    env_steps_per_s: f64,
    non_finite: u32,
    collision_steps: u32,
    max_joint_overrun_m: f32,
    max_joint_speed_m_per_s: f32,
    env_step_s: f32,
}

pub fn run(args: SimArgs) -> Result<()> {
    if args.steps == 0 {
        bail!("--steps 0: an episode needs at least one env step");
    }
    let layout = EnvLayout::load(&args.env)?;
    let goal = args.goal.unwrap_or(layout.target);
    if !layout.arena.contains(goal[0], goal[1]) {
        bail!(
            "goal ({}, {}) is outside the arena x {:?}, y {:?} of environment {}",
            goal[0],
            goal[1],
            layout.arena.x,
            layout.arena.y,
            layout.name
        );
    }
    // The goals a policy is trained and tested on: not in or near an obstacle or the edge.
    if let Err(p) = lalb_actor::sim::TargetSampler::new(&layout).check(goal[0], goal[1]) {
        bail!("--goal {},{}: {p}", goal[0], goal[1]);
    }
    let cfg = SimConfig {
        max_env_steps: args.steps,
        ..load_sim_config(args.config.as_deref())?
    };
    let env_step_s = cfg.env_step_s();
    let mut sim = Sim::new(cfg, layout.clone())?;
    let mut controller = Controller::new(args.controller, args.seed);
    let r = run_episode(&mut sim, &mut controller, goal, args.seed, args.steps)?;
    let start = r.path[0];
    let end = *r.path.last().expect("path has the start");
    let summary = Summary {
        env: layout.name.clone(),
        controller: args.controller.name(),
        seed: args.seed,
        goal,
        env_steps: r.env_steps,
        distance_m: r.distance_m(),
        displacement_m: ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt(),
        final_xy: [end[0], end[1]],
        reached: r.outcome == Outcome::Reached,
        outcome: r.outcome.name(),
        episode_return: r.episode_return,
        env_steps_per_s: r.env_steps_per_s(),
        non_finite: r.non_finite_steps,
        collision_steps: r.collision_steps,
        max_joint_overrun_m: r.max_joint_overrun_m,
        max_joint_speed_m_per_s: r.max_joint_speed_m_per_s,
        env_step_s,
    };
    if let Some(path) = &args.render {
        let title = format!(
            "lalb sim: {} on {}, {} after {} env steps",
            args.controller.name(),
            layout.name,
            r.outcome.name(),
            r.env_steps
        );
        let drawn = lalb_figures::Trajectory {
            path: &r.path,
            goal,
            outcome: r.outcome,
        };
        lalb_figures::top_view(&layout, &[drawn], &title, path)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let s = &summary;
        println!(
            "environment {} · controller {} · seed {}",
            s.env, s.controller, s.seed
        );
        println!("goal ({:.2}, {:.2}) · {}", s.goal[0], s.goal[1], s.outcome);
        println!(
            "{} env steps ({:.1} s simulated) · path {:.2} m · displacement {:.2} m · final ({:.2}, {:.2})",
            s.env_steps,
            s.env_steps as f32 * env_step_s,
            s.distance_m,
            s.displacement_m,
            s.final_xy[0],
            s.final_xy[1]
        );
        println!(
            "return {:.1} · {} collision steps · {:.0} env steps/s · non-finite steps {}",
            s.episode_return, s.collision_steps, s.env_steps_per_s, s.non_finite
        );
        if let Some(path) = &args.render {
            println!("top view written to {}", path.display());
        }
    }
    Ok(())
}
