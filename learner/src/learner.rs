//! The learner core, with no I/O: one SAC or TD3 optimiser step per minibatch, policy export.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
pub use lalb_proto::policy::fill_standard_normals;
use lalb_proto::{Algorithm, Batch, BatchError, Dense, PolicyWeights};

use crate::critics::{CriticNet, CriticWeights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{Backend, ConfigError, LearnerConfig};
use crate::nets::{
    Actor, ActorConfig, Critic, CriticConfig, Temperature, TwinCritic, initialise, soft_update,
    squashed_gaussian,
};

/// What one optimiser step did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Optimiser steps taken, this one included.
    pub opt_step: u64,
    /// The twin critics' loss, mean squared TD error summed over both.
    pub critic_loss: f32,
    /// The actor's loss; TD3 updates the actor every `policy_delay` steps only.
    pub actor_loss: Option<f32>,
    /// SAC's temperature after the step.
    pub alpha: Option<f32>,
    pub alpha_loss: Option<f32>,
    /// Mean Q1 of the minibatch's (obs, action) pairs.
    pub mean_q: f32,
    /// SAC's policy entropy estimate, −mean log π, on the minibatch's observations.
    pub entropy: Option<f32>,
}

/// Why an optimiser step was not taken, or why training must stop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UpdateError {
    #[error("minibatch refused: {0}")]
    Batch(#[from] BatchError),
    #[error("minibatch has {found} transitions, the learner trains on {expected}")]
    BatchSize { expected: usize, found: usize },
    #[error(
        "{what} is {value} at optimiser step {opt_step}: training stopped (the last checkpoint is kept)"
    )]
    NonFinite {
        what: &'static str,
        value: f32,
        opt_step: u64,
    },
}

/// Why a learner could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("backend {0} is not compiled into this build (cargo feature `{0}`)")]
    Backend(&'static str),
}

/// The training device for a backend: the CPU backend with autodiff recording.
pub fn training_device(backend: Backend) -> Result<Device, SetupError> {
    let plain = match backend {
        Backend::Flex => Device::flex(),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        Backend::NdArray => Device::ndarray(),
        #[cfg(not(feature = "ndarray"))]
        Backend::NdArray => return Err(SetupError::Backend("ndarray")),
    };
    Ok(plain.autodiff())
}

/// Matrix products `[m, k] × [k, n]` per second on `backend` (no autodiff) in a pool of
/// `threads`, as GFLOP/s (2·m·k·n per product): the ceiling of an optimiser step, which is
/// almost all products of these shapes. The best of 5 blocks of `reps`, after one warm-up.
pub fn matmul_gflop_per_s(
    backend: Backend,
    threads: usize,
    [m, k, n]: [usize; 3],
    reps: usize,
) -> Result<f64, SetupError> {
    let device = training_device(backend)?.without_autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let a = Tensor::<2>::from_data(
        TensorData::new(standard_normals(&mut rng, m * k), [m, k]),
        &device,
    );
    let b = Tensor::<2>::from_data(
        TensorData::new(standard_normals(&mut rng, k * n), [k, n]),
        &device,
    );
    let pool = thread_pool(threads);
    let block = || {
        let t0 = std::time::Instant::now();
        for _ in 0..reps.max(1) {
            // Reading one value waits for the product (a lazy backend computes on demand).
            let c = a.clone().matmul(b.clone());
            std::hint::black_box(c.slice([0..1, 0..1]).into_scalar::<f32>());
        }
        t0.elapsed().as_secs_f64()
    };
    pool.install(block);
    let best = (0..5)
        .map(|_| pool.install(block))
        .fold(f64::INFINITY, f64::min);
    Ok(2.0 * (m * k * n) as f64 * reps.max(1) as f64 / best / 1e9)
}

/// SAC or TD3: the networks, their targets, the optimisers and the counters.
pub struct Learner {
    pub(crate) config: LearnerConfig,
    pub(crate) device: Device,
    pub(crate) actor: Actor,
    pub(crate) critics: TwinCritic,
    /// Plain (no autodiff) copies that track the online networks by soft updates.
    pub(crate) target_critics: TwinCritic,
    /// TD3 only.
    pub(crate) target_actor: Option<Actor>,
    /// The Polyak average of the actor's weights (plain), with `policy_average` > 0 only.
    pub(crate) averaged_actor: Option<Actor>,
    /// SAC only.
    pub(crate) temperature: Option<Temperature>,
    pub(crate) actor_opt: ModuleOptimizer,
    /// One Adam per critic: the two are stepped in parallel.
    pub(crate) critic_opts: [ModuleOptimizer; 2],
    pub(crate) alpha_opt: Option<ModuleOptimizer>,
    /// Every noise draw of the updates (SAC's reparameterisation, TD3's target smoothing).
    pub(crate) rng: ChaCha8Rng,
    pub(crate) opt_steps: u64,
    /// The pool burn's parallel kernels run in during an update (`threads` wide).
    pub(crate) pool: std::sync::Arc<rayon::ThreadPool>,
}

