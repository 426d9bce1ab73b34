//! Reaching a service and proving who calls. With a token configured, every server requires
//! `authorization: Bearer <token>` on its neonav services (health and reflection stay open
//! for probes and `grpcurl list`); a call without it, or with another token, fails with
//! UNAUTHENTICATED. Clients attach the token to every request.

use std::time::Duration;

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Request, Status};

use crate::MAX_MESSAGE_BYTES;
use crate::v1::evaluator_client::EvaluatorClient;
use crate::v1::learner_client::LearnerClient;

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("{url}: not a valid address: {reason}")]
    Url { url: String, reason: String },
    #[error("cannot reach {url}: {reason}")]
    Connect { url: String, reason: String },
    #[error("the token may hold only visible ASCII characters")]
    Token,
}

/// Adds the bearer token (if any) to each request.
#[derive(Debug, Clone)]
pub struct AttachToken(Option<MetadataValue<Ascii>>);

impl Interceptor for AttachToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert("authorization", v.clone());
        }
        Ok(request)
    }
}

/// Server side: lets a request through only with the expected bearer token (or always,
/// when none is configured).
#[derive(Debug, Clone)]
pub struct RequireToken(Option<String>);

impl RequireToken {
    pub fn new(token: Option<String>) -> Self {
        Self(token.map(|t| format!("Bearer {t}")))
    }
}

impl Interceptor for RequireToken {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.0 else {
            return Ok(request);
        };
        match request.metadata().get("authorization") {
            Some(v) if v.as_bytes() == expected.as_bytes() => Ok(request),
            Some(_) => Err(Status::unauthenticated("authorization: wrong bearer token")),
            None => Err(Status::unauthenticated(
                "authorization: a bearer token is required",
            )),
        }
    }
}

/// A server's TLS certificate chain and key (PEM); read by the binaries from files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerTls {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
}

impl ServerTls {
    pub fn config(&self) -> tonic::transport::ServerTlsConfig {
        tonic::transport::ServerTlsConfig::new().identity(tonic::transport::Identity::from_pem(
            &self.cert_pem,
            &self.key_pem,
        ))
    }
}

pub type Learner = LearnerClient<InterceptedService<Channel, AttachToken>>;
pub type Evaluator = EvaluatorClient<InterceptedService<Channel, AttachToken>>;

/// Where a service listens (`http://host:port`, or `https://` with TLS), the token to call
/// it with, and the PEM certificate of the authority that signed its TLS certificate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Remote {
    pub url: String,
    pub token: Option<String>,
    pub tls_ca: Option<Vec<u8>>,
}

impl Remote {
    pub fn new(url: impl Into<String>, token: Option<String>) -> Self {
        Self {
            url: url.into(),
            token,
            tls_ca: None,
        }
    }

    /// Trusts the TLS certificates signed by `ca_pem` (for `https://` URLs).
    pub fn with_tls_ca(mut self, ca_pem: Option<Vec<u8>>) -> Self {
        self.tls_ca = ca_pem;
        self
    }

    async fn channel(&self) -> Result<(Channel, AttachToken), RemoteError> {
        let token = self
            .token
            .as_ref()
            .map(|t| MetadataValue::try_from(format!("Bearer {t}")).map_err(|_| RemoteError::Token))
            .transpose()?;
        let mut endpoint =
            Endpoint::from_shared(self.url.clone()).map_err(|e| RemoteError::Url {
                url: self.url.clone(),
                reason: e.to_string(),
            })?;
        if let Some(ca) = &self.tls_ca {
            endpoint = endpoint
                .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca)))
                .map_err(|e| RemoteError::Url {
                    url: self.url.clone(),
                    reason: format!("TLS: {e}"),
                })?;
        }
        let channel = endpoint
            .connect_timeout(Duration::from_secs(5))
            .http2_keep_alive_interval(crate::KEEPALIVE_INTERVAL)
            .keep_alive_timeout(crate::KEEPALIVE_TIMEOUT)
            .keep_alive_while_idle(true)
            .tcp_keepalive(Some(crate::KEEPALIVE_INTERVAL))
            .tcp_nodelay(true)
            .initial_stream_window_size(crate::STREAM_WINDOW_BYTES)
            .initial_connection_window_size(crate::CONNECTION_WINDOW_BYTES)
            .connect()
            .await
            .map_err(|e| RemoteError::Connect {
                url: self.url.clone(),
                reason: e.to_string(),
            })?;
        Ok((channel, AttachToken(token)))
    }

    /// A learner client with the message limits set.
    pub async fn learner(&self) -> Result<Learner, RemoteError> {
        let (channel, token) = self.channel().await?;
        Ok(LearnerClient::with_interceptor(channel, token)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES))
    }

    /// An evaluator client with the message limits set.
    pub async fn evaluator(&self) -> Result<Evaluator, RemoteError> {
        let (channel, token) = self.channel().await?;
        Ok(EvaluatorClient::with_interceptor(channel, token)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES))
    }
}
