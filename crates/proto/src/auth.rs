//! Reaching a service and proving who calls. With tokens configured, every server requires
//! `authorization: Bearer <token>` on its neonav services (health and reflection stay open
//! for probes and `grpcurl list`); a call without one, or with an unknown one, fails with
//! UNAUTHENTICATED, and one with a token of the wrong role with PERMISSION_DENIED. Tokens
//! are compared in constant time. Clients attach their token to every request.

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

/// What a caller may do. Workers push shards and read the policy; clients ask for status,
/// checkpoints and evaluations. A token of one role is refused (PERMISSION_DENIED) on the
/// other's calls. A worker token does read the current weights, since the policy a worker
/// acts with is them (`GetPolicy`, `WatchPolicy`); it cannot list or download checkpoints
/// (optimiser state, the run's history), read the status or ask for evaluations. A
/// client's token cannot feed the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Worker,
    Client,
}

impl Role {
    /// The role a gRPC method (`/package.Service/Method`) belongs to.
    pub fn of_path(path: &str) -> Role {
        match path {
            "/neonav.v1.Learner/PushShards"
            | "/neonav.v1.Learner/PushShard"
            | "/neonav.v1.Learner/GetPolicy"
            | "/neonav.v1.Learner/WatchPolicy" => Role::Worker,
            _ => Role::Client,
        }
    }
}

/// The bearer tokens a server accepts: `any` for every call (an operator's), `worker` and
/// `client` for their role's calls only. With none set the server is open.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Tokens {
    pub any: Option<String>,
    pub worker: Option<String>,
    pub client: Option<String>,
}

impl Tokens {
    /// One token for everything (the single `--token` of earlier versions).
    pub fn single(token: Option<String>) -> Self {
        Self {
            any: token,
            ..Self::default()
        }
    }

    pub fn is_open(&self) -> bool {
        self.any.is_none() && self.worker.is_none() && self.client.is_none()
    }

    /// Whether `authorization` (the header's value) may call `path`; the error says why not.
    pub fn check(&self, path: &str, authorization: Option<&[u8]>) -> Result<(), Status> {
        TokenDigests::of(self).check(path, authorization)
    }

    /// Whether any of the tokens is the documentation's example, `EXAMPLE_TOKEN`.
    pub fn holds_example(&self) -> bool {
        [&self.any, &self.worker, &self.client]
            .iter()
            .any(|t| t.as_deref() == Some(EXAMPLE_TOKEN))
    }
}

/// The token the documentation once used as an example. A service given it refuses to
/// start unless told it runs insecure on loopback: anyone can read the example.
pub const EXAMPLE_TOKEN: &str = "change-me";

/// The SHA-256 of each expected `authorization` value (`Bearer <token>`), computed once:
/// a presented value is hashed and compared with each digest, all 32 bytes, so the time a
/// check takes tells nothing about an expected token's bytes or its length.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TokenDigests {
    any: Option<[u8; 32]>,
    worker: Option<[u8; 32]>,
    client: Option<[u8; 32]>,
}

fn bearer_digest(token: &Option<String>) -> Option<[u8; 32]> {
    token
        .as_ref()
        .map(|t| digest(format!("Bearer {t}").as_bytes()))
}

fn digest(bytes: &[u8]) -> [u8; 32] {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).into()
}

impl TokenDigests {
    pub fn of(tokens: &Tokens) -> Self {
        Self {
            any: bearer_digest(&tokens.any),
            worker: bearer_digest(&tokens.worker),
            client: bearer_digest(&tokens.client),
        }
    }

    fn is_open(&self) -> bool {
        self.any.is_none() && self.worker.is_none() && self.client.is_none()
    }

    /// See `Tokens::check`.
    pub fn check(&self, path: &str, authorization: Option<&[u8]>) -> Result<(), Status> {
        if self.is_open() {
            return Ok(());
        }
        let Some(presented) = authorization else {
            return Err(Status::unauthenticated(
                "authorization: a bearer token is required",
            ));
        };
        let presented = digest(presented);
        let matches = |expected: &Option<[u8; 32]>| {
            expected.is_some_and(|e| constant_time_eq(&presented, &e))
        };
        // Every configured token is compared, whichever matches, so that the time taken
        // tells nothing about which one (or how much of one) was right.
        let (any, worker, client) = (
            matches(&self.any),
            matches(&self.worker),
            matches(&self.client),
        );
        let role = Role::of_path(path);
        if any || (worker && role == Role::Worker) || (client && role == Role::Client) {
            return Ok(());
        }
        if worker || client {
            return Err(Status::permission_denied(format!(
                "authorization: a {} token may not call {path}",
                if worker { "worker" } else { "client" }
            )));
        }
        Err(Status::unauthenticated("authorization: wrong bearer token"))
    }
}

