//! Behaviour of the simulator a user would notice: the robot stands, rolls, stays physical under
//! random commands, pays the paper's rewards, and repeats itself exactly for a seed.

use lalb_actor::controller::{Controller, ControllerKind, Gait};
use lalb_actor::sim::{EnvLayout, Sim, SimConfig, SimError};
use lalb_proto::layout::body_position;
use lalb_proto::{Goal, LEGS};

fn sim(env: &str) -> Sim {
    Sim::new(SimConfig::default(), EnvLayout::load(env).unwrap()).unwrap()
}

/// An open arena, x from `-x_min_abs` to 10 m and y from -10 to 10 m, with every obstacle far
/// from the centre (block 1, 0.4 m square, at (8, -8)), and the robot starting at `start`.
fn open_layout(start: [f32; 2], x_min_abs: f32) -> EnvLayout {
    let stones: String = (0..5)
        .map(|i| {
            format!(
                "[[stones]]\ncentre = [{}, 8.0]\nsemi_axes = [0.15, 0.15, 0.15]\nshape_seed = {i}\n",
                5.0 + i as f32 * 0.8
            )
        })
        .collect();
    let text = format!(
        "name = \"open\"\ntarget = [-4.0, -4.0]\n[arena]\nx = [-{x_min_abs}, 10.0]\ny = [-10.0, 10.0]\n\
         [start]\nxy = [{}, {}]\n{stones}\
         [[blocks]]\ncentre = [8.0, 5.0]\nsize = [0.4, 2.9, 0.6]\n\
         [[blocks]]\ncentre = [8.0, -8.0]\nsize = [0.4, 0.4, 0.6]\n",
        start[0], start[1]
    );
    EnvLayout::parse(&text, "open", None).unwrap()
}

#[test]
fn the_robot_rests_stably_on_three_legs() {
    let mut sim = sim("train");
    sim.reset(sim.layout().target, 0).unwrap();
    let mut heights = Vec::new();
    // 10 simulated seconds of the all-zero action (every joint held at mid-travel).
    let steps = (10.0 / sim.config().env_step_s()).round() as usize;
    for _ in 0..steps {
        let s = sim.step(&[0.0; LEGS]).unwrap();
        heights.push(sim.body_position()[2]);
        assert!(s.info.finite);
    }
    // After the first second (the drop onto the legs), the body height is steady within 1 cm.
    let settled = &heights[steps / 10..];
    let lo = settled.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = settled.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    assert!(hi - lo < 0.01, "body height varied from {lo} to {hi} m");
    assert!(
        lo > sim.config().robot.body_radius_m,
        "the body rests on its legs, not on the ground: {lo}"
    );
    let s = sim.step(&[0.0; LEGS]).unwrap();
    assert_eq!(s.flags.legs_on_ground, 3);
    assert_eq!(s.terms.r2, 0.0);
}

#[test]
fn the_gait_rolls_toward_any_heading() {
    let layout = open_layout([0.0, 0.0], 10.0);
    let mut sim = Sim::new(SimConfig::default(), layout).unwrap();
    let gait = Gait::default();
    for (k, heading) in [
        [1.0, 0.0],
        [0.0, 1.0],
        [-1.0, 0.0],
        [0.0, -1.0],
        [0.6, -0.8],
    ]
    .into_iter()
    .enumerate()
    {
        for seed in [1, 2] {
            sim.reset([-4.0, -4.0], seed * 10 + k as u64).unwrap();
            let start = sim.body_position();
            let along = |sim: &Sim| {
                let p = sim.body_position();
                (p[0] - start[0]) * heading[0] + (p[1] - start[1]) * heading[1]
            };
            let mut steps = 0;
            while steps < 200 && along(&sim) < 1.0 {
                let s = sim.step(&gait.act_towards(&sim, heading)).unwrap();
                assert!(
                    !s.terminal,
                    "heading {heading:?}: ended early at {:?}",
                    sim.body_position()
                );
                steps += 1;
            }
            let moved = along(&sim);
            assert!(
                moved >= 1.0,
                "heading {heading:?}, seed {seed}: moved only {moved:.2} m along it in 200 env steps"
            );
        }
    }
}

