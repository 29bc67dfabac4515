//! The samples-per-insert rate limiter, in the manner of Reverb's `SampleToInsertRatio`.
//!
//! Sampling may start once the warm-up episodes and `min_env_steps` env steps are stored; from
//! then on the learner may take `samples_per_env_step` sampled transitions per env step stored
//! since that moment, plus `sample_lead` ([`SampleLimits`], derived from the configured ratio
//! and the minibatch size by `RateLimiterConfig::limits`). Asked for more, the limiter says how long to wait
//! (in env steps still to be stored) instead of letting a small buffer be over-sampled.

use serde::{Deserialize, Serialize};

use crate::config::SampleLimits;

/// Why a sample has to wait.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Wait {
    #[error("warm-up: {episodes} of {needed} episodes stored")]
    WarmUp { episodes: u64, needed: u64 },
    #[error("buffer holds {env_steps} env steps, sampling starts at {needed}")]
    BelowMinSize { env_steps: u64, needed: u64 },
    #[error(
        "{sampled} transitions sampled of {allowed} allowed so far; {env_steps_needed} more env steps needed"
    )]
    AheadOfRatio {
        sampled: u64,
        allowed: u64,
        env_steps_needed: u64,
    },
    #[error("actors are {env_steps_ahead} env steps ahead of the learner, the limit is {limit}")]
    InsertsAhead { env_steps_ahead: u64, limit: u64 },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RateLimiter {
    config: SampleLimits,
    warmup_episodes: u64,
    episodes: u64,
    env_steps: u64,
    /// Env steps stored when sampling became possible; `None` before.
    start: Option<u64>,
    /// Transitions sampled since sampling became possible.
    sampled: u64,
}

impl RateLimiter {
    pub fn new(config: SampleLimits, warmup_episodes: u64) -> Self {
        let mut limiter = Self {
            config,
            warmup_episodes,
            episodes: 0,
            env_steps: 0,
            start: None,
            sampled: 0,
        };
        limiter.open_if_ready();
        limiter
    }

    fn open_if_ready(&mut self) {
        if self.start.is_none()
            && self.episodes >= self.warmup_episodes
            && self.env_steps >= self.config.min_env_steps
        {
            self.start = Some(self.env_steps);
        }
    }

    /// Records a stored episode of `env_steps` steps.
    pub fn inserted(&mut self, env_steps: u64) {
        self.episodes += 1;
        self.env_steps += env_steps;
        self.open_if_ready();
    }

    /// Samples allowed in total so far.
    pub fn allowed(&self) -> u64 {
        match self.start {
            None => 0,
            Some(start) => self.allowed_after(self.env_steps.saturating_sub(start)),
        }
    }

    /// Samples allowed once `env_steps` have been stored since sampling opened.
    fn allowed_after(&self, env_steps: u64) -> u64 {
        let earned = env_steps as f64 * self.config.samples_per_env_step;
        (earned + self.config.sample_lead).floor() as u64
    }

    /// Whether `n` transitions may be sampled now.
    pub fn check(&self, n: usize) -> Result<(), Wait> {
        if self.episodes < self.warmup_episodes {
            return Err(Wait::WarmUp {
                episodes: self.episodes,
                needed: self.warmup_episodes,
            });
        }
        if self.start.is_none() {
            return Err(Wait::BelowMinSize {
                env_steps: self.env_steps,
                needed: self.config.min_env_steps,
            });
        }
        let allowed = self.allowed();
        let wanted = self.sampled.saturating_add(n as u64);
        if wanted > allowed {
            return Err(Wait::AheadOfRatio {
                sampled: self.sampled,
                allowed,
                env_steps_needed: self.env_steps_needed(wanted),
            });
        }
        Ok(())
    }

    /// The fewest further env steps after which `wanted` samples are allowed.
    fn env_steps_needed(&self, wanted: u64) -> u64 {
        let since = self.env_steps - self.start.unwrap_or(self.env_steps);
        let spi = self.config.samples_per_env_step;
        let estimate = ((wanted as f64 - self.config.sample_lead) / spi).ceil() - since as f64;
        let mut needed = estimate.max(1.0).min(u64::MAX as f64 / 2.0) as u64;
        // The estimate is within one step of the answer either way; settle it with the same
        // floor the check uses.
        while needed > 1 && self.allowed_after(since + needed - 1) >= wanted {
            needed -= 1;
        }
        while self.allowed_after(since.saturating_add(needed)) < wanted && needed < u64::MAX / 2 {
            needed += 1;
        }
        needed
    }

    /// Whether another episode may be stored now, under `max_env_steps_ahead`: yes while the
    /// actors are fewer env steps ahead than the limit (so an episode longer than the limit
    /// still goes in once the learner has caught up). Before sampling can start every insert is
    /// allowed: the warm-up must fill the buffer.
    pub fn check_insert(&self) -> Result<(), Wait> {
        let (Some(limit), Some(start)) = (self.config.max_env_steps_ahead, self.start) else {
            return Ok(());
        };
        let consumed = (self.sampled as f64 / self.config.samples_per_env_step).floor() as u64;
        let env_steps_ahead = self
            .env_steps
            .saturating_sub(start)
            .saturating_sub(consumed);
        if env_steps_ahead >= limit {
            return Err(Wait::InsertsAhead {
                env_steps_ahead,
                limit,
            });
        }
        Ok(())
    }

