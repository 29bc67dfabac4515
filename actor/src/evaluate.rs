//! One greedy evaluation episode (the paper's section 6.3): the policy's deterministic action
//! every env step until the target is reached, a foot leaves the arena, or the step limit.
//! Offline `lalb eval`, `lalb plot episode` and the actors' in-cluster evaluation all run it.

use lalb_proto::{Action, Goal, Obs, Outcome, Policy};

use crate::sim::{Sim, SimError};

/// How one greedy episode ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GreedyEpisode {
    pub outcome: Outcome,
    /// Env steps run, 1 ..= the simulator's step limit.
    pub steps: u32,
    pub episode_return: f64,
    /// Distance in the x–y plane from the body centre to the goal when the episode ended, m.
    pub final_distance_m: f32,
    /// Where the body centre ended, (x, y) in m: beside a stone, off the arena, near the goal.
    pub final_position: [f32; 2],
    /// Sums of R1 … R6 over the episode: which terms made the return.
    pub term_sums: [f64; 6],
}

/// Runs `goal` greedily from a reset with `seed` (the start heading). Appends the body centre
/// after the reset and after every env step to `path` if given.
pub fn run_greedy(
    sim: &mut Sim,
    policy: &mut Policy,
    goal: Goal,
    seed: u64,
    path: Option<&mut Vec<[f32; 3]>>,
) -> Result<GreedyEpisode, SimError> {
    run_episode(sim, &mut |_, obs| policy.greedy(obs), goal, seed, path)
}

/// Runs `goal` as [`run_greedy`] does, with `act` choosing every action from the simulator and
/// the observation (a policy, or a hand-written controller as a reference).
pub fn run_episode(
    sim: &mut Sim,
    act: &mut dyn FnMut(&Sim, &Obs) -> Action,
    goal: Goal,
    seed: u64,
    mut path: Option<&mut Vec<[f32; 3]>>,
) -> Result<GreedyEpisode, SimError> {
    let mut obs = sim.reset(goal, seed)?;
    let mut episode_return = 0.0;
    let mut term_sums = [0.0f64; 6];
    let mut steps = 0;
    if let Some(p) = path.as_mut() {
        p.push(sim.body_position());
    }
    let outcome = loop {
        let action = act(sim, &obs);
        let s = sim.step(&action)?;
        steps += 1;
        episode_return += f64::from(s.reward);
        let t = s.terms;
        for (sum, r) in term_sums
            .iter_mut()
            .zip([t.r1, t.r2, t.r3, t.r4, t.r5, t.r6])
        {
            *sum += f64::from(r);
        }
        obs = s.obs;
        if let Some(p) = path.as_mut() {
            p.push(sim.body_position());
        }
        if let Some(outcome) = Outcome::of_terminal(s.reached, s.flags.out_of_bounds) {
            break outcome;
        }
        if s.truncated || s.terminal {
            break Outcome::Truncated;
        }
    };
    let p = sim.body_position();
    Ok(GreedyEpisode {
        outcome,
        steps,
        episode_return,
        final_distance_m: (p[0] - goal[0]).hypot(p[1] - goal[1]),
        final_position: [p[0], p[1]],
        term_sums,
    })
}
