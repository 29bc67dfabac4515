//! What the networks read: the observation as it is, or features computed from it alone.
//!
//! The observation (layout.rs) is the paper's state; how it is fed to a network the paper does
//! not say. Two of its parts are hard for a multilayer perceptron to use as they are:
//!
//! - **s6, the orientation as yaw, pitch and roll.** A rolling robot turns through every
//!   orientation, and Euler angles jump by 2π (and by π near pitch ±90°) where the orientation
//!   itself changes by nothing: whatever depends on the orientation is discontinuous in them.
//!   The rotation matrix is a continuous function of the orientation (Zhou et al. 2019, "On the
//!   continuity of rotation representations in neural networks").
//! - **Which leg is where.** Rolling is choosing the legs that point down and behind the body
//!   with respect to the goal (the hand-written gait, actor/src/controller.rs). The world axis of
//!   leg `i` is `R · dᵢ`, a product of the orientation and the robot's fixed leg directions
//!   (`leg_directions`).
//!
//! [`NetworkInput::Features`] therefore gives the networks 82 values, every one a function of
//! the 49 observation values alone (no other state, so relabelling a transition's goal changes
//! its features consistently):
//!
//! | range | content |
//! |---|---|
//! | 0..14 | s1, obstacle offsets, m |
//! | 14..16 | s2, goal offset, m |
//! | 16..18 | the goal's direction, a unit vector (0, 0 at the goal) |
//! | 18 | the goal's distance, m |
//! | 19..31 | s3, motor-joint extensions, in units of 10 cm (the stroke: 0 to 1) |
//! | 31..43 | s4, motor-joint velocities, m/s |
//! | 43..46 | s5, body centre, m |
//! | 46..55 | the body's rotation matrix (body to world), row by row, from s6 |
//! | 55..58 | s7, body velocity, m/s |
//! | 58..70 | per leg, the vertical component of its world axis (−1: pointing straight down) |
//! | 70..82 | per leg, its world axis along the goal's direction (−1: pointing straight back) |

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::layout::{OBS_DIM, S1, S2, S3, S4, S5, S6, S7, leg_directions};

/// Values in [`NetworkInput::Features`].
pub const FEATURE_DIM: usize = 82;

/// Metres per unit of the extension features (the robot's stroke, ROBOT.md).
const EXTENSION_UNIT_M: f32 = 0.1;

/// What the actor and critic networks are given for an observation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetworkInput {
    /// The 49 observation values as they are.
    Observation,
    /// The 82 features of the module documentation, computed from the observation.
    #[default]
    Features,
}

impl NetworkInput {
    pub fn name(self) -> &'static str {
        match self {
            Self::Observation => "observation",
            Self::Features => "features",
        }
    }

    /// Network inputs for observations of `obs_dim` values (only the robot's 49 have features).
    pub fn dim(self, obs_dim: usize) -> usize {
        match self {
            Self::Observation => obs_dim,
            Self::Features => FEATURE_DIM,
        }
    }

    /// Writes the network input for one observation into `out[..self.dim(obs.len())]`.
    ///
    /// # Panics
    /// For `Features`, if `obs` is not one robot observation.
    pub fn encode_into(self, obs: &[f32], out: &mut [f32]) {
        match self {
            Self::Observation => out[..obs.len()].copy_from_slice(obs),
            Self::Features => {
                let obs: &[f32; OBS_DIM] = obs.try_into().expect("a robot observation");
                features_into(obs, (&mut out[..FEATURE_DIM]).try_into().expect("length"));
            }
        }
    }

    /// The network inputs of a row-major block of observations of `obs_dim` values each.
    pub fn encode_rows(self, obs: &[f32], obs_dim: usize) -> Vec<f32> {
        match self {
            Self::Observation => obs.to_vec(),
            Self::Features => {
                let mut out = vec![0.0; obs.len() / obs_dim * FEATURE_DIM];
                for (o, row) in obs
                    .chunks_exact(obs_dim)
                    .zip(out.chunks_exact_mut(FEATURE_DIM))
                {
                    self.encode_into(o, row);
                }
                out
            }
        }
    }
}

impl std::str::FromStr for NetworkInput {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "observation" => Ok(Self::Observation),
            "features" => Ok(Self::Features),
            other => Err(format!(
                "unknown network input {other:?}: expected observation or features"
            )),
        }
    }
}

/// The body-to-world rotation of yaw, pitch and roll as the simulator writes them:
/// R = Rz(yaw) · Ry(pitch) · Rx(roll), nalgebra's Euler-angle convention.
pub fn rotation_matrix(yaw: f32, pitch: f32, roll: f32) -> Rotation3<f32> {
    Rotation3::from_euler_angles(roll, pitch, yaw)
}

