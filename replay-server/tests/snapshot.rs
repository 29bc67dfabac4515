//! Snapshots: exact round trip, freezing while the buffer goes on, and refusal of bad files
//! without touching them.

use std::path::PathBuf;

use lalb_envelope::EnvelopeError;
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
            ReplayBuffer::restore(&path, config(mode), RewardParams::default(), None).unwrap();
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
        None,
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
        let err = ReplayBuffer::restore(&path, cfg, RewardParams::default(), None)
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
        SnapshotError::File(EnvelopeError::Checksum { .. })
    ));

    let truncated = &bytes[..bytes.len() - 1000];
    assert!(matches!(
        restore("truncated", truncated),
        SnapshotError::File(EnvelopeError::Truncated { .. })
    ));

    let foreign = b"[replay]\ncapacity = 9000\n".repeat(10);
    assert!(matches!(
        restore("foreign", &foreign),
        SnapshotError::File(EnvelopeError::Foreign { .. })
    ));

    let mut future = bytes.clone();
    future[8] = 99;
    assert!(matches!(
        restore("future", &future),
        SnapshotError::File(EnvelopeError::Version { found: 99, .. })
    ));

    let missing = ReplayBuffer::restore(&d.join("absent"), cfg, RewardParams::default(), None);
    assert!(matches!(
        missing,
        Err(SnapshotError::File(EnvelopeError::Io { .. }))
    ));

    // A snapshot of another capacity or reward is refused by the field's name.
    let other = ReplayConfig {
        capacity: 10_000,
        ..cfg
    };
    let err = ReplayBuffer::restore(&good, other, RewardParams::default(), None)
        .err()
        .unwrap();
    assert!(err.to_string().contains("replay.capacity = 9000"), "{err}");
    let reward = RewardParams {
        goal_gain_per_m: 100.0,
        ..Default::default()
    };
    let err = ReplayBuffer::restore(&good, cfg, reward, None)
        .err()
        .unwrap();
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
fn concurrent_writers_of_one_path_leave_one_whole_snapshot() {
    let d = dir("concurrent");
    let path = d.join("replay.snapshot");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let big = filled(LookBackMode::Sampled, &mut rng);
    let mut small =
        ReplayBuffer::new(config(LookBackMode::Sampled), RewardParams::default()).unwrap();
    small.ingest(&synthetic::episode(&mut rng, 0, 30)).unwrap();
    for _ in 0..10 {
        let (a, b) = (big.snapshot(), small.snapshot());
        let (pa, pb) = (path.clone(), path.clone());
        let ta = std::thread::spawn(move || a.write(&pa).unwrap());
        let tb = std::thread::spawn(move || b.write(&pb).unwrap());
        ta.join().unwrap();
        tb.join().unwrap();
        let restored = ReplayBuffer::restore(
            &path,
            config(LookBackMode::Sampled),
            RewardParams::default(),
            None,
        )
        .unwrap();
        assert!(
            contents(&restored) == contents(&big) || contents(&restored) == contents(&small),
            "the file is neither snapshot"
        );
    }
    assert_eq!(
        std::fs::read_dir(&d).unwrap().count(),
        1,
        "temporary files left"
    );
}

