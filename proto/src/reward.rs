//! The reward of section 4 (Table 1) and the one function that knows how a goal enters an
//! observation and a reward: [`relabel`].
//!
//! R = R1 + R2 + R3 + R4 + R5 + R6 per env step. R1, R2, R3 and R6 do not depend on the goal:
//! the simulator computes them ([`GoalFreeTerms`]) and an episode stores their sum per step, so
//! relabelling a transition with another goal only recomputes R4, R5 and the terminal flag.

use serde::{Deserialize, Serialize};

use crate::layout::{Goal, Obs, S2, body_position, set_goal};

/// Widest success radius a config may set, m: about seven body radii, beyond which "reached"
/// no longer means the robot came to the target.
pub const MAX_SUCCESS_RADIUS_M: f32 = 1.0;

/// The tunable reward parameters of Table 1, with the readings of `NOTES.md`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardParams {
    /// r1: reward on a step where any foot tip is outside the arena (Table 1: −500). The step
    /// is terminal.
    pub out_of_bounds: f32,
    /// r2: reward on a step that ends with other than 2 or 3 legs on the ground (Table 1: −20).
    pub leg_count: f32,
    /// M, per metre: obstacle potential U = M·min(d, rho0) with d the distance from the body
    /// centre to an obstacle's centroid; R3 = U(t) − U(t+1). The text says M is negative, Table 1
    /// prints 100: we read −100, so approaching an obstacle is penalised (NOTES.md).
    pub obstacle_gain_per_m: f32,
    /// rho0, metres: obstacles farther than this from the body centre exert no potential; the
    /// clamp keeps R3 continuous and zero far from all obstacles (NOTES.md: 1.0 m).
    pub obstacle_influence_m: f32,
    /// C, per metre: goal potential U_p = C·d with d the x–y distance from the body centre to the
    /// goal; R4 = U_p(t) − U_p(t+1), so approaching pays (Table 1: 500).
    pub goal_gain_per_m: f32,
    /// r5: reward on the step that brings the body centre within `success_radius_m` of the goal
    /// (Table 1: 500). The step is terminal.
    pub goal_reached: f32,
    /// Success radius, metres, in the x–y plane. The paper gives none: 0.15 m, the body radius.
    /// At most `MAX_SUCCESS_RADIUS_M`: wider, a target counts as reached far from it.
    pub success_radius_m: f32,
    /// r6: reward on a step with any contact between the robot and a stone or a block (Table 1:
    /// −50). Ground and planks are not obstacles.
    pub collision: f32,
}

impl Default for RewardParams {
    fn default() -> Self {
        Self {
            out_of_bounds: -500.0,
            leg_count: -20.0,
            obstacle_gain_per_m: -100.0,
            obstacle_influence_m: 1.0,
            goal_gain_per_m: 500.0,
            goal_reached: 500.0,
            success_radius_m: 0.15,
            collision: -50.0,
        }
    }
}

/// A reward parameter that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("reward.{field} = {value}: {reason}")]
pub struct RewardParamsError {
    pub field: &'static str,
    pub value: f32,
    pub reason: &'static str,
}

impl RewardParams {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), RewardParamsError> {
        let fields = [
            ("out_of_bounds", self.out_of_bounds),
            ("leg_count", self.leg_count),
            ("obstacle_gain_per_m", self.obstacle_gain_per_m),
            ("obstacle_influence_m", self.obstacle_influence_m),
            ("goal_gain_per_m", self.goal_gain_per_m),
            ("goal_reached", self.goal_reached),
            ("success_radius_m", self.success_radius_m),
            ("collision", self.collision),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(RewardParamsError {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        for (field, value) in [
            ("obstacle_influence_m", self.obstacle_influence_m),
            ("success_radius_m", self.success_radius_m),
        ] {
            if value <= 0.0 {
                return Err(RewardParamsError {
                    field,
                    value,
                    reason: "must be positive",
                });
            }
        }
        if self.success_radius_m > MAX_SUCCESS_RADIUS_M {
            return Err(RewardParamsError {
                field: "success_radius_m",
                value: self.success_radius_m,
                reason: "must be at most 1 m: wider, a target is reached before the robot is near it",
            });
        }
        Ok(())
    }
}

/// Per-step events the goal-independent terms and the terminal flag depend on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepFlags {
    /// A foot tip left the arena during the step (R1; terminal).
    pub out_of_bounds: bool,
    /// The robot touched a stone or a block during the step (R6).
    pub collision: bool,
    /// Legs touching the ground (or a plank) at the end of the step (R2).
    pub legs_on_ground: u8,
}

/// The goal-independent reward terms of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalFreeTerms {
    pub r1: f32,
    pub r2: f32,
    pub r3: f32,
    pub r6: f32,
}

