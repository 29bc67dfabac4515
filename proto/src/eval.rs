//! Evaluation inside a running cluster (`lalb eval --cluster`): the CLI sends each actor a
//! share of a test target set on `lalb/<run>/eval/<actor>`; the actor runs it greedily with its
//! current policy between training episodes and answers the one query with several replies:
//! an [`EvalReply::Accepted`], then one [`EvalReply::Target`] per target, in the order run. A
//! refusal (another environment or simulator settings, no policy yet) is an error reply carrying the reason as text.

use serde::{Deserialize, Serialize};

use crate::episode::{MAX_EPISODE_STEPS, Outcome};
use crate::layout::Goal;

/// Most targets one request may carry (the paper's largest set is 2,000).
pub const MAX_EVAL_TARGETS: usize = 100_000;
/// Longest environment name or run id a request may carry, in bytes.
pub const MAX_NAME_LEN: usize = 256;

/// One target of a request: its index in the CLI's set, and the goal.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalTarget {
    pub index: u32,
    pub goal: Goal,
}

/// A share of a target set for one actor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRequest {
    pub run_id: String,
    /// The environment layout the set was checked against; an actor running another refuses.
    pub env_id: String,
    /// That layout's fingerprint (`EnvLayout::digest`): an actor whose layout of the same name
    /// differs (a layout file edited on one machine) refuses too.
    pub env_digest: String,
    /// The settings the asker wants the set run under: an actor running others refuses.
    /// `None` takes each actor's own, which its acceptance names.
    pub settings: Option<EvalSettings>,
    /// Step limit of one evaluation episode, env steps.
    pub max_env_steps: u32,
    /// Reset seed of target `index` is `seed + index` (the start heading), as in offline eval.
    pub seed: u64,
    /// The actor gives the request up this many milliseconds after it arrived: the CLI has
    /// stopped waiting by then, and training should not wait for an answer nobody reads.
    pub timeout_ms: u64,
    /// The id of the asker's liveliness token (`alive/eval-asker/<asker>`, `keys::Role::EvalAsker`):
    /// once the token goes (the CLI finished, failed, was interrupted or killed), the actor
    /// drops what is left of the request instead of running it on for nobody until
    /// `timeout_ms`.
    pub asker: String,
    pub targets: Vec<EvalTarget>,
}

/// What, besides the layout, makes two evaluations of one target set the same task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// The fingerprint of the simulator settings (`SimConfig::digest`: robot, physics,
    /// reward, the success radius among them).
    pub sim_digest: String,
    /// The start heading is drawn within ± this many degrees of the layout's
    /// (`sim.start_yaw_jitter_deg`, which the fingerprint leaves out: training actors may
    /// differ in it).
    pub start_yaw_jitter_deg: f32,
}

impl std::fmt::Display for EvalSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "simulator settings {} with a start heading within ±{}°",
            self.sim_digest, self.start_yaw_jitter_deg
        )
    }
}

impl EvalSettings {
    fn validate(&self) -> Result<(), EvalError> {
        if self.sim_digest.len() > MAX_NAME_LEN {
            return Err(EvalError::Name {
                what: "simulator settings' fingerprint",
                len: self.sim_digest.len(),
            });
        }
        if !(0.0..=180.0).contains(&self.start_yaw_jitter_deg) {
            return Err(EvalError::Jitter(self.start_yaw_jitter_deg));
        }
        Ok(())
    }
}

/// One of an actor's replies to an [`EvalRequest`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum EvalReply {
    /// The actor took the request and will run it with this policy version.
    Accepted {
        actor_id: u32,
        policy_version: u64,
        targets: u32,
        /// The settings the actor runs the share under.
        settings: EvalSettings,
    },
    /// One target's greedy episode.
    Target(EvalTargetResult),
}

/// How one target's greedy evaluation episode ended: what an actor reports for it, and what
/// `lalb eval` records for a target it runs itself.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetEpisode {
    pub goal: Goal,
    pub outcome: Outcome,
    /// Env steps until the episode ended.
    pub steps: u32,
    pub episode_return: f64,
    /// Distance in the x–y plane from the body centre to the goal at the end, m.
    pub final_distance_m: f32,
    /// The body centre's (x, y) at the end, m.
    pub final_position: [f32; 2],
}

/// One target's greedy evaluation episode, as an actor answers it. (bincode writes the nested
/// episode's fields in place, so the wire layout stays flat: index, the episode's fields, actor,
/// policy version.)
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalTargetResult {
    pub index: u32,
    pub episode: TargetEpisode,
    pub actor_id: u32,
    pub policy_version: u64,
}

