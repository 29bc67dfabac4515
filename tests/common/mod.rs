//! Helpers shared by the tests that talk over loopback: free ports, the real binary as a
//! process with its log, its Prometheus endpoint, bounded waits. Each test file uses a part.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A loopback TCP port free at the time of the call, below the kernel's ephemeral range. A
/// port the kernel hands out (`bind` to port 0) can be taken, before the role under test binds
/// it, as the local port of another role's outgoing connection; ports below the range never
/// are. Ports go out in turn from an offset of the process id, so no two calls of a test binary
/// return the same one.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let ephemeral_low: u32 = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|r| r.split_whitespace().next()?.parse().ok())
        .unwrap_or(32768);
    let low = 10_000.min(ephemeral_low.saturating_sub(1_000)).max(1_024);
    let span = ephemeral_low.saturating_sub(low).max(1);
    let offset = std::process::id() * 7;
    for _ in 0..span {
        let port = low + (offset + NEXT.fetch_add(1, Ordering::Relaxed)) % span;
        let port = u16::try_from(port).expect("ports below the ephemeral range fit u16");
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free loopback port in {low}..{ephemeral_low}");
}

/// The fingerprint of the default simulator settings, as reports carry it.
pub fn default_sim_digest() -> String {
    lalb_actor::sim::SimConfig::default().digest()
}

/// The real binary run with `args`, to its end.
pub fn lalb(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(args)
        .output()
        .expect("run lalb")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs the binary and asserts it succeeded.
pub fn lalb_ok(args: &[&str]) -> Output {
    let o = lalb(args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    o
}

/// Runs the binary, asserts it succeeded, and parses its one JSON object.
pub fn lalb_json(args: &[&str]) -> serde_json::Value {
    let o = lalb_ok(args);
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{args:?}: {e}"))
}

/// An empty directory of this test process named after `name`.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lalb-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The run's CA and credentials, made by the real `lalb certs` in `dir/certs`: replay,
/// learner, eval, the shared actor, and actor-0 .. actor-(actors-1).
pub fn certs(dir: &Path, actors: u32) -> PathBuf {
    let out = dir.join("certs");
    let o = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(["certs", "--out", out.to_str().unwrap(), "--actors"])
        .arg(actors.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "lalb certs: {o:?}");
    out
}

/// A small run: 40-step episodes, 16-16 networks, minibatches of 16, one update per env step.
pub fn small_config(dir: &Path, run_id: &str) -> PathBuf {
    let path = dir.join("small.toml");
    std::fs::write(
        &path,
        format!(
            "[train]\nseed = 5\n\
             [service]\nrun_id = \"{run_id}\"\npublish_interval_opt_steps = 10\n\
             latest_policy_timeout_s = 0.5\nprogress_interval_s = 1\n\
             [sim]\nmax_env_steps = 40\n\
             [replay]\ncapacity = 20000\nwarmup_episodes = 2\n\
             [replay.rate_limiter]\nlead_episodes = 2.5\n\
             [learner]\nhidden = [16, 16]\nbatch_size = 16\nthreads = 1\n"
        ),
    )
    .unwrap();
    path
}

/// Fetches `http://127.0.0.1:PORT/metrics`; `None` while the process is not serving yet.
pub fn scrape(port: u16) -> Option<String> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .ok()?;
    let mut body = String::new();
    s.read_to_string(&mut body).ok()?;
    body.starts_with("HTTP/1.1 200").then_some(body)
}

/// The value of an unlabelled sample, or the sum over a labelled family's samples.
pub fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter(|l| {
            l.strip_prefix(name)
                .is_some_and(|rest| rest.starts_with(' ') || rest.starts_with('{'))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

pub fn spawn(name: &str, dir: &Path, args: &[&str]) -> Proc {
    let log = dir.join(format!("{name}.log"));
    let child = Command::new(env!("CARGO_BIN_EXE_lalb"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {name}: {e}"));
    Proc {
        name: name.into(),
        child,
        log,
    }
}

impl Proc {
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn sigterm(&self) {
        let ok = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -TERM {}", self.name);
    }

    /// Waits for the exit, bounded; kills and fails on a hang.
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            if start.elapsed() > limit {
                let _ = self.child.kill();
                panic!(
                    "{} did not exit within {limit:?}:\n{}",
                    self.name,
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends SIGTERM to every process, then waits for each to exit with code 0.
pub fn sigterm_all(procs: &mut [Proc]) {
    for p in procs.iter() {
        p.sigterm();
    }
    for p in procs.iter_mut() {
        let status = p.wait(Duration::from_secs(60));
        assert!(
            status.success(),
            "{} exited with {status}:\n{}",
            p.name,
            p.log()
        );
    }
}

/// Asserts that a command failed and that its error says each of `says`.
pub fn refused(o: &std::process::Output, says: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && says.iter().all(|s| err.contains(s)),
        "wanted a failure saying {says:?}:\n{err}"
    );
}

/// Polls until `done` holds, at most `limit`; fails with the processes' logs.
pub fn wait_until(limit: Duration, procs: &[&Proc], mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > limit {
            let logs: Vec<String> = procs
                .iter()
                .map(|p| format!("--- {}\n{}", p.name, p.log()))
                .collect();
            panic!("condition not met within {limit:?}\n{}", logs.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Copies the directory `from` with everything in it to `to`.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}