#[test]
fn random_commands_stay_physical_in_every_environment() {
    for env in ["train", "planks"] {
        let mut sim = sim(env);
        let mut controller = Controller::new(ControllerKind::Random, 11);
        let (mut steps, mut episode) = (0, 0);
        let (mut worst_overrun, mut lowest) = (0.0f32, f32::INFINITY);
        // 60,000 physics steps, whatever the control interval.
        while steps < 60_000 / sim.config().physics.substeps {
            sim.reset(sim.layout().target, episode).unwrap();
            episode += 1;
            loop {
                let a = controller.act(&sim);
                let s = sim.step(&a).unwrap();
                steps += 1;
                assert!(s.info.finite, "{env}: non-finite state at env step {steps}");
                worst_overrun = worst_overrun.max(s.info.max_joint_overrun_m);
                lowest = lowest.min(s.info.body_clearance_m);
                if s.terminal || s.truncated {
                    break;
                }
            }
        }
        assert!(
            worst_overrun <= 0.005,
            "{env}: a joint went {worst_overrun} m beyond its travel"
        );
        // Contacts may interpenetrate by rapier's slop (5 mm), never more.
        assert!(
            lowest >= -0.005,
            "{env}: the body sank {lowest} m into the ground"
        );
    }
}

/// Steps with the gait toward `goal` until `stop` says so; returns the last step.
fn gait_until(
    sim: &mut Sim,
    goal: Goal,
    limit: usize,
    mut stop: impl FnMut(&lalb_actor::sim::StepResult) -> bool,
) -> lalb_actor::sim::StepResult {
    let gait = Gait::default();
    for _ in 0..limit {
        let a = gait.act(sim, goal);
        let s = sim.step(&a).unwrap();
        if stop(&s) || s.terminal || s.truncated {
            return s;
        }
    }
    panic!(
        "no step met the condition in {limit} env steps; robot at {:?}",
        sim.body_position()
    );
}

#[test]
fn leaving_the_arena_costs_r1_and_ends_the_episode() {
    // The arena's x edge is 0.45 m left of the start: roll out over it.
    let layout = open_layout([-5.55, 0.0], 6.0);
    let mut sim = Sim::new(SimConfig::default(), layout).unwrap();
    sim.reset([-8.0, 0.0], 3).unwrap();
    let s = gait_until(&mut sim, [-8.0, 0.0], 300, |s| s.flags.out_of_bounds);
    assert!(s.flags.out_of_bounds && s.terminal && !s.reached);
    assert_eq!(s.terms.r1, -500.0);
    assert!(
        sim.tip_positions().iter().any(|t| t[0] < -6.0),
        "a foot tip is past x = -6"
    );
    assert!(matches!(
        sim.step(&[0.0; LEGS]),
        Err(SimError::EpisodeOver("out of bounds"))
    ));
}