    /// Records `n` sampled transitions (after a successful `check`, or for a caller that
    /// samples without the limiter).
    pub fn sampled(&mut self, n: usize) {
        if self.start.is_some() {
            self.sampled += n as u64;
        }
    }

    /// The same counts under other settings (a restored snapshot under a new config).
    /// Sampling stays open from the same point if the new warm-up and minimum size are met,
    /// closes if they are not (and reopens from the env step where they are met).
    pub(crate) fn with_config(self, config: SampleLimits, warmup_episodes: u64) -> Self {
        let mut limiter = Self {
            config,
            warmup_episodes,
            ..self
        };
        if limiter.episodes < warmup_episodes || limiter.env_steps < config.min_env_steps {
            limiter.start = None;
            limiter.sampled = 0;
        }
        limiter.open_if_ready();
        limiter
    }

    /// Checks a restored limiter against the buffer's counters.
    pub(crate) fn check_counts(&self, episodes: u64, env_steps: u64) -> Result<(), String> {
        if (self.episodes, self.env_steps) != (episodes, env_steps) {
            return Err(format!(
                "rate limiter counts {} episodes and {} env steps, the buffer {episodes} and {env_steps}",
                self.episodes, self.env_steps
            ));
        }
        if self.start.is_some_and(|s| s > env_steps) {
            return Err(format!(
                "rate limiter opened at env step {:?}, after the {env_steps} stored",
                self.start
            ));
        }
        Ok(())
    }

    pub fn total_sampled(&self) -> u64 {
        self.sampled
    }

    pub fn config(&self) -> &SampleLimits {
        &self.config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limiter() -> RateLimiter {
        RateLimiter::new(
            SampleLimits {
                samples_per_env_step: 256.0,
                min_env_steps: 257,
                sample_lead: 512.0,
                max_env_steps_ahead: None,
            },
            2,
        )
    }

    #[test]
    fn waits_for_the_warm_up_and_the_minimum_size() {
        let mut l = limiter();
        assert!(matches!(l.check(1), Err(Wait::WarmUp { episodes: 0, .. })));
        l.inserted(100);
        l.inserted(100);
        assert_eq!(
            l.check(256),
            Err(Wait::BelowMinSize {
                env_steps: 200,
                needed: 257
            })
        );
        l.inserted(100);
        // Sampling opens at 300 env steps; only the lead is available.
        l.check(512).unwrap();
        assert!(l.check(513).is_err());
    }

    #[test]
    fn holds_the_ratio_and_says_how_many_env_steps_are_missing() {
        let mut l = limiter();
        for _ in 0..3 {
            l.inserted(100);
        }
        l.check(512).unwrap();
        l.sampled(512);
        assert_eq!(
            l.check(256),
            Err(Wait::AheadOfRatio {
                sampled: 512,
                allowed: 512,
                env_steps_needed: 1
            })
        );
        l.inserted(10);
        for _ in 0..10 {
            l.check(256).unwrap();
            l.sampled(256);
        }
        assert!(l.check(1).is_err());
        assert_eq!(l.total_sampled(), 512 + 2560);
    }

    #[test]
    fn the_wait_is_the_fewest_env_steps_that_allow_the_sample() {
        let mut l = RateLimiter::new(
            SampleLimits {
                samples_per_env_step: 0.3,
                min_env_steps: 1,
                sample_lead: 0.0,
                max_env_steps_ahead: None,
            },
            0,
        );
        l.inserted(1);
        for n in 1..40usize {
            let Err(Wait::AheadOfRatio {
                env_steps_needed, ..
            }) = l.check(n)
            else {
                panic!("{n} samples allowed with nothing earned");
            };
            let mut later = l;
            later.inserted(env_steps_needed);
            later.check(n).unwrap();
            let mut sooner = l;
            sooner.inserted(env_steps_needed - 1);
            assert!(
                sooner.check(n).is_err(),
                "{n}: {env_steps_needed} is not the fewest"
            );
        }
        assert!(l.check(usize::MAX).is_err(), "an absurd size must not wrap");
    }

    #[test]
    fn inserts_wait_only_when_a_limit_is_set_and_the_learner_is_behind() {
        let mut l = limiter();
        for _ in 0..3 {
            l.inserted(100);
            l.check_insert().unwrap();
        }
        let mut capped = RateLimiter::new(
            SampleLimits {
                max_env_steps_ahead: Some(150),
                ..*l.config()
            },
            2,
        );
        for _ in 0..3 {
            // The warm-up is never held back.
            capped.check_insert().unwrap();
            capped.inserted(100);
        }
        capped.check_insert().unwrap();
        capped.inserted(100);
        capped.check_insert().unwrap();
        capped.inserted(100);
        assert_eq!(
            capped.check_insert(),
            Err(Wait::InsertsAhead {
                env_steps_ahead: 200,
                limit: 150
            })
        );
        // 256 samples account for one env step at 256 per env step.
        capped.sampled(256 * 51);
        capped.check_insert().unwrap();
    }
}
