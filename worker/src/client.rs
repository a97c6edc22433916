//! The coordinator's HTTP API from the client side, one method per endpoint: the
//! worker's protocol, and what `submit`, `status`, `plot` and `demo` ask.

use std::time::Duration;
pub use wire::sha256_hex;
use wire::{Claim, ClaimRequest, HeartbeatReply, Progress};

#[derive(Debug)]
pub enum Error {
    /// The coordinator could not be reached (or timed out): retry later.
    Transport(String),
    /// 5xx: retry later.
    Server(String),
    /// 409: the lease is not ours any more.
    Conflict(String),
    /// Any other refusal (400, 401, 404, 413).
    Refused(u16, String),
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Transport(m) => write!(f, "coordinator unreachable: {m}"),
            Error::Server(m) => write!(f, "coordinator error: {m}"),
            Error::Conflict(m) => write!(f, "409 {m}"),
            Error::Refused(c, m) => write!(f, "{c} {m}"),
        }
    }
}

impl std::error::Error for Error {}

#[derive(Clone)]
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

impl Client {
    pub fn new(base: &str, token: Option<String>) -> anyhow::Result<Client> {
        let http = reqwest::Client::builder().connect_timeout(Duration::from_secs(10)).build()?;
        Ok(Client { http, base: base.trim_end_matches('/').to_string(), token })
    }

    fn req(&self, method: reqwest::Method, path: &str) -> reqwest::RequestBuilder {
        let r = self.http.request(method, format!("{}{path}", self.base)).timeout(Duration::from_secs(120));
        match &self.token {
            Some(t) => r.bearer_auth(t),
            None => r,
        }
    }

    async fn send(&self, r: reqwest::RequestBuilder) -> Result<reqwest::Response, Error> {
        let resp = r.send().await.map_err(|e| Error::Transport(e.to_string()))?;
        let status = resp.status();
        if status.is_success() {
            return Ok(resp);
        }
        let body = resp.text().await.unwrap_or_default();
        let msg = serde_json::from_str::<wire::ErrorBody>(&body).map(|b| b.error).unwrap_or(body);
        Err(match status.as_u16() {
            409 => Error::Conflict(msg),
            c if c >= 500 => Error::Server(format!("{c} {msg}")),
            c => Error::Refused(c, msg),
        })
    }

    async fn json<T: serde::de::DeserializeOwned>(&self, r: reqwest::RequestBuilder) -> Result<T, Error> {
        let resp = self.send(r).await?;
        resp.json().await.map_err(|e| Error::Transport(format!("reading the answer: {e}")))
    }

    pub async fn claim(&self, req: &ClaimRequest) -> Result<Option<Claim>, Error> {
        let r = self
            .req(reqwest::Method::POST, "/api/v1/claim")
            .json(req)
            .timeout(Duration::from_secs_f64(req.wait_s + 30.0));
        let resp = self.send(r).await?;
        if resp.status() == reqwest::StatusCode::NO_CONTENT {
            return Ok(None);
        }
        resp.json().await.map(Some).map_err(|e| Error::Transport(format!("reading the claim: {e}")))
    }

    pub async fn heartbeat(&self, id: i64, token: &str, progress: Progress) -> Result<HeartbeatReply, Error> {
        let hb = wire::Heartbeat { token: token.to_string(), progress };
        self.json(
            self.req(reqwest::Method::POST, &format!("/api/v1/jobs/{id}/heartbeat"))
                .json(&hb)
                .timeout(Duration::from_secs(30)),
        )
        .await
    }

    /// Report a result; returns the coordinator's status (`recorded`, `already_recorded`
    /// or `superseded`), or the answer as it came when it is none of those (a newer
    /// coordinator's word: the worker keeps the result aside rather than drop it).
    pub async fn complete(&self, id: i64, c: &wire::Complete) -> Result<Result<wire::CompleteStatus, String>, Error> {
        let v: serde_json::Value =
            self.json(self.req(reqwest::Method::POST, &format!("/api/v1/jobs/{id}/complete")).json(c)).await?;
        Ok(serde_json::from_value::<wire::CompleteReply>(v.clone()).map(|r| r.status).map_err(|_| v.to_string()))
    }

    pub async fn fail(&self, id: i64, token: &str, error: &str, permanent: bool) -> Result<(), Error> {
        let f = wire::Fail { token: token.to_string(), error: error.to_string(), permanent };
        self.send(self.req(reqwest::Method::POST, &format!("/api/v1/jobs/{id}/fail")).json(&f)).await.map(|_| ())
    }

