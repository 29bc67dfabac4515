//! The replay server's configuration: the `[replay]` section of a run config.

use serde::{Deserialize, Serialize};

/// How look-back finds the stored transitions similar to a step (Algorithm 1, lines 26–40).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LookBackMode {
    /// No look-back: plain HER with look-ahead only (the ablation's "HER").
    Off,
    /// The paper's: probe `look_back_probes` (k_h) random stored transitions and keep those
    /// within tau, at most `look_back_goals` per step. Cost grows with k_h; most probes miss.
    Sampled,
    /// A spatial hash over stored body positions returns the transitions within tau directly;
    /// up to `look_back_goals` of them, chosen uniformly, relabel each step. k_h is unused.
    /// About as many look-back as look-ahead relabels; with one training target it costs 6–12
    /// points of generalisation against HER (docs/results/README.md).
    Indexed,
}

impl LookBackMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Sampled => "sampled",
            Self::Indexed => "indexed",
        }
    }
}

/// The samples-per-insert rate limiter (in the manner of Reverb's `SampleToInsertRatio`), set
/// as a ratio of optimiser steps to env steps. The counts of sampled transitions it enforces
/// are derived from the minibatch size and the episode length ([`Pace`]), so changing
/// `learner.batch_size` keeps the ratio.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RateLimiterFile", into = "RateLimiterFile")]
pub struct RateLimiterConfig {
    /// Optimiser steps (minibatches) the learner may take per stored env step. 1: Algorithm 1's
    /// one optimiser step per env step. Sampling opens once the buffer holds more env steps than
    /// a minibatch has transitions (Algorithm 1: |D| > batch size); env steps stored before
    /// that buy no optimiser steps, as in Reverb.
    pub updates_per_env_step: f64,
    /// Episodes (of the step limit, `sim.max_env_steps`) the learner may train ahead of the
    /// ratio before it must wait. 1: it may train through the next episode while it is being
    /// collected, as Algorithm 1 does.
    pub lead_episodes: f64,
    /// Env steps actors may store ahead of the learner (beyond what its optimiser steps so far
    /// account for at the ratio) before an actor is told to wait before its next episode.
    /// 1,000, the default: two 500-step episodes, one in flight per actor of a 2-core machine.
    /// An actor simulates several times as many env steps per second as the learner takes
    /// optimiser steps (docs/results/performance.md), so without the limit actors would take
    /// the learner's cores and train far below the ratio. Absent from a config file means the
    /// default; set a very large value to let actors run free.
    pub max_env_steps_ahead: Option<u64>,
    /// The counts themselves, as a config written before the ratio gave them
    /// (`samples_per_env_step`, `min_env_steps`, `sample_lead`): a run directory made then
    /// resumes under the limits it ran with. Written back as read; not for new configs.
    pub counts: Option<SampleCounts>,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        Self {
            updates_per_env_step: 1.0,
            lead_episodes: 1.0,
            max_env_steps_ahead: Some(1000),
            counts: None,
        }
    }
}

/// The rate limiter's counts as an older config gave them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleCounts {
    pub samples_per_env_step: f64,
    pub min_env_steps: u64,
    pub sample_lead: f64,
}

/// `[replay.rate_limiter]` as written in a file: the ratio, or an older config's counts.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RateLimiterFile {
    #[serde(skip_serializing_if = "Option::is_none")]
    updates_per_env_step: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    lead_episodes: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_env_steps_ahead: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    samples_per_env_step: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    min_env_steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sample_lead: Option<f64>,
}

impl TryFrom<RateLimiterFile> for RateLimiterConfig {
    type Error = String;

    fn try_from(f: RateLimiterFile) -> Result<Self, String> {
        let d = Self::default();
        let old = [
            f.samples_per_env_step.is_some(),
            f.min_env_steps.is_some(),
            f.sample_lead.is_some(),
        ];
        let counts = if old.contains(&true) {
            if f.updates_per_env_step.is_some() || f.lead_episodes.is_some() {
                return Err(
                    "samples_per_env_step, min_env_steps and sample_lead (the counts \
                            of an older config) cannot be mixed with updates_per_env_step and \
                            lead_episodes (the ratio they are derived from now)"
                        .into(),
                );
            }
            // An older config's absent counts took the defaults of the paper's minibatch.
            let paper = d.limits(Pace::PAPER);
            Some(SampleCounts {
                samples_per_env_step: f.samples_per_env_step.unwrap_or(paper.samples_per_env_step),
                min_env_steps: f.min_env_steps.unwrap_or(paper.min_env_steps),
                sample_lead: f.sample_lead.unwrap_or(paper.sample_lead),
            })
        } else {
            None
        };
        Ok(Self {
            updates_per_env_step: f.updates_per_env_step.unwrap_or(d.updates_per_env_step),
            lead_episodes: f.lead_episodes.unwrap_or(d.lead_episodes),
            max_env_steps_ahead: f.max_env_steps_ahead.or(d.max_env_steps_ahead),
            counts,
        })
    }
}

