//! The envelope of every file lalb persists (replay snapshots, learner checkpoints): written
//! atomically, checked whole before anything in it is believed.
//!
//! Layout, little-endian: an 8-byte magic naming the kind of file, a format version (u32), the
//! payload, then the payload's end offset (u64) and a CRC-32 of everything before the CRC.
//! A file is written under a temporary name unique to the write, synced, and renamed over its
//! path; a failed write removes the temporary file and leaves the path as it was.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

const TRAILER_LEN: usize = 12;
const HEAD_LEN: usize = 12;

/// Why a file was not accepted. The file itself is never modified by reading it.
#[derive(Debug, thiserror::Error)]
pub enum EnvelopeError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error("{path} is not a {kind} (no {magic} magic)")]
    Foreign {
        path: PathBuf,
        kind: &'static str,
        magic: String,
    },
    #[error("{path} is a {kind} of format version {found}, this build reads {reads}")]
    Version {
        path: PathBuf,
        kind: &'static str,
        found: u32,
        /// The versions read: `3`, or `1 to 3`.
        reads: String,
    },
    #[error("{path} is truncated: {len} bytes, {reason}")]
    Truncated {
        path: PathBuf,
        len: u64,
        reason: &'static str,
    },
    #[error("{path} is corrupt: checksum {found:#010x}, expected {expected:#010x}")]
    Checksum {
        path: PathBuf,
        expected: u32,
        found: u32,
    },
}

/// A kind of file: its magic, its name in messages, the format version written, and the
/// oldest one still read.
#[derive(Clone, Copy, Debug)]
pub struct FileKind {
    pub magic: &'static [u8; 8],
    pub name: &'static str,
    pub version: u32,
    /// Files of `oldest_version ..= version` are read; the reader tells them apart by
    /// [`version_of`].
    pub oldest_version: u32,
}

/// The format version of a file that [`read_checked`] accepted (its bytes); `None` for bytes
/// too short to hold one.
pub fn version_of(bytes: &[u8]) -> Option<u32> {
    let version = bytes.get(8..12)?;
    Some(u32::from_le_bytes(version.try_into().expect("4 bytes")))
}

/// Writes `path` atomically: `produce` writes the payload into a buffered writer over a
/// temporary file beside `path`; the envelope goes around it. Returns the file's size.
/// Concurrent writers of one path each rename a whole file; the last rename wins.
pub fn write_atomic(
    path: &Path,
    kind: FileKind,
    produce: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<u64, EnvelopeError> {
    commit(path, |tmp| {
        let file = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, Crc32Writer::new(file));
        w.write_all(kind.magic)?;
        w.write_all(&kind.version.to_le_bytes())?;
        produce(&mut w)?;
        let mut crc_writer = w.into_inner().map_err(|e| e.into_error())?;
        let end = crc_writer.bytes;
        crc_writer.write_all(&end.to_le_bytes())?;
        let crc = crc_writer.hasher.clone().finalize();
        let mut file = crc_writer.inner;
        file.write_all(&crc.to_le_bytes())?;
        file.sync_all()?;
        Ok(end + TRAILER_LEN as u64)
    })
}

/// Writes a file with `produce` under a temporary name beside `path`, then renames it over
/// `path`; if `produce` or the rename fails, the temporary file is removed and `path` keeps
/// what it had.
pub fn commit(
    path: &Path,
    produce: impl FnOnce(&Path) -> io::Result<u64>,
) -> Result<u64, EnvelopeError> {
    let tmp = temp_path(path);
    let result = produce(&tmp).and_then(|n| fs::rename(&tmp, path).map(|()| n));
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    let n = result.map_err(|source| EnvelopeError::Io {
        path: path.into(),
        source,
    })?;
    // The new file is in place; syncing the directory makes the rename durable. Its failure
    // (some file systems refuse to sync a directory) does not undo the rename, so it is not
    // reported as a failed write.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        let _ = File::open(dir).and_then(|d| d.sync_all());
    }
    Ok(n)
}

/// A temporary name beside `path`, unique to this write: two writers of the same path (two
/// threads, or two processes) never share one.
fn temp_path(path: &Path) -> PathBuf {
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{}-{n}", std::process::id()));
    path.with_file_name(name)
}

/// Reads `path` whole and checks magic, version, length and checksum; returns the file's bytes
/// and the range of the payload in them.
pub fn read_checked(
    path: &Path,
    kind: FileKind,
) -> Result<(Vec<u8>, std::ops::Range<usize>), EnvelopeError> {
    let bytes = fs::read(path).map_err(|source| EnvelopeError::Io {
        path: path.into(),
        source,
    })?;
    let payload = check(path, kind, &bytes)?;
    Ok((bytes, payload))
}

