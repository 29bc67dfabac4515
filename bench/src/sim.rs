//! The simulator's bench (`lalb bench sim`): env steps per second on one core with random leg
//! commands, and how stable the robot is meanwhile.

use std::time::Instant;

use lalb_actor::controller::{Controller, ControllerKind};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig, SimError};
use serde::Serialize;

use crate::BenchError;

#[derive(Serialize)]
pub struct SimBench {
    pub env: String,
    pub env_steps: u32,
    pub env_steps_per_s: f64,
    pub physics_steps_per_s: f64,
    pub env_step_s: f32,
    pub physics_dt_s: f32,
    pub substeps: u32,
    pub solver_iterations: usize,
    pub episodes: u32,
    /// Worst distance of any joint beyond its travel during the timed steps, m.
    pub max_joint_overrun_m: f32,
    /// Fastest joint during the timed steps, m/s.
    pub max_joint_speed_m_per_s: f32,
    /// Range of the body height over 9 s of the all-zero action, after 1 s to settle, m.
    pub rest_height_range_m: f32,
}

/// How much the resting body moves: the all-zero action for 10 s, the last 9 s measured.
/// One episode long enough for all of it, whatever the config's step limit.
fn rest_height_range(cfg: &SimConfig, layout: &EnvLayout) -> Result<f32, SimError> {
    let steps = (10.0 / cfg.env_step_s()).round() as u32;
    let long = SimConfig {
        max_env_steps: cfg.max_env_steps.max(steps),
        ..cfg.clone()
    };
    let mut sim = Sim::new(long, layout.clone())?;
    sim.reset(layout.target, 0)?;
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for i in 0..steps {
        sim.step(&[0.0; lalb_proto::ACTION_DIM])?;
        if i >= steps / 10 {
            let z = sim.body_position()[2];
            (lo, hi) = (lo.min(z), hi.max(z));
        }
    }
    Ok(hi - lo)
}

/// Random actions in episodes of the configured length: the warm-up's workload, including resets.
pub fn measure(cfg: &SimConfig, layout: &EnvLayout, steps: u32) -> Result<SimBench, BenchError> {
    if steps == 0 {
        return Err(BenchError::NothingToTime { flag: "--steps" });
    }
    let mut sim = Sim::new(cfg.clone(), layout.clone())?;
    let mut controller = Controller::new(ControllerKind::Random, 1);
    let mut episodes = 0;
    let (mut overrun, mut speed) = (0.0f32, 0.0f32);
    let mut run = |steps: u32, sim: &mut Sim| -> Result<f64, SimError> {
        let t0 = Instant::now();
        let mut done = 0;
        while done < steps {
            sim.reset(layout.target, episodes as u64)?;
            episodes += 1;
            loop {
                let a = controller.act(sim);
                let s = sim.step(&a)?;
                done += 1;
                overrun = overrun.max(s.info.max_joint_overrun_m);
                speed = speed.max(s.info.max_joint_speed_m_per_s);
                if s.terminal || s.truncated || done >= steps {
                    break;
                }
            }
        }
        Ok(t0.elapsed().as_secs_f64())
    };
    run(steps / 10 + 1, &mut sim)?;
    let seconds = run(steps, &mut sim)?;
    let rate = steps as f64 / seconds;
    let rest_height_range_m = rest_height_range(cfg, layout)?;
    let b = SimBench {
        env: layout.name.clone(),
        env_steps: steps,
        env_steps_per_s: rate,
        physics_steps_per_s: rate * cfg.physics.substeps as f64,
        env_step_s: cfg.env_step_s(),
        physics_dt_s: cfg.physics.dt_s,
        substeps: cfg.physics.substeps,
        solver_iterations: cfg.physics.solver_iterations,
        episodes,
        max_joint_overrun_m: overrun,
        max_joint_speed_m_per_s: speed,
        rest_height_range_m,
    };
    Ok(b)
}

/// The figures as a reader wants them on a terminal.
impl std::fmt::Display for SimBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "sim ({}): {:.0} env steps/s on one core ({:.0} physics steps/s; env step {:.4} s = {} × {:.5} s, {} solver iterations)",
            self.env,
            self.env_steps_per_s,
            self.physics_steps_per_s,
            self.env_step_s,
            self.substeps,
            self.physics_dt_s,
            self.solver_iterations
        )?;
        writeln!(
            f,
            "stability: joints at most {:.1} mm beyond their travel, fastest joint {:.2} m/s, resting body height range {:.1} mm",
            self.max_joint_overrun_m * 1e3,
            self.max_joint_speed_m_per_s,
            self.rest_height_range_m * 1e3
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sim_bench_says_what_it_timed() {
        let layout = EnvLayout::load("train").unwrap();
        let cfg = SimConfig::default();
        let b = measure(&cfg, &layout, 200).unwrap();
        assert_eq!((b.env.as_str(), b.env_steps), ("train", 200));
        assert_eq!(b.substeps, cfg.physics.substeps);
        assert!(b.env_steps_per_s > 0.0 && b.episodes >= 1);
        let ratio = b.physics_steps_per_s / b.env_steps_per_s;
        assert!((ratio - f64::from(cfg.physics.substeps)).abs() < 1e-9);
        assert!(b.to_string().starts_with("sim (train): "), "{b}");
        let e = measure(&cfg, &layout, 0).err().unwrap();
        assert_eq!(e.to_string(), "--steps 0: nothing to time");
    }
}
