//! The three roles in one test process, each on its own Zenoh session, talking over loopback
//! TCP; and a rogue sender delivering garbage and messages of another format version on the
//! episodes key.

mod common;
use common::free_port;

use std::path::PathBuf;
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use lalb_actor::controller::Demonstrator;
use lalb_actor::service::{self as actor, ActorMetrics, ActorServiceConfig};
use lalb_actor::sim::{EnvLayout, SimConfig};
use lalb_actor::training::TrainConfig;
use lalb_learner::LearnerConfig;
use lalb_learner::service::{self as learner, LearnerMetrics, LearnerServiceConfig};
use lalb_proto::keys;
use lalb_replay::service::{self as replay, Delivery, ReplayMetrics, ReplayServiceConfig, RunEnv};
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
            .map(|d| (*d.episode).clone());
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

/// Runs one more actor with `config` on `session` until its `max_episodes`: its report, and
/// its deliveries to read.
async fn side_actor(
    session: &zenoh::Session,
    deliveries: &Deliveries,
    config: ActorServiceConfig,
    metrics: std::sync::Arc<ActorMetrics>,
    shutdown: CancellationToken,
) -> (actor::ActorReport, Watched) {
    let actor = config.actor_id;
    let report = actor::run(session.clone(), config, metrics, shutdown)
        .await
        .unwrap();
    let watched = Watched {
        deliveries: deliveries.clone(),
        actor,
        read: 0,
    };
    (report, watched)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn roles_over_loopback_train_survive_garbage_and_stop_in_order() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    let run = format!("inproc-{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("lalb-service-{}", std::process::id()));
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
    let reward = sim.reward;
    let sim_digest = sim.digest();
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
    let snapshot: PathBuf = dir.join("replay.snapshot");
    let checkpoint: PathBuf = dir.join("learner.ckpt");
    let replay_tx = CancellationToken::new();
    let replay_rx = replay_tx.clone();
    let learner_tx = CancellationToken::new();
    let learner_rx = learner_tx.clone();
    let actor_tx = CancellationToken::new();
    let actor_rx = actor_tx.clone();
    // A failed assertion stops the roles too.
    let _stop_on_panic = [&replay_tx, &learner_tx, &actor_tx].map(|t| t.clone().drop_guard());
    let replay_service = |sim_digest: &str, resume: bool| ReplayServiceConfig {
        run: RunEnv {
            run_id: run.clone(),
            env_id: "train".into(),
            env_digest: EnvLayout::load("train").unwrap().digest(),
            sim_digest: sim_digest.to_owned(),
        },
        replay: replay_config,
        reward,
        snapshot_path: Some(snapshot.clone()),
        snapshot_interval_s: 0.0,
        resume,
        tap: None,
    };
    let deliveries = Deliveries::default();
    let replay_task = tokio::spawn(replay::run(
        replay_session.clone(),
        ReplayServiceConfig {
            tap: Some(deliveries.tap()),
            ..replay_service(&sim_digest, false)
        },
        rm.clone(),
        replay_rx,
    ));
    let learner_task = tokio::spawn(learner::run(
        learner_session.clone(),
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
        learner_rx,
    ));
    tokio::time::sleep(Duration::from_millis(500)).await;
    let actor_task = tokio::spawn(actor::run(
        actor_session.clone(),
        ActorServiceConfig {
            sim,
            latest_policy_timeout: Duration::from_millis(500),
            ..actor_config(&run, 0, 1, 0)
        },
        am.clone(),
        actor_rx,
    ));

    let limit = Duration::from_secs(60);
    until(limit, "episodes stored and updates taken", || {
        rm.episodes_stored.get() >= 3 && lm.updates.get() >= 20
    })
    .await;
    until(limit, "the actor runs a published policy", || {
        am.policy_version.get() > 0
    })
    .await;
    let first_version = am.policy_version.get();

    // A rogue sender: garbage, a message of another format version, an empty payload.
    let rogue = keys::episodes(&run, 99);
    let mut other_version = vec![0u8; 64];
    other_version[0] = 77;
    let mut garbage = lalb_proto::FORMAT_VERSION.to_le_bytes().to_vec();
    garbage.extend([
        1, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff,
    ]);
    for payload in [garbage, other_version, vec![]] {
        refused_delivery(&rogue_session, &rogue, payload).await;
    }
    let rejected = |reason: &str| rm.rejected.with_label_values(&[reason]).get();
    until(limit, "the rogue messages are counted", || {
        rejected("version") >= 1 && rejected("truncated") >= 1 && rejected("malformed") >= 1
    })
    .await;
    // The replay server keeps serving: more episodes, more updates, a newer policy.
    let (episodes, updates) = (rm.episodes_stored.get(), lm.updates.get());
    until(limit, "training goes on after the garbage", || {
        rm.episodes_stored.get() > episodes
            && lm.updates.get() > updates
            && am.policy_version.get() > first_version
    })
    .await;
    assert!(rm.transitions.get() > 0);

    // A late-joining actor gets the current weights at once, not at the next publication. It
    // runs gait demonstrations only: toward a drawn target, marked as no policy's actions.
    let late_registry = Registry::new();
    let (late, mut late_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(1),
            ..actor_config(&run, 1, 2, 40)
        },
        ActorMetrics::register(&late_registry).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert!(late.joined_with_policy_version > 0, "{late:?}");
    assert_eq!(late.episodes, 1);
    let demo = next_episode(&mut late_episodes, "the late actor").await;
    assert_eq!(demo.policy_version, 0);
    assert_ne!(demo.goal, EnvLayout::load("train").unwrap().target);
    // An episode of another layout, or of an edited copy of the run's under its name, is
    // refused and counted, not stored.
    // Delivered on actor 99's key, so they name actor 99; one that names another actor than
    // its key is refused as such.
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
    for episode in [planks, edited, demo.clone()] {
        refused_delivery(&rogue_session, &rogue, lalb_proto::encode(&episode)).await;
    }
    until(limit, "the other layouts' episodes are counted", || {
        rejected("env") >= 2 && rejected("sender") >= 1
    })
    .await;
    assert!(lm.sample_latency_seconds.get_sample_count() > 0);

    // Demonstrations toward the training target (train.drawn_goal_demonstrations = 0), with
    // the late actor's seed, whose demonstration aimed at a drawn target.
    let (aimed, mut aimed_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                drawn_goal_demonstrations: 0.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(2),
            ..actor_config(&run, 6, 2, 40)
        },
        ActorMetrics::register(&Registry::new()).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert_eq!(aimed.episodes, 2);
    for _ in 0..2 {
        let e = next_episode(&mut aimed_episodes, "the training-target demonstrator").await;
        assert!(e.demonstration && e.policy_version == 0, "{e:?}");
        assert_eq!(e.goal, EnvLayout::load("train").unwrap().target);
    }

    // An actor whose policy episodes all aim at drawn targets (train.random_goal_share).
    let (drawn, mut drawn_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                ..planned_demonstrations()
            },
            max_episodes: Some(1),
            ..actor_config(&run, 2, 3, 20)
        },
        ActorMetrics::register(&Registry::new()).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert_eq!(drawn.episodes, 1);
    let e = next_episode(&mut drawn_episodes, "the drawn-goal actor").await;
    assert!(e.policy_version > 0 && !e.demonstration, "{e:?}");
    assert_ne!(e.goal, EnvLayout::load("train").unwrap().target);

    // An actor whose demonstrations the demonstrator takes over from the policy after 0 to 10
    // env steps (train.demonstration_takeover_steps).
    let (takeover, mut takeover_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                demonstration_share: 1.0,
                demonstration_takeover_steps: 10,
                ..planned_demonstrations()
            },
            max_episodes: Some(4),
            ..actor_config(&run, 3, 4, 30)
        },
        ActorMetrics::register(&Registry::new()).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert_eq!(takeover.episodes, 4);
    let mut taken_over = 0;
    for _ in 0..4 {
        let e = next_episode(&mut takeover_episodes, "the takeover actor").await;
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

    // An actor that aims every drawn goal near one its policy failed to reach
    // (train.failed_goal_share): in 5 env steps it reaches none, so its first goal is
    // uniform and remembered, and the next three lie within the radius of it.
    let retry_metrics = ActorMetrics::register(&Registry::new()).unwrap();
    let (retry, mut retry_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                failed_goal_share: 1.0,
                failed_goal_radius_m: 0.3,
                ..planned_demonstrations()
            },
            max_episodes: Some(4),
            ..actor_config(&run, 4, 5, 5)
        },
        retry_metrics.clone(),
        actor_tx.clone(),
    )
    .await;
    assert_eq!(
        (retry.episodes, retry.failed_goal_episodes),
        (4, 3),
        "{retry:?}"
    );
    assert_eq!(retry_metrics.failed_goal_episodes.get(), 3);
    assert_eq!(retry_metrics.failed_goals_held.get(), 1);
    let first = next_episode(&mut retry_episodes, "the failed-goal actor").await;
    assert_ne!(first.outcome, lalb_proto::Outcome::Reached);
    for _ in 0..3 {
        let e = next_episode(&mut retry_episodes, "the failed-goal actor").await;
        let d = ((e.goal[0] - first.goal[0]).powi(2) + (e.goal[1] - first.goal[1]).powi(2)).sqrt();
        assert!(
            d <= 0.3 + 1e-5,
            "{:?} is {d} m from {:?}",
            e.goal,
            first.goal
        );
        assert_ne!(e.goal, first.goal);
    }

    // An actor whose policy is taken over by the demonstrator at its first env step touching
    // an obstacle (train.collision_takeover_steps), the five stones ringed round the start so
    // that any way it rolls meets one. The replay server refuses its episodes (its layout is
    // not the run's); they are read here as published.
    let mut ringed = EnvLayout::load("train").unwrap();
    for (i, stone) in ringed.stones.iter_mut().enumerate() {
        let a = i as f32 * std::f32::consts::TAU / 5.0;
        stone.centre = [0.55 * a.cos(), 0.55 * a.sin()];
    }
    let (rescue, mut rescue_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                collision_takeover_steps: 1,
                ..planned_demonstrations()
            },
            layout: ringed,
            max_episodes: Some(2),
            ..actor_config(&run, 5, 6, 60)
        },
        ActorMetrics::register(&Registry::new()).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert!(rescue.collision_takeovers >= 1, "{rescue:?}");
    let mut rescued = 0;
    for _ in 0..2 {
        let e = next_episode(&mut rescue_episodes, "the rescuing actor").await;
        assert!(e.policy_version > 0, "{e:?}");
        if e.demonstration {
            // The policy's steps up to and including the first touch, the demonstrator's after.
            assert!(e.demonstration_from >= 1, "{e:?}");
            assert!((e.demonstration_from as usize) < e.steps(), "{e:?}");
            rescued += 1;
        }
    }
    assert_eq!(rescued, rescue.collision_takeovers);

    // An actor whose policy gives way to a uniform action at half its env steps
    // (train.random_action_share), counted in its report and its metric.
    let random_metrics = ActorMetrics::register(&Registry::new()).unwrap();
    let (random, mut random_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            train: TrainConfig {
                random_goal_share: 1.0,
                random_action_share: 0.5,
                ..planned_demonstrations()
            },
            max_episodes: Some(2),
            ..actor_config(&run, 7, 7, 40)
        },
        random_metrics.clone(),
        actor_tx.clone(),
    )
    .await;
    let mut policy_steps = 0;
    for _ in 0..2 {
        let e = next_episode(&mut random_episodes, "the random-action actor").await;
        assert!(e.policy_version > 0 && !e.demonstration, "{e:?}");
        policy_steps += e.steps() as u64;
    }
    assert_eq!(random_metrics.random_actions.get(), random.random_actions);
    assert!(
        random.random_actions > 0 && random.random_actions < policy_steps,
        "{} random actions in {policy_steps} policy env steps",
        random.random_actions
    );

    // An actor started with another config file's simulator settings, here a weaker gravity:
    // its episodes are refused by the fingerprint of the settings (an episode of a wider
    // success radius, whose rewards the server would relabel under its own, as well), while
    // the side actors above, of other step limits, were stored.
    let (moon, mut moon_episodes) = side_actor(
        &rogue_session,
        &deliveries,
        ActorServiceConfig {
            sim: SimConfig {
                physics: lalb_actor::sim::PhysicsConfig {
                    gravity_m_per_s2: 1.62,
                    ..Default::default()
                },
                max_env_steps: 10,
                ..SimConfig::default()
            },
            max_episodes: Some(1),
            ..actor_config(&run, 8, 8, 10)
        },
        ActorMetrics::register(&Registry::new()).unwrap(),
        actor_tx.clone(),
    )
    .await;
    assert_eq!(moon.episodes, 1);
    let moon_episode = next_episode(&mut moon_episodes, "the weaker-gravity actor").await;
    assert_ne!(moon_episode.sim_digest, sim_digest);
    let mut wider = lalb_proto::Episode {
        actor_id: 99,
        ..demo.clone()
    };
    let mut wider_sim = SimConfig::default();
    wider_sim.reward.success_radius_m = 0.5;
    wider.sim_digest = wider_sim.digest();
    refused_delivery(&rogue_session, &rogue, lalb_proto::encode(&wider)).await;
    until(limit, "the other settings' episodes are counted", || {
        rejected("sim") >= 2
    })
    .await;

    // Evaluation requests from a session that holds no asker token: over the actor's limits,
    // refused by the setting's name; within them, accepted, then dropped as its asker is never
    // seen (a client that died before its token was declared, or never declared one).
    let request = |targets: u32, max_env_steps: u32| lalb_proto::EvalRequest {
        run_id: run.clone(),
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
    let ask = |r: lalb_proto::EvalRequest| {
        let rogue = rogue_session.clone();
        async move {
            rogue
                .get(keys::eval(&r.run_id, 0))
                .payload(lalb_proto::encode(&r))
                .timeout(Duration::from_secs(20))
                .await
                .unwrap()
        }
    };
    let limits = actor::EvalLimits::default();
    for (r, says) in [
        (
            request(limits.max_targets + 1, 10),
            "service.eval_max_targets = 10000",
        ),
        (
            request(2, limits.max_env_steps + 1),
            "service.eval_max_env_steps = 2000",
        ),
    ] {
        let reply = ask(r).await.recv_async().await.unwrap();
        let err = reply.result().expect_err("refused");
        let text = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
        assert!(text.contains(says), "{text}");
    }
    let over = am.eval_requests_refused.with_label_values(&["over_limit"]);
    assert_eq!(over.get(), 2);
    let abandoned = |reason: &str| {
        am.eval_requests_abandoned
            .with_label_values(&[reason])
            .get()
    };
    let replies = ask(request(2_000, 10)).await;
    until(limit, "the unseen asker's request is dropped", || {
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

    // Stop in order: actors (no partial episode is published), learner, replay.
    actor_tx.cancel();
    let a = actor_task.await.unwrap().unwrap();
    assert!(a.episodes >= 3 && a.last_policy_version > 0, "{a:?}");
    learner_tx.cancel();
    let l = learner_task.await.unwrap().unwrap();
    assert!(l.opt_steps >= 20, "{l:?}");
    replay_tx.cancel();
    let r = replay_task.await.unwrap().unwrap();
    // Every episode the actor published was stored, none twice, the rogue's none; the side
    // actors' 1 + 2 + 1 + 4 + 4 + 2 + 2 too, but for the two of the ringed layout: another
    // layout under the run's layout's name, refused by its fingerprint, as the rogue's two;
    // the weaker-gravity actor's one is refused by its settings', as the rogue's wider one.
    assert_eq!(
        r.episodes,
        a.episodes + 14,
        "{r:?} vs {a:?} and fourteen side-actor episodes"
    );
    assert_eq!(
        (rejected("env"), rejected("sim"), rejected("sender")),
        (4, 2, 1)
    );
    assert!(checkpoint.is_file() && snapshot.is_file());
    // The snapshot is labelled with the run's simulator settings: it restores under them, and
    // the replay server resumed under the weaker gravity's refuses it, leaving it as it was.
    let (restored, label) = lalb_replay::ReplayBuffer::restore_labelled(
        &snapshot,
        replay_config,
        reward,
        Some(&sim_digest),
    )
    .unwrap();
    assert_eq!(restored.counters().episodes, r.episodes);
    assert_eq!(label.as_ref(), Some(&sim_digest));
    let written = std::fs::read(&snapshot).unwrap();
    let resumed_rx = CancellationToken::new();
    let err = replay::run(
        replay_session.clone(),
        replay_service(&moon_episode.sim_digest, true),
        rm.clone(),
        resumed_rx,
    )
    .await
    .expect_err("a snapshot of other simulator settings is refused");
    let text = format!("{err:#}");
    assert!(
        text.contains("simulator settings' fingerprint")
            && text.contains(&sim_digest)
            && text.contains(&moon_episode.sim_digest),
        "{text}"
    );
    assert_eq!(std::fs::read(&snapshot).unwrap(), written);
    let resumed = lalb_learner::Learner::load_checkpoint(&checkpoint).unwrap();
    assert_eq!(resumed.opt_steps(), l.opt_steps);
    let _ = std::fs::remove_dir_all(&dir);
}