#[test]
fn reaching_the_goal_while_leaving_the_arena_is_out_of_bounds_everywhere() {
    use lalb_actor::episode::{EpisodeMeta, EpisodeRecorder};
    use lalb_proto::Outcome;
    // The start 0.1 m from the arena's x edge (closer than a layout file may put it), so a
    // foot tip is past it at the first env step, and the goal at the start, so the body is
    // within the success radius then too.
    let mut layout = open_layout([-5.5, 0.0], 6.0);
    layout.start.xy = [-5.9, 0.0];
    let start = layout.start.xy;
    let mut sim = Sim::new(SimConfig::default(), layout.clone()).unwrap();
    let obs = sim.reset(start, 3).unwrap();
    let meta = EpisodeMeta {
        run_id: "edge".into(),
        actor_id: 0,
        incarnation: 1,
        episode_id: 0,
        policy_version: 0,
        demonstration: false,
        env_id: layout.name.clone(),
        env_digest: layout.digest(),
        sim_digest: sim.config().digest(),
    };
    let mut recorder = EpisodeRecorder::new(meta, start, &obs);
    let action = [0.0; LEGS];
    let s = sim.step(&action).unwrap();
    // Both happened: R1 and R5 are paid, as the paper sums the terms.
    assert!(s.flags.out_of_bounds, "no foot tip out at the first step");
    assert_eq!((s.terms.r1, s.terms.r5), (-500.0, 500.0));
    // Leaving the arena wins: not reached, a terminal, and the episode is out of bounds.
    assert!(s.terminal && !s.reached && !s.truncated);
    assert!(matches!(
        sim.step(&action),
        Err(SimError::EpisodeOver("out of bounds"))
    ));
    assert!(recorder.record(&action, &s));
    let episode = recorder.finish();
    assert_eq!(episode.outcome, Outcome::OutOfBounds);
    // The replay server's validator takes it (it refused a Reached one before).
    episode.validate().unwrap();
    // Evaluation counts the same step alike.
    let mut policy = lalb_proto::Policy::new(still_weights()).unwrap();
    let e = lalb_actor::evaluate::run_greedy(&mut sim, &mut policy, start, 3, None).unwrap();
    assert_eq!((e.outcome, e.steps), (Outcome::OutOfBounds, 1));
}

/// TD3 weights whose greedy action is all zeros, whatever the observation.
fn still_weights() -> lalb_proto::PolicyWeights {
    use lalb_proto::{ACTION_DIM, Algorithm, Dense, NetworkInput, OBS_DIM};
    let zeros = |inputs: usize, outputs: usize| Dense {
        inputs: inputs as u32,
        outputs: outputs as u32,
        weights: vec![0.0; inputs * outputs],
        bias: vec![0.0; outputs],
    };
    lalb_proto::PolicyWeights {
        run_id: "edge".into(),
        learner_incarnation: 1,
        policy_version: 1,
        opt_steps: 1,
        algorithm: Algorithm::Td3,
        input: NetworkInput::Observation,
        hidden: vec![zeros(OBS_DIM, 8)],
        mean: zeros(8, ACTION_DIM),
        log_std: None,
        log_std_min: -20.0,
        log_std_max: 2.0,
    }
}

#[test]
fn touching_a_block_costs_r6() {
    // Block 1 of the open layout stands at (8, -8), its face at x = 7.8; start 0.6 m in front.
    let layout = open_layout([7.2, -8.0], 10.0);
    let mut sim = Sim::new(SimConfig::default(), layout).unwrap();
    sim.reset([8.5, -8.0], 1).unwrap();
    let mut clear_steps = 0;
    let s = gait_until(&mut sim, [8.5, -8.0], 300, |s| {
        if !s.flags.collision {
            assert_eq!(s.terms.r6, 0.0);
            clear_steps += 1;
        }
        s.flags.collision
    });
    assert!(clear_steps > 0, "the robot started clear of the block");
    assert_eq!(s.terms.r6, -50.0);
}