impl GoalFreeTerms {
    /// R1, R2, R3 and R6 for a step from body centre `from` to `to` (3-D, metres), with the
    /// centroids of the threatening obstacles.
    pub fn compute(
        params: &RewardParams,
        flags: StepFlags,
        from: [f32; 3],
        to: [f32; 3],
        obstacle_centroids: &[[f32; 3]],
    ) -> Self {
        let r1 = if flags.out_of_bounds {
            params.out_of_bounds
        } else {
            0.0
        };
        let r2 = if matches!(flags.legs_on_ground, 2 | 3) {
            0.0
        } else {
            params.leg_count
        };
        let rho = params.obstacle_influence_m;
        let potential = |p: [f32; 3]| -> f32 {
            obstacle_centroids
                .iter()
                .map(|c| distance3(p, *c).min(rho))
                .sum::<f32>()
                * params.obstacle_gain_per_m
        };
        let r3 = potential(from) - potential(to);
        let r6 = if flags.collision {
            params.collision
        } else {
            0.0
        };
        Self { r1, r2, r3, r6 }
    }

    /// R1 + R2 + R3 + R6, in that order: the value an episode stores per step.
    pub fn sum(&self) -> f32 {
        self.r1 + self.r2 + self.r3 + self.r6
    }
}

/// The goal-dependent reward terms of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalTerms {
    pub r4: f32,
    pub r5: f32,
    /// The body centre ends the step within the success radius of the goal.
    pub reached: bool,
}

/// A transition made for a goal: what the replay buffer stores and the learner trains on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relabelled {
    pub obs: Obs,
    pub next_obs: Obs,
    /// R1 + … + R6 for this goal.
    pub reward: f32,
    /// 0 at a true terminal (goal reached, out of bounds), else 1; a truncation keeps 1.
    pub mask: f32,
    pub terms: GoalTerms,
}

/// Makes the transition `(obs, next_obs)` one made for `goal`: rewrites s2 in both
/// observations, recomputes R4 and R5 and the terminal mask, and adds the stored
/// goal-independent reward.
///
/// The simulator computes its own observations and rewards through this function, so a
/// transition relabelled with its own goal is bit-identical to the original.
pub fn relabel(
    params: &RewardParams,
    obs: &Obs,
    next_obs: &Obs,
    goal_free_reward: f32,
    flags: StepFlags,
    goal: Goal,
) -> Relabelled {
    let GoalReward {
        reward,
        mask,
        terms,
    } = goal_reward(params, obs, next_obs, goal_free_reward, flags, goal);
    let mut obs = *obs;
    let mut next_obs = *next_obs;
    set_goal(&mut obs, goal);
    set_goal(&mut next_obs, goal);
    Relabelled {
        obs,
        next_obs,
        reward,
        mask,
        terms,
    }
}

/// The reward and mask part of [`Relabelled`], for a caller that stores observations once and
/// the goal beside them (the replay buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoalReward {
    pub reward: f32,
    pub mask: f32,
    pub terms: GoalTerms,
}

/// The reward and mask [`relabel`] gives the transition `(obs, next_obs)` for `goal`, without
/// copying the observations. `relabel` computes its reward here, so the two agree bit for bit.
pub fn goal_reward(
    params: &RewardParams,
    obs: &Obs,
    next_obs: &Obs,
    goal_free_reward: f32,
    flags: StepFlags,
    goal: Goal,
) -> GoalReward {
    let before = goal_distance_from(obs, goal);
    let after = goal_distance_from(next_obs, goal);
    let terms = goal_terms_of(params, before, after);
    let terminal = terms.reached || flags.out_of_bounds;
    GoalReward {
        reward: goal_free_reward + (terms.r4 + terms.r5),
        mask: if terminal { 0.0 } else { 1.0 },
        terms,
    }
}

/// R4 and R5 of a step whose observations already carry the goal in s2.
pub fn goal_terms(params: &RewardParams, obs: &Obs, next_obs: &Obs) -> GoalTerms {
    goal_terms_of(params, goal_distance(obs), goal_distance(next_obs))
}

fn goal_terms_of(params: &RewardParams, before: f32, after: f32) -> GoalTerms {
    let reached = after <= params.success_radius_m;
    GoalTerms {
        r4: params.goal_gain_per_m * before - params.goal_gain_per_m * after,
        r5: if reached { params.goal_reached } else { 0.0 },
        reached,
    }
}

/// The x–y distance from the body centre to the goal, read from s2.
#[inline]
pub fn goal_distance(obs: &Obs) -> f32 {
    planar_norm(obs[S2.start], obs[S2.start + 1])
}

/// The x–y distance from the body centre of `obs` to `goal`: what [`goal_distance`] reads after
/// [`set_goal`], computed with the same f32 operations.
#[inline]
fn goal_distance_from(obs: &Obs, goal: Goal) -> f32 {
    let [x, y, _] = body_position(obs);
    planar_norm(goal[0] - x, goal[1] - y)
}

#[inline]
fn planar_norm(dx: f32, dy: f32) -> f32 {
    (dx * dx + dy * dy).sqrt()
}

