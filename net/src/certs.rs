//! The run's certificate authority and one credential per role.
//!
//! ```text
//! DIR/ca.crt, DIR/ca.key        the run's CA (the key signs credentials; keep it off the hosts)
//! DIR/replay/                   the router's: its certificate names the --router-host names
//! DIR/learner/, DIR/eval/       one each
//! DIR/actor/                    shared by every actor started with --id auto (compose's replicas);
//!                               the router admits it only where no actor-N exists
//! DIR/actor-N/                  actor id N only, for actors started one by one
//! ```
//!
//! Each credential directory holds `ca.crt`, `cert.pem`, `key.pem` (mode 600) and
//! `credential.toml`, and is all that role's host needs. Credentials already there are kept;
//! `--renew` issues them all again from the same CA.

use std::io::Write;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

use crate::NetError;
use crate::security::{CA_CERT, CERT, CREDENTIAL_FILE, CredentialInfo, KEY, NetRole, unix_now};

type Result<T, E = NetError> = std::result::Result<T, E>;

/// What `make` is asked for.
#[derive(Clone, Debug)]
pub struct CertsOptions {
    /// Directory for the CA and the credentials (made if absent; what is there is kept).
    pub out: PathBuf,
    /// Also make actor-0 .. actor-(N-1), each bound to its actor id.
    pub actors: u32,
    /// The names the router is reached by; empty: localhost, 127.0.0.1, replay.
    pub router_hosts: Vec<String>,
    /// Days each credential's certificate is valid.
    pub days: u32,
    /// Issue every credential again, with new keys, from the same CA.
    pub renew: bool,
}

/// What happened to one credential directory.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Made {
        dir: PathBuf,
        expires: String,
    },
    Kept {
        dir: PathBuf,
    },
    /// The router's, kept, admitting actor-0 .. actor-`last` now.
    KeptAdmitting {
        dir: PathBuf,
        last: u32,
    },
}

/// What `make` did: the CA, each credential, where the CA's key is.
#[derive(Clone, Debug)]
pub struct CertsReport {
    pub ca_cert: PathBuf,
    pub ca_made: bool,
    pub credentials: Vec<Outcome>,
    pub ca_key: PathBuf,
}

impl std::fmt::Display for CertsReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let verb = if self.ca_made { "made" } else { "kept" };
        writeln!(f, "{verb} {}", self.ca_cert.display())?;
        let mut made = 0;
        for c in &self.credentials {
            match c {
                Outcome::Made { dir, expires } => {
                    made += 1;
                    writeln!(f, "made {} (until {expires})", dir.display())?;
                }
                Outcome::Kept { dir } => writeln!(f, "kept {}", dir.display())?,
                Outcome::KeptAdmitting { dir, last } => writeln!(
                    f,
                    "kept {} (now admits actor-0 .. actor-{last})",
                    dir.display()
                )?,
            }
        }
        writeln!(
            f,
            "{made} credential(s) made. Give each host its role's directory only; keep {} off them.",
            self.ca_key.display()
        )
    }
}

/// The most per-actor credentials one command makes.
const MAX_ACTOR_CREDENTIALS: u32 = 10_000;
const CA_DAYS: u32 = 3650;
const DAY_S: u64 = 86_400;