impl From<RateLimiterConfig> for RateLimiterFile {
    fn from(c: RateLimiterConfig) -> Self {
        let ratio = c.counts.is_none();
        Self {
            updates_per_env_step: ratio.then_some(c.updates_per_env_step),
            lead_episodes: ratio.then_some(c.lead_episodes),
            max_env_steps_ahead: c.max_env_steps_ahead,
            samples_per_env_step: c.counts.map(|k| k.samples_per_env_step),
            min_env_steps: c.counts.map(|k| k.min_env_steps),
            sample_lead: c.counts.map(|k| k.sample_lead),
        }
    }
}

/// What turns the rate limiter's ratio into counts of transitions: the learner's minibatch
/// size and the episodes' step limit. Not a config key: the run config sets it from
/// `learner.batch_size` and `sim.max_env_steps`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pace {
    pub batch_size: usize,
    pub episode_steps: u32,
}

impl Pace {
    /// The paper's: minibatches of 256, episodes of at most 500 env steps.
    pub const PAPER: Pace = Pace {
        batch_size: 256,
        episode_steps: 500,
    };
}

impl Default for Pace {
    fn default() -> Self {
        Self::PAPER
    }
}

/// The counts the rate limiter enforces, in sampled transitions and env steps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleLimits {
    /// Sampled transitions allowed per stored env step.
    pub samples_per_env_step: f64,
    /// No sampling before the buffer holds this many env steps.
    pub min_env_steps: u64,
    /// Sampled transitions the learner may take ahead of the ratio.
    pub sample_lead: f64,
    /// Env steps actors may store ahead of the learner.
    pub max_env_steps_ahead: Option<u64>,
}

impl RateLimiterConfig {
    /// The counts at `pace`: with the defaults and the paper's pace, 256 transitions per env
    /// step from 257 env steps on, 128,000 ahead.
    pub fn limits(&self, pace: Pace) -> SampleLimits {
        if let Some(k) = self.counts {
            return SampleLimits {
                samples_per_env_step: k.samples_per_env_step,
                min_env_steps: k.min_env_steps,
                sample_lead: k.sample_lead,
                max_env_steps_ahead: self.max_env_steps_ahead,
            };
        }
        let batch = pace.batch_size as f64;
        SampleLimits {
            samples_per_env_step: self.updates_per_env_step * batch,
            min_env_steps: pace.batch_size as u64 + 1,
            sample_lead: self.lead_episodes
                * f64::from(pace.episode_steps)
                * self.updates_per_env_step
                * batch,
            max_env_steps_ahead: self.max_env_steps_ahead,
        }
    }
}

/// The replay buffer and its relabelling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Transitions held, relabelled ones included; the oldest is overwritten first (Table 2:
    /// 1,000,000).
    pub capacity: usize,
    /// k: look-ahead (HER "future") goals per step, drawn without replacement from the body
    /// positions the episode reaches after the step (Table 3: 10). 0 turns look-ahead off.
    pub look_ahead_goals: usize,
    /// Look-back mode. Default `sampled`, the paper's, because the paper's figures were
    /// obtained with it; `indexed` finds every neighbour at a cost that does not grow with k_h.
    pub look_back: LookBackMode,
    /// k_h: stored transitions probed per step in `sampled` mode (Table 3: 30).
    pub look_back_probes: usize,
    /// At most this many look-back goals per step (Algorithm 1 uses k, 10).
    pub look_back_goals: usize,
    /// tau, metres: two body positions (3-D) within this distance are similar (paper: 0.05 m).
    pub similarity_m: f32,
    /// Episodes stored with no relabelling at the start (the paper's warm-up of 30 random
    /// episodes); no sampling before they are in.
    pub warmup_episodes: u64,
    /// Seed of every random choice the replay server makes (look-ahead indices, look-back
    /// probes, minibatches).
    pub seed: u64,
    pub rate_limiter: RateLimiterConfig,
    /// The minibatch size and episode length the rate limiter's counts derive from; set by
    /// the run config, not a key of its own.
    #[serde(skip)]
    pub pace: Pace,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity: 1_000_000,
            look_ahead_goals: 10,
            look_back: LookBackMode::Sampled,
            look_back_probes: 30,
            look_back_goals: 10,
            similarity_m: 0.05,
            warmup_episodes: 30,
            seed: 0,
            rate_limiter: RateLimiterConfig::default(),
            pace: Pace::PAPER,
        }
    }
}

