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

/// The samples-per-insert rate limiter (in the manner of Reverb's `SampleToInsertRatio`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RateLimiterConfig {
    /// Sampled transitions allowed per stored env step. 256 = one minibatch of 256 per env
    /// step, Algorithm 1's one optimiser step per env step.
    pub samples_per_env_step: f64,
    /// No sampling before the buffer holds this many env steps (Algorithm 1: |D| > batch size
    /// of 256). Env steps stored before sampling may start buy no samples, as in Reverb.
    pub min_env_steps: u64,
    /// Sampled transitions the learner may take ahead of the ratio before it must wait.
    /// 128,000 = one 500-step episode's worth at 256 per env step: the learner may train
    /// through the next episode while it is being collected, as Algorithm 1 does.
    pub sample_lead: f64,
    /// Env steps actors may store ahead of the learner (beyond what its samples so far account
    /// for at the ratio) before an actor is told to wait before its next episode. 1,000, the
    /// default: two 500-step episodes, one in flight per actor of a 2-core machine. Actors
    /// simulate 3,000+ env steps/s here against the learner's ~200 updates/s, so without the
    /// limit they would take the learner's cores and train at a sixtieth of Algorithm 1's
    /// one optimiser step per env step. Absent from a config file means the default; set a
    /// very large value to let actors run free.
    pub max_env_steps_ahead: Option<u64>,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        Self {
            samples_per_env_step: 256.0,
            min_env_steps: 257,
            sample_lead: 128_000.0,
            max_env_steps_ahead: Some(1000),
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
        for (field, value) in [
            ("rate_limiter.min_env_steps", rl.min_env_steps),
            ("warmup_episodes", self.warmup_episodes),
        ] {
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
        if !(rl.samples_per_env_step.is_finite() && rl.samples_per_env_step > 0.0) {
            return bad(
                "rate_limiter.samples_per_env_step",
                &rl.samples_per_env_step,
                "must be positive".into(),
            );
        }
        if !(rl.sample_lead.is_finite() && rl.sample_lead >= 0.0) {
            return bad(
                "rate_limiter.sample_lead",
                &rl.sample_lead,
                "must be a finite number of samples, at least 0".into(),
            );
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
        c.rate_limiter.sample_lead = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "rate_limiter.sample_lead");
        let mut c = ReplayConfig::default();
        c.rate_limiter.min_env_steps = u64::MAX;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("rate_limiter.min_env_steps = 18446744073709551615")
                && e.contains("at most 10000000000"),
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