/// Makes (or keeps) the run's CA in `args.out` and one credential per role (`lalb certs`).
pub fn make(args: &CertsOptions) -> Result<CertsReport> {
    if args.actors > MAX_ACTOR_CREDENTIALS {
        return Err(NetError::flag(
            "--actors",
            args.actors,
            format!("at most {MAX_ACTOR_CREDENTIALS}"),
        ));
    }
    if !(1..=CA_DAYS).contains(&args.days) {
        return Err(NetError::flag(
            "--days",
            args.days,
            format!("give 1 to {CA_DAYS} (the CA's own validity)"),
        ));
    }
    let hosts = if args.router_hosts.is_empty() {
        vec!["localhost".into(), "127.0.0.1".into(), "replay".into()]
    } else {
        args.router_hosts.clone()
    };
    for h in &hosts {
        check_host(h)?;
    }
    let out = &args.out;
    if out.exists() && !out.is_dir() {
        return Err(NetError::flag("--out", out.display(), "not a directory"));
    }
    make_private_dir(out)?;
    let (ca, made_ca) = certificate_authority(out)?;
    // The CA's certificate goes beside every credential issued.
    let ca_path = out.join(CA_CERT);
    let ca_pem = std::fs::read(&ca_path).map_err(NetError::file("reading", &ca_path))?;
    let mut outcomes = Vec::new();

    let mut wanted = vec![
        (NetRole::Replay.as_str().to_owned(), NetRole::Replay, None),
        (NetRole::Learner.as_str().to_owned(), NetRole::Learner, None),
        (NetRole::Actor.as_str().to_owned(), NetRole::Actor, None),
        (NetRole::Eval.as_str().to_owned(), NetRole::Eval, None),
    ];
    wanted.extend((0..args.actors).map(|i| (format!("actor-{i}"), NetRole::Actor, Some(i))));
    // The router admits every per-actor credential there is, made now or before.
    let actor_credentials = (0..)
        .take_while(|i| {
            out.join(format!("actor-{i}"))
                .join(CREDENTIAL_FILE)
                .is_file()
        })
        .count() as u32;
    let actor_credentials = actor_credentials.max(args.actors);

    for (name, role, actor_id) in &wanted {
        let dir = out.join(name);
        let existing = dir.join(CREDENTIAL_FILE);
        let mut info = CredentialInfo {
            name: name.clone(),
            role: *role,
            actor_id: *actor_id,
            actor_credentials: (*role == NetRole::Replay).then_some(actor_credentials),
            expires: String::new(),
            expires_unix: 0,
        };
        if existing.is_file() && !args.renew {
            if *role == NetRole::Replay {
                // Keep its certificate; only the list of per-actor credentials it admits grows.
                let text = std::fs::read_to_string(&existing)
                    .map_err(NetError::file("reading", &existing))?;
                let old: CredentialInfo = toml::from_str(&text).map_err(|e| NetError::Pem {
                    path: existing.clone(),
                    what: "not a credential file",
                    source: e.into(),
                })?;
                if old.actor_credentials != info.actor_credentials {
                    info.expires = old.expires;
                    info.expires_unix = old.expires_unix;
                    write_file(&existing, credential_toml(&info)?.as_bytes(), 0o644)?;
                    outcomes.push(Outcome::KeptAdmitting {
                        dir,
                        last: actor_credentials.saturating_sub(1),
                    });
                    continue;
                }
            }
            outcomes.push(Outcome::Kept { dir });
            continue;
        }
        let sans = if *role == NetRole::Replay {
            hosts.clone()
        } else {
            Vec::new()
        };
        issue(&ca, &ca_pem, &dir, &mut info, sans, args.days)?;
        outcomes.push(Outcome::Made {
            dir,
            expires: info.expires,
        });
    }
    Ok(CertsReport {
        ca_cert: ca_path,
        ca_made: made_ca,
        credentials: outcomes,
        ca_key: out.join("ca.key"),
    })
}

/// A router name as a certificate can hold it: an IP address or a DNS name.
fn check_host(host: &str) -> Result<()> {
    let dns = !host.is_empty()
        && host.len() <= 253
        && host.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !label.starts_with('-')
                && !label.ends_with('-')
        });
    if dns || host.parse::<std::net::IpAddr>().is_ok() {
        Ok(())
    } else {
        Err(NetError::flag(
            "--router-host",
            format!("{host:?}"),
            "give a DNS name (replay, node1.example.org) or an IP address",
        ))
    }
}

/// The CA in `out`, made if neither of its files is there.
fn certificate_authority(out: &Path) -> Result<(Issuer<'static, KeyPair>, bool)> {
    let (cert_path, key_path) = (out.join(CA_CERT), out.join("ca.key"));
    match (cert_path.is_file(), key_path.is_file()) {
        (true, true) => {
            let key_pem =
                std::fs::read_to_string(&key_path).map_err(NetError::file("reading", &key_path))?;
            let key = KeyPair::from_pem(&key_pem).map_err(|e| NetError::Pem {
                path: key_path.clone(),
                what: "not a private key",
                source: e.into(),
            })?;
            let cert_pem = std::fs::read_to_string(&cert_path)
                .map_err(NetError::file("reading", &cert_path))?;
            let issuer = Issuer::from_ca_cert_pem(&cert_pem, key).map_err(|e| NetError::Pem {
                path: cert_path.clone(),
                what: "not a CA certificate",
                source: e.into(),
            })?;
            Ok((issuer, false))
        }
        (false, false) => {
            let key = KeyPair::generate().map_err(issuing("generating the CA key"))?;
            let mut params = CertificateParams::default();
            params.distinguished_name = rcgen::DistinguishedName::new();
            params
                .distinguished_name
                .push(DnType::CommonName, "lalb run CA");
            params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
            params.key_usages = vec![
                KeyUsagePurpose::KeyCertSign,
                KeyUsagePurpose::CrlSign,
                KeyUsagePurpose::DigitalSignature,
            ];
            set_validity(&mut params, CA_DAYS);
            let cert = params
                .self_signed(&key)
                .map_err(issuing("signing the CA certificate"))?;
            write_file(&key_path, key.serialize_pem().as_bytes(), 0o600)?;
            write_file(&cert_path, cert.pem().as_bytes(), 0o644)?;
            Ok((Issuer::new(params, key), true))
        }
        (has_cert, _) => {
            let (there, missing) = if has_cert {
                (&cert_path, &key_path)
            } else {
                (&key_path, &cert_path)
            };
            Err(NetError::flag(
                "--out",
                out.display(),
                format!(
                    "{} is there but {} is not; restore it, or give --out a new directory for a new CA",
                    there.display(),
                    missing.display()
                ),
            ))
        }
    }
}

