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
    /// Any other refusal (400, 401, 404, 413; a redirect, which is never followed).
    Refused(u16, String),
    /// An answer that is not what was asked (not JSON of the expected shape, or longer
    /// than the bound for it): the coordinator was reached, and said something else.
    Malformed(String),
}

/// The longest JSON answer read (a map or a model of 20,000 cells is a few MB; a job's
/// detail a few kB): a coordinator that sends more is not believed (issue 37: a 400 MB
/// body was read whole).
pub const MAX_ANSWER_BYTES: u64 = 256 << 20;
/// The longest job detail read (`reproduce --job`).
pub const MAX_JOB_BYTES: u64 = 16 << 20;

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Transport(m) => write!(f, "coordinator unreachable: {m}"),
            Error::Server(m) => write!(f, "coordinator error: {m}"),
            Error::Conflict(m) => write!(f, "409 {m}"),
            Error::Refused(c, m) => write!(f, "{c} {m}"),
            Error::Malformed(m) => write!(f, "the coordinator answered something that is not {m}"),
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
        // A coordinator never redirects: a redirect is refused, not followed (to where a
        // token would go along).
        // Idle connections are let go after 5 s, before the coordinator's header timeout
        // (10 s by default) closes them from its side, so a request is never sent on a
        // connection the coordinator is closing.
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .pool_idle_timeout(Duration::from_secs(5))
            .redirect(reqwest::redirect::Policy::none())
            .build()?;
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
        let resp = r.send().await.map_err(|e| {
            // A connection never made: the request did not reach the coordinator.
            Error::Transport(if e.is_connect() { format!("{e} (could not connect)") } else { e.to_string() })
        })?;
        let status = resp.status();
        if status.is_success() {
            return Ok(resp);
        }
        if status.is_redirection() {
            let to = resp.headers().get(reqwest::header::LOCATION).and_then(|v| v.to_str().ok()).unwrap_or("?");
            let to: String = to.chars().take(200).collect();
            return Err(Error::Refused(status.as_u16(), format!("a redirect to {to}, which is not followed")));
        }
        let body = capped(resp, 64 << 10).await.unwrap_or_default();
        let body = String::from_utf8_lossy(&body).to_string();
        let msg = serde_json::from_str::<wire::ErrorBody>(&body).map(|b| b.error).unwrap_or(body);
        Err(match status.as_u16() {
            409 => Error::Conflict(msg),
            c if c >= 500 => Error::Server(format!("{c} {msg}")),
            c => Error::Refused(c, msg),
        })
    }

    async fn json<T: serde::de::DeserializeOwned>(&self, r: reqwest::RequestBuilder) -> Result<T, Error> {
        let what = std::any::type_name::<T>().rsplit("::").next().unwrap_or("the answer").to_string();
        self.json_within(r, MAX_ANSWER_BYTES, &what).await
    }

    /// A JSON answer of at most `max` bytes, parsed as `T`.
    async fn json_within<T: serde::de::DeserializeOwned>(
        &self,
        r: reqwest::RequestBuilder,
        max: u64,
        what: &str,
    ) -> Result<T, Error> {
        let resp = self.send(r).await?;
        let body = match capped(resp, max).await {
            Ok(b) => b,
            Err(Capped::Transport(m)) => return Err(Error::Transport(format!("reading the answer: {m}"))),
            Err(Capped::TooLong(_)) => return Err(Error::Malformed(format!("{what}: it is longer than {max} bytes"))),
        };
        serde_json::from_slice(&body).map_err(|e| Error::Malformed(format!("{what}: {e}")))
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
        let resp = self.send(self.req(reqwest::Method::GET, &format!("/api/v1/artifacts/{hash}"))).await?;
        let b = capped(resp, max_bytes).await.map_err(|e| match e {
            Capped::Transport(m) => Error::Transport(m),
            Capped::TooLong(n) => {
                Error::Refused(413, format!("artifact {hash}: {n} bytes or more, at most {max_bytes}"))
            }
        })?;
        let got = sha256_hex(&b);
        if got != hash {
            return Err(Error::Transport(format!("artifact {hash} arrived hashing to {got}")));
        }
        Ok(b)
    }

    /// Submit a sweep spec (its JSON text, sent as it is: the coordinator keeps its bytes)
    /// under `key` or a fresh idempotency key; an answer lost on the way (the coordinator
    /// restarted, the connection broke) is asked for again with the same key, up to
    /// three more times, so the retry gets the sweep the first try made, not a second one.
    /// A key of the user's own makes a later resubmission (a script run twice) return
    /// the same sweep.
    pub async fn submit_sweep(&self, spec_json: String, key: Option<&str>) -> Result<wire::SweepCreated, Error> {
        let key = key.map(str::to_string).unwrap_or_else(|| uuid::Uuid::new_v4().simple().to_string());
        let mut tries = 0;
        loop {
            let r = self
                .req(reqwest::Method::POST, "/api/v1/sweeps")
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .header("Idempotency-Key", &key)
                .body(spec_json.clone());
            match self.json(r).await {
                Err(Error::Transport(m)) if tries < 3 && !m.contains("(could not connect)") => {
                    tries += 1;
                    tokio::time::sleep(Duration::from_secs(1 << tries)).await;
                }
                Err(Error::Server(m)) if tries < 3 => {
                    tries += 1;
                    tracing::warn!("submitting: {m}; asking again under the same idempotency key");
                    tokio::time::sleep(Duration::from_secs(1 << tries)).await;
                }
                r => return r,
            }
        }
    }

    /// A sweep's spec as submitted and with every default resolved.
    pub async fn sweep_spec(&self, id: i64) -> Result<serde_json::Value, Error> {
        self.json(self.req(reqwest::Method::GET, &format!("/api/v1/sweeps/{id}/spec"))).await
    }

    /// Cancel a sweep's unfinished jobs (what ran stays).
    pub async fn cancel_sweep(&self, id: i64) -> Result<wire::CancelReply, Error> {
        self.json(self.req(reqwest::Method::POST, &format!("/api/v1/sweeps/{id}/cancel"))).await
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

    /// A job's detail (its spec, state, result and attempts), at most `MAX_JOB_BYTES`.
    pub async fn job(&self, id: i64) -> Result<serde_json::Value, Error> {
        let v: serde_json::Value = self
            .json_within(self.req(reqwest::Method::GET, &format!("/api/v1/jobs/{id}")), MAX_JOB_BYTES, "a job's detail")
            .await?;
        if !v.is_object() {
            return Err(Error::Malformed(format!("a job's detail: a JSON {}", kind_of(&v))));
        }
        Ok(v)
    }
}

fn kind_of(v: &serde_json::Value) -> &'static str {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "boolean",
        serde_json::Value::Number(_) => "number",
        serde_json::Value::String(_) => "string",
        serde_json::Value::Array(_) => "array",
        serde_json::Value::Object(_) => "object",
    }
}

enum Capped {
    Transport(String),
    /// Longer than the bound: this many bytes or more.
    TooLong(u64),
}

/// A response's body, refused once it passes `max` bytes (by its length when it says
/// one, else as it arrives): never held beyond the bound.
async fn capped(mut resp: reqwest::Response, max: u64) -> Result<Vec<u8>, Capped> {
    if let Some(n) = resp.content_length().filter(|n| *n > max) {
        return Err(Capped::TooLong(n));
    }
    let mut b = Vec::new();
    while let Some(chunk) = resp.chunk().await.map_err(|e| Capped::Transport(e.to_string()))? {
        if (b.len() + chunk.len()) as u64 > max {
            return Err(Capped::TooLong((b.len() + chunk.len()) as u64));
        }
        b.extend_from_slice(&chunk);
    }
    Ok(b)
}
