//! Checkpoints: everything a learner needs to continue exactly — networks, target networks,
//! optimiser states, the temperature, the noise generator, the counters and the config.
//!
//! The file is a `lalb_envelope` (magic `LALBCKPT`, version, CRC-32, written
//! atomically) around: header length (u64), a bincode header (config, counters, generator
//! state, section lengths), then the sections, each a burn record (burnpack bytes).

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use lalb_envelope::{self as envelope, EnvelopeError, FileKind};
use lalb_proto::Algorithm;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::LearnerConfig;
use crate::learner::{Learner, adam, thread_pool, training_device};
use crate::nets::{Temperature, TwinCritic};

/// Bump on any change to the layout.
/// 2: the learner config gained `reward_scale` and `bc_weight`.
/// 3: the learner config gained `network_input`.
/// 4: the learner config gained `bc_q_filter`.
/// 5: the learner config gained the learning-rate decay and `policy_average`; an
///    `averaged_actor` section where that is above 0.
/// 6: the learner config gained `bc_weight_end`.
pub const CHECKPOINT_VERSION: u32 = 6;
const KIND: FileKind = FileKind {
    magic: b"LALBCKPT",
    name: "learner checkpoint",
    version: CHECKPOINT_VERSION,
    oldest_version: CHECKPOINT_VERSION,
};

#[derive(Serialize, Deserialize)]
struct Header {
    config: LearnerConfig,
    opt_steps: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    /// (name, bytes) of each section, in file order.
    sections: Vec<(String, u64)>,
}

/// Why a checkpoint could not be written or read. A refused file is never modified.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Missing, unreadable, foreign, of another version, truncated or corrupt.
    #[error(transparent)]
    File(#[from] EnvelopeError),
    #[error("checkpoint {path} is malformed: {reason}")]
    Malformed { path: PathBuf, reason: String },
    #[error("checkpoint {path} could not be encoded: {reason}")]
    Encode { path: PathBuf, reason: String },
}

/// What a written checkpoint holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckpointInfo {
    pub bytes: u64,
    pub opt_steps: u64,
}

fn record_bytes<M: Module>(module: &M) -> Result<Vec<u8>, String> {
    module
        .clone()
        .into_record()
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| e.to_string())
}

impl Learner {
    /// Writes a checkpoint to `path` atomically; on error `path` keeps what it had.
    pub fn save_checkpoint(&self, path: &Path) -> Result<CheckpointInfo, CheckpointError> {
        let encode = |reason: String| CheckpointError::Encode {
            path: path.into(),
            reason,
        };
        let mut sections: Vec<(&str, Vec<u8>)> = vec![
            ("actor", record_bytes(&self.actor).map_err(encode)?),
            ("critics", record_bytes(&self.critics).map_err(encode)?),
            (
                "target_critics",
                record_bytes(&self.target_critics).map_err(encode)?,
            ),
        ];
        if let Some(t) = &self.target_actor {
            sections.push(("target_actor", record_bytes(t).map_err(encode)?));
        }
        if let Some(a) = &self.averaged_actor {
            sections.push(("averaged_actor", record_bytes(a).map_err(encode)?));
        }
        if let Some(t) = &self.temperature {
            sections.push(("temperature", record_bytes(t).map_err(encode)?));
        }
        let opt = |o: &burn::optim::ModuleOptimizer| {
            o.into_bytes()
                .map(|b| b.to_vec())
                .map_err(|e| encode(e.to_string()))
        };
        sections.push(("actor_opt", opt(&self.actor_opt)?));
        sections.push(("critic1_opt", opt(&self.critic_opts[0])?));
        sections.push(("critic2_opt", opt(&self.critic_opts[1])?));
        if let Some(o) = &self.alpha_opt {
            sections.push(("alpha_opt", opt(o)?));
        }
        let header = Header {
            config: self.config.clone(),
            opt_steps: self.opt_steps,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
            sections: sections
                .iter()
                .map(|(n, b)| (n.to_string(), b.len() as u64))
                .collect(),
        };
        let header = bincode::serde::encode_to_vec(&header, bincode::config::standard())
            .map_err(|e| encode(e.to_string()))?;
        let bytes = envelope::write_atomic(path, KIND, |w: &mut dyn Write| {
            w.write_all(&(header.len() as u64).to_le_bytes())?;
            w.write_all(&header)?;
            for (_, b) in &sections {
                w.write_all(b)?;
            }
            io::Result::Ok(())
        })?;
        Ok(CheckpointInfo {
            bytes,
            opt_steps: self.opt_steps,
        })
    }