/// The pool an update runs in: burn's CPU backends split work with rayon, and inside
/// `install` they see this pool instead of the process-wide one.
pub(crate) fn thread_pool(threads: usize) -> std::sync::Arc<rayon::ThreadPool> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("lalb-learner-{i}"))
        .build()
        .expect("a rayon pool of a validated size");
    std::sync::Arc::new(pool)
}

/// Adam as the paper uses it (Table 2), with PyTorch's epsilon, one pass per parameter.
pub(crate) fn adam() -> ModuleOptimizer {
    crate::adam::FusedAdam::paper()
}

impl Learner {
    /// Fresh networks from the config's seed.
    pub fn new(config: LearnerConfig) -> Result<Self, SetupError> {
        config.validate()?;
        let device = training_device(config.backend)?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let sac = config.algorithm == Algorithm::Sac;
        let actor = initialise(config.actor_config().init(&device), &mut rng);
        let critic_config = config.critic_config();
        let critics = initialise(TwinCritic::init(&critic_config, &device), &mut rng);
        Ok(Self {
            target_critics: critics.valid(),
            target_actor: (!sac).then(|| actor.valid()),
            averaged_actor: (config.policy_average > 0.0).then(|| actor.valid()),
            temperature: sac.then(|| Temperature::new(config.sac.initial_alpha, &device)),
            actor_opt: adam(),
            critic_opts: [adam(), adam()],
            alpha_opt: sac.then(adam),
            actor,
            critics,
            device,
            rng,
            opt_steps: 0,
            pool: thread_pool(config.threads),
            config,
        })
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// Optimiser steps taken.
    pub fn opt_steps(&self) -> u64 {
        self.opt_steps
    }

    /// SAC's current temperature.
    pub fn alpha(&self) -> Option<f32> {
        self.temperature.as_ref().map(Temperature::alpha)
    }

    fn tensor(&self, values: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(values.to_vec(), [rows, cols]), device)
    }

    /// `rows × cols` standard normal draws from the learner's generator.
    fn normal(&mut self, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        let values = standard_normals(&mut self.rng, rows * cols);
        Tensor::from_data(TensorData::new(values, [rows, cols]), device)
    }

