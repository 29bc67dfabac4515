//! The learner's contract: exported policies act as the learner's network does, checkpoints
//! resume exactly, bad minibatches and non-finite losses are refused.

use std::path::PathBuf;

use lalb_envelope::EnvelopeError;
use lalb_learner::checkpoint::{CheckpointError, checkpoint_opt_steps};
use lalb_learner::synthetic::{batch, small_config as config};
use lalb_learner::{Backend, Learner, LearnerConfig, UpdateError};
use lalb_proto::{ACTION_DIM, Algorithm, OBS_DIM, Policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("learner-tests")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every weight and bias of a policy, in layer order.
fn flat(w: &lalb_proto::PolicyWeights) -> Vec<f32> {
    w.hidden
        .iter()
        .chain(std::iter::once(&w.mean))
        .chain(w.log_std.iter())
        .flat_map(|l| l.weights.iter().chain(&l.bias).copied())
        .collect()
}

/// The largest difference of two policies' weights.
fn max_difference(a: &lalb_proto::PolicyWeights, b: &lalb_proto::PolicyWeights) -> f32 {
    flat(a)
        .iter()
        .zip(flat(b))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn an_exported_policy_acts_as_the_learners_network() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let mut learner = Learner::new(LearnerConfig {
            algorithm,
            ..Default::default()
        })
        .unwrap();
        for _ in 0..3 {
            learner.update(&batch(256, &mut rng)).unwrap();
        }
        let weights = learner.export_policy("run-1", 7);
        assert_eq!((weights.policy_version, weights.opt_steps), (7, 3));
        let decoded: lalb_proto::PolicyWeights =
            lalb_proto::decode(&lalb_proto::encode(&weights)).unwrap();
        let mut policy = Policy::new(decoded).unwrap();
        let obs: Vec<f32> = (0..16 * OBS_DIM)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let (mean, log_std) = learner.actor_output(&obs);
        for i in 0..16 {
            let o: [f32; OBS_DIM] = obs[i * OBS_DIM..(i + 1) * OBS_DIM].try_into().unwrap();
            let out = policy.forward(&o);
            for j in 0..ACTION_DIM {
                let d = (out.mean[j] - mean[i * ACTION_DIM + j]).abs();
                assert!(d <= 1e-5, "{algorithm:?} mean {i},{j} differs by {d}");
                if let Some(ls) = &log_std {
                    let d = (out.log_std[j] - ls[i * ACTION_DIM + j]).abs();
                    assert!(d <= 1e-5, "{algorithm:?} log-std {i},{j} differs by {d}");
                }
            }
        }
    }
}

#[test]
fn a_checkpoint_resumes_training_exactly() {
    let d = dir("resume");
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut learner = Learner::new(config(algorithm)).unwrap();
        for _ in 0..5 {
            learner.update(&batch(32, &mut rng)).unwrap();
        }
        let path = d.join(format!("{}.ckpt", algorithm.name()));
        let info = learner.save_checkpoint(&path).unwrap();
        assert_eq!(info.opt_steps, 5);
        assert_eq!(
            checkpoint_opt_steps(&path).unwrap(),
            5,
            "read from the header alone"
        );
        let mut resumed = Learner::load_checkpoint(&path).unwrap();
        assert_eq!(resumed.opt_steps(), 5);
        assert_eq!(resumed.config(), learner.config());
        // The next updates on the same minibatches give the same parameters.
        for _ in 0..3 {
            let b = batch(32, &mut rng);
            let a = learner.update(&b).unwrap();
            let r = resumed.update(&b).unwrap();
            assert_eq!(a, r);
        }
        let (a, b) = (learner.export_policy("r", 1), resumed.export_policy("r", 1));
        for (x, y) in flat(&a).iter().zip(flat(&b)) {
            assert!((x - y).abs() <= 1e-6, "{algorithm:?}: {x} vs {y}");
        }
        assert_eq!(learner.alpha(), resumed.alpha());
    }
}

