//! The three roles in one test process, each on its own Zenoh session, talking over loopback
//! TCP, with a rogue session beside them. Each test starts a run of its own ([`Roles::start`]),
//! trained until its actor runs a published policy, and checks one behaviour.

mod common;
use common::free_port;

use std::path::PathBuf;
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;
use tokio_util::sync::DropGuard;

use lalb_actor::controller::Demonstrator;
use lalb_actor::service::{self as actor, ActorMetrics, ActorServiceConfig};
use lalb_actor::sim::{EnvLayout, SimConfig};
use lalb_actor::training::TrainConfig;
use lalb_learner::LearnerConfig;
use lalb_learner::service::{self as learner, LearnerMetrics, LearnerServiceConfig};
use lalb_proto::{RewardParams, keys};
use lalb_replay::service::{
    self as replay, Delivery, ReplayMetrics, ReplayServiceConfig, RunEnv, Verdict,
};
use lalb_replay::{Pace, RateLimiterConfig, ReplayConfig};
use prometheus::Registry;
use tokio_util::sync::CancellationToken;

async fn session(listen: &[String], connect: &[String]) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("listen/endpoints", &serde_json::to_string(listen).unwrap())
        .unwrap();
    c.insert_json5(
        "connect/endpoints",
        &serde_json::to_string(connect).unwrap(),
    )
    .unwrap();
    zenoh::open(c).await.unwrap()
}