    /// One optimiser step on a minibatch of `batch_size` transitions (Algorithm 1, line 14).
    /// A minibatch of another size, the wrong shape or with a non-finite value is refused
    /// before anything is trained; a non-finite loss stops training with an error.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        let c = &self.config;
        batch.validate_dims(c.obs_dim, c.action_dim)?;
        if batch.len() != c.batch_size {
            return Err(UpdateError::BatchSize {
                expected: c.batch_size,
                found: batch.len(),
            });
        }
        let pool = self.pool.clone();
        pool.install(|| match self.config.algorithm {
            Algorithm::Sac => self.update_sac(batch),
            Algorithm::Td3 => self.update_td3(batch),
        })
    }

    fn check(&self, what: &'static str, value: f32) -> Result<f32, UpdateError> {
        if value.is_finite() {
            Ok(value)
        } else {
            Err(UpdateError::NonFinite {
                what,
                value,
                opt_step: self.opt_steps + 1,
            })
        }
    }

    /// The minibatch as tensors: (obs, action) on the training device, next obs, reward and
    /// mask on the plain device (the TD target is a constant).
    fn inputs(&self, batch: &Batch) -> Inputs {
        let (n, ad) = (batch.len(), self.config.action_dim);
        let (encode, od) = (self.config.network_input, self.config.input_dim());
        let rows = |obs: &[f32]| encode.encode_rows(obs, self.config.obs_dim);
        let plain = self.device.clone().without_autodiff();
        let scale = self.config.reward_scale;
        let rewards: Vec<f32> = batch.rewards.iter().map(|r| r * scale).collect();
        let n_demos: f32 = batch.demos.iter().sum();
        Inputs {
            obs: self.tensor(&rows(&batch.obs), n, od, &self.device),
            actions: self.tensor(&batch.actions, n, ad, &self.device),
            demos: (self.config.bc_weight > 0.0 && n_demos > 0.0)
                .then(|| (self.tensor(&batch.demos, n, 1, &self.device), n_demos)),
            next_obs: self.tensor(&rows(&batch.next_obs), n, od, &plain),
            rewards: self.tensor(&rewards, n, 1, &plain),
            masks: self.tensor(&batch.masks, n, 1, &plain),
            plain,
        }
    }

    /// The critics' step against `target`; returns (loss, mean Q1).
    fn critic_step(
        &mut self,
        obs: Tensor<2>,
        actions: Tensor<2>,
        target: Tensor<2>,
    ) -> Result<(f32, f32), UpdateError> {
        let critics = self.critics.clone();
        let (critics, loss, mean_q) = regress_critics(
            critics,
            &mut self.critic_opts,
            self.config.lr_at(self.opt_steps),
            Tensor::cat(vec![obs, actions], 1),
            target,
        );
        self.critics = critics;
        self.check("critic loss", loss)?;
        Ok((loss, mean_q))
    }

    /// Adam on the actor (the optimiser consumes the module and returns the stepped one).
    fn step_actor(&mut self, grads: GradientsParams) {
        let placeholder = self.actor.valid();
        let actor = std::mem::replace(&mut self.actor, placeholder);
        self.actor = self
            .actor_opt
            .step(self.config.lr_at(self.opt_steps), actor, grads);
    }

    /// Moves the average of the actor's weights toward the actor after its `actor_steps`-th
    /// step: by 1/`actor_steps` while that is above `policy_average` (a plain mean of the
    /// first steps, so the average does not start from the random initial weights), by
    /// `policy_average` after.
    fn average_actor(&mut self, actor_steps: u64) {
        if let Some(average) = self.averaged_actor.take() {
            let rate = self
                .config
                .policy_average
                .max(1.0 / actor_steps.max(1) as f32);
            self.averaged_actor = Some(soft_update(average, &self.actor, rate));
        }
    }

    fn update_sac(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        let n = batch.len();
        let ad = self.config.action_dim;
        let (lo, hi) = (self.config.sac.log_std_min, self.config.sac.log_std_max);
        let (gamma, lr) = (self.config.gamma, self.config.lr_at(self.opt_steps));
        let x = self.inputs(batch);
        let alpha = self
            .temperature
            .as_ref()
            .expect("SAC has a temperature")
            .alpha();
        // Both noise draws first, in a fixed order, so the result does not depend on threads.
        let target_noise = self.normal(n, ad, &x.plain);
        let actor_noise = self.normal(n, ad, &self.device.clone());

        // The critics' and the actor's losses are both taken on the critics as they were
        // before this step, as the authors' implementation (softlearning) does, so the two
        // updates run side by side, one per core.
        let frozen = self.critics.clone().no_grad();
        let actor_plain = self.actor.valid();
        let actor = std::mem::replace(&mut self.actor, actor_plain.clone());
        let critics = self.critics.clone();
        let target_critics = &self.target_critics;
        let critic_opts = &mut self.critic_opts;
        let actor_opt = &mut self.actor_opt;
        let (obs, actions) = (x.obs.clone(), x.actions);
        let bc = x.demos.map(|(demos, n)| (actions.clone(), demos, n));
        let (bc_weight, bc_q_filter) = (
            self.config.bc_weight_at(self.opt_steps),
            self.config.bc_q_filter,
        );
        let critic_side = move || {
            // Target (eqs. 4–6): y = r + γ·mask·(min Q'(s', a') − α log π(a'|s')), a' ~ π(·|s').
            let (mean, log_std) = actor_plain.forward(x.next_obs.clone());
            let (next_action, next_log_pi) = squashed_gaussian(
                mean,
                log_std.expect("SAC actor").clamp(lo, hi),
                target_noise,
            );
            let (q1, q2) = target_critics.forward(Tensor::cat(vec![x.next_obs, next_action], 1));
            let soft_value = q1.min_pair(q2) - next_log_pi * alpha;
            let target = x.rewards + x.masks * soft_value * gamma;
            let obs_action = Tensor::cat(vec![obs, actions], 1);
            regress_critics(critics, critic_opts, lr, obs_action, target)
        };
        let obs = x.obs;
        let actor_side = move || {
            // Actor (eq. 9): E[α log π(a|s) − min Q(s, a)], a = tanh(mean + std·ε), through
            // critics whose parameters this loss must not move.
            let (mean, log_std) = actor.forward(obs.clone());
            let (action, log_pi) = squashed_gaussian(
                mean.clone(),
                log_std.expect("SAC actor").clamp(lo, hi),
                actor_noise,
            );
            let (q1, q2) = frozen.forward(Tensor::cat(vec![obs.clone(), action], 1));
            let q_pi = q1.min_pair(q2);
            let mut loss = (log_pi.clone() * alpha - q_pi).mean();
            if let Some((demo_actions, demos, n)) = bc {
                // The Q filter compares the demonstrated action with the one cloning moves,
                // the policy's deterministic tanh(mean), not the sampled action.
                let action = mean.tanh();
                let filter = bc_q_filter.then(|| {
                    let (d1, d2) =
                        frozen.forward(Tensor::cat(vec![obs.clone(), demo_actions.clone()], 1));
                    let (p1, p2) =
                        frozen.forward(Tensor::cat(vec![obs, action.clone().detach()], 1));
                    (d1.min_pair(d2), p1.min_pair(p2))
                });
                loss = loss + behaviour_cloning(action, demo_actions, demos, n, filter) * bc_weight;
            }
            let value = loss.clone().into_scalar::<f32>();
            let log_pi = log_pi.without_autodiff();
            if !value.is_finite() {
                return (actor, value, log_pi);
            }
            let grads = GradientsParams::from_grads(loss.backward(), &actor);
            (actor_opt.step(lr, actor, grads), value, log_pi)
        };
        let ((critics, critic_loss, mean_q), (actor, actor_loss, log_pi)) =
            rayon::join(critic_side, actor_side);
        self.critics = critics;
        self.actor = actor;
        self.check("critic loss", critic_loss)?;
        self.check("actor loss", actor_loss)?;
        self.average_actor(self.opt_steps + 1);
        let entropy = -log_pi.clone().mean().into_scalar::<f32>();

        // Temperature (eq. 11): E[−log α · (log π + H*)].
        let temperature = self.temperature.take().expect("SAC has a temperature");
        let log_alpha = temperature.log_alpha.val().unsqueeze::<2>();
        let alpha_loss = (log_alpha * (log_pi + self.config.target_entropy())).mean() * -1.0;
        let alpha_loss_value = alpha_loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(alpha_loss.backward(), &temperature);
        let optimiser = self
            .alpha_opt
            .as_mut()
            .expect("SAC has a temperature optimiser");
        let temperature = optimiser.step(self.config.sac.alpha_lr, temperature, grads);
        let alpha = self.check("alpha", temperature.alpha())?;
        self.temperature = Some(temperature);

        let target = std::mem::replace(&mut self.target_critics, self.critics.valid());
        self.target_critics = soft_update(target, &self.critics, self.config.tau);
        self.opt_steps += 1;
        Ok(UpdateStats {
            opt_step: self.opt_steps,
            critic_loss,
            actor_loss: Some(actor_loss),
            alpha: Some(alpha),
            alpha_loss: Some(alpha_loss_value),
            mean_q,
            entropy: Some(entropy),
        })
    }

    fn update_td3(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        let n = batch.len();
        let ad = self.config.action_dim;
        let td3 = self.config.td3;
        let gamma = self.config.gamma;
        let x = self.inputs(batch);

        // Target with policy smoothing: a' = clip(tanh(μ'(s')) + clip(ε·σ, −c, c), −1, 1).
        let target_actor = self.target_actor.as_ref().expect("TD3 has a target actor");
        let (mean, _) = target_actor.forward(x.next_obs.clone());
        let noise = (self.normal(n, ad, &x.plain) * td3.target_noise)
            .clamp(-td3.target_noise_clip, td3.target_noise_clip);
        let next_action = (mean.tanh() + noise).clamp(-1.0, 1.0);
        let (q1, q2) = self
            .target_critics
            .forward(Tensor::cat(vec![x.next_obs, next_action], 1));
        let target = x.rewards + x.masks * q1.min_pair(q2) * gamma;
        let (critic_loss, mean_q) = self.critic_step(x.obs.clone(), x.actions.clone(), target)?;

        let mut actor_loss = None;
        if (self.opt_steps + 1).is_multiple_of(u64::from(td3.policy_delay)) {
            let (mean, _) = self.actor.forward(x.obs.clone());
            let frozen = self.critics.clone().no_grad();
            let action = mean.tanh();
            let q1 = frozen
                .q1
                .forward(Tensor::cat(vec![x.obs.clone(), action.clone()], 1));
            let mut loss = q1.clone().mean() * -1.0;
            if let Some((demos, n)) = x.demos {
                let filter = self.config.bc_q_filter.then(|| {
                    let q_demo = frozen
                        .q1
                        .forward(Tensor::cat(vec![x.obs, x.actions.clone()], 1));
                    (q_demo, q1)
                });
                loss = loss
                    + behaviour_cloning(action, x.actions, demos, n, filter)
                        * self.config.bc_weight_at(self.opt_steps);
            }
            actor_loss = Some(self.check("actor loss", loss.clone().into_scalar::<f32>())?);
            let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
            self.step_actor(grads);
            self.average_actor((self.opt_steps + 1) / u64::from(td3.policy_delay));
            let tau = self.config.tau;
            let target = self.target_actor.take().expect("TD3 has a target actor");
            self.target_actor = Some(soft_update(target, &self.actor, tau));
            let target = std::mem::replace(&mut self.target_critics, self.critics.valid());
            self.target_critics = soft_update(target, &self.critics, tau);
        }
        self.opt_steps += 1;
        Ok(UpdateStats {
            opt_step: self.opt_steps,
            critic_loss,
            actor_loss,
            alpha: None,
            alpha_loss: None,
            mean_q,
            entropy: None,
        })
    }

    /// The actor's mean and clamped log-std (SAC) for `n` observations, computed by burn:
    /// the reference an exported policy must agree with.
    pub fn actor_output(&self, obs: &[f32]) -> (Vec<f32>, Option<Vec<f32>>) {
        let c = &self.config;
        let n = obs.len() / c.obs_dim;
        let plain = self.device.clone().without_autodiff();
        let input = c.network_input.encode_rows(obs, c.obs_dim);
        let (mean, log_std) =
            self.actor
                .valid()
                .forward(self.tensor(&input, n, c.input_dim(), &plain));
        let read = |t: Tensor<2>| t.into_data().try_into_vec::<f32>().expect("f32 tensor");
        let (lo, hi) = (self.config.sac.log_std_min, self.config.sac.log_std_max);
        (read(mean), log_std.map(|t| read(t.clamp(lo, hi))))
    }

    /// The weights an actor needs, as the message the learner publishes: the average of the
    /// actor's weights with `policy_average` > 0, the actor as trained otherwise.
    pub fn export_policy(&self, run_id: &str, policy_version: u64) -> PolicyWeights {
        match &self.averaged_actor {
            Some(average) => self.export(average, run_id, policy_version),
            None => self.export_online_policy(run_id, policy_version),
        }
    }

    /// The actor as trained, whether or not an average is kept.
    pub fn export_online_policy(&self, run_id: &str, policy_version: u64) -> PolicyWeights {
        self.export(&self.actor.valid(), run_id, policy_version)
    }

    /// Whether the published policy is an average of the actor's weights.
    pub fn policy_is_averaged(&self) -> bool {
        self.averaged_actor.is_some()
    }

    /// The online twin critics' weights, for evaluation that lets them choose among candidate
    /// actions (`lalb_eval::critics::Critics`).
    pub fn export_critics(&self) -> CriticWeights {
        let net = |c: &Critic| CriticNet {
            hidden: c.hidden.iter().map(dense).collect(),
            out: dense(&c.out),
        };
        let critics = self.critics.valid();
        CriticWeights {
            input: self.config.network_input,
            q1: net(&critics.q1),
            q2: net(&critics.q2),
        }
    }

    /// min(Q1, Q2) of the online critics for `n` observations and actions, computed by burn:
    /// the reference exported critics must agree with.
    pub fn critic_values(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        let c = &self.config;
        let n = obs.len() / c.obs_dim;
        let plain = self.device.clone().without_autodiff();
        let input = self.tensor(
            &c.network_input.encode_rows(obs, c.obs_dim),
            n,
            c.input_dim(),
            &plain,
        );
        let actions = self.tensor(actions, n, c.action_dim, &plain);
        let (q1, q2) = self
            .critics
            .valid()
            .forward(Tensor::cat(vec![input, actions], 1));
        q1.min_pair(q2)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor")
    }

    fn export(&self, actor: &Actor, run_id: &str, policy_version: u64) -> PolicyWeights {
        PolicyWeights {
            run_id: run_id.into(),
            // The learner service stamps its own start; a bare learner has one start.
            learner_incarnation: 0,
            policy_version,
            opt_steps: self.opt_steps,
            algorithm: self.config.algorithm,
            input: self.config.network_input,
            hidden: actor.hidden.iter().map(dense).collect(),
            mean: dense(&actor.mean),
            log_std: actor.log_std.as_ref().map(dense),
            log_std_min: self.config.sac.log_std_min,
            log_std_max: self.config.sac.log_std_max,
        }
    }
}

