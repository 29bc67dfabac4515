//! Proof of learning: SAC and TD3, with a fixed seed, solve small continuous-control tasks
//! written in `common/`. Each test is a real training run of a few thousand env steps.

mod common;

use common::{Pendulum, PointMass, evaluate, small_config, train};
use lalb_proto::Algorithm;

/// Pendulum swing-up: mean return better than −300 over 10 greedy episodes (a random policy
/// scores about −1,200; reference SAC implementations get there in 10–20k env steps).
fn pendulum(algorithm: Algorithm) {
    let config = small_config::<Pendulum>(algorithm, 1);
    // The bar is not met by the untrained network.
    let untrained = lalb_learner::Learner::new(config.clone()).unwrap();
    let (before, _) = evaluate::<Pendulum>(&untrained, 10, 77, |_| true);
    assert!(
        before < -600.0,
        "untrained {algorithm:?} already scores {before:.0}"
    );
    let learner = train::<Pendulum>(config, 12_000, 1_000);
    let (mean_return, _) = evaluate::<Pendulum>(&learner, 10, 77, |_| true);
    eprintln!(
        "{algorithm:?} pendulum: mean return {before:.0} untrained, {mean_return:.0} after 12,000 env steps"
    );
    assert!(
        mean_return > -300.0,
        "{algorithm:?}: mean return {mean_return:.0} over 10 episodes"
    );
}

/// Point mass to a random goal: at least 18 of 20 greedy episodes end within 0.1 of the goal.
fn point_mass(algorithm: Algorithm) {
    let config = small_config::<PointMass>(algorithm, 2);
    let untrained = lalb_learner::Learner::new(config.clone()).unwrap();
    let (_, before) = evaluate::<PointMass>(&untrained, 20, 78, |t| t.distance() < 0.1);
    assert!(
        before < 10,
        "untrained {algorithm:?} already reaches {before} of 20"
    );
    let learner = train::<PointMass>(config, 6_000, 500);
    let (_, reached) = evaluate::<PointMass>(&learner, 20, 78, |t| t.distance() < 0.1);
    eprintln!(
        "{algorithm:?} point mass: {before} of 20 reached untrained, {reached} after 6,000 env steps"
    );
    assert!(
        reached >= 18,
        "{algorithm:?}: {reached} of 20 goals reached"
    );
}

#[test]
fn sac_swings_up_the_pendulum() {
    pendulum(Algorithm::Sac);
}

#[test]
fn td3_swings_up_the_pendulum() {
    pendulum(Algorithm::Td3);
}

#[test]
fn sac_steers_the_point_mass_to_its_goal() {
    point_mass(Algorithm::Sac);
}

#[test]
fn td3_steers_the_point_mass_to_its_goal() {
    point_mass(Algorithm::Td3);
}