#[test]
fn every_reward_term_matches_its_definition_along_an_episode() {
    // Roll past stone 0 and block 0 of the training layout toward the target, checking R2..R5
    // against values computed by hand from the observations.
    let mut sim = sim("train");
    let p = sim.config().reward;
    let centroids = sim.layout().obstacle_centroids();
    let goal = [-1.6, 1.0];
    let mut obs = sim.reset(goal, 5).unwrap();
    let gait = Gait::default();
    let (mut reached, mut wrong_leg_count) = (false, 0);
    for _ in 0..500 {
        let before = body_position(&obs);
        let s = sim.step(&gait.act(&sim, goal)).unwrap();
        let after = body_position(&s.obs);
        let d = |q: [f32; 3]| ((goal[0] - q[0]).powi(2) + (goal[1] - q[1]).powi(2)).sqrt();
        assert!(
            (s.terms.r4 - 500.0 * (d(before) - d(after))).abs() < 1e-3,
            "R4 {:?}",
            s.terms
        );
        let u = |q: [f32; 3]| -> f32 {
            centroids
                .iter()
                .map(|c| {
                    ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2))
                        .sqrt()
                        .min(1.0)
                })
                .sum::<f32>()
                * -100.0
        };
        assert!(
            (s.terms.r3 - (u(before) - u(after))).abs() < 1e-3,
            "R3 {:?}",
            s.terms
        );
        let legs_ok = matches!(s.flags.legs_on_ground, 2 | 3);
        assert_eq!(s.terms.r2, if legs_ok { 0.0 } else { -20.0 });
        wrong_leg_count += usize::from(!legs_ok);
        assert_eq!(
            s.terms.r5,
            if d(after) <= p.success_radius_m {
                500.0
            } else {
                0.0
            }
        );
        let t = s.terms;
        assert!((s.reward - (t.r1 + t.r2 + t.r3 + t.r4 + t.r5 + t.r6)).abs() < 1e-3);
        obs = s.obs;
        if s.terminal {
            reached = s.reached;
            break;
        }
    }
    assert!(
        reached,
        "the gait reaches a target 1.9 m away; ended at {:?}",
        body_position(&obs)
    );
    assert!(
        wrong_leg_count > 0,
        "rolling passes through steps with other than 2 or 3 legs down"
    );
}

#[test]
fn reaching_the_goal_pays_r5_and_is_terminal() {
    let mut sim = sim("train");
    let goal = [0.6, -0.6];
    sim.reset(goal, 2).unwrap();
    let s = gait_until(&mut sim, goal, 300, |s| s.reached);
    assert!(s.reached && s.terminal && !s.truncated);
    assert_eq!(s.terms.r5, 500.0);
    assert!(matches!(
        sim.step(&[0.0; LEGS]),
        Err(SimError::EpisodeOver("goal reached"))
    ));
}

#[test]
fn the_step_limit_truncates_without_a_terminal() {
    let cfg = SimConfig {
        max_env_steps: 5,
        ..SimConfig::default()
    };
    let mut sim = Sim::new(cfg, EnvLayout::load("train").unwrap()).unwrap();
    sim.reset([-1.02, 3.5], 0).unwrap();
    for i in 0..5 {
        let s = sim.step(&[0.0; LEGS]).unwrap();
        assert_eq!(s.truncated, i == 4);
        assert!(!s.terminal);
    }
}

#[test]
fn the_same_seed_gives_a_bit_identical_trajectory() {
    let run = |sim: &mut Sim| -> Vec<u32> {
        let mut c = Controller::new(ControllerKind::Random, 99);
        let mut bits = sim
            .reset([-1.02, 3.5], 1234)
            .unwrap()
            .map(f32::to_bits)
            .to_vec();
        for _ in 0..300 {
            let s = sim.step(&c.act(sim)).unwrap();
            bits.extend(s.obs.map(f32::to_bits));
            bits.push(s.reward.to_bits());
            if s.terminal {
                break;
            }
        }
        bits
    };
    let mut a = sim("train");
    let mut b = sim("train");
    let first = run(&mut a);
    assert_eq!(first, run(&mut b), "two simulators, one seed");
    // An episode does not depend on the episodes before it.
    run(&mut b);
    assert_eq!(
        first,
        run(&mut b),
        "the same simulator after other episodes"
    );
    let mut c = Controller::new(ControllerKind::Random, 99);
    a.reset([-1.02, 3.5], 1235).unwrap();
    let other = a.step(&c.act(&a)).unwrap();
    assert_ne!(
        other.obs.map(f32::to_bits).to_vec(),
        first[49..98].to_vec(),
        "another seed, another start"
    );
}