/// A burn layer's weights as the plain layer an exported network carries.
fn dense(layer: &burn::nn::Linear) -> Dense {
    let [inputs, outputs] = layer.weight.val().dims();
    Dense {
        inputs: inputs as u32,
        outputs: outputs as u32,
        weights: layer
            .weight
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 weights"),
        bias: layer
            .bias
            .as_ref()
            .map(|b| b.val().into_data().try_into_vec::<f32>().expect("f32 bias"))
            .unwrap_or_else(|| vec![0.0; outputs]),
    }
}

/// Regresses Q1 and Q2 on `target`, each with its own Adam, side by side (they are
/// independent networks with independent losses). Returns the stepped critics, the summed
/// loss and the mean Q1; a non-finite loss leaves that critic unstepped.
fn regress_critics(
    critics: TwinCritic,
    opts: &mut [ModuleOptimizer; 2],
    lr: f64,
    obs_action: Tensor<2>,
    target: Tensor<2>,
) -> (TwinCritic, f32, f32) {
    let [opt1, opt2] = opts;
    let regress = |critic: Critic, opt: &mut ModuleOptimizer, x: Tensor<2>, y: Tensor<2>| {
        let q = critic.forward(x);
        let mean_q = q.clone().mean().into_scalar::<f32>();
        let loss = (q - y).square().mean();
        let value = loss.clone().into_scalar::<f32>();
        if !value.is_finite() {
            return (critic, value, mean_q);
        }
        let grads = GradientsParams::from_grads(loss.backward(), &critic);
        (opt.step(lr, critic, grads), value, mean_q)
    };
    let (x1, y1) = (obs_action.clone(), target.clone());
    let TwinCritic { q1, q2 } = critics;
    let ((q1, loss1, mean_q), (q2, loss2, _)) = rayon::join(
        move || regress(q1, opt1, x1, y1),
        move || regress(q2, opt2, obs_action, target),
    );
    (TwinCritic { q1, q2 }, loss1 + loss2, mean_q)
}

