//! The critics' plain forward pass against the learner's: exported critics rate every action
//! as burn's critics do.

use lalb_eval::critics::Critics;
use lalb_learner::Learner;
use lalb_learner::synthetic::{batch, small_config as config};
use lalb_proto::{ACTION_DIM, Algorithm, OBS_DIM};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn exported_critics_rate_actions_as_the_learners_critics_do() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for algorithm in [Algorithm::Sac, Algorithm::Td3] {
        let mut learner = Learner::new(config(algorithm)).unwrap();
        for _ in 0..3 {
            learner.update(&batch(32, &mut rng)).unwrap();
        }
        let mut critics = Critics::new(learner.export_critics()).unwrap();
        let obs: Vec<f32> = (0..8 * OBS_DIM)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let actions: Vec<f32> = (0..8 * ACTION_DIM)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let reference = learner.critic_values(&obs, &actions);
        assert_eq!(reference.len(), 8);
        for i in 0..8 {
            let o: [f32; OBS_DIM] = obs[i * OBS_DIM..(i + 1) * OBS_DIM].try_into().unwrap();
            let a: [f32; ACTION_DIM] = actions[i * ACTION_DIM..(i + 1) * ACTION_DIM]
                .try_into()
                .unwrap();
            let v = critics.value(&o, &a);
            let d = (v - reference[i]).abs();
            assert!(
                d <= 1e-4 * reference[i].abs().max(1.0),
                "{algorithm:?} row {i}: {v} against {}",
                reference[i]
            );
        }
    }
}
