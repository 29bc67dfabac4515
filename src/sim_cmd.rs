//! `lalb sim`: one episode with a hand-written controller.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::rollout::run_episode;
use lalb_actor::sim::{EnvLayout, Sim, SimConfig};
use lalb_proto::Goal;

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
        ..args
            .config
            .as_deref()
            .map(SimConfig::load)
            .transpose()?
            .unwrap_or_default()
    };
    let env_step_s = cfg.env_step_s();
    let mut sim = Sim::new(cfg, layout.clone())?;
    let mut controller = Controller::new(args.controller, args.seed);
    let r = run_episode(&mut sim, &mut controller, goal, args.seed, args.steps)?;
    let summary = r.summary(&layout.name, args.controller.name(), args.seed, env_step_s);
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
        print!("{summary}");
        if let Some(path) = &args.render {
            println!("top view written to {}", path.display());
        }
    }
    Ok(())
}
