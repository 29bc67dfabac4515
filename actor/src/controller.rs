//! Hand-written controllers: uniformly random leg commands (the paper's warm-up), a gait that
//! rolls the robot toward a point — the proof that the task is physically possible — and the same
//! gait steered along a route planned round the obstacles (the demonstrator).

use lalb_proto::{ACTION_DIM, Action, Goal, LEGS};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::planner::{Route, RoutePlanner};
use crate::sim::Sim;

/// Which hand-written controller to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    Random,
    /// The gait steered by a local potential field ([`Gait::heading`]).
    Gait,
    /// The gait steered along a planned route ([`PlannedGait`]).
    Planned,
}

impl ControllerKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Gait => "gait",
            Self::Planned => "planned",
        }
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(Self::Random),
            "gait" => Ok(Self::Gait),
            "planned" => Ok(Self::Planned),
            other => Err(format!(
                "unknown controller {other:?}: expected random, gait or planned"
            )),
        }
    }
}

/// Which controller drives the demonstration episodes (`train.demonstrator`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Demonstrator {
    /// The gait steered by its local potential field (76 % of 100 random targets). The default,
    /// so a run directory whose config.toml has no `demonstrator` key resumes with the
    /// demonstrator it started with; `configs/demonstrations.toml` names `planned`.
    #[default]
    Gait,
    /// The gait along a planned route (99 % of 100; see [`PlannedGait`]).
    Planned,
}

impl Demonstrator {
    pub fn controller(self) -> Controller {
        match self {
            Self::Gait => Controller::new(ControllerKind::Gait, 0),
            Self::Planned => Controller::new(ControllerKind::Planned, 0),
        }
    }
}

/// A controller: chooses the next action from the simulator's state.
pub enum Controller {
    /// A new uniform draw in [-1, 1] for every leg at every env step.
    Random(Box<ChaCha8Rng>),
    Gait(Gait),
    Planned(Box<PlannedGait>),
}

impl Controller {
    pub fn new(kind: ControllerKind, seed: u64) -> Self {
        match kind {
            ControllerKind::Random => Self::Random(Box::new(ChaCha8Rng::seed_from_u64(seed))),
            ControllerKind::Gait => Self::Gait(Gait::default()),
            ControllerKind::Planned => Self::Planned(Box::default()),
        }
    }

    /// Forgets what it saw of the episode so far, to take over mid-episode from a state it did
    /// not lead to (`train.demonstration_takeover_steps`).
    pub fn take_over(&mut self) {
        if let Self::Planned(g) = self {
            g.last_position = None;
        }
    }

    pub fn act(&mut self, sim: &Sim) -> Action {
        match self {
            Self::Random(rng) => std::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
            Self::Gait(g) => g.act(sim, sim.goal()),
            Self::Planned(g) => g.act(sim, sim.goal()),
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
        let unit = |v: Vector2<f32>| v / v.norm().max(1e-6);
        let at = Vector2::from(p);
        let pull = unit(Vector2::from(goal) - at);
        let mut h = pull;
        for f in sim.footprints() {
            let d = f.distance(p[0], p[1]).max(0.02);
            if d >= AVOID_M {
                continue;
            }
            // The outward normal of the footprint, by central differences of the distance.
            let e = 1e-3;
            let n = unit(Vector2::new(
                f.distance(p[0] + e, p[1]) - f.distance(p[0] - e, p[1]),
                f.distance(p[0], p[1] + e) - f.distance(p[0], p[1] - e),
            ));
            let w = AVOID_M / d - 1.0;
            // Slide along the wall on the side the goal lies.
            let side = if n.perp(&pull) > 0.0 { 1.0 } else { -1.0 };
            let tangent = Vector2::new(-n.y, n.x) * side;
            h += (n + tangent) * w;
        }
        unit(h).into()
    }

    /// The action that rolls the robot along the unit x–y direction `heading`.
    pub fn act_towards(&self, sim: &Sim, heading: [f32; 2]) -> Action {
        let axes = sim.leg_axes_world();
        let mut action = [-1.0; ACTION_DIM];
        let heading = Vector2::from(heading);
        for leg in 0..LEGS {
            let w = axes[leg];
            let behind = -Vector2::new(w[0], w[1]).dot(&heading);
            if w[2] < self.down_below && behind > self.push_behind {
                action[leg] = 1.0;
            }
        }
        action
    }
}

/// The gait steered along a route planned over the whole arena ([`RoutePlanner`]): where the
/// potential field stalls in front of block 0 (its pull and push cancel), the route goes round.
/// Near the goal it brakes: the pushing legs extend only part of their stroke while the body
/// still rolls, so it stops on targets near the arena edge instead of rolling out (R1). The
/// planner is built from the simulator's layout on the first action and the route is replanned
/// whenever the goal changes.
///
/// Tuned with `lalb eval --controller planned --targets T1000` (1000 training-environment
/// targets, seed 2): without braking 94.0 %, with it 99.2 %.
#[derive(Clone, Debug)]
pub struct PlannedGait {
    pub gait: Gait,
    /// The gait heads for the point this far down the route: that many metres over the
    /// 5 cm grid's cell size in grid moves (0.8 m: 16 moves, 0.8–1.1 m), or straight at the
    /// goal once it is nearer than this.
    pub look_ahead_m: f32,
    /// Nearer than this to the goal the push shrinks with the distance, metres.
    pub brake_within_m: f32,
    /// The smallest push while braking, as a fraction of the stroke.
    pub brake_min: f32,
    /// No braking when the body moved less than this in the last env step (it is stuck, or on
    /// a plank), metres.
    pub brake_above_m: f32,
    planner: Option<RoutePlanner>,
    route: Option<Route>,
    last_position: Option<[f32; 3]>,
}

impl Default for PlannedGait {
    fn default() -> Self {
        Self {
            gait: Gait::default(),
            look_ahead_m: 0.8,
            brake_within_m: 1.0,
            brake_min: 0.5,
            brake_above_m: 0.06,
            planner: None,
            route: None,
            last_position: None,
        }
    }
}

impl PlannedGait {
    /// The action that rolls the robot along the planned route to `goal`.
    pub fn act(&mut self, sim: &Sim, goal: Goal) -> Action {
        let planner = self
            .planner
            .get_or_insert_with(|| RoutePlanner::from_parts(sim.layout(), sim.footprints()));
        if self.route.as_ref().is_none_or(|r| r.goal() != goal) {
            self.route = Some(planner.route(goal));
        }
        if sim.env_steps() == 0 {
            // A new episode (perhaps toward the same goal): the body has not rolled yet.
            self.last_position = None;
        }
        let route = self.route.as_ref().expect("route planned above");
        let p = sim.body_position();
        let heading = planner.heading(route, [p[0], p[1]], self.look_ahead_m);
        let mut action = self.gait.act_towards(sim, heading);
        let moved = self
            .last_position
            .map_or(0.0, |q| (p[0] - q[0]).hypot(p[1] - q[1]));
        self.last_position = Some(p);
        if moved >= self.brake_above_m {
            let d = (goal[0] - p[0]).hypot(goal[1] - p[1]);
            let push = (d / self.brake_within_m).clamp(self.brake_min, 1.0);
            for a in action.iter_mut().filter(|a| **a > 0.0) {
                *a = -1.0 + 2.0 * push;
            }
        }
        action
    }
}