    pub async fn release(&self, id: i64, token: &str) -> Result<(), Error> {
        let r = wire::Release { token: token.to_string() };
        self.send(self.req(reqwest::Method::POST, &format!("/api/v1/jobs/{id}/release")).json(&r)).await.map(|_| ())
    }

    pub async fn put_checkpoint(&self, id: i64, token: &str, step: u64, bytes: Vec<u8>) -> Result<(), Error> {
        let r = self
            .req(reqwest::Method::PUT, &format!("/api/v1/jobs/{id}/checkpoint"))
            .query(&[("token", token.to_string()), ("step", step.to_string())])
            .body(bytes);
        self.send(r).await.map(|_| ())
    }

    pub async fn get_checkpoint(&self, id: i64) -> Result<Option<Vec<u8>>, Error> {
        match self.send(self.req(reqwest::Method::GET, &format!("/api/v1/jobs/{id}/checkpoint"))).await {
            Ok(resp) => resp.bytes().await.map(|b| Some(b.to_vec())).map_err(|e| Error::Transport(e.to_string())),
            Err(Error::Refused(404, _)) => Ok(None),
            Err(e) => Err(e),
        }
    }

    pub async fn put_artifact(&self, hash: &str, kind: wire::ArtifactKind, bytes: Vec<u8>) -> Result<(), Error> {
        let r = self
            .req(reqwest::Method::PUT, &format!("/api/v1/artifacts/{hash}"))
            .query(&[("kind", kind.name())])
            .body(bytes);
        self.send(r).await.map(|_| ())
    }

    /// An artifact, at most `max_bytes` long (a longer one is refused as it arrives, not
    /// held: a 1 GiB "aggregate" was held twice), checked against its hash.
    pub async fn get_artifact(&self, hash: &str, max_bytes: u64) -> Result<Vec<u8>, Error> {
        let mut resp = self.send(self.req(reqwest::Method::GET, &format!("/api/v1/artifacts/{hash}"))).await?;
        let too_big = |n: u64| Error::Refused(413, format!("artifact {hash}: {n} bytes or more, at most {max_bytes}"));
        if let Some(n) = resp.content_length().filter(|n| *n > max_bytes) {
            return Err(too_big(n));
        }
        let mut b = Vec::new();
        while let Some(chunk) = resp.chunk().await.map_err(|e| Error::Transport(e.to_string()))? {
            if (b.len() + chunk.len()) as u64 > max_bytes {
                return Err(too_big((b.len() + chunk.len()) as u64));
            }
            b.extend_from_slice(&chunk);
        }
        let got = sha256_hex(&b);
        if got != hash {
            return Err(Error::Transport(format!("artifact {hash} arrived hashing to {got}")));
        }
        Ok(b)
    }

    /// Submit a sweep spec (its JSON text, sent as it is: the coordinator keeps its bytes).
    pub async fn submit_sweep(&self, spec_json: String) -> Result<wire::SweepCreated, Error> {
        let r = self
            .req(reqwest::Method::POST, "/api/v1/sweeps")
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(spec_json);
        self.json(r).await
    }

    pub async fn sweep_status(&self, id: i64) -> Result<wire::SweepStatus, Error> {
        self.json(self.req(reqwest::Method::GET, &format!("/api/v1/sweeps/{id}"))).await
    }

    /// Every sweep's status.
    pub async fn sweeps(&self) -> Result<Vec<wire::SweepStatus>, Error> {
        self.json(self.req(reqwest::Method::GET, "/api/v1/sweeps")).await
    }

    pub async fn map(&self, id: i64) -> Result<wire::map::Map, Error> {
        self.json(self.req(reqwest::Method::GET, &format!("/api/v1/sweeps/{id}/map"))).await
    }

    /// The sweep as a collision model (`wire::model`), as served.
    pub async fn model(&self, id: i64) -> Result<wire::model::CollisionModel, Error> {
        self.json(self.req(reqwest::Method::GET, &format!("/api/v1/sweeps/{id}/model.json"))).await
    }

    /// A job's detail (its spec, state, result and attempts).
    pub async fn job(&self, id: i64) -> Result<serde_json::Value, Error> {
        self.json(self.req(reqwest::Method::GET, &format!("/api/v1/jobs/{id}"))).await
    }
}