/// Why an evaluation message is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    #[error("evaluation request without targets")]
    NoTargets,
    #[error("evaluation request of {0} targets, over the limit of {MAX_EVAL_TARGETS}")]
    TooManyTargets(usize),
    #[error(
        "evaluation request with a step limit of {0} env steps; it must be 1 ..= {MAX_EPISODE_STEPS}"
    )]
    StepLimit(u32),
    #[error("evaluation {what} of {len} bytes, over the limit of {MAX_NAME_LEN}")]
    Name { what: &'static str, len: usize },
    #[error("evaluation request: {0}")]
    Asker(crate::keys::KeyError),
    #[error("evaluation settings with a start-heading jitter of {0}°; it must be 0 ..= 180")]
    Jitter(f32),
    #[error("evaluation target {index} at ({x}, {y}) is not finite")]
    NonFinite { index: u32, x: f32, y: f32 },
    #[error("evaluation result for target {index}: final distance {distance} m")]
    Distance { index: u32, distance: f32 },
    #[error("evaluation result for target {index}: final position ({x}, {y}) is not finite")]
    Position { index: u32, x: f32, y: f32 },
    #[error("evaluation result for target {index}: {steps} env steps")]
    Steps { index: u32, steps: u32 },
}

fn check_goal(index: u32, goal: Goal) -> Result<(), EvalError> {
    if goal.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EvalError::NonFinite {
            index,
            x: goal[0],
            y: goal[1],
        })
    }
}

impl EvalRequest {
    pub fn validate(&self) -> Result<(), EvalError> {
        for (what, s) in [
            ("run id", &self.run_id),
            ("environment name", &self.env_id),
            ("environment fingerprint", &self.env_digest),
            ("asker id", &self.asker),
        ] {
            if s.len() > MAX_NAME_LEN {
                return Err(EvalError::Name { what, len: s.len() });
            }
        }
        crate::keys::check_chunk("asker id", &self.asker).map_err(EvalError::Asker)?;
        if let Some(settings) = &self.settings {
            settings.validate()?;
        }
        if self.targets.is_empty() {
            return Err(EvalError::NoTargets);
        }
        if self.targets.len() > MAX_EVAL_TARGETS {
            return Err(EvalError::TooManyTargets(self.targets.len()));
        }
        if self.max_env_steps == 0 || self.max_env_steps as usize > MAX_EPISODE_STEPS {
            return Err(EvalError::StepLimit(self.max_env_steps));
        }
        self.targets
            .iter()
            .try_for_each(|t| check_goal(t.index, t.goal))
    }
}

