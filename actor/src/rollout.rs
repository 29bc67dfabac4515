//! Running one episode with a hand-written controller, keeping what a summary or a picture needs.

use std::time::Instant;

use lalb_proto::{Goal, Outcome};
use serde::Serialize;

use crate::controller::Controller;
use crate::sim::{Sim, SimError, StepInfo};

/// What one episode did.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub goal: Goal,
    /// Body centre after reset and after every env step.
    pub path: Vec<[f32; 3]>,
    /// Sum of the rewards.
    pub episode_return: f32,
    pub env_steps: u32,
    pub outcome: Outcome,
    /// Steps that produced any non-finite number.
    pub non_finite_steps: u32,
    /// Steps with any contact with a stone or block.
    pub collision_steps: u32,
    /// Worst diagnostics over the episode.
    pub max_joint_overrun_m: f32,
    pub max_joint_speed_m_per_s: f32,
    pub min_body_clearance_m: f32,
    /// Wall-clock seconds spent in `Sim::step`.
    pub step_seconds: f64,
}

impl Rollout {
    /// Length of the body centre's path in the x–y plane, m.
    pub fn distance_m(&self) -> f32 {
        self.path
            .windows(2)
            .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
            .sum()
    }

    /// Env steps per wall-clock second of stepping.
    pub fn env_steps_per_s(&self) -> f64 {
        self.env_steps as f64 / self.step_seconds.max(1e-9)
    }
}

/// An episode as `lalb sim` reports it: one JSON object, or four lines of text.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub env: String,
    pub controller: &'static str,
    pub seed: u64,
    pub goal: Goal,
    pub env_steps: u32,
    /// Length of the body centre's path, and how far it ended from where it started, m.
    pub distance_m: f32,
    pub displacement_m: f32,
    pub final_xy: [f32; 2],
    pub reached: bool,
    pub outcome: &'static str,
    #[serde(rename = "return")]
    pub episode_return: f32,
    pub env_steps_per_s: f64,
    pub non_finite: u32,
    pub collision_steps: u32,
    pub max_joint_overrun_m: f32,
    pub max_joint_speed_m_per_s: f32,
    pub env_step_s: f32,
}

impl Rollout {
    /// The summary of this episode in environment `env` by `controller` from `seed`, at env
    /// steps of `env_step_s`.
    pub fn summary(
        &self,
        env: &str,
        controller: &'static str,
        seed: u64,
        env_step_s: f32,
    ) -> Summary {
        let start = self.path[0];
        let end = *self.path.last().expect("a path has its start");
        Summary {
            env: env.to_owned(),
            controller,
            seed,
            goal: self.goal,
            env_steps: self.env_steps,
            distance_m: self.distance_m(),
            displacement_m: ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt(),
            final_xy: [end[0], end[1]],
            reached: self.outcome == Outcome::Reached,
            outcome: self.outcome.name(),
            episode_return: self.episode_return,
            env_steps_per_s: self.env_steps_per_s(),
            non_finite: self.non_finite_steps,
            collision_steps: self.collision_steps,
            max_joint_overrun_m: self.max_joint_overrun_m,
            max_joint_speed_m_per_s: self.max_joint_speed_m_per_s,
            env_step_s,
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "environment {} · controller {} · seed {}",
            self.env, self.controller, self.seed
        )?;
        writeln!(
            f,
            "goal ({:.2}, {:.2}) · {}",
            self.goal[0], self.goal[1], self.outcome
        )?;
        writeln!(
            f,
            "{} env steps ({:.1} s simulated) · path {:.2} m · displacement {:.2} m · final ({:.2}, {:.2})",
            self.env_steps,
            self.env_steps as f32 * self.env_step_s,
            self.distance_m,
            self.displacement_m,
            self.final_xy[0],
            self.final_xy[1]
        )?;
        writeln!(
            f,
            "return {:.1} · {} collision steps · {:.0} env steps/s · non-finite steps {}",
            self.episode_return, self.collision_steps, self.env_steps_per_s, self.non_finite
        )
    }
}

/// Runs an episode for `goal` of at most `max_steps` env steps (and the simulator's own limit).
pub fn run_episode(
    sim: &mut Sim,
    controller: &mut Controller,
    goal: Goal,
    seed: u64,
    max_steps: u32,
) -> Result<Rollout, SimError> {
    sim.reset(goal, seed)?;
    let mut r = Rollout {
        goal,
        path: vec![sim.body_position()],
        episode_return: 0.0,
        env_steps: 0,
        outcome: Outcome::Truncated,
        non_finite_steps: 0,
        collision_steps: 0,
        max_joint_overrun_m: 0.0,
        max_joint_speed_m_per_s: 0.0,
        min_body_clearance_m: f32::INFINITY,
        step_seconds: 0.0,
    };
    while r.env_steps < max_steps {
        let action = controller.act(sim);
        let t0 = Instant::now();
        let s = sim.step(&action)?;
        r.step_seconds += t0.elapsed().as_secs_f64();
        r.env_steps += 1;
        r.episode_return += s.reward;
        r.path.push(sim.body_position());
        r.record(&s.info, s.flags.collision);
        if let Some(outcome) = Outcome::of_terminal(s.reached, s.flags.out_of_bounds) {
            r.outcome = outcome;
            break;
        }
        if s.truncated {
            break;
        }
    }
    Ok(r)
}

impl Rollout {
    fn record(&mut self, info: &StepInfo, collision: bool) {
        self.non_finite_steps += u32::from(!info.finite);
        self.collision_steps += u32::from(collision);
        self.max_joint_overrun_m = self.max_joint_overrun_m.max(info.max_joint_overrun_m);
        self.max_joint_speed_m_per_s = self
            .max_joint_speed_m_per_s
            .max(info.max_joint_speed_m_per_s);
        self.min_body_clearance_m = self.min_body_clearance_m.min(info.body_clearance_m);
    }
}
