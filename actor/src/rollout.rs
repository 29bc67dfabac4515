//! Running one episode with a hand-written controller, keeping what a summary or a picture needs.

use std::time::Instant;

use lalb_proto::{Goal, Outcome};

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
