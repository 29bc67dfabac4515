//! Small continuous-control tasks for the proof-of-learning tests, written here so that a
//! learner bug cannot hide behind the robot's difficulty.

#![allow(dead_code)]

use rand::Rng;

/// A task with observations of `OBS` floats and actions of `ACT` floats in [-1, 1].
pub trait Task {
    const OBS: usize;
    const ACT: usize;
    /// Env steps per episode.
    const STEPS: usize;
    fn reset(&mut self, rng: &mut impl Rng) -> Vec<f32>;
    /// (next observation, reward, terminal).
    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool);
}

/// The classic pendulum swing-up (Gym's Pendulum-v1): obs (cos θ, sin θ, θ'), torque
/// 2 · action, reward −(θ² + 0.1 θ'² + 0.001 u²), 200 steps, never terminal. A random policy
/// scores about −1,200 per episode; a good one −150 or better.
#[derive(Default)]
pub struct Pendulum {
    theta: f32,
    theta_dot: f32,
}

impl Pendulum {
    fn obs(&self) -> Vec<f32> {
        vec![self.theta.cos(), self.theta.sin(), self.theta_dot]
    }
}

fn angle_normalize(x: f32) -> f32 {
    use std::f32::consts::PI;
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Task for Pendulum {
    const OBS: usize = 3;
    const ACT: usize = 1;
    const STEPS: usize = 200;

    fn reset(&mut self, rng: &mut impl Rng) -> Vec<f32> {
        use std::f32::consts::PI;
        self.theta = rng.random_range(-PI..PI);
        self.theta_dot = rng.random_range(-1.0..1.0);
        self.obs()
    }

    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool) {
        let (g, m, l, dt) = (10.0f32, 1.0f32, 1.0f32, 0.05f32);
        let u = (action[0] * 2.0).clamp(-2.0, 2.0);
        let th = self.theta;
        let cost = angle_normalize(th).powi(2) + 0.1 * self.theta_dot.powi(2) + 0.001 * u * u;
        let new_dot = (self.theta_dot
            + (3.0 * g / (2.0 * l) * th.sin() + 3.0 / (m * l * l) * u) * dt)
            .clamp(-8.0, 8.0);
        self.theta = th + new_dot * dt;
        self.theta_dot = new_dot;
        (self.obs(), -cost, false)
    }
}

/// A point mass in the unit square that must reach a random goal: obs (x, y, gx − x, gy − y),
/// action a velocity of up to 0.1 per step on each axis, reward −distance per step, terminal
/// within 0.05 of the goal, 50 steps.
#[derive(Default)]
pub struct PointMass {
    pos: [f32; 2],
    goal: [f32; 2],
}

impl PointMass {
    fn obs(&self) -> Vec<f32> {
        vec![
            self.pos[0],
            self.pos[1],
            self.goal[0] - self.pos[0],
            self.goal[1] - self.pos[1],
        ]
    }

    pub fn distance(&self) -> f32 {
        ((self.goal[0] - self.pos[0]).powi(2) + (self.goal[1] - self.pos[1]).powi(2)).sqrt()
    }
}

impl Task for PointMass {
    const OBS: usize = 4;
    const ACT: usize = 2;
    const STEPS: usize = 50;