/// Whether `goal` counts as reached from the body centre of `obs`.
pub fn reached(params: &RewardParams, obs: &Obs, goal: Goal) -> bool {
    let [x, y, _] = body_position(obs);
    let (dx, dy) = (goal[0] - x, goal[1] - y);
    (dx * dx + dy * dy).sqrt() <= params.success_radius_m
}

fn distance3(a: [f32; 3], b: [f32; 3]) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{OBS_DIM, S5};

    fn obs_at(x: f32, y: f32, z: f32) -> Obs {
        let mut o = [0.0; OBS_DIM];
        o[S5.start] = x;
        o[S5.start + 1] = y;
        o[S5.start + 2] = z;
        o
    }

    #[test]
    fn defaults_are_table_1_with_the_settled_readings() {
        let p = RewardParams::default();
        assert_eq!(
            (
                p.out_of_bounds,
                p.leg_count,
                p.obstacle_gain_per_m,
                p.goal_gain_per_m
            ),
            (-500.0, -20.0, -100.0, 500.0)
        );
        assert_eq!((p.goal_reached, p.collision), (500.0, -50.0));
        p.validate().unwrap();
    }

    #[test]
    fn bad_params_name_the_field() {
        let p = RewardParams {
            success_radius_m: -0.1,
            ..Default::default()
        };
        let e = p.validate().unwrap_err();
        assert_eq!(e.field, "success_radius_m");
        assert!(e.to_string().contains("-0.1"), "{e}");
        let p = RewardParams {
            collision: f32::NAN,
            ..Default::default()
        };
        assert_eq!(p.validate().unwrap_err().field, "collision");
        let p = RewardParams {
            success_radius_m: 10.0,
            ..Default::default()
        };
        let e = p.validate().unwrap_err();
        assert!(e.to_string().contains("at most 1 m"), "{e}");
    }

    #[test]
    fn approaching_the_goal_pays_c_per_metre() {
        let p = RewardParams::default();
        let r = relabel(
            &p,
            &obs_at(0.0, 0.0, 0.2),
            &obs_at(0.0, 0.1, 0.2),
            0.0,
            StepFlags::default(),
            [0.0, 3.0],
        );
        // d goes 3.0 -> 2.9: R4 = 500 * 0.1.
        assert!((r.terms.r4 - 50.0).abs() < 1e-3, "{:?}", r.terms);
        assert_eq!((r.terms.r5, r.mask), (0.0, 1.0));
    }

    #[test]
    fn reaching_the_goal_pays_r5_and_is_terminal() {
        let p = RewardParams::default();
        let r = relabel(
            &p,
            &obs_at(0.0, 0.0, 0.2),
            &obs_at(0.0, 0.1, 0.2),
            -20.0,
            StepFlags::default(),
            [0.0, 0.2],
        );
        assert!(r.terms.reached);
        assert_eq!(r.terms.r5, 500.0);
        assert!((r.reward - (-20.0 + 500.0 * 0.1 + 500.0)).abs() < 1e-3);
        assert_eq!(r.mask, 0.0);
    }

    #[test]
    fn out_of_bounds_is_terminal_for_every_goal() {
        let p = RewardParams::default();
        let flags = StepFlags {
            out_of_bounds: true,
            ..Default::default()
        };
        let r = relabel(
            &p,
            &obs_at(0.0, 0.0, 0.2),
            &obs_at(0.0, 0.0, 0.2),
            -500.0,
            flags,
            [2.0, 2.0],
        );
        assert_eq!(r.mask, 0.0);
        assert_eq!(r.reward, -500.0);
    }

    #[test]
    fn goal_free_terms_match_hand_computation() {
        let p = RewardParams::default();
        let obstacles = [[1.0, 0.0, 0.1], [10.0, 10.0, 0.3]];
        // Moving from 0.8 m to 0.6 m of the first obstacle, far from the second.
        let flags = StepFlags {
            out_of_bounds: true,
            collision: true,
            legs_on_ground: 4,
        };
        let t = GoalFreeTerms::compute(&p, flags, [0.2, 0.0, 0.1], [0.4, 0.0, 0.1], &obstacles);
        assert_eq!((t.r1, t.r2, t.r6), (-500.0, -20.0, -50.0));
        // U = -100 * (min(d1, 1) + min(d2, 1)); R3 = U(t) - U(t+1) = -100 * (0.8 - 0.6) = -20.
        assert!((t.r3 + 20.0).abs() < 1e-4, "{t:?}");
        let calm = StepFlags {
            legs_on_ground: 3,
            ..Default::default()
        };
        let t = GoalFreeTerms::compute(&p, calm, [5.0, 5.0, 0.1], [5.1, 5.0, 0.1], &obstacles);
        assert_eq!(
            t,
            GoalFreeTerms::default(),
            "far from every obstacle, on 3 legs"
        );
        for legs in [0, 1, 4, 12] {
            let f = StepFlags {
                legs_on_ground: legs,
                ..Default::default()
            };
            assert_eq!(
                GoalFreeTerms::compute(&p, f, [5.0; 3], [5.0; 3], &obstacles).r2,
                -20.0
            );
        }
    }
}
