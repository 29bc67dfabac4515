//! The networks: a tanh-squashed Gaussian actor (a deterministic tanh actor for TD3) and twin
//! critics, as burn modules.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, softplus};
use burn::tensor::container::TensorContainer;
use rand::Rng;

/// The actor network.
#[derive(Config, Debug)]
pub struct ActorConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    /// A log-std head (SAC's Gaussian policy); without it the actor is deterministic (TD3).
    pub stochastic: bool,
}

/// # Shapes
/// - input: `[batch, obs_dim]`
/// - `forward`: mean `[batch, action_dim]` and, if stochastic, log-std `[batch, action_dim]`
///   before clamping
#[derive(Module, Debug)]
pub struct Actor {
    pub hidden: Vec<Linear>,
    pub mean: Linear,
    pub log_std: Option<Linear>,
}

impl ActorConfig {
    pub fn init(&self, device: &Device) -> Actor {
        let mut hidden = Vec::new();
        let mut width = self.obs_dim;
        for &w in &self.hidden {
            hidden.push(LinearConfig::new(width, w).init(device));
            width = w;
        }
        Actor {
            hidden,
            mean: LinearConfig::new(width, self.action_dim).init(device),
            log_std: self
                .stochastic
                .then(|| LinearConfig::new(width, self.action_dim).init(device)),
        }
    }
}

impl Actor {
    fn trunk(&self, obs: Tensor<2>) -> Tensor<2> {
        self.hidden
            .iter()
            .fold(obs, |x, layer| relu(layer.forward(x)))
    }

    /// The mean and (stochastic actor) the raw log-std.
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Option<Tensor<2>>) {
        let x = self.trunk(obs);
        let log_std = self.log_std.as_ref().map(|head| head.forward(x.clone()));
        (self.mean.forward(x), log_std)
    }
}

/// One critic: Q(obs, action).
#[derive(Config, Debug)]
pub struct CriticConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
}

/// # Shapes
/// - input: obs `[batch, obs_dim]`, action `[batch, action_dim]`
/// - output: `[batch, 1]`
#[derive(Module, Debug)]
pub struct Critic {
    pub hidden: Vec<Linear>,
    pub out: Linear,
}

impl CriticConfig {
    pub fn init(&self, device: &Device) -> Critic {
        let mut hidden = Vec::new();
        let mut width = self.obs_dim + self.action_dim;
        for &w in &self.hidden {
            hidden.push(LinearConfig::new(width, w).init(device));
            width = w;
        }
        Critic {
            hidden,
            out: LinearConfig::new(width, 1).init(device),
        }
    }
}

impl Critic {
    pub fn forward(&self, obs_action: Tensor<2>) -> Tensor<2> {
        let x = self
            .hidden
            .iter()
            .fold(obs_action, |x, layer| relu(layer.forward(x)));
        self.out.forward(x)
    }
}

/// The twin critics of SAC and TD3, one module so one optimiser and one backward pass cover both.
#[derive(Module, Debug)]
pub struct TwinCritic {
    pub q1: Critic,
    pub q2: Critic,
}

impl TwinCritic {
    pub fn init(config: &CriticConfig, device: &Device) -> Self {
        Self {
            q1: config.init(device),
            q2: config.init(device),
        }
    }

    /// Q1 and Q2 of `[obs, action]` (already concatenated), each on its own core.
    pub fn forward(&self, obs_action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = obs_action.clone();
        rayon::join(|| self.q1.forward(x), || self.q2.forward(obs_action))
    }
}

/// The learnable temperature of SAC, kept as log alpha.
#[derive(Module, Debug)]
pub struct Temperature {
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    pub fn new(alpha: f32, device: &Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(Tensor::<1>::from_floats([alpha.ln()], device)),
        }
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.val().exp().into_scalar::<f32>()
    }
}

/// Squashes a Gaussian sample: a = tanh(u), u = mean + std·ε, and
/// log π(a) = Σ log N(u; mean, std) − Σ log(1 − a²), with log(1 − tanh²(u)) written as
/// 2 (log 2 − u − softplus(−2u)) so it stays finite where tanh saturates.
///
/// # Shapes
/// - mean, log_std, noise: `[batch, action_dim]`
/// - output: action `[batch, action_dim]`, log π `[batch, 1]`
pub fn squashed_gaussian(
    mean: Tensor<2>,
    log_std: Tensor<2>,
    noise: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let u = mean + log_std.clone().exp() * noise.clone();
    let log_2pi = (2.0 * std::f32::consts::PI).ln();
    let gaussian = (noise.square() * -0.5 - log_std - 0.5 * log_2pi).sum_dim(1);
    let correction = (softplus(u.clone() * -2.0, 1.0) + u.clone() - std::f32::consts::LN_2) * -2.0;
    (u.tanh(), gaussian - correction.sum_dim(1))
}