/// Largest capacity. Row references are 32-bit and resolve uniquely while the live rows span
/// fewer than 2^32 rows; every step has at least its original transition, so the span stays
/// under twice the capacity plus a chunk.
pub const MAX_CAPACITY: usize = 1 << 30;
/// Largest k (look-ahead or look-back goals per step) accepted; the paper's grid goes to 15.
/// It bounds the relabels one episode can plan: 10,000 steps × 201 transitions.
pub const MAX_GOALS_PER_STEP: usize = 100;
/// Largest k_h accepted.
pub const MAX_PROBES_PER_STEP: usize = 100_000;

/// A config value that cannot be used.
/// More env steps than any run simulates: 11 days at 10,000 env steps/s, 500 times the
/// paper's 40,000 episodes of 500 env steps.
pub const MAX_RUN_ENV_STEPS: u64 = 10_000_000_000;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("replay.{field} = {value}: {reason}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: String,
    pub reason: String,
}

impl ReplayConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, value: &dyn std::fmt::Display, reason: String| {
            Err(ConfigError {
                field,
                value: value.to_string(),
                reason,
            })
        };
        if self.capacity == 0 || self.capacity > MAX_CAPACITY {
            return bad(
                "capacity",
                &self.capacity,
                format!("must be in [1, {MAX_CAPACITY}] transitions"),
            );
        }
        for (field, value) in [
            ("look_ahead_goals", self.look_ahead_goals),
            ("look_back_goals", self.look_back_goals),
        ] {
            if value > MAX_GOALS_PER_STEP {
                return bad(
                    field,
                    &value,
                    format!("must be at most {MAX_GOALS_PER_STEP}"),
                );
            }
        }
        if self.look_back_probes > MAX_PROBES_PER_STEP {
            return bad(
                "look_back_probes",
                &self.look_back_probes,
                format!("must be at most {MAX_PROBES_PER_STEP}"),
            );
        }
        if !(self.similarity_m.is_finite() && self.similarity_m > 0.0) {
            return bad(
                "similarity_m",
                &self.similarity_m,
                "must be a positive distance in metres".into(),
            );
        }
        let rl = &self.rate_limiter;
        // Counts that no run reaches would keep sampling closed for good (an episode has at
        // least one env step, so the bound holds for the warm-up's episodes too).
        let older_minimum = rl
            .counts
            .map(|k| ("rate_limiter.min_env_steps", k.min_env_steps));
        for (field, value) in [("warmup_episodes", self.warmup_episodes)]
            .into_iter()
            .chain(older_minimum)
        {
            if value > MAX_RUN_ENV_STEPS {
                return bad(
                    field,
                    &value,
                    format!(
                        "must be at most {MAX_RUN_ENV_STEPS}, more env steps than a run \
                         simulates (11 days at 10,000 env steps/s), or sampling would never start"
                    ),
                );
            }
        }
        if !(rl.updates_per_env_step.is_finite() && rl.updates_per_env_step > 0.0) {
            return bad(
                "rate_limiter.updates_per_env_step",
                &rl.updates_per_env_step,
                "must be a positive number of optimiser steps per env step".into(),
            );
        }
        if !(rl.lead_episodes.is_finite() && rl.lead_episodes >= 0.0) {
            return bad(
                "rate_limiter.lead_episodes",
                &rl.lead_episodes,
                "must be a finite number of episodes, at least 0".into(),
            );
        }
        if let Some(k) = rl.counts {
            if !(k.samples_per_env_step.is_finite() && k.samples_per_env_step > 0.0) {
                return bad(
                    "rate_limiter.samples_per_env_step",
                    &k.samples_per_env_step,
                    "must be positive".into(),
                );
            }
            if !(k.sample_lead.is_finite() && k.sample_lead >= 0.0) {
                return bad(
                    "rate_limiter.sample_lead",
                    &k.sample_lead,
                    "must be a finite number of samples, at least 0".into(),
                );
            }
        }
        if rl.max_env_steps_ahead == Some(0) {
            return bad(
                "rate_limiter.max_env_steps_ahead",
                &0,
                "must be at least 1 env step, or absent for no limit".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_valid() {
        let c = ReplayConfig::default();
        c.validate().unwrap();
        assert_eq!(
            (c.capacity, c.look_ahead_goals, c.look_back_probes),
            (1_000_000, 10, 30)
        );
        assert_eq!((c.similarity_m, c.warmup_episodes), (0.05, 30));
    }

    #[test]
    fn bad_values_are_named() {
        let e = ReplayConfig {
            capacity: 0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "capacity");
        let e = ReplayConfig {
            similarity_m: -0.05,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("similarity_m = -0.05"), "{e}");
        let mut c = ReplayConfig::default();
        c.rate_limiter.lead_episodes = f64::NAN;
        assert_eq!(
            c.validate().unwrap_err().field,
            "rate_limiter.lead_episodes"
        );
        let mut c = ReplayConfig::default();
        c.rate_limiter.updates_per_env_step = 0.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("rate_limiter.updates_per_env_step = 0: must be a positive"),
            "{e}"
        );
        let e = ReplayConfig {
            warmup_episodes: u64::MAX,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "warmup_episodes");
    }

    #[test]
    fn the_limiter_counts_follow_the_minibatch_and_the_episode_length() {
        let rl = RateLimiterConfig::default();
        let paper = rl.limits(Pace::PAPER);
        assert_eq!(
            (
                paper.samples_per_env_step,
                paper.min_env_steps,
                paper.sample_lead
            ),
            (256.0, 257, 128_000.0)
        );
        assert_eq!(paper.max_env_steps_ahead, Some(1000));
        // A smaller minibatch keeps one optimiser step per env step and one episode's lead.
        let small = rl.limits(Pace {
            batch_size: 64,
            episode_steps: 200,
        });
        assert_eq!(
            (
                small.samples_per_env_step,
                small.min_env_steps,
                small.sample_lead
            ),
            (64.0, 65, 12_800.0)
        );
        let twice = RateLimiterConfig {
            updates_per_env_step: 2.0,
            lead_episodes: 0.5,
            ..rl
        }
        .limits(Pace::PAPER);
        assert_eq!(
            (twice.samples_per_env_step, twice.sample_lead),
            (512.0, 128_000.0)
        );
    }

    #[test]
    fn an_older_configs_counts_are_kept_and_written_back() {
        let text = "[rate_limiter]\nsamples_per_env_step = 16\nmin_env_steps = 17\n";
        let c: ReplayConfig = toml::from_str(text).unwrap();
        let limits = c.rate_limiter.limits(Pace::PAPER);
        assert_eq!(
            (
                limits.samples_per_env_step,
                limits.min_env_steps,
                limits.sample_lead
            ),
            (16.0, 17, 128_000.0)
        );
        let again: ReplayConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(again, c);
        let mixed = "[rate_limiter]\nsample_lead = 16\nupdates_per_env_step = 2\n";
        let e = toml::from_str::<ReplayConfig>(mixed)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot be mixed"), "{e}");
        let typo = "[rate_limiter]\nupdates_per_envstep = 2\n";
        let e = toml::from_str::<ReplayConfig>(typo)
            .unwrap_err()
            .to_string();
        assert!(e.contains("updates_per_envstep"), "{e}");
        // A new config writes the ratio only.
        let text = toml::to_string(&ReplayConfig::default()).unwrap();
        assert!(
            text.contains("updates_per_env_step = 1.0") && !text.contains("sample_lead"),
            "{text}"
        );
    }

    #[test]
    fn the_documented_default_file_is_the_default() {
        let text = include_str!("../../configs/replay.toml");
        let c: ReplayConfig = toml::from_str(text).unwrap();
        assert_eq!(c, ReplayConfig::default());
    }

    #[test]
    fn unknown_keys_are_refused() {
        let e = toml::from_str::<ReplayConfig>("capacity = 10\nlook_bakc = \"indexed\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("look_bakc"), "{e}");
        let c: ReplayConfig = toml::from_str("look_back = \"indexed\"\n").unwrap();
        assert_eq!(c.look_back, LookBackMode::Indexed);
    }
}