impl EvalReply {
    pub fn validate(&self) -> Result<(), EvalError> {
        match self {
            EvalReply::Accepted { settings, .. } => settings.validate(),
            EvalReply::Target(r) => {
                check_goal(r.index, r.episode.goal)?;
                if !(r.episode.final_distance_m.is_finite() && r.episode.final_distance_m >= 0.0) {
                    return Err(EvalError::Distance {
                        index: r.index,
                        distance: r.episode.final_distance_m,
                    });
                }
                if !r.episode.final_position.iter().all(|v| v.is_finite()) {
                    return Err(EvalError::Position {
                        index: r.index,
                        x: r.episode.final_position[0],
                        y: r.episode.final_position[1],
                    });
                }
                if r.episode.steps == 0 {
                    return Err(EvalError::Steps {
                        index: r.index,
                        steps: r.episode.steps,
                    });
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DecodeError, decode, encode};

    fn settings() -> EvalSettings {
        EvalSettings {
            sim_digest: "f690cf607740f321".into(),
            start_yaw_jitter_deg: 180.0,
        }
    }

    fn request() -> EvalRequest {
        EvalRequest {
            run_id: "r".into(),
            env_id: "train".into(),
            env_digest: "0318c388745526a4".into(),
            settings: Some(settings()),
            max_env_steps: 500,
            seed: 7,
            timeout_ms: 60_000,
            asker: "8f3a0c1d".into(),
            targets: vec![
                EvalTarget {
                    index: 0,
                    goal: [1.0, 2.0],
                },
                EvalTarget {
                    index: 5,
                    goal: [-1.5, 0.25],
                },
            ],
        }
    }

    #[test]
    fn requests_and_replies_round_trip() {
        let r = request();
        assert_eq!(decode::<EvalRequest>(&encode(&r)).unwrap(), r);
        let replies = [
            EvalReply::Accepted {
                actor_id: 3,
                policy_version: 1200,
                targets: 2,
                settings: settings(),
            },
            EvalReply::Target(EvalTargetResult {
                index: 5,
                episode: TargetEpisode {
                    goal: [-1.5, 0.25],
                    outcome: Outcome::Reached,
                    steps: 41,
                    episode_return: 612.5,
                    final_distance_m: 0.12,
                    final_position: [-1.41, 0.17],
                },
                actor_id: 3,
                policy_version: 1200,
            }),
        ];
        for reply in replies {
            assert_eq!(decode::<EvalReply>(&encode(&reply)).unwrap(), reply);
        }
        // The largest request allowed fits under its own size limit.
        let mut big = request();
        big.targets = (0..MAX_EVAL_TARGETS as u32)
            .map(|index| EvalTarget {
                index: u32::MAX - index,
                goal: [f32::MAX, f32::MIN],
            })
            .collect();
        assert!(decode::<EvalRequest>(&encode(&big)).is_ok());
    }

    #[test]
    fn bad_requests_are_refused_by_what_is_wrong() {
        let mut empty = request();
        empty.targets.clear();
        let mut zero = request();
        zero.max_env_steps = 0;
        let mut nan = request();
        nan.targets[1].goal[0] = f32::NAN;
        let mut digest = request();
        digest.env_digest = "f".repeat(MAX_NAME_LEN + 1);
        let mut sim = request();
        sim.settings.as_mut().unwrap().sim_digest = "f".repeat(MAX_NAME_LEN + 1);
        let mut jitter = request();
        jitter.settings.as_mut().unwrap().start_yaw_jitter_deg = f32::NAN;
        let mut asker = request();
        asker.asker = "eval/*".into();
        let mut no_asker = request();
        no_asker.asker.clear();
        for (bad, says) in [
            (empty, "without targets"),
            (zero, "step limit of 0"),
            (nan, "target 5"),
            (digest, "environment fingerprint of 257 bytes"),
            (sim, "simulator settings' fingerprint of 257 bytes"),
            (jitter, "start-heading jitter of NaN°"),
            (asker, "asker id \"eval/*\" contains '/'"),
            (no_asker, "asker id is empty"),
        ] {
            let err = decode::<EvalRequest>(&encode(&bad)).unwrap_err();
            assert!(matches!(err, DecodeError::Eval(_)), "{err}");
            assert!(err.to_string().contains(says), "{err}");
        }
        // A reply is not a request.
        let reply = EvalReply::Accepted {
            actor_id: 0,
            policy_version: 0,
            targets: 1,
            settings: settings(),
        };
        assert!(matches!(
            decode::<EvalRequest>(&encode(&reply)),
            Err(DecodeError::Kind { .. })
        ));
    }
    #[test]
    fn a_target_result_keeps_the_flat_wire_layout() {
        // The fields in the order the wire carries them, flat.
        #[derive(Serialize)]
        struct Flat {
            index: u32,
            goal: Goal,
            outcome: Outcome,
            steps: u32,
            episode_return: f64,
            final_distance_m: f32,
            final_position: [f32; 2],
            actor_id: u32,
            policy_version: u64,
        }
        let flat = Flat {
            index: 7,
            goal: [0.5, -0.25],
            outcome: Outcome::OutOfBounds,
            steps: 33,
            episode_return: -812.25,
            final_distance_m: 2.5,
            final_position: [2.75, -1.5],
            actor_id: 2,
            policy_version: 4100,
        };
        let nested = EvalTargetResult {
            index: 7,
            episode: TargetEpisode {
                goal: [0.5, -0.25],
                outcome: Outcome::OutOfBounds,
                steps: 33,
                episode_return: -812.25,
                final_distance_m: 2.5,
                final_position: [2.75, -1.5],
            },
            actor_id: 2,
            policy_version: 4100,
        };
        let standard = bincode::config::standard();
        assert_eq!(
            bincode::serde::encode_to_vec(nested, standard).unwrap(),
            bincode::serde::encode_to_vec(&flat, standard).unwrap()
        );
    }

    #[test]
    fn bad_replies_are_refused_by_what_is_wrong() {
        let good = EvalTargetResult {
            index: 4,
            episode: TargetEpisode {
                goal: [1.0, 2.0],
                outcome: Outcome::Truncated,
                steps: 500,
                episode_return: -6_000.0,
                final_distance_m: 1.5,
                final_position: [1.0, 0.5],
            },
            actor_id: 1,
            policy_version: 9,
        };
        assert!(decode::<EvalReply>(&encode(&EvalReply::Target(good))).is_ok());
        // An acceptance's settings are checked as a request's; a fingerprint too long for the
        // reply's size limit is refused by it.
        let accepted = |settings| EvalReply::Accepted {
            actor_id: 1,
            policy_version: 9,
            targets: 3,
            settings,
        };
        let wide = accepted(EvalSettings {
            start_yaw_jitter_deg: 200.0,
            ..settings()
        });
        let err = decode::<EvalReply>(&encode(&wide)).unwrap_err();
        assert!(err.to_string().contains("jitter of 200°"), "{err}");
        let long = accepted(EvalSettings {
            sim_digest: "f".repeat(MAX_NAME_LEN + 1),
            ..settings()
        });
        let err = decode::<EvalReply>(&encode(&long)).unwrap_err();
        assert!(matches!(err, DecodeError::Oversize { .. }), "{err}");
        let mut distance = good;
        distance.episode.final_distance_m = f32::NAN;
        let mut position = good;
        position.episode.final_position[1] = f32::INFINITY;
        let mut steps = good;
        steps.episode.steps = 0;
        for (bad, says) in [
            (distance, "final distance NaN"),
            (position, "final position (1, inf)"),
            (steps, "0 env steps"),
        ] {
            let err = decode::<EvalReply>(&encode(&EvalReply::Target(bad))).unwrap_err();
            assert!(matches!(err, DecodeError::Eval(_)), "{err}");
            assert!(err.to_string().contains("target 4"), "{err}");
            assert!(err.to_string().contains(says), "{err}");
        }
    }
}
