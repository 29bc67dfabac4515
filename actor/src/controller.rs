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

impl ControllerKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Gait => "gait",
        }
    }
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
    Random(Box<ChaCha8Rng>),
    Gait(Gait),
}

impl Controller {
    pub fn new(kind: ControllerKind, seed: u64) -> Self {
        match kind {
            ControllerKind::Random => Self::Random(Box::new(ChaCha8Rng::seed_from_u64(seed))),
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
    /// The action that rolls the robot toward `goal`, steering around the threatening obstacles
    /// (see [`Gait::heading`]).
    pub fn act(&self, sim: &Sim, goal: Goal) -> Action {
        let p = sim.body_position();
        self.act_towards(sim, self.heading(sim, [p[0], p[1]], goal))
    }

    /// The direction to roll from `p`: an artificial potential field, the idea behind the
    /// paper's R3 and R4 — a unit pull toward the goal plus, from each obstacle footprint nearer
    /// than `AVOID_M`, a push away from it that grows as `AVOID_M / d - 1`, with a sideways part
    /// so the robot slides along a wall instead of stopping in front of it.
    pub fn heading(&self, sim: &Sim, p: [f32; 2], goal: Goal) -> [f32; 2] {
        const AVOID_M: f32 = 0.6;
        let unit = |v: [f32; 2]| {
            let n = (v[0] * v[0] + v[1] * v[1]).sqrt().max(1e-6);
            [v[0] / n, v[1] / n]
        };
        let pull = unit([goal[0] - p[0], goal[1] - p[1]]);
        let mut h = pull;
        for f in sim.footprints() {
            let d = f.distance(p[0], p[1]).max(0.02);
            if d >= AVOID_M {
                continue;
            }
            // The outward normal of the footprint, by central differences of the distance.
            let e = 1e-3;
            let n = unit([
                f.distance(p[0] + e, p[1]) - f.distance(p[0] - e, p[1]),
                f.distance(p[0], p[1] + e) - f.distance(p[0], p[1] - e),
            ]);
            let w = AVOID_M / d - 1.0;
            // Slide along the wall on the side the goal lies.
            let side = if n[0] * pull[1] - n[1] * pull[0] > 0.0 {
                1.0
            } else {
                -1.0
            };
            let tangent = [-n[1] * side, n[0] * side];
            h = [
                h[0] + w * (n[0] + tangent[0]),
                h[1] + w * (n[1] + tangent[1]),
            ];
        }
        unit(h)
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
