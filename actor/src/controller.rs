//! Hand-written controllers: uniformly random leg commands (the paper's warm-up), and a gait that
//! rolls the robot toward a point — the proof that the task is physically possible.

use lalb_proto::{ACTION_DIM, Action, Goal, LEGS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::sim::Sim;

/// Which hand-written controller to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    Random,
    Gait,
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(Self::Random),
            "gait" => Ok(Self::Gait),
            other => Err(format!(
                "unknown controller {other:?}: expected random or gait"
            )),
        }
    }
}

/// A controller: chooses the next action from the simulator's state.
pub enum Controller {
    /// A new uniform draw in [-1, 1] for every leg at every env step.
    Random(ChaCha8Rng),
    Gait(Gait),
}

impl Controller {
    pub fn new(kind: ControllerKind, seed: u64) -> Self {
        match kind {
            ControllerKind::Random => Self::Random(ChaCha8Rng::seed_from_u64(seed)),
            ControllerKind::Gait => Self::Gait(Gait::default()),
        }
    }

    pub fn act(&mut self, sim: &Sim) -> Action {
        match self {
            Self::Random(rng) => std::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
            Self::Gait(g) => g.act(sim, sim.goal()),
        }
    }
}

/// A rolling gait with simple feedback. Every env step it looks at where each leg points in the
/// world: legs pointing down and behind the body (with respect to the direction of the goal)
/// push out, every other leg pulls in. The pushing legs lift the back of the body and shift it
/// past the front edge of its support polygon, so it tips forward onto the next legs; since the
/// choice is remade from the current orientation, the roll continues leg after leg.
#[derive(Clone, Copy, Debug)]
pub struct Gait {
    /// A leg whose world axis has a vertical component below this counts as pointing down.
    pub down_below: f32,
    /// A down leg pushes when its axis points backwards by more than this (cosine to the heading).
    pub push_behind: f32,
}

impl Default for Gait {
    fn default() -> Self {
        Self {
            down_below: -0.2,
            push_behind: 0.05,
        }
    }
}

impl Gait {
    /// The action that rolls the robot toward `goal`.
    pub fn act(&self, sim: &Sim, goal: Goal) -> Action {
        let p = sim.body_position();
        let (dx, dy) = (goal[0] - p[0], goal[1] - p[1]);
        let n = (dx * dx + dy * dy).sqrt().max(1e-6);
        self.act_towards(sim, [dx / n, dy / n])
    }

    /// The action that rolls the robot along the unit x–y direction `heading`.
    pub fn act_towards(&self, sim: &Sim, heading: [f32; 2]) -> Action {
        let axes = sim.leg_axes_world();
        let mut action = [-1.0; ACTION_DIM];
        for leg in 0..LEGS {
            let w = axes[leg];
            let behind = -(w[0] * heading[0] + w[1] * heading[1]);
            if w[2] < self.down_below && behind > self.push_behind {
                action[leg] = 1.0;
            }
        }
        action
    }
}