async fn until(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "not within {limit:?}: {what}");
        eprintln!("waiting: {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// An actor of `run` on the training layout, policy episodes toward the training target, no
/// demonstrations, episodes of `max_env_steps`, until stopped.
fn actor_config(run: &str, actor_id: u32, seed: u64, max_env_steps: u32) -> ActorServiceConfig {
    ActorServiceConfig {
        run_id: run.to_string(),
        actor_id,
        sim: SimConfig {
            max_env_steps,
            ..SimConfig::default()
        },
        layout: EnvLayout::load("train").unwrap(),
        seed,
        td3_noise_std: 0.1,
        train: planned_demonstrations(),
        first_episode_id: 0,
        max_episodes: None,
        latest_policy_timeout: Duration::from_secs(2),
        eval: Default::default(),
        policy_verifier: None,
    }
}

/// The default `[train]` settings, with the planned gait as the demonstrator wherever one drives.
fn planned_demonstrations() -> TrainConfig {
    TrainConfig {
        demonstrator: Demonstrator::Planned,
        ..TrainConfig::default()
    }
}

/// Delivers `payload` on `key` as an actor would: the replay server answers with an error
/// naming why it refused it.
async fn refused_delivery(session: &zenoh::Session, key: &str, payload: Vec<u8>) {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("an answer");
    let err = reply.result().expect_err("a refusal");
    let text = err.payload().try_to_string().unwrap().into_owned();
    assert!(text.starts_with(keys::REFUSED), "{text}");
}

/// Every episode delivered to the replay server, in order of arrival, with what it did with
/// it (the service's tap).
#[derive(Clone, Default)]
struct Deliveries(Arc<Mutex<Vec<Delivery>>>);

impl Deliveries {
    /// A tap for the replay server's config; what it tells is kept here.
    fn tap(&self) -> mpsc::Sender<Delivery> {
        let (tx, rx) = mpsc::channel();
        let log = self.0.clone();
        std::thread::spawn(move || {
            while let Ok(d) = rx.recv() {
                log.lock().unwrap().push(d);
            }
        });
        tx
    }
}

/// One actor's deliveries, read in order.
struct Watched {
    deliveries: Deliveries,
    actor: u32,
    read: usize,
}

/// The next episode the watched actor delivered, within 10 s.
async fn next_episode(w: &mut Watched, whose: &str) -> lalb_proto::Episode {
    next_delivery(w, whose).await.0
}

/// The next episode the watched actor delivered and what the replay server did with it.
async fn next_delivery(w: &mut Watched, whose: &str) -> (lalb_proto::Episode, Verdict) {
    let start = Instant::now();
    loop {
        let found = w
            .deliveries
            .0
            .lock()
            .unwrap()
            .iter()
            .filter(|d| d.episode.actor_id == w.actor)
            .nth(w.read)
            .map(|d| ((*d.episode).clone(), d.verdict));
        if let Some(e) = found {
            w.read += 1;
            return e;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no episode of {whose} within 10 s"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

const LIMIT: Duration = Duration::from_secs(60);

/// The replay server of `run` on the training layout under simulator settings `sim_digest`,
/// snapshotting to `snapshot`.
fn replay_service(
    run: &str,
    replay: ReplayConfig,
    reward: RewardParams,
    snapshot: &std::path::Path,
    sim_digest: &str,
    resume: bool,
) -> ReplayServiceConfig {
    ReplayServiceConfig {
        run: RunEnv {
            run_id: run.to_owned(),
            env_id: "train".into(),
            env_digest: EnvLayout::load("train").unwrap().digest(),
            sim_digest: sim_digest.to_owned(),
        },
        replay,
        reward,
        snapshot_path: Some(snapshot.to_owned()),
        snapshot_interval_s: 0.0,
        resume,
        tap: None,
    }
}

/// A run's three roles on their own sessions, training: the replay server (the hub of the
/// loopback sessions), the learner and one actor; a rogue session beside them.
struct Roles {
    run: String,
    dir: PathBuf,
    replay_session: zenoh::Session,
    rogue_session: zenoh::Session,
    rm: Arc<ReplayMetrics>,
    lm: Arc<LearnerMetrics>,
    am: Arc<ActorMetrics>,
    deliveries: Deliveries,
    sim_digest: String,
    replay_config: ReplayConfig,
    reward: RewardParams,
    snapshot: PathBuf,
    checkpoint: PathBuf,
    replay_tx: CancellationToken,
    learner_tx: CancellationToken,
    actor_tx: CancellationToken,
    replay_task: JoinHandle<Result<replay::ReplayReport, replay::ServiceError>>,
    learner_task: JoinHandle<Result<learner::LearnerReport, learner::ServiceError>>,
    actor_task: JoinHandle<Result<actor::ActorReport, actor::ServiceError>>,
    /// A failed assertion stops the roles too.
    _stop_on_drop: [DropGuard; 3],
}

impl Roles {
    /// Starts run `name`'s roles and waits until episodes are stored, the learner has taken
    /// optimiser steps and the actor runs a published policy.
    async fn start(name: &str) -> Roles {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_test_writer()
            .try_init();
        let run = format!("inproc-{}-{name}", std::process::id());
        let dir = std::env::temp_dir().join(format!("lalb-service-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let hub = format!("tcp/127.0.0.1:{}", free_port());
        let local = vec!["tcp/127.0.0.1:0".to_string()];
        let replay_session = session(std::slice::from_ref(&hub), &[]).await;
        let learner_session = session(&local, std::slice::from_ref(&hub)).await;
        let actor_session = session(&local, std::slice::from_ref(&hub)).await;
        let rogue_session = session(&local, std::slice::from_ref(&hub)).await;

        let registry = Registry::new();
        let (rm, lm, am) = (
            ReplayMetrics::register(&registry).unwrap(),
            LearnerMetrics::register(&registry).unwrap(),
            ActorMetrics::register(&registry).unwrap(),
        );
        let sim = SimConfig {
            max_env_steps: 40,
            ..SimConfig::default()
        };
        let replay_config = ReplayConfig {
            capacity: 20_000,
            warmup_episodes: 2,
            // 16 sampled transitions per env step from 17 on, 1,600 ahead.
            rate_limiter: RateLimiterConfig {
                lead_episodes: 2.5,
                max_env_steps_ahead: None,
                ..RateLimiterConfig::default()
            },
            pace: Pace {
                batch_size: 16,
                episode_steps: 40,
            },
            ..ReplayConfig::default()
        };
        let learner_config = LearnerConfig {
            hidden: vec![16, 16],
            batch_size: 16,
            threads: 1,
            ..LearnerConfig::default()
        };
        let (replay_tx, learner_tx, actor_tx) = (
            CancellationToken::new(),
            CancellationToken::new(),
            CancellationToken::new(),
        );
        let deliveries = Deliveries::default();
        let snapshot = dir.join("replay.snapshot");
        let checkpoint = dir.join("learner.ckpt");
        let replay_task = tokio::spawn(replay::run(
            replay_session.clone(),
            ReplayServiceConfig {
                tap: Some(deliveries.tap()),
                ..replay_service(
                    &run,
                    replay_config,
                    sim.reward,
                    &snapshot,
                    &sim.digest(),
                    false,
                )
            },
            rm.clone(),
            replay_tx.clone(),
        ));
        let learner_task = tokio::spawn(learner::run(
            learner_session,
            LearnerServiceConfig {
                run_id: run.clone(),
                learner: learner_config,
                publish_interval_opt_steps: 10,
                sample_queries_in_flight: 2,
                sample_timeout: Duration::from_secs(5),
                checkpoint_path: Some(checkpoint.clone()),
                checkpoint_interval_s: 600.0,
                resume: false,
                max_opt_steps: None,
                policy_signer: None,
            },
            lm.clone(),
            learner_tx.clone(),
        ));
        tokio::time::sleep(Duration::from_millis(500)).await;
        let actor_task = tokio::spawn(actor::run(
            actor_session,
            ActorServiceConfig {
                sim: sim.clone(),
                latest_policy_timeout: Duration::from_millis(500),
                ..actor_config(&run, 0, 1, 0)
            },
            am.clone(),
            actor_tx.clone(),
        ));
        let roles = Roles {
            sim_digest: sim.digest(),
            reward: sim.reward,
            _stop_on_drop: [&replay_tx, &learner_tx, &actor_tx].map(|t| t.clone().drop_guard()),
            snapshot,
            checkpoint,
            replay_task,
            learner_task,
            actor_task,
            run,
            dir,
            replay_session,
            rogue_session,
            rm,
            lm,
            am,
            deliveries,
            replay_config,
            replay_tx,
            learner_tx,
            actor_tx,
        };
        let (rm, lm, am) = (&roles.rm, &roles.lm, &roles.am);
        until(LIMIT, "episodes stored and updates taken", || {
            rm.episodes_stored.get() >= 3 && lm.updates.get() >= 20
        })
        .await;
        until(LIMIT, "the actor runs a published policy", || {
            am.policy_version.get() > 0
        })
        .await;
        roles
    }

    /// Messages the replay server refused for `reason`.
    fn rejected(&self, reason: &str) -> u64 {
        self.rm.rejected.with_label_values(&[reason]).get()
    }

    /// The episodes key of actor 99, which no actor of the run holds.
    fn rogue_key(&self) -> String {
        keys::episodes(&self.run, 99)
    }

    /// Runs a side actor of `config` on the rogue session until its `max_episodes`.
    async fn side(&self, config: ActorServiceConfig) -> (actor::ActorReport, Watched) {
        self.side_with(config, ActorMetrics::register(&Registry::new()).unwrap())
            .await
    }

    async fn side_with(
        &self,
        config: ActorServiceConfig,
        metrics: Arc<ActorMetrics>,
    ) -> (actor::ActorReport, Watched) {
        let actor = config.actor_id;
        let report = actor::run(
            self.rogue_session.clone(),
            config,
            metrics,
            self.actor_tx.clone(),
        )
        .await
        .unwrap();
        let watched = Watched {
            deliveries: self.deliveries.clone(),
            actor,
            read: 0,
        };
        (report, watched)
    }

    /// One demonstration toward a drawn target, by a side actor of id 1: an episode to forge.
    async fn an_episode(&self) -> lalb_proto::Episode {
        let (_, mut w) = self
            .side(ActorServiceConfig {
                train: TrainConfig {
                    demonstration_share: 1.0,
                    ..planned_demonstrations()
                },
                max_episodes: Some(1),
                ..actor_config(&self.run, 1, 2, 40)
            })
            .await;
        next_episode(&mut w, "the demonstrating actor").await
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_replay_server_refuses_garbage_and_other_format_versions_and_training_goes_on() {
    let r = Roles::start("garbage").await;
    let first_version = r.am.policy_version.get();
    // Garbage, a message of another format version, an empty payload.
    let mut other_version = vec![0u8; 64];
    other_version[0] = 77;
    let mut garbage = lalb_proto::FORMAT_VERSION.to_le_bytes().to_vec();
    garbage.extend([
        1, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff,
    ]);
    for payload in [garbage, other_version, vec![]] {
        refused_delivery(&r.rogue_session, &r.rogue_key(), payload).await;
    }
    until(LIMIT, "the rogue messages are counted", || {
        r.rejected("version") >= 1 && r.rejected("truncated") >= 1 && r.rejected("malformed") >= 1
    })
    .await;
    // More episodes, more updates, a newer policy.
    let (episodes, updates) = (r.rm.episodes_stored.get(), r.lm.updates.get());
    until(LIMIT, "training goes on after the garbage", || {
        r.rm.episodes_stored.get() > episodes
            && r.lm.updates.get() > updates
            && r.am.policy_version.get() > first_version
    })
    .await;
    assert!(r.rm.transitions.get() > 0);
    assert!(r.lm.sample_latency_seconds.get_sample_count() > 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_joining_actor_gets_the_current_weights_at_once() {
    let r = Roles::start("late").await;
    // It runs gait demonstrations only: toward a drawn target, marked as no policy's actions.
    let (late, mut episodes) = r
        .side(ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(1),
            ..actor_config(&r.run, 1, 2, 40)
        })
        .await;
    assert!(late.joined_with_policy_version > 0, "{late:?}");
    assert_eq!(late.episodes, 1);
    let (demo, verdict) = next_delivery(&mut episodes, "the late actor").await;
    assert_eq!(verdict, Verdict::Stored);
    assert_eq!(demo.policy_version, 0);
    assert_ne!(demo.goal, EnvLayout::load("train").unwrap().target);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn episodes_of_another_layout_or_of_another_actor_than_their_key_are_refused() {
    let r = Roles::start("layouts").await;
    let demo = r.an_episode().await;
    // Delivered on actor 99's key, so the first two name actor 99: another layout, an edited
    // copy of the run's under its name; the third names actor 1.
    let mut planks = lalb_proto::Episode {
        actor_id: 99,
        ..demo.clone()
    };
    planks.env_id = "planks".into();
    let mut edited = lalb_proto::Episode {
        actor_id: 99,
        ..demo.clone()
    };
    edited.env_digest = "0123456789abcdef".into();
    let stored = r.rm.episodes_stored.get();
    for episode in [planks, edited, demo] {
        refused_delivery(
            &r.rogue_session,
            &r.rogue_key(),
            lalb_proto::encode(&episode),
        )
        .await;
    }
    until(LIMIT, "the other layouts' episodes are counted", || {
        r.rejected("env") >= 2 && r.rejected("sender") >= 1
    })
    .await;
    assert_eq!((r.rejected("env"), r.rejected("sender")), (2, 1));
    let ours: Vec<_> = r
        .deliveries
        .0
        .lock()
        .unwrap()
        .iter()
        .filter(|d| d.episode.actor_id == 99)
        .map(|d| d.verdict)
        .collect();
    assert!(ours.iter().all(|v| *v != Verdict::Stored), "{ours:?}");
    assert!(r.rm.episodes_stored.get() >= stored);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demonstrations_aim_at_the_training_target_when_none_is_to_be_drawn() {
    let r = Roles::start("aimed").await;
    // train.drawn_goal_demonstrations = 0, with the seed whose demonstration aims at a drawn
    // target otherwise (the late actor's).
    let (aimed, mut episodes) = r
        .side(ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                drawn_goal_demonstrations: 0.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(2),
            ..actor_config(&r.run, 6, 2, 40)
        })
        .await;
    assert_eq!(aimed.episodes, 2);
    for _ in 0..2 {
        let (e, verdict) = next_delivery(&mut episodes, "the training-target demonstrator").await;
        assert_eq!(verdict, Verdict::Stored);
        assert!(e.demonstration && e.policy_version == 0, "{e:?}");
        assert_eq!(e.goal, EnvLayout::load("train").unwrap().target);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_random_goal_share_of_1_aims_every_policy_episode_at_a_drawn_target() {
    let r = Roles::start("drawn").await;
    let (drawn, mut episodes) = r
        .side(ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(1),
            ..actor_config(&r.run, 2, 3, 20)
        })
        .await;
    assert_eq!(drawn.episodes, 1);
    let (e, verdict) = next_delivery(&mut episodes, "the drawn-goal actor").await;
    assert_eq!(verdict, Verdict::Stored);
    assert!(e.policy_version > 0 && !e.demonstration, "{e:?}");
    assert_ne!(e.goal, EnvLayout::load("train").unwrap().target);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demonstrator_takes_demonstrations_over_from_the_policy_after_0_to_10_env_steps() {
    let r = Roles::start("takeover").await;
    let (takeover, mut episodes) = r
        .side(ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                demonstration_takeover_steps: 10,
                ..planned_demonstrations()
            },
            max_episodes: Some(4),
            ..actor_config(&r.run, 3, 4, 30)
        })
        .await;
    assert_eq!(takeover.episodes, 4);
    let mut taken_over = 0;
    for _ in 0..4 {
        let (e, verdict) = next_delivery(&mut episodes, "the takeover actor").await;
        assert_eq!(verdict, Verdict::Stored);
        // Taken over at step 1-10 with the policy's actions before it, or driven from the reset;
        // not a demonstration only if it ended before the takeover.
        if !e.demonstration {
            assert!(e.steps() <= 10 && e.outcome != lalb_proto::Outcome::Truncated);
            continue;
        }
        assert!(e.demonstration_from <= 10, "{}", e.demonstration_from);
        assert_eq!(e.policy_version > 0, e.demonstration_from > 0, "{e:?}");
        taken_over += usize::from(e.demonstration_from > 0);
    }
    assert!(taken_over > 0, "no demonstration of seed 4 was taken over");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drawn_goals_are_aimed_near_a_goal_the_policy_failed_to_reach() {
    let r = Roles::start("retry").await;
    // train.failed_goal_share: in 5 env steps it reaches none, so its first goal is uniform
    // and remembered, and the next three lie within the radius of it.
    let metrics = ActorMetrics::register(&Registry::new()).unwrap();
    let (retry, mut episodes) = r
        .side_with(
            ActorServiceConfig {
                train: TrainConfig {
                    random_goal_share: 1.0,
                    failed_goal_share: 1.0,
                    failed_goal_radius_m: 0.3,
                    ..planned_demonstrations()
                },
                max_episodes: Some(4),
                ..actor_config(&r.run, 4, 5, 5)
            },
            metrics.clone(),
        )
        .await;
    assert_eq!(
        (retry.episodes, retry.failed_goal_episodes),
        (4, 3),
        "{retry:?}"
    );
    assert_eq!(metrics.failed_goal_episodes.get(), 3);
    assert_eq!(metrics.failed_goals_held.get(), 1);
    let first = next_episode(&mut episodes, "the failed-goal actor").await;
    assert_ne!(first.outcome, lalb_proto::Outcome::Reached);
    for _ in 0..3 {
        let e = next_episode(&mut episodes, "the failed-goal actor").await;
        let d = ((e.goal[0] - first.goal[0]).powi(2) + (e.goal[1] - first.goal[1]).powi(2)).sqrt();
        assert!(
            d <= 0.3 + 1e-5,
            "{:?} is {d} m from {:?}",
            e.goal,
            first.goal
        );
        assert_ne!(e.goal, first.goal);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demonstrator_takes_over_a_policy_at_its_first_touch_of_an_obstacle() {
    let r = Roles::start("rescue").await;
    // train.collision_takeover_steps, the five stones ringed round the start so that any way
    // it rolls meets one. The replay server refuses its episodes (its layout is not the
    // run's); they are read here as published.
    let mut ringed = EnvLayout::load("train").unwrap();
    for (i, stone) in ringed.stones.iter_mut().enumerate() {
        let a = i as f32 * std::f32::consts::TAU / 5.0;
        stone.centre = [0.55 * a.cos(), 0.55 * a.sin()];
    }
    let (rescue, mut episodes) = r
        .side(ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                collision_takeover_steps: 1,
                ..planned_demonstrations()
            },
            layout: ringed,
            max_episodes: Some(2),
            ..actor_config(&r.run, 5, 6, 60)
        })
        .await;
    assert!(rescue.collision_takeovers >= 1, "{rescue:?}");
    let mut rescued = 0;
    for _ in 0..2 {
        let (e, verdict) = next_delivery(&mut episodes, "the rescuing actor").await;
        assert_eq!(verdict, Verdict::Refused("env"));
        assert!(e.policy_version > 0, "{e:?}");
        if e.demonstration {
            // The policy's steps up to and including the first touch, the demonstrator's after.
            assert!(e.demonstration_from >= 1, "{e:?}");
            assert!((e.demonstration_from as usize) < e.steps(), "{e:?}");
            rescued += 1;
        }
    }
    assert_eq!(rescued, rescue.collision_takeovers);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_random_action_share_gives_half_the_policys_env_steps_to_uniform_actions() {
    let r = Roles::start("random").await;
    let metrics = ActorMetrics::register(&Registry::new()).unwrap();
    let (random, mut episodes) = r
        .side_with(
            ActorServiceConfig {
                train: TrainConfig {
                    random_goal_share: 1.0,
                    random_action_share: 0.5,
                    ..planned_demonstrations()
                },
                max_episodes: Some(2),
                ..actor_config(&r.run, 7, 7, 40)
            },
            metrics.clone(),
        )
        .await;
    let mut policy_steps = 0;
    for _ in 0..2 {
        let e = next_episode(&mut episodes, "the random-action actor").await;
        assert!(e.policy_version > 0 && !e.demonstration, "{e:?}");
        policy_steps += e.steps() as u64;
    }
    assert_eq!(metrics.random_actions.get(), random.random_actions);
    assert!(
        random.random_actions > 0 && random.random_actions < policy_steps,
        "{} random actions in {policy_steps} policy env steps",
        random.random_actions
    );
}

/// Simulator settings of a weaker gravity, as another config file's.
fn moon() -> SimConfig {
    SimConfig {
        physics: lalb_actor::sim::PhysicsConfig {
            gravity_m_per_s2: 1.62,
            ..Default::default()
        },
        max_env_steps: 10,
        ..SimConfig::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn episodes_of_other_simulator_settings_are_refused_by_their_fingerprint() {
    let r = Roles::start("settings").await;
    // An actor started with a weaker gravity.
    let (moon, mut episodes) = r
        .side(ActorServiceConfig {
            sim: moon(),
            max_episodes: Some(1),
            ..actor_config(&r.run, 8, 8, 10)
        })
        .await;
    assert_eq!(moon.episodes, 1);
    let (moon_episode, verdict) = next_delivery(&mut episodes, "the weaker-gravity actor").await;
    assert_eq!(verdict, Verdict::Refused("sim"));
    assert_ne!(moon_episode.sim_digest, r.sim_digest);
    // An episode of a wider success radius, whose rewards the server would relabel under its
    // own.
    let mut wider = lalb_proto::Episode {
        actor_id: 99,
        ..r.an_episode().await
    };
    let mut wider_sim = SimConfig::default();
    wider_sim.reward.success_radius_m = 0.5;
    wider.sim_digest = wider_sim.digest();
    refused_delivery(&r.rogue_session, &r.rogue_key(), lalb_proto::encode(&wider)).await;
    until(LIMIT, "the other settings' episodes are counted", || {
        r.rejected("sim") >= 2
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluation_requests_over_the_limits_are_refused_and_those_of_an_unseen_asker_dropped() {
    let r = Roles::start("eval").await;
    // From a session that holds no asker token: over the actor's limits, refused by the
    // setting's name; within them, accepted, then dropped as its asker is never seen (a client
    // that died before its token was declared, or never declared one).
    let request = |targets: u32, max_env_steps: u32| lalb_proto::EvalRequest {
        run_id: r.run.clone(),
        env_id: "train".into(),
        env_digest: EnvLayout::load("train").unwrap().digest(),
        settings: None,
        max_env_steps,
        seed: 1,
        timeout_ms: 300_000,
        asker: "ghost".into(),
        targets: (0..targets)
            .map(|index| lalb_proto::EvalTarget {
                index,
                goal: [0.5, 0.5],
            })
            .collect(),
    };
    let ask = |q: lalb_proto::EvalRequest| {
        let rogue = r.rogue_session.clone();
        async move {
            rogue
                .get(keys::eval(&q.run_id, 0))
                .payload(lalb_proto::encode(&q))
                .timeout(Duration::from_secs(20))
                .await
                .unwrap()
        }
    };
    let limits = actor::EvalLimits::default();
    for (q, says) in [
        (
            request(limits.max_targets + 1, 10),
            "service.eval_max_targets = 10000",
        ),
        (
            request(2, limits.max_env_steps + 1),
            "service.eval_max_env_steps = 2000",
        ),
    ] {
        let reply = ask(q).await.recv_async().await.unwrap();
        let err = reply.result().expect_err("refused");
        let text = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
        assert!(text.contains(says), "{text}");
    }
    let over =
        r.am.eval_requests_refused
            .with_label_values(&["over_limit"]);
    assert_eq!(over.get(), 2);
    let abandoned = |reason: &str| {
        r.am.eval_requests_abandoned
            .with_label_values(&[reason])
            .get()
    };
    let replies = ask(request(2_000, 10)).await;
    until(LIMIT, "the unseen asker's request is dropped", || {
        abandoned("asker_unseen") == 1
    })
    .await;
    // It was accepted, and not run to its end: a few targets at most, within the grace.
    let mut answered = 0;
    while let Ok(Ok(reply)) =
        tokio::time::timeout(Duration::from_secs(2), replies.recv_async()).await
    {
        let ok = reply.result().expect("an answer");
        if let Ok(lalb_proto::EvalReply::Target(_)) =
            lalb_proto::decode::<lalb_proto::EvalReply>(&ok.payload().to_bytes())
        {
            answered += 1;
        }
    }
    assert!(answered < 2_000, "{answered} targets run for nobody");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_roles_stop_in_order_with_every_episode_stored_once_and_a_labelled_snapshot() {
    let r = Roles::start("stop").await;
    // Actors first (no partial episode is published), then the learner, then the replay server.
    r.actor_tx.cancel();
    let a = r.actor_task.await.unwrap().unwrap();
    assert!(a.episodes >= 3 && a.last_policy_version > 0, "{a:?}");
    r.learner_tx.cancel();
    let l = r.learner_task.await.unwrap().unwrap();
    assert!(l.opt_steps >= 20, "{l:?}");
    r.replay_tx.cancel();
    let replayed = r.replay_task.await.unwrap().unwrap();
    // Every episode the actor published was stored, none twice.
    assert_eq!(replayed.episodes, a.episodes, "{replayed:?} vs {a:?}");
    let verdicts: Vec<Verdict> = r
        .deliveries
        .0
        .lock()
        .unwrap()
        .iter()
        .map(|d| d.verdict)
        .collect();
    assert!(
        verdicts.iter().all(|v| *v == Verdict::Stored),
        "{verdicts:?}"
    );
    assert!(r.checkpoint.is_file() && r.snapshot.is_file());
    // The snapshot is labelled with the run's simulator settings: it restores under them, and
    // the replay server resumed under the weaker gravity's refuses it, leaving it as it was.
    let (restored, label) = lalb_replay::ReplayBuffer::restore_labelled(
        &r.snapshot,
        r.replay_config,
        r.reward,
        Some(&r.sim_digest),
    )
    .unwrap();
    assert_eq!(restored.counters().episodes, replayed.episodes);
    assert_eq!(label.as_ref(), Some(&r.sim_digest));
    let written = std::fs::read(&r.snapshot).unwrap();
    let moon_digest = moon().digest();
    let err = replay::run(
        r.replay_session.clone(),
        replay_service(
            &r.run,
            r.replay_config,
            r.reward,
            &r.snapshot,
            &moon_digest,
            true,
        ),
        r.rm.clone(),
        CancellationToken::new(),
    )
    .await
    .expect_err("a snapshot of other simulator settings is refused");
    let text = format!("{err:#}");
    assert!(
        text.contains("simulator settings' fingerprint")
            && text.contains(&r.sim_digest)
            && text.contains(&moon_digest),
        "{text}"
    );
    assert_eq!(std::fs::read(&r.snapshot).unwrap(), written);
    let resumed = lalb_learner::Learner::load_checkpoint(&r.checkpoint).unwrap();
    assert_eq!(resumed.opt_steps(), l.opt_steps);
    let _ = std::fs::remove_dir_all(&r.dir);
}