    /// Restores a learner from a checkpoint, with the config it was saved with: the next
    /// update is the one the saved learner would have made.
    pub fn load_checkpoint(path: &Path) -> Result<Learner, CheckpointError> {
        let malformed = |reason: String| CheckpointError::Malformed {
            path: path.into(),
            reason,
        };
        let (bytes, payload) = envelope::read_checked(path, KIND)?;
        let (header, mut rest) = read_header(path, &bytes[payload])?;
        let mut take = |n: usize| -> Result<&[u8], CheckpointError> {
            if rest.len() < n {
                return Err(malformed(format!("{n} bytes wanted, {} left", rest.len())));
            }
            let (head, tail) = rest.split_at(n);
            rest = tail;
            Ok(head)
        };
        let mut sections = std::collections::HashMap::new();
        for (name, len) in &header.sections {
            sections.insert(name.clone(), take(*len as usize)?.to_vec());
        }
        if !rest.is_empty() {
            return Err(malformed(format!(
                "{} bytes after the sections",
                rest.len()
            )));
        }
        let mut section = |name: &str| -> Result<Bytes, CheckpointError> {
            sections
                .remove(name)
                .map(Bytes::from_bytes_vec)
                .ok_or_else(|| malformed(format!("no {name} section")))
        };
        let config = header.config;
        let config_threads = config.threads;
        let device = training_device(config.backend).map_err(|e| malformed(e.to_string()))?;
        let plain = device.clone().without_autodiff();
        let load = |what: &str, bytes: Bytes| -> Result<ModuleRecord, CheckpointError> {
            ModuleRecord::from_bytes(bytes).map_err(|e| malformed(format!("{what}: {e}")))
        };
        let loaded = |what: &str, e: burn::store::RecordError| malformed(format!("{what}: {e}"));
        let sac = config.algorithm == Algorithm::Sac;
        // Each actor network (the actor, TD3's target, the average) from its section.
        let mut actor_section = |name: &str, device: &burn::prelude::Device| {
            config
                .actor_config()
                .init(device)
                .try_load_record(load(name, section(name)?)?)
                .map_err(|e| loaded(name, e))
        };
        let actor = actor_section("actor", &device)?;
        let target_actor = (!sac)
            .then(|| actor_section("target_actor", &plain))
            .transpose()?;
        let averaged_actor = (config.policy_average > 0.0)
            .then(|| actor_section("averaged_actor", &plain))
            .transpose()?;
        let critics = TwinCritic::init(&config.critic_config(), &device)
            .try_load_record(load("critics", section("critics")?)?)
            .map_err(|e| loaded("critics", e))?;
        let target_critics = TwinCritic::init(&config.critic_config(), &plain)
            .try_load_record(load("target_critics", section("target_critics")?)?)
            .map_err(|e| loaded("target_critics", e))?;
        let temperature = if sac {
            Some(
                Temperature::new(1.0, &device)
                    .try_load_record(load("temperature", section("temperature")?)?)
                    .map_err(|e| loaded("temperature", e))?,
            )
        } else {
            None
        };
        let opt = |what: &str, bytes: Bytes| {
            adam()
                .from_bytes(bytes)
                .map_err(|e| malformed(format!("{what}: {e}")))
        };
        let actor_opt = opt("actor_opt", section("actor_opt")?)?;
        let critic_opts = [
            opt("critic1_opt", section("critic1_opt")?)?,
            opt("critic2_opt", section("critic2_opt")?)?,
        ];
        let alpha_opt = if sac {
            Some(opt("alpha_opt", section("alpha_opt")?)?)
        } else {
            None
        };
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::from_seed(header.rng_seed);
        rng.set_stream(header.rng_stream);
        rng.set_word_pos(header.rng_word_pos);
        Ok(Learner {
            config,
            device,
            actor,
            critics,
            target_critics,
            target_actor,
            averaged_actor,
            temperature,
            actor_opt,
            critic_opts,
            alpha_opt,
            rng,
            opt_steps: header.opt_steps,
            pool: thread_pool(config_threads),
        })
    }
}

/// The optimiser steps a checkpoint was written at, read from its header without building
/// the networks (the file's checksum is still verified).
pub fn checkpoint_opt_steps(path: &Path) -> Result<u64, CheckpointError> {
    let (bytes, payload) = envelope::read_checked(path, KIND)?;
    Ok(read_header(path, &bytes[payload])?.0.opt_steps)
}

/// The learner config a checkpoint was written with (the one a learner resumed from it
/// trains with), read from its header without building the networks.
pub fn checkpoint_config(path: &Path) -> Result<LearnerConfig, CheckpointError> {
    let (bytes, payload) = envelope::read_checked(path, KIND)?;
    Ok(read_header(path, &bytes[payload])?.0.config)
}

/// Splits a checkpoint's payload into its validated header and the section bytes after it.
fn read_header<'a>(path: &Path, payload: &'a [u8]) -> Result<(Header, &'a [u8]), CheckpointError> {
    let malformed = |reason: String| CheckpointError::Malformed {
        path: path.into(),
        reason,
    };
    if payload.len() < 8 {
        return Err(malformed(format!(
            "{} bytes, too short for a header length",
            payload.len()
        )));
    }
    let (len, rest) = payload.split_at(8);
    let header_len = u64::from_le_bytes(len.try_into().expect("8 bytes")) as usize;
    if rest.len() < header_len {
        return Err(malformed(format!(
            "{header_len} bytes wanted, {} left",
            rest.len()
        )));
    }
    let (head, rest) = rest.split_at(header_len);
    let (header, used): (Header, usize) =
        bincode::serde::decode_from_slice(head, bincode::config::standard())
            .map_err(|e| malformed(format!("header: {e}")))?;
    if used != header_len {
        return Err(malformed("header has trailing bytes".into()));
    }
    header
        .config
        .validate()
        .map_err(|e| malformed(format!("its config is invalid: {e}")))?;
    Ok((header, rest))
}