/// Issues `info`'s credential into `dir`: a new key, a certificate of the CA, the CA's
/// certificate beside them, and `credential.toml`.
fn issue(
    ca: &Issuer<'static, KeyPair>,
    ca_pem: &[u8],
    dir: &Path,
    info: &mut CredentialInfo,
    sans: Vec<String>,
    days: u32,
) -> Result<()> {
    let key = KeyPair::generate().map_err(issuing(format!("generating {}'s key", info.name)))?;
    let mut params =
        CertificateParams::new(sans).map_err(issuing(format!("{}'s names", info.name)))?;
    params.distinguished_name = rcgen::DistinguishedName::new();
    params
        .distinguished_name
        .push(DnType::CommonName, info.name.as_str());
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    // Every role is a TLS client of the router; the router is also its listener.
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
    if info.role == NetRole::Replay {
        params
            .extended_key_usages
            .push(ExtendedKeyUsagePurpose::ServerAuth);
    }
    params.use_authority_key_identifier_extension = true;
    let expires_unix = set_validity(&mut params, days);
    let cert = params
        .signed_by(&key, ca)
        .map_err(issuing(format!("signing {}'s certificate", info.name)))?;
    info.expires_unix = expires_unix;
    info.expires = date(expires_unix);
    make_private_dir(dir)?;
    write_file(&dir.join(KEY), key.serialize_pem().as_bytes(), 0o600)?;
    write_file(&dir.join(CERT), cert.pem().as_bytes(), 0o644)?;
    write_file(&dir.join(CA_CERT), ca_pem, 0o644)?;
    write_file(
        &dir.join(CREDENTIAL_FILE),
        credential_toml(info)?.as_bytes(),
        0o644,
    )
}

fn credential_toml(info: &CredentialInfo) -> Result<String> {
    Ok(format!(
        "# Made by `lalb certs`: the {} credential of a lalb run (read by --credentials).\n{}",
        info.role.as_str(),
        toml::to_string(info)?
    ))
}

/// Valid from midnight UTC yesterday (a host whose clock is a little behind still accepts
/// it) to midnight `days` from today; returns the end in seconds since 1970.
fn set_validity(params: &mut CertificateParams, days: u32) -> u64 {
    let today = unix_now() / DAY_S;
    let at = |day: u64| {
        let (y, m, d) = civil_from_days(day as i64);
        rcgen::date_time_ymd(y, m, d)
    };
    let end = today + u64::from(days);
    params.not_before = at(today - 1);
    params.not_after = at(end);
    end * DAY_S
}

/// `YYYY-MM-DD` of a time in seconds since 1970 (UTC).
fn date(unix: u64) -> String {
    let (y, m, d) = civil_from_days((unix / DAY_S) as i64);
    format!("{y:04}-{m:02}-{d:02}")
}

/// The calendar date of a day count since 1970-01-01 (proleptic Gregorian; H. Hinnant's
/// algorithm).
fn civil_from_days(days: i64) -> (i32, u8, u8) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y as i32, m as u8, d as u8)
}

fn make_private_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(NetError::file("creating", dir))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .map_err(NetError::file("setting the permissions of", dir))?;
    }
    Ok(())
}

/// Writes `bytes` to `path` with `mode`, through a file beside it renamed over it
/// (`envelope::commit`), so an interrupted run leaves the old file or the new one, never half
/// of one.
fn write_file(path: &Path, bytes: &[u8], mode: u32) -> Result<()> {
    lalb_envelope::commit(path, |tmp| {
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            options.mode(mode);
        }
        #[cfg(not(unix))]
        let _ = mode;
        let mut file = options.open(tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        Ok(bytes.len() as u64)
    })?;
    Ok(())
}

/// `lalb certs --out OUT --actors N` with the defaults, for other modules' tests.
#[cfg(test)]
pub(crate) fn make_for_tests(out: &Path, actors: u32) -> Result<()> {
    make(&CertsOptions {
        out: out.to_owned(),
        actors,
        router_hosts: Vec::new(),
        days: 365,
        renew: false,
    })
    .map(drop)
}

/// The error of making a key or a certificate, for `map_err`.
fn issuing(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> NetError {
    let what = what.into();
    move |source| NetError::Issue { what, source }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn days_since_1970_are_calendar_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(59), (1970, 3, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(20_808), (2026, 12, 21));
        assert_eq!(date(20_808 * DAY_S + 3_600), "2026-12-21");
    }

    #[test]
    fn router_hosts_are_names_or_addresses() {
        for ok in ["replay", "node1.example.org", "127.0.0.1", "::1", "a-b"] {
            assert!(check_host(ok).is_ok(), "{ok}");
        }
        for bad in ["", "-a", "a..b", "tls/replay:7447", "host name", "a_b"] {
            let err = check_host(bad).unwrap_err().to_string();
            assert!(err.contains(&format!("{bad:?}")), "{err}");
        }
    }
}
