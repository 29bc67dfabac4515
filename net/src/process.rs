//! The process's edges besides Zenoh: Prometheus metrics over HTTP, and Ctrl-C and SIGTERM
//! turned into a shutdown signal.

use std::net::SocketAddr;

use prometheus::{Encoder, Registry, TextEncoder};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::NetError;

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