/// The behaviour-cloning term of Nair et al. (2018): the squared distance of the policy's
/// deterministic action from a demonstrated one, summed over the minibatch's demonstration
/// transitions — with the Q filter `(q_demo, q_policy)`, only where the critics rate the
/// demonstrated action above the policy's — over the demonstration count.
fn behaviour_cloning(
    policy_action: Tensor<2>,
    demo_actions: Tensor<2>,
    demos: Tensor<2>,
    n_demos: f32,
    q_filter: Option<(Tensor<2>, Tensor<2>)>,
) -> Tensor<1> {
    let error = (policy_action - demo_actions).powi_scalar(2).sum_dim(1);
    let cloned = match q_filter {
        Some((q_demo, q_policy)) => demos * q_demo.detach().greater(q_policy.detach()).float(),
        None => demos,
    };
    (error * cloned).sum() / n_demos
}

struct Inputs {
    obs: Tensor<2>,
    actions: Tensor<2>,
    /// The demonstration flags on the training device and their count, when the behaviour
    /// cloning term applies to this minibatch.
    demos: Option<(Tensor<2>, f32)>,
    next_obs: Tensor<2>,
    rewards: Tensor<2>,
    masks: Tensor<2>,
    plain: Device,
}

/// `n` standard normal draws (Box–Muller, both outputs used).
pub fn standard_normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    let mut out = vec![0.0; n];
    fill_standard_normals(rng, &mut out);
    out
}

impl LearnerConfig {
    /// Values the networks read per observation.
    pub fn input_dim(&self) -> usize {
        self.network_input.dim(self.obs_dim)
    }

    pub(crate) fn actor_config(&self) -> ActorConfig {
        ActorConfig::new(
            self.input_dim(),
            self.action_dim,
            self.hidden.clone(),
            self.algorithm == Algorithm::Sac,
        )
    }

    pub(crate) fn critic_config(&self) -> CriticConfig {
        CriticConfig::new(self.input_dim(), self.action_dim, self.hidden.clone())
    }
}
