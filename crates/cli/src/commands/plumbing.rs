//! What every command that serves or calls a service shares: the async runtime, the
//! shutdown signals, and the arguments for bearer tokens, TLS and Prometheus metrics. The
//! commands live beside it: `service.rs` (learner, worker, status, checkpoint),
//! `evaluation.rs` (evaluator, eval request|list|show), `cluster.rs` (cluster local).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

pub use neonav_proto::answered;

pub fn runtime() -> Result<tokio::runtime::Runtime> {
    // Only the workers idle and wake, so these hooks mark them and not the blocking pool,
    // whose threads run model inference and checkpoint writes on glibc like the trainer.
    tokio::runtime::Builder::new_multi_thread()
        .on_thread_park(crate::allocator::mark_runtime_worker)
        .on_thread_unpark(crate::allocator::mark_runtime_worker)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// `--metrics-listen`: where Prometheus scrapes `/metrics`.
#[derive(Args, Clone, Debug, Default)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics over HTTP on this address (e.g. 0.0.0.0:9100).
    #[arg(long)]
    pub metrics_listen: Option<std::net::SocketAddr>,
}

impl MetricsArgs {
    /// Installs the exporter; call from inside the runtime.
    pub fn install(&self) -> Result<()> {
        if let Some(addr) = self.metrics_listen {
            metrics_exporter_prometheus::PrometheusBuilder::new()
                .with_http_listener(addr)
                .install()
                .with_context(|| format!("cannot serve metrics on {addr}"))?;
            tracing::info!(%addr, "Prometheus metrics at /metrics");
        }
        Ok(())
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM; Ctrl-C only");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// `--token` (or `NEONAV_TOKEN`) and `--tls-ca` (or `NEONAV_TLS_CA`).
#[derive(Args, Clone, Debug, Default)]
pub struct Auth {
    /// Bearer token: servers require it of callers, clients send it.
    #[arg(long, env = "NEONAV_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// PEM file of the certificate authority to trust for `https://` services.
    #[arg(long, env = "NEONAV_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
}

impl Auth {
    pub fn ca_pem(&self) -> Result<Option<Vec<u8>>> {
        self.tls_ca
            .as_ref()
            .map(|p| {
                std::fs::read(p).with_context(|| format!("cannot read --tls-ca {}", p.display()))
            })
            .transpose()
    }

    /// How to reach the service at `url` as this caller.
    pub fn remote(&self, url: &str) -> Result<neonav_proto::Remote> {
        Ok(neonav_proto::Remote::new(url, self.token.clone()).with_tls_ca(self.ca_pem()?))
    }
}

/// `--tls-cert` and `--tls-key` of a server (both, or neither for plaintext).
#[derive(Args, Clone, Debug, Default)]
pub struct ServerTlsArgs {
    /// PEM certificate chain to serve TLS with.
    #[arg(long, env = "NEONAV_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "NEONAV_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

impl ServerTlsArgs {
    pub fn load(&self) -> Result<Option<neonav_proto::auth::ServerTls>> {
        let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) else {
            return Ok(None);
        };
        Ok(Some(neonav_proto::auth::ServerTls {
            cert_pem: std::fs::read(cert)
                .with_context(|| format!("cannot read --tls-cert {}", cert.display()))?,
            key_pem: std::fs::read(key)
                .with_context(|| format!("cannot read --tls-key {}", key.display()))?,
        }))
    }
}
