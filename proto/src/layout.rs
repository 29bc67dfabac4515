//! The observation and action layouts: the paper's state s1..s7 (eqs. 12–19) and action (eq. 20).
//!
//! An observation is 49 `f32`s in this order:
//!
//! | part | content | range |
//! |---|---|---|
//! | s1 | (Δx, Δy) from the body centre to each of the 7 threatening obstacles | `S1` |
//! | s2 | (Δx, Δy) from the body centre to the goal | `S2` |
//! | s3 | extensions of the 12 motor-driven joints, m | `S3` |
//! | s4 | velocities of those 12 joints, m/s | `S4` |
//! | s5 | body centre x, y, z, m | `S5` |
//! | s6 | body yaw, pitch, roll, rad | `S6` |
//! | s7 | body linear velocity, m/s | `S7` |
//!
//! Δ is always "obstacle (or goal) minus body centre", in the world x–y plane.

use std::ops::Range;

/// Number of legs; each leg has a motor-driven and a belt-driven prismatic joint.
pub const LEGS: usize = 12;
/// Joints in the robot: the motor joint and the belt joint of every leg.
pub const JOINTS: usize = 2 * LEGS;
/// Threatening obstacles in s1: 5 stones and 2 large blocks (planks are not threatening).
pub const THREAT_OBSTACLES: usize = 7;

/// Floats in one observation.
pub const OBS_DIM: usize = 49;
/// Floats in one action: one extension command in [-1, 1] per leg, driving both joints of the leg.
pub const ACTION_DIM: usize = LEGS;
/// Floats in a goal: a point (x, y) on the ground.
pub const GOAL_DIM: usize = 2;

/// s1: obstacle offsets, `(Δx, Δy)` per obstacle, obstacles in layout order.
pub const S1: Range<usize> = 0..2 * THREAT_OBSTACLES;
/// s2: goal offset `(Δx, Δy)`.
pub const S2: Range<usize> = S1.end..S1.end + 2;
/// s3: motor-joint extensions.
pub const S3: Range<usize> = S2.end..S2.end + LEGS;
/// s4: motor-joint velocities.
pub const S4: Range<usize> = S3.end..S3.end + LEGS;
/// s5: body centre position (x, y, z).
pub const S5: Range<usize> = S4.end..S4.end + 3;
/// s6: body orientation (yaw, pitch, roll).
pub const S6: Range<usize> = S5.end..S5.end + 3;
/// s7: body linear velocity.
pub const S7: Range<usize> = S6.end..S6.end + 3;

const _: () = assert!(S7.end == OBS_DIM);

/// One observation.
pub type Obs = [f32; OBS_DIM];
/// One action.
pub type Action = [f32; ACTION_DIM];
/// A goal: a point on the ground.
pub type Goal = [f32; GOAL_DIM];

/// The body centre (x, y, z), s5, of an observation.
#[inline]
pub fn body_position(obs: &Obs) -> [f32; 3] {
    [obs[S5.start], obs[S5.start + 1], obs[S5.start + 2]]
}

/// Writes s2, the goal offset from the body centre, into an observation.
#[inline]
pub fn set_goal(obs: &mut Obs, goal: Goal) {
    let [x, y, _] = body_position(obs);
    obs[S2.start] = goal[0] - x;
    obs[S2.start + 1] = goal[1] - y;
}

/// The goal an observation was made for, recovered from s2 and s5.
///
/// This is what look-back takes from a stored transition. It is exact up to one f32 rounding of
/// the subtraction that wrote s2; `relabel` always recomputes s2 from the goal, so a relabelled
/// transition is consistent with the goal it was given.
#[inline]
pub fn goal_of(obs: &Obs) -> Goal {
    let [x, y, _] = body_position(obs);
    [obs[S2.start] + x, obs[S2.start + 1] + y]
}

/// Maps an action value in [-1, 1] to a joint extension target in `[0, travel]` metres.
#[inline]
pub fn action_to_extension(a: f32, travel_m: f32) -> f32 {
    (a + 1.0) * 0.5 * travel_m
}

/// Maps a joint extension in metres back to an action value (the inverse of
/// [`action_to_extension`]).
#[inline]
pub fn extension_to_action(extension_m: f32, travel_m: f32) -> f32 {
    extension_m / travel_m * 2.0 - 1.0
}

/// Unit vectors from the body centre to the 12 vertices of an icosahedron: the cyclic
/// permutations of (0, ±1, ±φ), normalised. Leg `i` points along `leg_directions()[i]` in the
/// body frame (the robot's geometry, ROBOT.md; the network input `features` needs it too).
pub fn leg_directions() -> [[f32; 3]; LEGS] {
    let phi = (1.0 + 5f32.sqrt()) / 2.0;
    let n = (1.0 + phi * phi).sqrt();
    let mut dirs = [[0.0; 3]; LEGS];
    let mut k = 0;
    for s1 in [1.0, -1.0] {
        for s2 in [1.0, -1.0] {
            let (a, b) = (s1 / n, s2 * phi / n);
            dirs[k] = [0.0, a, b];
            dirs[k + 1] = [a, b, 0.0];
            dirs[k + 2] = [b, 0.0, a];
            k += 3;
        }
    }
    dirs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_tile_the_observation() {
        let parts = [S1, S2, S3, S4, S5, S6, S7];
        let mut next = 0;
        for part in parts {
            assert_eq!(part.start, next);
            next = part.end;
        }
        assert_eq!(next, OBS_DIM);
        assert_eq!(S1.len(), 14);
        assert_eq!(S3.len() + S4.len(), 24);
    }

    #[test]
    fn goal_offset_round_trips() {
        let mut obs = [0.0; OBS_DIM];
        obs[S5.start] = 0.25;
        obs[S5.start + 1] = -1.5;
        set_goal(&mut obs, [-1.02, 3.5]);
        assert_eq!(obs[S2.start], -1.27);
        assert_eq!(obs[S2.start + 1], 5.0);
        let g = goal_of(&obs);
        assert!((g[0] + 1.02).abs() < 1e-6 && (g[1] - 3.5).abs() < 1e-6);
    }

    #[test]
    fn action_maps_onto_the_travel() {
        assert_eq!(action_to_extension(-1.0, 0.1), 0.0);
        assert_eq!(action_to_extension(1.0, 0.1), 0.1);
        assert!((action_to_extension(0.0, 0.1) - 0.05).abs() < 1e-7);
        assert!((extension_to_action(0.05, 0.1)).abs() < 1e-6);
    }
}