#[test]
fn bad_actions_and_goals_are_refused_by_name() {
    let mut sim = sim("train");
    assert!(matches!(sim.step(&[0.0; LEGS]), Err(SimError::NotReset)));
    sim.reset([-1.02, 3.5], 0).unwrap();
    let e = sim.step(&[0.0; 11]).unwrap_err();
    assert_eq!(e.to_string(), "action has 11 values, expected 12");
    let mut a = [0.0; LEGS];
    a[4] = f32::NAN;
    assert_eq!(
        sim.step(&a).unwrap_err().to_string(),
        "action[4] = NaN: must be a finite number in [-1, 1]"
    );
    a[4] = 1.5;
    assert!(
        sim.step(&a)
            .unwrap_err()
            .to_string()
            .starts_with("action[4] = 1.5")
    );
    let e = sim.reset([f32::INFINITY, 0.0], 0).unwrap_err();
    assert!(e.to_string().contains("inf"), "{e}");
    // Refused calls change nothing: the episode goes on.
    assert!(sim.step(&[0.0; LEGS]).is_ok());
}

#[test]
fn a_bad_config_is_refused_with_the_field() {
    let mut cfg = SimConfig::default();
    cfg.robot.travel_m = -0.1;
    let e = Sim::new(cfg, EnvLayout::load("train").unwrap())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("robot.travel_m = -0.1"), "{e}");
    let mut cfg = SimConfig::default();
    cfg.physics.substeps = 0;
    let e = Sim::new(cfg, EnvLayout::load("train").unwrap())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("physics.substeps"), "{e}");
}

#[test]
fn the_gait_reaches_the_training_target_around_the_block() {
    // The proof that the paper's task is physically possible: from the start, around block 0,
    // to (-1.02, 3.5), for several start headings.
    for env in ["train"] {
        let mut sim = sim(env);
        for seed in 0..4 {
            let goal = sim.layout().target;
            sim.reset(goal, seed).unwrap();
            let s = gait_until(&mut sim, goal, 500, |s| s.reached);
            assert!(
                s.reached,
                "{env}, seed {seed}: ended at {:?}",
                sim.body_position()
            );
        }
    }
}

/// Behind block 0, where the potential field stalls against the 2.9 m wall (its pull and push
/// cancel), the planned route goes round: the demonstrator reaches targets the gait cannot.
#[test]
fn the_planned_gait_reaches_targets_behind_block_0_the_gait_cannot() {
    use lalb_actor::controller::PlannedGait;
    let mut sim = sim("train");
    for goal in [[0.84, 4.22], [0.3, 2.4], [0.5, 3.0]] {
        sim.reset(goal, 0).unwrap();
        let field = gait_until(&mut sim, goal, 500, |s| s.reached);
        assert!(
            !field.reached,
            "the gait reached {goal:?}: pick a harder target"
        );
        sim.reset(goal, 0).unwrap();
        let mut planned = PlannedGait::default();
        let reached = (0..500).any(|_| {
            let s = sim.step(&planned.act(&sim, goal)).unwrap();
            assert!(!s.flags.out_of_bounds, "{goal:?}: rolled out of the arena");
            s.reached
        });
        assert!(
            reached,
            "{goal:?}: planned gait ended at {:?}",
            sim.body_position()
        );
    }
}

/// The network features (`lalb_proto::features`) rebuild each leg's world axis from the
/// observation's yaw, pitch and roll: they must agree with the simulator's own, in every
/// orientation a random roll passes through (which is what pins the Euler convention).
#[test]
fn the_features_leg_axes_are_the_simulators() {
    use lalb_proto::NetworkInput;
    let mut sim = sim("train");
    let mut controller = Controller::new(ControllerKind::Random, 5);
    sim.reset(sim.layout().target, 0).unwrap();
    let mut worst = 0.0f32;
    for _ in 0..200 {
        let a = controller.act(&sim);
        let s = sim.step(&a).unwrap();
        let f = NetworkInput::Features.encode_rows(sim.obs(), lalb_proto::OBS_DIM);
        let axes = sim.leg_axes_world();
        for leg in 0..LEGS {
            worst = worst.max((f[58 + leg] - axes[leg][2]).abs());
        }
        if s.terminal || s.truncated {
            sim.reset(sim.layout().target, 1).unwrap();
        }
    }
    assert!(worst < 1e-4, "a leg's vertical axis differs by {worst}");
}
