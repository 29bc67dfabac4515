//! A route planner for the demonstrating gait: the cost-to-goal over a grid of the arena, from
//! which the gait reads the direction to roll. The potential field of [`crate::controller::Gait`]
//! stalls in front of a long wall (block 0 is 2.9 m long) where pull and push cancel; a route
//! planned over the whole arena has no such local minimum, so it goes round.
//!
//! The planner reads the layout (the threatening obstacles' footprints and the arena), which the
//! policy never sees; it only drives demonstrations and the reference controller `planned`.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use lalb_proto::Goal;

use crate::sim::env::{EnvLayout, Footprint, Slab};

/// Grid cell size, metres: a third of the 0.15 m success radius, fine enough for the 1 m gap
/// beside block 1.
pub const CELL_M: f32 = 0.05;

/// How a distance to something becomes an extra cost per metre of route (open ground costs 1):
/// `inside` nearer than `blocked`, falling linearly from `near` at `blocked` to 0 at `safe`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keepout {
    pub blocked_m: f32,
    pub safe_m: f32,
    pub inside: f32,
    pub near: f32,
}

impl Keepout {
    fn cost(&self, d: f32) -> f32 {
        if d < self.blocked_m {
            self.inside
        } else if d < self.safe_m {
            self.near * (self.safe_m - d) / (self.safe_m - self.blocked_m)
        } else {
            0.0
        }
    }
}

/// Threatening obstacles: nearer than 0.2 m the body (radius 0.15 m) plus a retracted leg
/// touches the footprint, so a route only crosses such cells to leave them; out to 0.6 m the
/// extended legs (0.365 m) would brush it.
pub const OBSTACLES: Keepout = Keepout {
    blocked_m: 0.2,
    safe_m: 0.6,
    inside: 50.0,
    near: 4.0,
};
/// The arena edge: a foot tip outside ends the episode (R1), and the rolling body carries on a
/// body length after the command changes, so routes keep 1.2 m off it where they can. Tuned on
/// `lalb eval --controller planned --targets T1000`: 0.3 m / 0.6 m / 4 with a 0.5 m look-ahead
/// and no braking reached 90.6 %; these with a 0.8 m look-ahead 94.0 %; braking then 99.2 %
/// (`PlannedGait`).
pub const EDGE: Keepout = Keepout {
    blocked_m: 0.6,
    safe_m: 1.2,
    inside: 50.0,
    near: 10.0,
};
/// Planks (terrain, in the planks environment only): the gait cannot always roll over a 5 cm
/// board, so routes go round them where that is cheap (planks 1000 targets: 82.0 % → 88.2 %).
pub const PLANKS: Keepout = Keepout {
    blocked_m: 0.01,
    safe_m: 0.4,
    inside: 20.0,
    near: 10.0,
};

/// The per-metre cost of every cell of one layout (computed once; goals vary per episode).
#[derive(Clone, Debug)]
pub struct RoutePlanner {
    origin: [f32; 2],
    nx: usize,
    ny: usize,
    cost: Vec<f32>,
}

/// The cost to the goal of every cell, and the route read from it.
#[derive(Clone, Debug)]
pub struct Route {
    goal: Goal,
    to_goal: Vec<f32>,
}

