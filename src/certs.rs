//! `lalb certs`: the run's certificate authority and one credential per role
//! (`lalb_net::certs`, where the layout of the directory is described).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use lalb_net::certs::CertsOptions;

#[derive(Args)]
pub struct CertsArgs {
    /// Directory for the CA and the credentials (made if absent; what is there is kept).
    #[arg(long)]
    out: PathBuf,
    /// Also make actor-0 .. actor-(N-1), each bound to its actor id (the shared `actor`
    /// credential is always made).
    #[arg(long, default_value_t = 0)]
    actors: u32,
    /// A name the router is reached by: the host of the other roles' `--connect
    /// tls/HOST:PORT` (repeatable) [default: localhost, 127.0.0.1, replay].
    #[arg(long = "router-host")]
    router_hosts: Vec<String>,
    /// Days each credential's certificate is valid (the CA's: 10 years).
    #[arg(long, default_value_t = 365)]
    days: u32,
    /// Issue every credential again, with new keys, from the same CA (rotation).
    #[arg(long)]
    renew: bool,
}

pub fn run(args: CertsArgs) -> Result<()> {
    let report = lalb_net::certs::make(&CertsOptions {
        out: args.out,
        actors: args.actors,
        router_hosts: args.router_hosts,
        days: args.days,
        renew: args.renew,
    })?;
    print!("{report}");
    Ok(())
}
