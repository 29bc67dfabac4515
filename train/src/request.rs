//! What `lalb train` is asked for, resolved into the run it starts or resumes: a new run from a
//! config, or a run directory's own config with the budgets raised. A resumed run keeps its
//! seed, its environment (a different one is refused) and its learner's networks.

use std::path::PathBuf;

use lalb_actor::sim::EnvLayout;
use lalb_run::{RunConfig, RunDir};

use crate::TrainError;

/// The run asked for, as the flags give it; `None` leaves the config's value.
#[derive(Clone, Debug, Default)]
pub struct Request {
    /// A new run's config file (default: the built-in config).
    pub config: Option<PathBuf>,
    /// A new run's directory.
    pub out: Option<PathBuf>,
    /// The run directory to continue, with its config.
    pub resume: Option<PathBuf>,
    pub env: Option<String>,
    pub episodes: Option<u64>,
    pub env_steps: Option<u64>,
    pub seed: Option<u64>,
    pub actors: Option<usize>,
}

/// The run to start: its config with the request applied, its layout, its directory.
pub struct Resolved {
    pub cfg: RunConfig,
    pub layout: EnvLayout,
    pub out: Option<PathBuf>,
    pub resume: bool,
}

impl Request {
    /// Resolves the request, every file it reads checked before any is written. `notice` hears
    /// what the caller should say: a run directory that records no environment, the resumed
    /// learner's settings that override the config's, a warm-up as long as the run.
    pub fn resolve(&self, notice: &mut dyn FnMut(String)) -> Result<Resolved, TrainError> {
        let (mut cfg, out) = match &self.resume {
            Some(dir) => (
                RunDir::load_config(dir).map_err(TrainError::Resume)?,
                Some(dir.clone()),
            ),
            None => {
                if let Some(dir) = &self.out {
                    RunDir::refuse_existing_run(dir)?;
                }
                (RunConfig::load(self.config.as_deref())?, self.out.clone())
            }
        };
        // A run directory written before `[train] env` does not know where it trained: --env
        // says it, as it did then.
        let recorded = match &self.resume {
            Some(dir) => RunDir::records_env(dir)?,
            None => true,
        };
        match (&self.env, &self.resume) {
            (Some(env), Some(dir)) if recorded && *env != cfg.train.env => {
                return Err(TrainError::OtherEnv {
                    env: env.clone(),
                    dir: dir.clone(),
                    trained: cfg.train.env,
                });
            }
            (Some(env), _) => cfg.train.env = env.clone(),
            (None, Some(dir)) if !recorded => notice(format!(
                "{} records no [train] env (written before the key): resuming in `train`; \
                 give --env NAME if the run trained elsewhere",
                RunDir::config_path(dir).display()
            )),
            (None, _) => {}
        }
        if let Some(n) = self.episodes {
            cfg.train.episodes = n;
        }
        if let Some(n) = self.env_steps {
            cfg.train.env_steps = n;
        }
        if let Some(seed) = self.seed {
            cfg.set_seed(seed);
        }
        if let Some(n) = self.actors {
            cfg.service.actors = n;
            cfg.service.validate()?;
        }
        if let Some(dir) = &self.resume {
            let overridden = RunDir::check_resumed_learner(dir, &cfg.learner, "config.toml")?;
            if !overridden.is_empty() {
                notice(format!(
                    "the resumed learner keeps its checkpoint's settings: {overridden}"
                ));
            }
        }
        let warmup = cfg.replay.warmup_episodes;
        if warmup >= cfg.train.episodes {
            notice(format!(
                "replay.warmup_episodes = {warmup} is not below the run's {} episodes: the run \
                 ends in the warm-up, with random actions and no optimiser step",
                cfg.train.episodes
            ));
        }
        let layout = EnvLayout::load(&cfg.train.env).map_err(|source| TrainError::Env {
            what: match &self.env {
                Some(env) => format!("--env {env}"),
                None => format!("train.env = {:?}", cfg.train.env),
            },
            source: Box::new(source),
        })?;
        if let Some(dir) = &self.resume {
            RunDir::check_env_digest(dir, &layout, &cfg.train.env)?;
        }
        Ok(Resolved {
            cfg,
            layout,
            out,
            resume: self.resume.is_some(),
        })
    }
}