#[derive(PartialEq)]
struct Open(f32, usize);
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Open {
    // A min-heap on the cost.
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

const NEIGHBOURS: [(i32, i32); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

impl RoutePlanner {
    pub fn new(layout: &EnvLayout) -> Self {
        Self::from_parts(layout, &layout.footprints())
    }

    pub fn from_parts(layout: &EnvLayout, footprints: &[Footprint]) -> Self {
        let a = layout.arena;
        let origin = [a.x[0], a.y[0]];
        let nx = ((a.x[1] - a.x[0]) / CELL_M).ceil() as usize + 1;
        let ny = ((a.y[1] - a.y[0]) / CELL_M).ceil() as usize + 1;
        let planks: Vec<Footprint> = layout.planks.iter().map(Slab::footprint).collect();
        let nearest = |fs: &[Footprint], x: f32, y: f32| {
            fs.iter()
                .map(|f| f.distance(x, y))
                .fold(f32::INFINITY, f32::min)
        };
        let mut cost = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (origin[0] + i as f32 * CELL_M, origin[1] + j as f32 * CELL_M);
                let extra = OBSTACLES
                    .cost(nearest(footprints, x, y))
                    .max(EDGE.cost(a.margin(x, y)))
                    .max(PLANKS.cost(nearest(&planks, x, y)));
                cost.push(1.0 + extra);
            }
        }
        Self {
            origin,
            nx,
            ny,
            cost,
        }
    }

    /// The index of the cell nearest to `p` (clamped to the grid).
    fn index(&self, p: [f32; 2]) -> usize {
        let f =
            |v: f32, o: f32, n: usize| (((v - o) / CELL_M).round().max(0.0) as usize).min(n - 1);
        f(p[1], self.origin[1], self.ny) * self.nx + f(p[0], self.origin[0], self.nx)
    }

    /// The cells of the grid next to cell `k` (8-connected, in `NEIGHBOURS` order), each with
    /// the length of the move to it.
    fn neighbours(&self, k: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (i, j) = ((k % self.nx) as i32, (k / self.nx) as i32);
        NEIGHBOURS.iter().filter_map(move |&(di, dj)| {
            let (ni, nj) = (i + di, j + dj);
            let inside = ni >= 0 && nj >= 0 && ni < self.nx as i32 && nj < self.ny as i32;
            let len = if di != 0 && dj != 0 {
                std::f32::consts::SQRT_2
            } else {
                1.0
            } * CELL_M;
            inside.then(|| (nj as usize * self.nx + ni as usize, len))
        })
    }

    fn centre(&self, k: usize) -> [f32; 2] {
        [
            self.origin[0] + (k % self.nx) as f32 * CELL_M,
            self.origin[1] + (k / self.nx) as f32 * CELL_M,
        ]
    }

    /// Dijkstra from the goal's cell over the 8-connected grid: every cell's cheapest cost to the
    /// goal, a step costing its length times the mean of its two cells' costs.
    pub fn route(&self, goal: Goal) -> Route {
        let mut to_goal = vec![f32::INFINITY; self.nx * self.ny];
        let start = self.index(goal);
        to_goal[start] = 0.0;
        let mut open = BinaryHeap::new();
        open.push(Open(0.0, start));
        while let Some(Open(c, k)) = open.pop() {
            if c > to_goal[k] {
                continue;
            }
            for (n, len) in self.neighbours(k) {
                let nc = c + len * 0.5 * (self.cost[k] + self.cost[n]);
                if nc < to_goal[n] {
                    to_goal[n] = nc;
                    open.push(Open(nc, n));
                }
            }
        }
        Route { goal, to_goal }
    }

    /// The unit x–y direction to roll from `p` along `route`: toward the point
    /// `look_ahead_m / CELL_M` grid moves down the route (steepest descent of the cost to the
    /// goal), or straight at the goal once it is nearer than `look_ahead_m`. (That last approach
    /// ignores obstacles; targets keep 0.35 m from them, and it was measured as it is.)
    pub fn heading(&self, route: &Route, p: [f32; 2], look_ahead_m: f32) -> [f32; 2] {
        let unit = |v: [f32; 2]| {
            let n = v[0].hypot(v[1]).max(1e-6);
            [v[0] / n, v[1] / n]
        };
        let g = route.goal;
        if (g[0] - p[0]).hypot(g[1] - p[1]) <= look_ahead_m {
            return unit([g[0] - p[0], g[1] - p[1]]);
        }
        let mut k = self.index(p);
        let steps = (look_ahead_m / CELL_M).ceil() as usize;
        for _ in 0..steps {
            let best = self
                .neighbours(k)
                .map(|(n, _)| n)
                .min_by(|&a, &b| route.to_goal[a].total_cmp(&route.to_goal[b]));
            match best {
                Some(n) if route.to_goal[n] < route.to_goal[k] => k = n,
                _ => break,
            }
        }
        let c = self.centre(k);
        let d = [c[0] - p[0], c[1] - p[1]];
        if d[0].hypot(d[1]) < 1e-3 {
            unit([g[0] - p[0], g[1] - p[1]])
        } else {
            unit(d)
        }
    }

    /// The route's cost from `p` to its goal (metres of open ground, more near obstacles).
    pub fn cost_to_goal(&self, route: &Route, p: [f32; 2]) -> f32 {
        route.to_goal[self.index(p)]
    }
}

impl Route {
    pub fn goal(&self) -> Goal {
        self.goal
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn train() -> EnvLayout {
        EnvLayout::load("train").unwrap()
    }

    #[test]
    fn the_route_to_the_training_target_goes_round_block_0() {
        let layout = train();
        let planner = RoutePlanner::new(&layout);
        let route = planner.route(layout.target);
        let footprints = layout.footprints();
        // Follow the headings in 5 cm moves: the route must reach the target without entering
        // any footprint's body clearance, and be longer than the straight line (a detour).
        let mut p = layout.start.xy;
        let mut length = 0.0;
        let mut reached = false;
        let start_cost = planner.cost_to_goal(&route, p);
        for _ in 0..2000 {
            let h = planner.heading(&route, p, 0.5);
            p = [p[0] + CELL_M * h[0], p[1] + CELL_M * h[1]];
            length += CELL_M;
            let nearest = footprints
                .iter()
                .map(|f| f.distance(p[0], p[1]))
                .fold(f32::INFINITY, f32::min);
            // Within 0.5 m of the target the heading is straight at it: so 0.15 m, the body's
            // radius, not the 0.2 m the route's cost keeps.
            assert!(
                nearest > 0.15,
                "the route passes {nearest} m from an obstacle at {p:?}"
            );
            if (p[0] - layout.target[0]).hypot(p[1] - layout.target[1]) < 0.1 {
                reached = true;
                break;
            }
        }
        assert!(reached, "the route ends at {p:?}, not at the target");
        let straight =
            (layout.target[0] - layout.start.xy[0]).hypot(layout.target[1] - layout.start.xy[1]);
        // The headings follow the route (cutting its corners), not a wander round the arena:
        // no longer than its cost, which is at least its length.
        assert!(
            length <= start_cost + 0.1,
            "moved {length} m on a route of cost {start_cost}"
        );
        assert!(
            length > straight + 0.3,
            "route {length} m vs straight {straight} m: no detour round block 0"
        );
    }

    #[test]
    fn costs_are_finite_everywhere_and_dearer_near_obstacles_and_edges() {
        let layout = train();
        let planner = RoutePlanner::new(&layout);
        let route = planner.route(layout.target);
        assert!(route.to_goal.iter().all(|c| c.is_finite()));
        // From the start the route is longer than the 3.65 m straight line through block 0.
        let start = planner.cost_to_goal(&route, layout.start.xy);
        assert!(start > 3.65, "cost from the start {start}");
        // Open ground costs 1 per metre, the arena edge and block 0's wall more.
        let open = planner.cost[planner.index([0.0, 0.5])];
        let edge = planner.cost[planner.index([2.9, 0.5])];
        let wall = planner.cost[planner.index([0.35, 1.35])];
        assert_eq!(open, 1.0);
        assert!(edge > 10.0 && wall > 2.0, "edge {edge}, wall {wall}");
    }
}