/// Rewrites the trailer so a modified file passes the checksum: what a bug in a writer, not a
/// disk error, would produce.
fn with_valid_crc(mut bytes: Vec<u8>) -> Vec<u8> {
    let body = bytes.len() - 4;
    let crc = crc32fast::hash(&bytes[..body]);
    bytes[body..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

#[test]
fn a_file_with_a_valid_checksum_but_impossible_contents_is_refused() {
    let d = dir("crafted");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let b = filled(LookBackMode::Indexed, &mut rng);
    let good = d.join("good.snapshot");
    b.snapshot().write(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let header_len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let slots = 20 + header_len;
    let n = 9_000;
    let cfg = config(LookBackMode::Indexed);
    let refused = |name: &str, bytes: Vec<u8>, expected: &str| {
        let path = d.join(name);
        std::fs::write(&path, with_valid_crc(bytes)).unwrap();
        let err = ReplayBuffer::restore(&path, cfg, RewardParams::default(), None)
            .err()
            .unwrap_or_else(|| panic!("{name} was accepted"));
        assert!(
            matches!(err, SnapshotError::Malformed { .. }),
            "{name}: {err}"
        );
        assert!(err.to_string().contains(expected), "{name}: {err}");
    };
    // The first slot refers to a row that was never stored.
    let mut far_row = bytes.clone();
    far_row[slots..slots + 4].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
    refused("far-row", far_row, "outside the live rows");
    // The first slot's reward is not the one its goal gives.
    let reward_at = slots + 4 * n + 8 * n;
    let mut reward = bytes.clone();
    reward[reward_at..reward_at + 4].copy_from_slice(&12345.0f32.to_le_bytes());
    refused("reward", reward, "recomputed for its goal");
    // The first slot's kind bits are not a kind.
    let meta_at = slots + 4 * n + 8 * n + 4 * n;
    let mut meta = bytes.clone();
    meta[meta_at] = 0x0e;
    refused("kind", meta, "invalid kind bits");
    // A header that claims 2^58 rows: refused before anything is allocated for them.
    let mut huge = bytes.clone();
    let header: Vec<u8> = bytes[20..20 + header_len].to_vec();
    let end = bincode_u64_positions(&header, b.next_row());
    assert!(!end.is_empty(), "rows_end not found in the header");
    let patched = patch_varint(&header, end[0], b.next_row(), 1 << 58);
    huge.splice(20..20 + header_len, patched.iter().copied());
    let new_len = (patched.len() as u64).to_le_bytes();
    huge[12..20].copy_from_slice(&new_len);
    let payload_end = huge.len() - 12;
    huge[payload_end..payload_end + 8].copy_from_slice(&(payload_end as u64).to_le_bytes());
    refused("huge-rows", huge, "impossible for capacity");
}

/// Positions in a bincode (varint) header where `value` is encoded.
fn bincode_u64_positions(header: &[u8], value: u64) -> Vec<usize> {
    let encoded = varint(value);
    (0..header.len().saturating_sub(encoded.len()))
        .filter(|&i| header[i..i + encoded.len()] == encoded[..])
        .collect()
}

fn varint(v: u64) -> Vec<u8> {
    match v {
        0..=250 => vec![v as u8],
        251..=0xffff => [&[251u8][..], &(v as u16).to_le_bytes()].concat(),
        0x1_0000..=0xffff_ffff => [&[252u8][..], &(v as u32).to_le_bytes()].concat(),
        _ => [&[253u8][..], &v.to_le_bytes()].concat(),
    }
}

fn patch_varint(header: &[u8], at: usize, old: u64, new: u64) -> Vec<u8> {
    let mut out = header[..at].to_vec();
    out.extend(varint(new));
    out.extend_from_slice(&header[at + varint(old).len()..]);
    out
}

#[test]
fn a_snapshot_restores_under_another_look_back_mode() {
    let d = dir("other-mode");
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let b = filled(LookBackMode::Sampled, &mut rng);
    let path = d.join("replay.snapshot");
    b.snapshot().write(&path).unwrap();
    let indexed = ReplayConfig {
        similarity_m: 0.08,
        ..config(LookBackMode::Indexed)
    };
    let mut restored =
        ReplayBuffer::restore(&path, indexed, RewardParams::default(), None).unwrap();
    restored.verify().unwrap();
    assert!(contents(&restored) == contents(&b));
    let report = restored
        .ingest(&synthetic::episode(&mut rng, 500, 120))
        .unwrap();
    assert!(report.look_back > 0, "{report:?}");
    restored.verify().unwrap();
}
