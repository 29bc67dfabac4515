//! Adam as the paper uses it (Table 2: β₁ 0.9, β₂ 0.999, PyTorch's ε 1e-8), one pass over each
//! parameter.
//!
//! burn's Adam computes a step as thirteen tensor operations, each a pass over the parameter
//! with a fresh or rewritten buffer. This one reads the parameter, its gradient and both
//! moments once and writes them once. It computes every value with the same `f32` operations
//! in the same order as burn's (`Adam::step` in burn-optim 0.22), so a seed's run is
//! bit-identical with either, and its state is burn's `AdamState`: checkpoints keep their
//! format.

use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::prelude::*;

use crate::nets::values;

#[derive(Clone, Debug)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
}

impl FusedAdam {
    /// The paper's Adam, over every parameter of a module.
    pub fn paper() -> ModuleOptimizer {
        ModuleOptimizer::from(Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        })
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let (shape, device) = (tensor.shape(), tensor.device());
        let mut param = values(tensor);
        let grad = values(grad);
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let (mut m, mut v, time) = match state {
            Some(s) => {
                let s = s.momentum;
                (values(s.moment_1), values(s.moment_2), s.time + 1)
            }
            None => (vec![0.0; grad.len()], vec![0.0; grad.len()], 1),
        };
        let bias_correction2_sqrt = (1.0 - b2.powi(time as i32)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - b1.powi(time as i32));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        let first = time == 1;
        for (((p, &g), m), v) in param.iter_mut().zip(&grad).zip(&mut m).zip(&mut v) {
            // The first step's moments are the scaled gradient alone, as burn's.
            if first {
                *m = g * f1;
                *v = (g * g) * f2;
            } else {
                *m = *m * b1 + g * f1;
                *v = *v * b2 + (g * g) * f2;
            }
            let update = (*m * combined) / (v.sqrt() + eps);
            *p -= update * lr;
        }
        let tensor = |values: Vec<f32>| {
            Tensor::<D>::from_data(TensorData::new(values, shape.clone()), &device)
        };
        let momentum = AdaptiveMomentumState::new(time, tensor(m), tensor(v));
        (tensor(param), Some(AdamState { momentum }))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        let m = &mut state.momentum;
        m.moment_1 = m.moment_1.clone().to_device(device);
        m.moment_2 = m.moment_2.clone().to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{AdamConfig, GradientsParams};
    use rand::SeedableRng;

    use crate::nets::{Critic, CriticConfig, initialise, parameter_bits};

    /// Ten steps of a critic's regression, once with burn's Adam and once with this one, from
    /// the same weights and minibatches, then an eleventh with burn's Adam restored from this
    /// one's record: every parameter bit for bit the same after each.
    #[test]
    fn steps_are_bit_identical_to_burns_adam() {
        let device = crate::learner::training_device(crate::Backend::Flex).unwrap();
        let config = CriticConfig {
            obs_dim: 7,
            action_dim: 3,
            hidden: vec![16, 16],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let start = initialise(config.init(&device), &mut rng);
        let (mut burns, mut fused) = (start.clone(), start);
        let mut burn_opt = AdamConfig::new().with_epsilon(1e-8).init();
        let mut fused_opt = FusedAdam::paper();
        let minibatch = |rng: &mut rand_chacha::ChaCha8Rng| {
            let x = crate::learner::standard_normals(rng, 32 * 10);
            let y = crate::learner::standard_normals(rng, 32);
            (
                Tensor::<2>::from_data(TensorData::new(x, [32, 10]), &device),
                Tensor::<2>::from_data(TensorData::new(y, [32, 1]), &device),
            )
        };
        let stepped =
            |critic: Critic, opt: &mut ModuleOptimizer, (x, y): (Tensor<2>, Tensor<2>), lr: f64| {
                let loss = (critic.forward(x) - y).square().mean();
                let grads = GradientsParams::from_grads(loss.backward(), &critic);
                opt.step(lr, critic, grads)
            };
        for step in 1..=11 {
            if step == 11 {
                burn_opt = AdamConfig::new()
                    .with_epsilon(1e-8)
                    .init()
                    .load_record(fused_opt.to_record());
            }
            let batch = minibatch(&mut rng);
            let lr = 3e-4 * step as f64;
            burns = stepped(burns, &mut burn_opt, batch.clone(), lr);
            fused = stepped(fused, &mut fused_opt, batch, lr);
            assert_eq!(
                parameter_bits(&burns),
                parameter_bits(&fused),
                "after step {step}"
            );
        }
    }
}
