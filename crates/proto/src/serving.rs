//! Serving one neonav service the same way everywhere: `grpc.health.v1` (serving) and
//! server reflection beside it, the bearer-token check in front of it, message limits,
//! HTTP/2 windows, optional TLS, and graceful shutdown when `shutdown` resolves.

use std::convert::Infallible;
use std::future::Future;

use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::body::Body;
use tonic::codegen::{Service, http};
use tonic::server::NamedService;
use tonic::service::interceptor::InterceptedService;

use crate::auth::{RequireToken, ServerTls};
use crate::{CONNECTION_WINDOW_BYTES, STREAM_WINDOW_BYTES};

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
    token: Option<String>,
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
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| fail(e.to_string()))?;
    let mut server = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        server = server
            .tls_config(tls.config())
            .map_err(|e| fail(format!("TLS: {e}")))?;
    }
    tracing::info!(%addr, service = S::NAME, tls = tls.is_some(), auth = token.is_some(), "serving");
    server
        .tcp_nodelay(true)
        .initial_stream_window_size(STREAM_WINDOW_BYTES)
        .initial_connection_window_size(CONNECTION_WINDOW_BYTES)
        .add_service(health_service)
        .add_service(reflection)
        .add_service(InterceptedService::new(service, RequireToken::new(token)))
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await
        .map_err(|e| fail(e.to_string()))
}