/// Equality of two digests whose time does not depend on where they differ.
pub fn constant_time_eq(a: &[u8; 32], b: &[u8; 32]) -> bool {
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Server side: a service behind the token check of `Tokens`, which needs the method path
/// (a tonic interceptor sees only the metadata).
#[derive(Debug, Clone)]
pub struct RoleGate<S> {
    inner: S,
    tokens: std::sync::Arc<TokenDigests>,
}

impl<S> RoleGate<S> {
    pub fn new(inner: S, tokens: Tokens) -> Self {
        Self {
            inner,
            tokens: std::sync::Arc::new(TokenDigests::of(&tokens)),
        }
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for RoleGate<S> {
    const NAME: &'static str = S::NAME;
}

impl<S, B> tonic::codegen::Service<tonic::codegen::http::Request<B>> for RoleGate<S>
where
    S: tonic::codegen::Service<
            tonic::codegen::http::Request<B>,
            Response = tonic::codegen::http::Response<tonic::body::Body>,
        >,
    S::Future: Send + 'static,
{
    type Response = tonic::codegen::http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = tonic::codegen::BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(
        &mut self,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: tonic::codegen::http::Request<B>) -> Self::Future {
        let authorization = request.headers().get("authorization").map(|v| v.as_bytes());
        match self.tokens.check(request.uri().path(), authorization) {
            Ok(()) => Box::pin(self.inner.call(request)),
            Err(status) => {
                let response = status.into_http();
                Box::pin(async move { Ok(response) })
            }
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
        let endpoint = endpoint
            .connect_timeout(Duration::from_secs(5))
            .http2_keep_alive_interval(crate::KEEPALIVE_INTERVAL)
            .keep_alive_timeout(crate::KEEPALIVE_TIMEOUT)
            .keep_alive_while_idle(true)
            .tcp_keepalive(Some(crate::KEEPALIVE_INTERVAL))
            .tcp_nodelay(true)
            .initial_stream_window_size(crate::STREAM_WINDOW_BYTES)
            .initial_connection_window_size(crate::CONNECTION_WINDOW_BYTES);
        let connecting = endpoint.connect();
        // The TCP connect has its own timeout; this one also covers a peer that accepts
        // and then never speaks (a half-dead link, a frozen process).
        let channel = crate::opened(connecting)
            .await
            .map_err(|e| RemoteError::Connect {
                url: self.url.clone(),
                reason: e.to_string(),
            })?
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_token_calls_its_role_and_the_any_token_everything() {
        let tokens = Tokens {
            any: Some("root".into()),
            worker: Some("w".into()),
            client: Some("c".into()),
        };
        let push = "/neonav.v1.Learner/PushShards";
        let status = "/neonav.v1.Learner/GetStatus";
        let evaluate = "/neonav.v1.Evaluator/RequestEvaluation";
        let code = |path: &str, header: Option<&str>| {
            tokens
                .check(path, header.map(str::as_bytes))
                .err()
                .map(|s| s.code())
        };
        assert_eq!(code(push, Some("Bearer w")), None);
        assert_eq!(code(status, Some("Bearer c")), None);
        assert_eq!(code(evaluate, Some("Bearer c")), None);
        for path in [push, status, evaluate] {
            assert_eq!(code(path, Some("Bearer root")), None);
            assert_eq!(code(path, None), Some(tonic::Code::Unauthenticated));
            assert_eq!(
                code(path, Some("Bearer x")),
                Some(tonic::Code::Unauthenticated)
            );
            // A prefix of a token, or a token without its scheme, is no token.
            assert_eq!(
                code(path, Some("Bearer roo")),
                Some(tonic::Code::Unauthenticated)
            );
            assert_eq!(code(path, Some("root")), Some(tonic::Code::Unauthenticated));
        }
        assert_eq!(
            code(status, Some("Bearer w")),
            Some(tonic::Code::PermissionDenied)
        );
        assert_eq!(
            code(push, Some("Bearer c")),
            Some(tonic::Code::PermissionDenied)
        );
        assert_eq!(
            Tokens::default().check(push, None).err().map(|s| s.code()),
            None
        );
    }

    #[test]
    fn constant_time_equality_is_equality() {
        let (a, b) = (digest(b"abc"), digest(b"abd"));
        assert!(constant_time_eq(&a, &a));
        assert!(!constant_time_eq(&a, &b));
        // Tokens of other lengths, a prefix of the expected one among them, are refused.
        let tokens = Tokens::single(Some("secret".into()));
        for presented in [
            "Bearer secre",
            "Bearer secret!",
            "Bearer ",
            "",
            "Bearer secret\0",
        ] {
            assert!(
                tokens
                    .check("/neonav.v1.Learner/GetStatus", Some(presented.as_bytes()))
                    .is_err(),
                "{presented:?}"
            );
        }
        assert!(
            tokens
                .check("/neonav.v1.Learner/GetStatus", Some(b"Bearer secret"))
                .is_ok()
        );
    }
}