/// Replaces every parameter with PyTorch's default initialisation, U(±1/√fan_in) for weights
/// and biases, drawn from `rng`: reproducible from the config's seed, independent of burn's
/// process-wide generator.
pub fn initialise<M: Module>(module: M, rng: &mut impl Rng) -> M {
    struct Init<'a, R> {
        rng: &'a mut R,
        fan_in: usize,
    }
    impl<R: Rng> ModuleMapper for Init<'_, R> {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let dims: [usize; D] = p.val().dims();
            // Weights are [fan_in, fan_out]; a bias [fan_out] takes the fan-in of its weight,
            // which a Linear visits first.
            if D == 2 {
                self.fan_in = dims[0];
            }
            let bound = 1.0 / (self.fan_in.max(1) as f32).sqrt();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = (0..n)
                .map(|_| self.rng.random_range(-bound..bound))
                .collect();
            p.map(|t| {
                let fresh = Tensor::<D>::from_data(TensorData::new(values, dims), &t.device());
                if t.is_require_grad() {
                    fresh.require_grad()
                } else {
                    fresh
                }
            })
        }
    }
    module.map(&mut Init { rng, fan_in: 1 })
}

/// θ' ← τθ + (1 − τ)θ' for every parameter of `target`, matched to `online` by id: one pass
/// over each parameter, with the `f32` operations and order of the tensor expression
/// `θ' · (1 − τ) + θ · τ`, so the result is bit for bit the same.
pub fn soft_update<M: Module>(target: M, online: &M, tau: f32) -> M {
    struct Collect(TensorContainer<ParamId>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.register(p.id, p.val().without_autodiff());
        }
    }
    struct Polyak {
        online: TensorContainer<ParamId>,
        tau: f32,
    }
    impl ModuleMapper for Polyak {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let online: Tensor<D> = self
                .online
                .remove(&p.id)
                .expect("target and online networks share parameter ids");
            let (tau, keep) = (self.tau, 1.0 - self.tau);
            p.map(|t| {
                let (shape, device, grad) = (t.shape(), t.device(), t.is_require_grad());
                let mut moved = values(t);
                for (t, o) in moved.iter_mut().zip(values(online)) {
                    *t = *t * keep + o * tau;
                }
                let moved = Tensor::<D>::from_data(TensorData::new(moved, shape), &device);
                if grad { moved.require_grad() } else { moved }
            })
        }
    }
    let mut c = Collect(TensorContainer::new());
    online.visit(&mut c);
    target.map(&mut Polyak { online: c.0, tau })
}

/// A float tensor's values, moved out without a copy where nothing else holds them.
pub(crate) fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32 parameters")
}

/// Every float parameter's values, in visiting order (for tests and comparisons).
pub fn parameters<M: Module>(module: &M) -> Vec<Vec<f32>> {
    struct Values(Vec<Vec<f32>>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push(values(p.val()));
        }
    }
    let mut v = Values(Vec::new());
    module.visit(&mut v);
    v.0
}

/// Every float parameter's values as bits, in visiting order: what bit-identity tests compare.
#[cfg(test)]
pub(crate) fn parameter_bits<M: Module>(module: &M) -> Vec<Vec<u32>> {
    parameters(module)
        .iter()
        .map(|p| p.iter().map(|v| v.to_bits()).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The one-pass soft update gives the bits of the tensor expression it replaces.
    #[test]
    fn soft_update_is_bit_identical_to_the_tensor_expression() {
        let device = crate::learner::training_device(crate::Backend::Flex).unwrap();
        let config = CriticConfig {
            obs_dim: 5,
            action_dim: 2,
            hidden: vec![8, 8],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let online = initialise(config.init(&device), &mut rng);
        // Other values under the online network's parameter ids, as a target network has.
        let target = initialise(online.valid(), &mut rng);
        let tau = 0.005f32;
        let expected: Vec<Vec<u32>> = parameters(&target)
            .iter()
            .zip(parameters(&online))
            .map(|(t, o)| {
                let t = Tensor::<1>::from_floats(t.as_slice(), &device);
                let o = Tensor::<1>::from_floats(o.as_slice(), &device);
                let moved = t * (1.0 - tau) + o * tau;
                values(moved).iter().map(|v| v.to_bits()).collect()
            })
            .collect();
        let moved = soft_update(target, &online.valid(), tau);
        assert_eq!(parameter_bits(&moved), expected);
        assert_ne!(parameters(&moved), parameters(&online.valid()));
    }
}
