//! The process's edges besides Zenoh: Prometheus metrics over HTTP, Ctrl-C and SIGTERM
//! turned into a shutdown signal, and a role's process around both.

use std::net::SocketAddr;

use prometheus::{Encoder, Registry, TextEncoder};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::{Exposure, NetError, NetRole, SessionOptions, security};

/// What a role process is given to run with: its open session, the registry its metrics
/// go in (served when an address was given), the shutdown signal and what the session
/// exposes.
pub struct RoleProcess {
    pub session: zenoh::Session,
    pub registry: Registry,
    pub shutdown: CancellationToken,
    pub exposure: Exposure,
}

/// The runtime a lalb process runs its network side on: two worker threads, time and I/O.
pub fn runtime() -> Result<tokio::runtime::Runtime, NetError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| NetError::Process {
            what: "starting the runtime",
            reason: e.to_string(),
        })
}

/// Runs one role as a process: the [`runtime`], the shutdown signal on Ctrl-C and
/// SIGTERM, `role`'s session for run `run`, then `/metrics` at `metrics` (the session first:
/// once `/metrics` answers, the process is on the network). Runs `role` to its end, logs
/// what it returned and closes the session.
pub fn serve_role<F, Fut, T, E>(
    options: &SessionOptions,
    net_role: NetRole,
    run: &str,
    metrics: Option<&str>,
    role: F,
) -> Result<(), E>
where
    F: FnOnce(RoleProcess) -> Fut,
    Fut: std::future::Future<Output = Result<T, E>>,
    T: std::fmt::Debug,
    E: From<NetError>,
{
    let process = |what, e: &dyn std::fmt::Display| NetError::Process {
        what,
        reason: e.to_string(),
    };
    runtime()?.block_on(async {
        let shutdown = shutdown_on_signals();
        let (session, exposure) = crate::open_session(options, net_role, run).await?;
        let registry = Registry::new();
        security::register(&registry).map_err(|e| process("registering metrics", &e))?;
        if let Some(addr) = metrics {
            serve_metrics(addr, registry.clone(), shutdown.clone()).await?;
        }
        let report = role(RoleProcess {
            session: session.clone(),
            registry,
            shutdown,
            exposure,
        })
        .await?;
        tracing::info!("stopped: {report:?}");
        session
            .close()
            .await
            .map_err(|e| process("closing the session", &crate::zenoh_error(e)))?;
        Ok(())
    })
}

/// Serves `registry` as Prometheus text at `http://ADDR/metrics` until `shutdown` is cancelled.
/// Returns the bound address (port 0 picks a free one).
pub async fn serve_metrics(
    addr: &str,
    registry: Registry,
    shutdown: CancellationToken,
) -> Result<SocketAddr, NetError> {
    let socket: SocketAddr = addr.parse().map_err(|_| {
        let reason = match addr.rsplit_once(':').map(|(_, port)| port.parse::<u64>()) {
            Some(Ok(port)) if port > 65535 => format!("port {port} is above 65535"),
            _ => "expected HOST:PORT, e.g. 127.0.0.1:9464".to_owned(),
        };
        NetError::flag("metrics address", format!("{addr:?}"), reason)
    })?;
    let bind = |source| NetError::Bind {
        addr: addr.to_owned(),
        source,
    };
    let listener = TcpListener::bind(socket).await.map_err(bind)?;
    let bound = listener.local_addr().map_err(bind)?;
    let app = axum::Router::new()
        .route(
            "/metrics",
            axum::routing::get(move || {
                let registry = registry.clone();
                async move { metrics_text(&registry) }
            }),
        )
        .fallback(|| async {
            (
                axum::http::StatusCode::NOT_FOUND,
                [(axum::http::header::CONNECTION, "close")],
                "lalb serves GET /metrics\n",
            )
        });
    tokio::spawn(async move {
        let stopped = async move { shutdown.cancelled().await };
        if let Err(e) = axum::serve(listener, app)
            .with_graceful_shutdown(stopped)
            .await
        {
            tracing::warn!("metrics endpoint: {e}");
        }
    });
    tracing::info!("metrics at http://{bound}/metrics");
    Ok(bound)
}

/// The registry as Prometheus text. Each answer closes its connection: a scrape every few
/// seconds costs nothing to reconnect, and no idle connection holds a task.
fn metrics_text(registry: &Registry) -> axum::response::Response {
    use axum::http::{StatusCode, header};
    use axum::response::IntoResponse;
    let encoder = TextEncoder::new();
    let mut body = Vec::new();
    match encoder.encode(&registry.gather(), &mut body) {
        Ok(()) => (
            [
                (header::CONTENT_TYPE, encoder.format_type().to_owned()),
                (header::CONNECTION, "close".to_owned()),
            ],
            body,
        )
            .into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

/// A shutdown signal: cancelled on Ctrl-C or SIGTERM (or when cancelled directly).
pub fn shutdown_on_signals() -> CancellationToken {
    let token = CancellationToken::new();
    let signal = token.clone();
    tokio::spawn(async move {
        let name = wait_for_signal().await;
        tracing::info!("{name}: shutting down");
        signal.cancel();
    });
    token
}

async fn wait_for_signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).expect("installing the SIGTERM handler");
        tokio::select! {
            _ = tokio::signal::ctrl_c() => "Ctrl-C",
            _ = term.recv() => "SIGTERM",
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "Ctrl-C"
    }
}