    fn reset(&mut self, rng: &mut impl Rng) -> Vec<f32> {
        self.pos = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        self.goal = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        self.obs()
    }

    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool) {
        for (p, a) in self.pos.iter_mut().zip(action) {
            *p = (*p + 0.1 * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        let d = self.distance();
        (self.obs(), -d, d < 0.05)
    }
}

use lalb_learner::{Learner, LearnerConfig};
use lalb_proto::{Algorithm, Batch};

/// A config for a small task: the paper's algorithm settings with the widths, rates and
/// batch the small tasks are usually trained with.
pub fn small_config<T: Task>(algorithm: Algorithm, seed: u64) -> LearnerConfig {
    LearnerConfig {
        algorithm,
        hidden: vec![64, 64],
        lr: 1e-3,
        batch_size: 128,
        network_input: lalb_proto::NetworkInput::Observation,
        obs_dim: T::OBS,
        action_dim: T::ACT,
        seed,
        tau: 0.01,
        sac: lalb_learner::SacConfig {
            alpha_lr: 1e-3,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The learner's action for `obs`: greedy, or exploring as its algorithm does.
pub fn act(learner: &Learner, obs: &[f32], explore: bool, rng: &mut impl Rng) -> Vec<f32> {
    let (mean, log_std) = learner.actor_output(obs);
    let normal = |rng: &mut dyn rand::RngCore| {
        let u1: f32 = 1.0 - rng.random::<f32>();
        let u2: f32 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    };
    mean.iter()
        .enumerate()
        .map(|(i, &m)| {
            if !explore {
                return m.tanh();
            }
            match learner.config().algorithm {
                Algorithm::Sac => {
                    let std = log_std.as_ref().expect("SAC has a log-std")[i].exp();
                    (m + std * normal(rng)).tanh()
                }
                Algorithm::Td3 => (m.tanh() + learner.config().td3.exploration_noise * normal(rng))
                    .clamp(-1.0, 1.0),
            }
        })
        .collect()
}

/// A uniform replay of plain transitions for the learning tests.
pub struct Replay {
    obs: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    rewards: Vec<f32>,
    next_obs: Vec<Vec<f32>>,
    masks: Vec<f32>,
}

impl Replay {
    pub fn new() -> Self {
        Self {
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_obs: Vec::new(),
            masks: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn push(&mut self, o: Vec<f32>, a: Vec<f32>, r: f32, o2: Vec<f32>, terminal: bool) {
        self.obs.push(o);
        self.actions.push(a);
        self.rewards.push(r);
        self.next_obs.push(o2);
        self.masks.push(if terminal { 0.0 } else { 1.0 });
    }

    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Batch {
        let mut b = Batch::default();
        for _ in 0..n {
            let i = rng.random_range(0..self.len());
            b.obs.extend(&self.obs[i]);
            b.actions.extend(&self.actions[i]);
            b.rewards.push(self.rewards[i]);
            b.next_obs.extend(&self.next_obs[i]);
            b.masks.push(self.masks[i]);
            b.demos.push(0.0);
        }
        b
    }
}

/// Algorithm 1 on a small task: random actions for `warmup` env steps, then one optimiser
/// step per env step. Returns the trained learner.
pub fn train<T: Task + Default>(config: LearnerConfig, env_steps: usize, warmup: usize) -> Learner {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed);
    let batch = config.batch_size;
    let mut learner = Learner::new(config).unwrap();
    let mut task = T::default();
    let mut replay = Replay::new();
    let mut obs = task.reset(&mut rng);
    let mut t = 0;
    for step in 0..env_steps {
        let action = if step < warmup {
            (0..T::ACT).map(|_| rng.random_range(-1.0..1.0)).collect()
        } else {
            act(&learner, &obs, true, &mut rng)
        };
        let (next, reward, terminal) = task.step(&action);
        replay.push(obs, action, reward, next.clone(), terminal);
        t += 1;
        obs = if terminal || t == T::STEPS {
            t = 0;
            task.reset(&mut rng)
        } else {
            next
        };
        if step >= warmup && replay.len() >= batch {
            learner.update(&replay.sample(batch, &mut rng)).unwrap();
        }
    }
    learner
}

/// Greedy evaluation: the mean return over `episodes` and the returns' final states through
/// `judge` (called on the task at the end of each episode).
pub fn evaluate<T: Task + Default>(
    learner: &Learner,
    episodes: usize,
    seed: u64,
    mut judge: impl FnMut(&T) -> bool,
) -> (f32, usize) {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut total = 0.0;
    let mut good = 0;
    for _ in 0..episodes {
        let mut task = T::default();
        let mut obs = task.reset(&mut rng);
        for _ in 0..T::STEPS {
            let a = act(learner, &obs, false, &mut rng);
            let (next, r, terminal) = task.step(&a);
            total += r;
            obs = next;
            if terminal {
                break;
            }
        }
        good += usize::from(judge(&task));
    }
    (total / episodes as f32, good)
}
