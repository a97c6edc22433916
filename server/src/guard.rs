//! Requests from where they should not come: a Host allow-list (against DNS
//! rebinding), the Origin of state-changing requests (against other sites' pages), and
//! JSON bodies only with `Content-Type: application/json` (a cross-site form or
//! `text/plain` POST cannot pass). Tokens are compared in constant time.

use crate::AppState;
use axum::extract::{Request, State};
use axum::http::{header, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

/// The host part of a `Host` header or an origin's authority (no port, no brackets).
fn host_of(authority: &str) -> &str {
    let a = authority.trim();
    if let Some(rest) = a.strip_prefix('[') {
        return rest.split(']').next().unwrap_or("");
    }
    a.rsplit_once(':').filter(|(_, p)| p.bytes().all(|b| b.is_ascii_digit())).map(|(h, _)| h).unwrap_or(a)
}

/// Loopback names, IP literals (a rebinding attack needs a name) and the configured
/// public names are allowed.
pub(crate) fn host_allowed(host: &str, public_names: &[String]) -> bool {
    let h = host.trim_end_matches('.').to_ascii_lowercase();
    h == "localhost"
        || h.ends_with(".localhost")
        || h.parse::<std::net::IpAddr>().is_ok()
        || (!h.is_empty() && public_names.iter().any(|n| n.eq_ignore_ascii_case(&h)))
}

fn refuse(code: StatusCode, msg: String) -> Response {
    (code, axum::Json(wire::ErrorBody { error: msg, errors: vec![] })).into_response()
}

/// POST routes that take no body (the rest take JSON).
fn bodyless(path: &str) -> bool {
    path.ends_with("/cancel") || path.ends_with("/retry")
}

pub(crate) async fn guard(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let names = &st.cfg.public_names;
    let host = req.headers().get(header::HOST).and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    if !host.is_empty() && !host_allowed(host_of(&host), names) {
        return refuse(
            StatusCode::MISDIRECTED_REQUEST,
            format!(
                "Host {host:?} is not one of this coordinator's names (loopback, IP addresses, and those given \
                 with --public-name)"
            ),
        );
    }
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if mutating {
        if let Some(origin) = req.headers().get(header::ORIGIN) {
            let origin = origin.to_str().unwrap_or("null");
            // An opaque origin (`null`: a sandboxed frame, a file, a redirect) has no
            // authority and matches nothing, not even an empty public name.
            let authority = origin.split_once("://").map(|(_, a)| a).unwrap_or("");
            let origin_host = host_of(authority);
            let same = !host.is_empty() && !authority.is_empty() && authority.eq_ignore_ascii_case(&host);
            if !same
                && (origin_host.is_empty()
                    || !names.iter().any(|n| !n.is_empty() && n.eq_ignore_ascii_case(origin_host)))
            {
                return refuse(
                    StatusCode::FORBIDDEN,
                    format!("cross-origin request from {origin:?} refused: only this coordinator's own page may change state"),
                );
            }
        }
        if *req.method() == Method::POST && req.uri().path().starts_with("/api/") && !bodyless(req.uri().path()) {
            let ct = req.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
            let mime = ct.split(';').next().unwrap_or("").trim();
            if !mime.eq_ignore_ascii_case("application/json") {
                return refuse(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    format!("Content-Type: this route takes application/json, got {ct:?}"),
                );
            }
        }
    }
    next.run(req).await
}

/// Equal tokens, in time independent of where they differ (and of their lengths:
/// both are hashed first).
pub(crate) fn token_eq(given: &str, expected: &str) -> bool {
    let (a, b) = (Sha256::digest(given.as_bytes()), Sha256::digest(expected.as_bytes()));
    a.iter().zip(b.iter()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_and_tokens() {
        let names = vec!["coordinator".to_string(), "maps.example.org".to_string()];
        for ok in ["localhost", "127.0.0.1", "::1", "10.1.2.3", "coordinator", "Maps.Example.Org", "a.localhost"] {
            assert!(host_allowed(ok, &names), "{ok}");
        }
        for bad in ["evil.example", "localhost.evil.example", "coordinator.evil", ""] {
            assert!(!host_allowed(bad, &names), "{bad}");
        }
        assert_eq!(host_of("127.0.0.1:8470"), "127.0.0.1");
        assert_eq!(host_of("[::1]:8470"), "::1");
        assert_eq!(host_of("evil.example"), "evil.example");
        assert!(token_eq("secret", "secret"));
        assert!(!token_eq("secret", "secreT"));
        assert!(!token_eq("", "secret"));
    }
}
