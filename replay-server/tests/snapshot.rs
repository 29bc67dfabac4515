//! Snapshots: exact round trip, freezing while the buffer goes on, and refusal of bad files
//! without touching them.

use std::path::PathBuf;

use lalb_proto::{Batch, RewardParams};
use lalb_replay::synthetic;
use lalb_replay::{LookBackMode, ReplayBuffer, ReplayConfig, SnapshotError, StoredTransition};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("snapshot-tests")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config(mode: LookBackMode) -> ReplayConfig {
    ReplayConfig {
        capacity: 9_000,
        look_back: mode,
        warmup_episodes: 1,
        seed: 11,
        ..Default::default()
    }
}

/// A buffer that has wrapped around several times.
fn filled(mode: LookBackMode, rng: &mut ChaCha8Rng) -> ReplayBuffer {
    let mut b = ReplayBuffer::new(config(mode), RewardParams::default()).unwrap();
    for id in 0..40 {
        b.ingest(&synthetic::episode(rng, id, 120)).unwrap();
    }
    assert!(b.counters().overwritten > 9_000);
    b
}

fn contents(b: &ReplayBuffer) -> Vec<StoredTransition> {
    b.transitions().collect()
}

#[test]
fn round_trip_gives_an_identical_buffer_that_continues_identically() {
    for mode in [LookBackMode::Sampled, LookBackMode::Indexed] {
        let d = dir(mode.name());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut original = filled(mode, &mut rng);
        let path = d.join("replay.snapshot");
        let info = original.snapshot().write(&path).unwrap();
        assert_eq!(info.transitions, 9_000);
        assert_eq!(info.bytes, std::fs::metadata(&path).unwrap().len());
        let mut restored =
            ReplayBuffer::restore(&path, config(mode), RewardParams::default()).unwrap();
        restored.verify().unwrap();
        assert!(contents(&restored) == contents(&original));
        assert_eq!(restored.counters(), original.counters());
        assert_eq!(restored.limiter(), original.limiter());
        // The random streams are restored too: the next episode and minibatch are the same.
        let next = synthetic::episode(&mut rng, 99, 120);
        assert_eq!(
            original.ingest(&next).unwrap(),
            restored.ingest(&next).unwrap()
        );
        let (mut a, mut b) = (Batch::default(), Batch::default());
        original.sample_into(256, &mut a).unwrap();
        restored.sample_into(256, &mut b).unwrap();
        let first_diff = (a.rewards.iter().zip(&b.rewards)).position(|(x, y)| x != y);
        assert!(
            a == b,
            "{mode:?}: minibatches differ, first at reward {first_diff:?}"
        );
        assert!(contents(&restored) == contents(&original));
        let leftovers: Vec<_> = std::fs::read_dir(&d).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "temporary files left: {leftovers:?}");
    }
}

#[test]
fn a_snapshot_is_the_state_when_taken_while_the_buffer_goes_on() {
    let d = dir("frozen");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut b = filled(LookBackMode::Indexed, &mut rng);
    let at_snapshot = contents(&b);
    let counters = *b.counters();
    let snapshot = b.snapshot();
    // Ingest and sample on this thread while another writes the snapshot.
    let path = d.join("replay.snapshot");
    let writer = {
        let path = path.clone();
        std::thread::spawn(move || snapshot.write(&path).unwrap())
    };
    let mut batch = Batch::default();
    for id in 100..110 {
        b.ingest(&synthetic::episode(&mut rng, id, 120)).unwrap();
        b.sample_into(256, &mut batch).unwrap();
    }
    writer.join().unwrap();
    b.verify().unwrap();
    assert_ne!(contents(&b), at_snapshot);
    let restored = ReplayBuffer::restore(
        &path,
        config(LookBackMode::Indexed),
        RewardParams::default(),
    )
    .unwrap();
    assert_eq!(contents(&restored), at_snapshot);
    assert_eq!(*restored.counters(), counters);
}

#[test]
fn bad_files_are_refused_by_reason_and_left_untouched() {
    let d = dir("bad");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let b = filled(LookBackMode::Sampled, &mut rng);
    let good = d.join("good.snapshot");
    b.snapshot().write(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cfg = config(LookBackMode::Sampled);
    let restore = |name: &str, content: &[u8]| {
        let path = d.join(name);
        std::fs::write(&path, content).unwrap();
        let err = ReplayBuffer::restore(&path, cfg, RewardParams::default())
            .err()
            .expect("a bad snapshot is refused");
        assert_eq!(
            std::fs::read(&path).unwrap(),
            content,
            "{name} was modified"
        );
        assert!(
            err.to_string().contains(name),
            "{err} does not name the file"
        );
        err
    };

    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x40;
    assert!(matches!(
        restore("flipped", &flipped),
        SnapshotError::Checksum { .. }
    ));

    let truncated = &bytes[..bytes.len() - 1000];
    assert!(matches!(
        restore("truncated", truncated),
        SnapshotError::Truncated { .. }
    ));

    let foreign = b"[replay]\ncapacity = 9000\n".repeat(10);
    assert!(matches!(
        restore("foreign", &foreign),
        SnapshotError::NotASnapshot { .. }
    ));

    let mut future = bytes.clone();
    future[8] = 2;
    assert!(matches!(
        restore("future", &future),
        SnapshotError::Version { found: 2, .. }
    ));

    let missing = ReplayBuffer::restore(&d.join("absent"), cfg, RewardParams::default());
    assert!(matches!(missing, Err(SnapshotError::Io { .. })));

    // A snapshot of another capacity or reward is refused by the field's name.
    let other = ReplayConfig {
        capacity: 10_000,
        ..cfg
    };
    let err = ReplayBuffer::restore(&good, other, RewardParams::default())
        .err()
        .unwrap();
    assert!(err.to_string().contains("replay.capacity = 9000"), "{err}");
    let reward = RewardParams {
        goal_gain_per_m: 100.0,
        ..Default::default()
    };
    let err = ReplayBuffer::restore(&good, cfg, reward).err().unwrap();
    assert!(
        matches!(
            err,
            SnapshotError::Mismatch {
                field: "reward",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(std::fs::read(&good).unwrap(), bytes);
}

#[test]
fn a_failed_write_keeps_the_previous_snapshot() {
    let d = dir("failed-write");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let b = filled(LookBackMode::Off, &mut rng);
    let path = d.join("replay.snapshot");
    b.snapshot().write(&path).unwrap();
    let before = std::fs::read(&path).unwrap();
    // A directory where the temporary file would go makes the write fail.
    std::fs::create_dir(d.join(format!("replay.snapshot.tmp-{}", std::process::id()))).unwrap();
    assert!(b.snapshot().write(&path).is_err());
    assert_eq!(std::fs::read(&path).unwrap(), before);
}