fn check(
    path: &Path,
    kind: FileKind,
    bytes: &[u8],
) -> Result<std::ops::Range<usize>, EnvelopeError> {
    let len = bytes.len() as u64;
    if bytes.len() < kind.magic.len() || &bytes[..kind.magic.len()] != kind.magic {
        return Err(EnvelopeError::Foreign {
            path: path.into(),
            kind: kind.name,
            magic: String::from_utf8_lossy(kind.magic).into_owned(),
        });
    }
    if bytes.len() < HEAD_LEN + TRAILER_LEN {
        return Err(EnvelopeError::Truncated {
            path: path.into(),
            len,
            reason: "shorter than the header and trailer",
        });
    }
    let found = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if !(kind.oldest_version..=kind.version).contains(&found) {
        return Err(EnvelopeError::Version {
            path: path.into(),
            kind: kind.name,
            found,
            reads: if kind.oldest_version == kind.version {
                kind.version.to_string()
            } else {
                format!("{} to {}", kind.oldest_version, kind.version)
            },
        });
    }
    let end = bytes.len() - TRAILER_LEN;
    let recorded = u64::from_le_bytes(bytes[end..end + 8].try_into().expect("8 bytes"));
    if recorded != end as u64 {
        return Err(EnvelopeError::Truncated {
            path: path.into(),
            len,
            reason: "the recorded length does not match the file",
        });
    }
    let expected = u32::from_le_bytes(bytes[end + 8..].try_into().expect("4 bytes"));
    let found = crc32fast::hash(&bytes[..end + 8]);
    if found != expected {
        return Err(EnvelopeError::Checksum {
            path: path.into(),
            expected,
            found,
        });
    }
    Ok(HEAD_LEN..end)
}

/// Counts the bytes written through it and their CRC-32.
struct Crc32Writer<W> {
    inner: W,
    hasher: crc32fast::Hasher,
    bytes: u64,
}

impl<W> Crc32Writer<W> {
    fn new(inner: W) -> Self {
        Self {
            inner,
            hasher: crc32fast::Hasher::new(),
            bytes: 0,
        }
    }
}

impl<W: Write> Write for Crc32Writer<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KIND: FileKind = FileKind {
        magic: b"LALBTEST",
        name: "test file",
        version: 3,
        oldest_version: 2,
    };

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lalb-envelope-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn round_trip_and_every_defect_by_name() {
        let d = dir("defects");
        let path = d.join("f");
        let n = write_atomic(&path, KIND, |w| w.write_all(b"hello payload")).unwrap();
        let (bytes, payload) = read_checked(&path, KIND).unwrap();
        assert_eq!(n, bytes.len() as u64);
        assert_eq!(&bytes[payload], b"hello payload");
        assert_eq!(version_of(&bytes), Some(3));
        assert_eq!(version_of(&bytes[..11]), None);
        // A file of an older version still read is read, and says which it is.
        let old = d.join("old");
        let older = FileKind { version: 2, ..KIND };
        write_atomic(&old, older, |w| w.write_all(b"old payload")).unwrap();
        let (old_bytes, old_payload) = read_checked(&old, KIND).unwrap();
        assert_eq!(
            (version_of(&old_bytes), &old_bytes[old_payload]),
            (Some(2), &b"old payload"[..])
        );
        let cases: [(&str, Vec<u8>); 5] = [
            ("flipped", {
                let mut b = bytes.clone();
                b[14] ^= 1;
                b
            }),
            ("truncated", bytes[..bytes.len() - 3].to_vec()),
            ("foreign", b"{\"json\": true}".repeat(3)),
            ("future", {
                let mut b = bytes.clone();
                b[8] = 9;
                b
            }),
            ("ancient", {
                let mut b = bytes.clone();
                b[8] = 1;
                b
            }),
        ];
        for (name, content) in cases {
            let p = d.join(name);
            fs::write(&p, &content).unwrap();
            let err = read_checked(&p, KIND).unwrap_err();
            let ok = match name {
                "flipped" => matches!(err, EnvelopeError::Checksum { .. }),
                "truncated" => matches!(err, EnvelopeError::Truncated { .. }),
                "foreign" => matches!(err, EnvelopeError::Foreign { .. }),
                "future" => matches!(err, EnvelopeError::Version { found: 9, .. }),
                _ => err
                    .to_string()
                    .contains("format version 1, this build reads 2 to 3"),
            };
            assert!(ok, "{name}: {err}");
            assert!(
                err.to_string().contains(name),
                "{err} does not name the file"
            );
            assert_eq!(fs::read(&p).unwrap(), content, "{name} was modified");
        }
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_write_failing_half_way_keeps_the_previous_file_and_no_temporary() {
        let d = dir("failed");
        let path = d.join("f");
        write_atomic(&path, KIND, |w| w.write_all(b"first")).unwrap();
        let before = fs::read(&path).unwrap();
        let err = write_atomic(&path, KIND, |w| {
            w.write_all(&[7; 3 << 20])?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("disk full"), "{err}");
        assert_eq!(fs::read(&path).unwrap(), before);
        assert_eq!(
            fs::read_dir(&d).unwrap().count(),
            1,
            "a temporary file was left"
        );
        fs::remove_dir_all(&d).unwrap();
    }
}
