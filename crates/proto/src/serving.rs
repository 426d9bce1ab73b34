//! Serving one neonav service the same way everywhere: `grpc.health.v1` (serving) and
//! server reflection (`v1` and `v1alpha`) beside it, the bearer-token check in front of it, message limits,
//! HTTP/2 windows and keepalive (so that streams of peers that vanished are closed), optional
//! TLS, and graceful shutdown when `shutdown` resolves: health turns NOT_SERVING, and open
//! connections get `DRAIN_DEADLINE` to finish before they are dropped, so that a client
//! that never hangs up cannot keep a stopping server alive.

use std::convert::Infallible;
use std::future::Future;

use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::body::Body;
use tonic::codegen::{Service, http};
use tonic::server::NamedService;

use crate::auth::{RoleGate, ServerTls, Tokens};
use crate::{CONNECTION_WINDOW_BYTES, STREAM_WINDOW_BYTES};

/// After shutdown is asked for, how long open calls may go on before the server stops anyway.
pub const DRAIN_DEADLINE: std::time::Duration = std::time::Duration::from_secs(10);

/// The stream a server-streaming RPC answers with, in every neonav service.
pub type ResponseStream<T> =
    std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<T, tonic::Status>> + Send + 'static>>;

#[derive(Debug, thiserror::Error)]
#[error("cannot serve on {addr}: {reason}")]
pub struct ServeError {
    pub addr: String,
    pub reason: String,
}

/// Serves `service` (with its message limits already set) on `listener`.
pub async fn serve<S>(
    service: S,
    tls: Option<&ServerTls>,
    tokens: Tokens,
    listener: TcpListener,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServeError>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>
        + NamedService
        + Clone
        + Send
        + Sync
        + 'static,
    S::Future: Send + 'static,
{
    let addr = listener
        .local_addr()
        .map(|a| a.to_string())
        .unwrap_or_else(|_| "?".into());
    let fail = |reason: String| ServeError {
        addr: addr.clone(),
        reason,
    };
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<S>().await;
    // Reflection in both versions: `v1` for current clients, `v1alpha` for the many that
    // speak only it (Python's grpcio-reflection, older grpcurl and GUI clients).
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(crate::v1::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1alpha = reflection()
        .build_v1alpha()
        .map_err(|e| fail(e.to_string()))?;
    let reflection = reflection().build_v1().map_err(|e| fail(e.to_string()))?;
    let mut server = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        server = server
            .tls_config(tls.config())
            .map_err(|e| fail(format!("TLS: {e}")))?;
    }
    tracing::info!(%addr, service = S::NAME, tls = tls.is_some(), auth = !tokens.is_open(), "serving");
    let (draining, drain_started) = tokio::sync::oneshot::channel::<()>();
    let shutdown = async move {
        shutdown.await;
        health.set_not_serving::<S>().await;
        let _ = draining.send(());
    };
    let deadline = async move {
        // Without a shutdown the deadline never comes.
        if drain_started.await.is_ok() {
            tokio::time::sleep(DRAIN_DEADLINE).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    let serving = server
        .tcp_nodelay(true)
        .tcp_keepalive(Some(crate::KEEPALIVE_INTERVAL))
        .http2_keepalive_interval(Some(crate::KEEPALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(crate::KEEPALIVE_TIMEOUT))
        .initial_stream_window_size(STREAM_WINDOW_BYTES)
        .initial_connection_window_size(CONNECTION_WINDOW_BYTES)
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(RoleGate::new(service, tokens))
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown);
    tokio::select! {
        served = serving => served.map_err(|e| fail(e.to_string())),
        _ = deadline => {
            tracing::warn!(%addr, deadline_s = DRAIN_DEADLINE.as_secs(), "calls still open at the drain deadline; closing them");
            Ok(())
        }
    }
}
