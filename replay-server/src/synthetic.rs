//! Synthetic episodes for benchmarks and tests: body paths shaped like the robot's in the
//! training environment, every other field random but valid.
//!
//! Every episode starts near the training start (0, 0), walks about 2.5 cm per env step (the
//! gait's pace at 1/24 s per env step) with smoothly wandering heading, bounces off the
//! training arena's walls (x in [-3, 3], y in [-1.5, 5]) and is run for the training target.
//! So later episodes revisit the places earlier ones passed, densely near the start, as in
//! training: what makes look-back find neighbours.

use lalb_proto::layout::{S2, S5, set_goal};
use lalb_proto::{ACTION_DIM, Episode, OBS_DIM, Outcome, StepFlags};
use rand::Rng;

/// The training target (NOTES.md).
pub const TRAINING_TARGET: [f32; 2] = [-1.02, 3.5];
const ARENA_X: [f32; 2] = [-3.0, 3.0];
const ARENA_Y: [f32; 2] = [-1.5, 5.0];
const STEP_M: f32 = 0.025;
const BODY_Z_M: f32 = 0.16;

/// One synthetic episode of `steps` env steps.
pub fn episode(rng: &mut impl Rng, episode_id: u64, steps: usize) -> Episode {
    let mut x = rng.random_range(-0.02..0.02);
    let mut y = rng.random_range(-0.02..0.02);
    let mut heading: f32 = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let mut obs = Vec::with_capacity((steps + 1) * OBS_DIM);
    for t in 0..=steps {
        let mut o = [0.0f32; OBS_DIM];
        for (i, v) in o.iter_mut().enumerate() {
            if !S2.contains(&i) && !S5.contains(&i) {
                *v = rng.random_range(-1.0..1.0);
            }
        }
        o[S5.start] = x;
        o[S5.start + 1] = y;
        o[S5.start + 2] = BODY_Z_M + 0.01 * (t as f32 * 0.7).sin();
        set_goal(&mut o, TRAINING_TARGET);
        obs.extend_from_slice(&o);
        heading += rng.random_range(-0.3..0.3);
        x += STEP_M * heading.cos();
        y += STEP_M * heading.sin();
        if !(ARENA_X[0]..=ARENA_X[1]).contains(&x) {
            x = x.clamp(ARENA_X[0], ARENA_X[1]);
            heading = std::f32::consts::PI - heading;
        }
        if !(ARENA_Y[0]..=ARENA_Y[1]).contains(&y) {
            y = y.clamp(ARENA_Y[0], ARENA_Y[1]);
            heading = -heading;
        }
    }
    Episode {
        run_id: "synthetic".into(),
        actor_id: 0,
        incarnation: 0,
        episode_id,
        policy_version: 0,
        demonstration: false,
        demonstration_from: 0,
        env_id: "train".into(),
        // The built-in `train` layout's fingerprint (pinned in lalb-actor's tests).
        env_digest: "0318c388745526a4".into(),
        // Not any simulator's: these episodes are ingested directly, never sent to a server.
        sim_digest: "synthetic".into(),
        goal: TRAINING_TARGET,
        obs,
        actions: (0..steps * ACTION_DIM)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect(),
        goal_free_rewards: (0..steps)
            .map(|_| {
                let leg_count = if rng.random_bool(0.3) { -20.0 } else { 0.0 };
                leg_count + rng.random_range(-2.0..2.0)
            })
            .collect(),
        flags: (0..steps)
            .map(|_| StepFlags {
                out_of_bounds: false,
                collision: rng.random_bool(0.05),
                legs_on_ground: rng.random_range(1..=5),
            })
            .collect(),
        outcome: Outcome::Truncated,
    }
}