#[test]
fn bad_checkpoints_are_refused_and_left_untouched() {
    let d = dir("bad");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut learner = Learner::new(config(Algorithm::Sac)).unwrap();
    learner.update(&batch(32, &mut rng)).unwrap();
    let good = d.join("good.ckpt");
    learner.save_checkpoint(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cases: [(&str, Vec<u8>); 3] = [
        ("truncated.ckpt", bytes[..bytes.len() / 2].to_vec()),
        (
            "foreign.ckpt",
            b"LALBRPLY not a checkpoint at all, a snapshot".to_vec(),
        ),
        ("flipped.ckpt", {
            let mut b = bytes.clone();
            let mid = b.len() / 2;
            b[mid] ^= 0x10;
            b
        }),
    ];
    for (name, content) in cases {
        let path = d.join(name);
        std::fs::write(&path, &content).unwrap();
        let err = Learner::load_checkpoint(&path).err().expect("refused");
        assert!(err.to_string().contains(name), "{err}");
        let header_err = checkpoint_opt_steps(&path).expect_err("refused");
        assert_eq!(header_err.to_string(), err.to_string());
        assert!(
            matches!(
                err,
                CheckpointError::File(
                    EnvelopeError::Truncated { .. }
                        | EnvelopeError::Foreign { .. }
                        | EnvelopeError::Checksum { .. }
                )
            ),
            "{name}: {err}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), content);
    }
    // A checkpoint written over an existing one replaces it whole.
    learner.update(&batch(32, &mut rng)).unwrap();
    learner.save_checkpoint(&good).unwrap();
    assert_eq!(Learner::load_checkpoint(&good).unwrap().opt_steps(), 2);
}

#[test]
fn bad_minibatches_are_refused_before_training() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut learner = Learner::new(config(Algorithm::Sac)).unwrap();
    let before = learner.export_policy("r", 1);
    let mut short = batch(32, &mut rng);
    short.next_obs.truncate(31 * OBS_DIM);
    assert!(matches!(learner.update(&short), Err(UpdateError::Batch(_))));
    let mut nan = batch(32, &mut rng);
    nan.rewards[3] = f32::NAN;
    let e = learner.update(&nan).unwrap_err();
    assert!(e.to_string().contains("rewards"), "{e}");
    assert!(matches!(
        learner.update(&batch(31, &mut rng)),
        Err(UpdateError::BatchSize {
            expected: 32,
            found: 31
        })
    ));
    assert_eq!(learner.opt_steps(), 0);
    assert_eq!(learner.export_policy("r", 1), before);
}

#[test]
fn an_infinite_loss_stops_training_with_a_clear_error() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut learner = Learner::new(config(Algorithm::Td3)).unwrap();
    let mut huge = batch(32, &mut rng);
    // Finite inputs whose squared TD error overflows f32.
    huge.rewards.iter_mut().for_each(|r| *r = 3e38);
    let e = learner.update(&huge).unwrap_err();
    assert!(
        matches!(
            e,
            UpdateError::NonFinite {
                what: "critic loss",
                opt_step: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("training stopped"), "{e}");
}

#[test]
fn the_same_seed_gives_the_same_training() {
    let run = |backend| {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut learner = Learner::new(LearnerConfig {
            backend,
            ..config(Algorithm::Sac)
        })
        .unwrap();
        let stats: Vec<_> = (0..4)
            .map(|_| learner.update(&batch(32, &mut rng)).unwrap())
            .collect();
        (stats, learner.export_policy("r", 1))
    };
    let (a, wa) = run(Backend::Flex);
    let (b, wb) = run(Backend::Flex);
    assert_eq!(a, b);
    assert_eq!(wa, wb);
    // burn-ndarray starts from the same weights and follows closely.
    let (c, _) = run(Backend::NdArray);
    for (x, y) in a.iter().zip(&c) {
        let rel = (x.critic_loss - y.critic_loss).abs() / x.critic_loss.abs().max(1.0);
        assert!(rel < 1e-3, "flex {x:?} vs ndarray {y:?}");
    }
}

#[test]
fn bad_configs_are_refused_by_field() {
    let e = Learner::new(LearnerConfig {
        gamma: 1.5,
        ..Default::default()
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("learner.gamma = 1.5"), "{e}");
    for (c, field) in [
        (
            LearnerConfig {
                policy_average: 1.0,
                ..Default::default()
            },
            "learner.policy_average = 1",
        ),
        (
            LearnerConfig {
                lr_end: 0.0,
                ..Default::default()
            },
            "learner.lr_end = 0",
        ),
    ] {
        let e = Learner::new(c).err().unwrap();
        assert!(e.to_string().contains(field), "{e}");
    }
    let e = toml::from_str::<LearnerConfig>("algorithm = \"ppo\"\n").unwrap_err();
    assert!(e.to_string().contains("ppo"), "{e}");
    let e = toml::from_str::<LearnerConfig>("hiden = [64]\n").unwrap_err();
    assert!(e.to_string().contains("hiden"), "{e}");
}

#[test]
fn the_documented_default_file_is_the_default() {
    let text = include_str!("../../configs/learner.toml");
    let c: LearnerConfig = toml::from_str(text).unwrap();
    assert_eq!(c, LearnerConfig::default());
    c.validate().unwrap();
}

/// Minibatches where half the transitions are demonstrations of one action that pays +1, the
/// rest random actions that pay −1.
fn demo_batch(n: usize, demo_action: f32, rng: &mut impl Rng) -> lalb_proto::Batch {
    let mut b = batch(n, rng);
    for i in 0..n {
        let demo = i % 2 == 0;
        b.demos[i] = if demo { 1.0 } else { 0.0 };
        b.rewards[i] = if demo { 1.0 } else { -1.0 };
        b.masks[i] = 0.0;
        if demo {
            b.actions[i * ACTION_DIM..(i + 1) * ACTION_DIM].fill(demo_action);
        }
    }
    b
}

#[test]
fn behaviour_cloning_pulls_the_policy_to_the_demonstrations() {
    let demo_action = 0.6;
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let distance = |bc_weight: f32, bc_q_filter: bool| {
            // The observation as it is: the random observations here are no robot's states,
            // and what is tested is the loss term, whatever the encoding.
            let mut learner = Learner::new(LearnerConfig {
                bc_weight,
                bc_q_filter,
                lr: 1e-3,
                network_input: lalb_proto::NetworkInput::Observation,
                ..config(algorithm)
            })
            .unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            for _ in 0..150 {
                learner
                    .update(&demo_batch(32, demo_action, &mut rng))
                    .unwrap();
            }
            let obs = lalb_learner::synthetic::observations(32, &mut rng);
            let (mean, _) = learner.actor_output(&obs);
            mean.iter()
                .map(|m| (m.tanh() - demo_action).abs())
                .sum::<f32>()
                / mean.len() as f32
        };
        let plain = distance(0.0, true);
        for filter in [true, false] {
            let cloned = distance(10.0, filter);
            assert!(
                cloned < 0.5 * plain && cloned < 0.15,
                "{algorithm:?}, Q filter {filter}: mean distance to the demonstrated action {cloned} with cloning, {plain} without"
            );
        }
    }
}

#[test]
fn the_learning_rate_falls_linearly_between_its_steps() {
    let c = LearnerConfig {
        lr: 1e-4,
        lr_decay_start_opt_step: 100,
        lr_decay_opt_steps: 50,
        lr_end: 2e-5,
        ..Default::default()
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    assert!(close(c.lr_at(0), 1e-4));
    assert!(close(c.lr_at(100), 1e-4));
    assert!(close(c.lr_at(125), 6e-5));
    assert!(close(c.lr_at(150), 2e-5));
    assert!(close(c.lr_at(10_000), 2e-5));
    let constant = LearnerConfig::default();
    assert!(close(constant.lr_at(1_000_000), constant.lr));
    // The cloning weight falls over the same steps with bc_weight_end, and stays without.
    let bc = LearnerConfig {
        bc_weight: 100.0,
        bc_weight_end: Some(10.0),
        ..c.clone()
    };
    let near = |a: f32, b: f32| (a - b).abs() < 1e-4;
    assert!(near(bc.bc_weight_at(100), 100.0));
    assert!(near(bc.bc_weight_at(125), 55.0));
    assert!(near(bc.bc_weight_at(150), 10.0));
    assert!(near(bc.bc_weight_at(10_000), 10.0));
    let kept = LearnerConfig {
        bc_weight: 100.0,
        ..c.clone()
    };
    assert!(near(kept.bc_weight_at(10_000), 100.0));
    for (bad, named) in [
        (
            LearnerConfig {
                bc_weight_end: Some(-1.0),
                ..c.clone()
            },
            "bc_weight_end = -1",
        ),
        (
            LearnerConfig {
                bc_weight_end: Some(1.0),
                ..LearnerConfig::default()
            },
            "needs lr_decay_opt_steps > 0",
        ),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(named), "{e}");
    }

    // After the decay to a rate of 1e-12 an optimiser step moves no weight visibly; at the
    // constant rate the same steps do.
    let moved = |lr_decay_opt_steps| {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut learner = Learner::new(LearnerConfig {
            lr_decay_opt_steps,
            lr_end: 1e-12,
            ..config(Algorithm::Sac)
        })
        .unwrap();
        learner.update(&batch(32, &mut rng)).unwrap();
        let before = learner.export_policy("r", 1);
        for _ in 0..3 {
            learner.update(&batch(32, &mut rng)).unwrap();
        }
        max_difference(&before, &learner.export_policy("r", 1))
    };
    let (decayed, constant) = (moved(1), moved(0));
    assert!(decayed < 1e-8, "moved {decayed} after the decay");
    assert!(
        constant > 1e-5,
        "moved only {constant} at the constant rate"
    );
}

#[test]
fn the_averaged_policy_is_the_mean_of_the_actors_first_steps_and_survives_a_checkpoint() {
    let d = dir("average");
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let mut learner = Learner::new(LearnerConfig {
            policy_average: 0.01,
            ..config(algorithm)
        })
        .unwrap();
        assert!(learner.policy_is_averaged());
        // Before 1/0.01 = 100 actor steps the average is the plain mean of the actor after
        // each of its steps.
        let mut sum: Vec<f32> = Vec::new();
        let mut actor_steps = 0;
        for _ in 0..6 {
            let stats = learner.update(&batch(32, &mut rng)).unwrap();
            if stats.actor_loss.is_some() {
                actor_steps += 1;
                let online = flat(&learner.export_online_policy("r", 1));
                if sum.is_empty() {
                    sum = vec![0.0; online.len()];
                }
                sum.iter_mut().zip(online).for_each(|(s, w)| *s += w);
            }
        }
        let average = learner.export_policy("r", 1);
        for (a, s) in flat(&average).iter().zip(&sum) {
            let mean = s / actor_steps as f32;
            assert!(
                (a - mean).abs() <= 1e-5,
                "{algorithm:?}: {a} vs mean {mean}"
            );
        }
        let online = learner.export_online_policy("r", 1);
        assert!(max_difference(&average, &online) > 1e-6, "{algorithm:?}");

        let path = d.join(format!("{}.ckpt", algorithm.name()));
        learner.save_checkpoint(&path).unwrap();
        let resumed = Learner::load_checkpoint(&path).unwrap();
        assert!(max_difference(&resumed.export_policy("r", 1), &average) <= 1e-6);
        assert!(max_difference(&resumed.export_online_policy("r", 1), &online) <= 1e-6);
    }
    // Without an average the published policy is the actor.
    let learner = Learner::new(config(Algorithm::Sac)).unwrap();
    assert!(!learner.policy_is_averaged());
    assert_eq!(
        learner.export_policy("r", 1),
        learner.export_online_policy("r", 1)
    );
}

/// A matrix product's output is not zeroed before the kernel writes it (vendor/burn-flex): every
/// element must still be the product, whatever the allocator's recycled memory held. Shapes
/// cover the kernel's paths: a row, a column, k = 1, k = 0, the update's own and one large
/// enough to run on several threads.
#[test]
fn matrix_products_overwrite_what_recycled_memory_held() {
    use burn::prelude::*;
    let device = lalb_learner::learner::training_device(Backend::Flex)
        .unwrap()
        .without_autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for [m, k, n] in [
        [1, 82, 256],
        [256, 256, 1],
        [7, 1, 5],
        [4, 0, 3],
        [256, 102, 256],
        [300, 300, 300],
    ] {
        let a = lalb_learner::standard_normals(&mut rng, m * k);
        let b = lalb_learner::standard_normals(&mut rng, k * n);
        let expected: Vec<f64> = (0..m * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                (0..k)
                    .map(|l| f64::from(a[i * k + l]) * f64::from(b[l * n + j]))
                    .sum()
            })
            .collect();
        for _ in 0..3 {
            // Freed NaNs of the output's size, for the allocator to hand out again.
            drop(std::hint::black_box(vec![f32::NAN; m * n]));
            let product =
                Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &device).matmul(
                    Tensor::<2>::from_data(TensorData::new(b.clone(), [k, n]), &device),
                );
            let got = product.into_data().try_into_vec::<f32>().unwrap();
            assert_eq!(got.len(), m * n);
            for (g, e) in got.iter().zip(&expected) {
                assert!(
                    (f64::from(*g) - e).abs() <= 1e-4 * (1.0 + e.abs()),
                    "[{m}, {k}] x [{k}, {n}]: {g} where the product is {e}"
                );
            }
        }
    }
}