fn features_into(obs: &[f32; OBS_DIM], out: &mut [f32; FEATURE_DIM]) {
    let (gx, gy) = (obs[S2.start], obs[S2.start + 1]);
    let distance = (gx * gx + gy * gy).sqrt();
    let (ux, uy) = if distance > 1e-6 {
        (gx / distance, gy / distance)
    } else {
        (0.0, 0.0)
    };
    let r = rotation_matrix(obs[S6.start], obs[S6.start + 1], obs[S6.start + 2]);
    let mut k = 0;
    let mut put = |values: &mut dyn Iterator<Item = f32>| {
        for v in values {
            out[k] = v;
            k += 1;
        }
    };
    put(&mut obs[S1].iter().copied());
    put(&mut obs[S2].iter().copied());
    put(&mut [ux, uy, distance].into_iter());
    put(&mut obs[S3].iter().map(|e| e / EXTENSION_UNIT_M));
    put(&mut obs[S4].iter().copied());
    put(&mut obs[S5].iter().copied());
    // Row by row, as a row-major matrix reads.
    put(&mut (0..3).flat_map(|i| (0..3).map(move |j| r[(i, j)])));
    put(&mut obs[S7].iter().copied());
    let axes = leg_directions().map(|d| r * Vector3::from(d));
    put(&mut axes.iter().map(|w| w[2]));
    put(&mut axes.iter().map(|w| w[0] * ux + w[1] * uy));
    debug_assert_eq!(k, FEATURE_DIM);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{LEGS, Obs, set_goal};

    fn observation(yaw: f32, pitch: f32, roll: f32) -> Obs {
        let mut obs: Obs = std::array::from_fn(|i| i as f32 * 0.01);
        obs[S5.start] = 0.5;
        obs[S5.start + 1] = -1.0;
        obs[S6].copy_from_slice(&[yaw, pitch, roll]);
        set_goal(&mut obs, [3.5, 3.0]);
        obs
    }

    fn features(obs: &Obs) -> Vec<f32> {
        NetworkInput::Features.encode_rows(obs, OBS_DIM)
    }

    #[test]
    fn the_rotation_matrix_is_a_rotation() {
        let r = rotation_matrix(0.7, -1.1, 2.9);
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[(i, k)] * r[(j, k)]).sum();
                assert!((dot - f32::from(i == j)).abs() < 1e-6, "{i}{j}: {dot}");
            }
        }
        // Yaw alone turns x toward y.
        let r = rotation_matrix(std::f32::consts::FRAC_PI_2, 0.0, 0.0);
        assert!((r[(1, 0)] - 1.0).abs() < 1e-6 && r[(0, 0)].abs() < 1e-6);
    }

    #[test]
    fn features_do_not_jump_where_the_euler_angles_wrap() {
        // Roll just below +π and just above −π is the same orientation.
        let a = features(&observation(0.3, 0.2, std::f32::consts::PI - 1e-4));
        let b = features(&observation(0.3, 0.2, -std::f32::consts::PI + 1e-4));
        let largest = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(largest < 1e-3, "{largest}");
    }

    #[test]
    fn features_hold_the_goal_and_the_legs() {
        let obs = observation(0.0, 0.0, 0.0);
        let f = features(&obs);
        assert_eq!(f.len(), FEATURE_DIM);
        assert_eq!(&f[..16], &obs[..16]);
        let (gx, gy) = (3.0, 4.0);
        assert!((f[18] - 5.0).abs() < 1e-5 && (f[16] - gx / 5.0).abs() < 1e-6);
        assert!((f[17] - gy / 5.0).abs() < 1e-6);
        // Identity orientation: the world axes are the body directions.
        let dirs = leg_directions();
        for leg in 0..LEGS {
            assert!((f[58 + leg] - dirs[leg][2]).abs() < 1e-6);
            let along = dirs[leg][0] * 0.6 + dirs[leg][1] * 0.8;
            assert!((f[70 + leg] - along).abs() < 1e-6);
        }
        assert!((f[19] - obs[S3.start] / 0.1).abs() < 1e-6);
        assert_eq!(&f[55..58], &obs[S7]);
    }

    #[test]
    fn network_input_names_round_trip() {
        for input in [NetworkInput::Observation, NetworkInput::Features] {
            assert_eq!(input.name().parse::<NetworkInput>(), Ok(input));
        }
        let err = "euler".parse::<NetworkInput>().unwrap_err();
        assert!(err.contains("\"euler\""), "{err}");
    }
}
