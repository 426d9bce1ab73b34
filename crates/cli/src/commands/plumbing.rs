//! What every command that serves or calls a service shares: the async runtime, the
//! shutdown signals, and the arguments for bearer tokens, TLS and Prometheus metrics. The
//! commands live beside it: `service.rs` (learner, worker, status, checkpoint),
//! `evaluation.rs` (evaluator, eval request|list|show), `cluster.rs` (cluster local).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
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

/// Resolves on Ctrl-C or SIGTERM, caught from the moment this is called rather than from
/// the future's first poll. Until a process listens, these signals end it at once (their
/// default action): a learner told to stop before its serve loop polled would die
/// without its final checkpoint, and `cluster local` would leave its children running.
/// So every command calls this before it announces itself or starts anything.
pub fn stop_signal(
    rt: &tokio::runtime::Runtime,
) -> Result<impl std::future::Future<Output = ()> + Send + 'static> {
    let _inside = rt.enter();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).context("cannot listen for SIGTERM")?;
        let mut interrupt = signal(SignalKind::interrupt()).context("cannot listen for Ctrl-C")?;
        Ok(async move {
            tokio::select! {
                _ = term.recv() => {}
                _ = interrupt.recv() => {}
            }
        })
    }
    #[cfg(not(unix))]
    {
        Ok(async {
            let _ = tokio::signal::ctrl_c().await;
        })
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

/// A server's consent to the documentation's example token.
#[derive(Args, Clone, Debug, Default)]
pub struct ExampleTokenArgs {
    /// Accept the example token `change-me` (anyone can read it): only with --listen on a
    /// loopback address, for trying the service out on one machine.
    #[arg(long)]
    pub insecure_example_token: bool,
}

impl ExampleTokenArgs {
    /// Refuses `tokens` holding the example token, unless it was allowed and `listen` is a
    /// loopback address.
    pub fn check(&self, tokens: &neonav_proto::auth::Tokens, listen: &str) -> Result<()> {
        if !tokens.holds_example() {
            return Ok(());
        }
        let loopback = listen
            .parse::<std::net::SocketAddr>()
            .is_ok_and(|a| a.ip().is_loopback());
        match (self.insecure_example_token, loopback) {
            (true, true) => {
                tracing::warn!(%listen, "serving with the example token; anyone who has read the docs can call this service");
                Ok(())
            }
            (true, false) => bail!(
                "--insecure-example-token is only for a loopback --listen (127.0.0.1:PORT or [::1]:PORT), not {listen}; create a token of your own (openssl rand -hex 32)"
            ),
            (false, _) => bail!(
                "a token is the example {:?}, which anyone can read; create one of your own (openssl rand -hex 32), or pass --insecure-example-token with a loopback --listen",
                neonav_proto::auth::EXAMPLE_TOKEN
            ),
        }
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
