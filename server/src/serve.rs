//! The accept loop: HTTP/1.1 connections with a header-read timeout and a connection cap
//! (issue 37: 1,100 clients sending headers slowly took every file descriptor, and a
//! worker's claim waited 20 s).
//!
//! - A client has `Config::header_timeout_s` to send a request's headers, on a new
//!   connection and between the requests of a kept-alive one (hyper's header-read
//!   timer, which also runs while a kept-alive connection waits for its next request).
//!   A request's body and a response (a long-poll claim, an event stream) are not under
//!   it.
//! - At most `Config::max_connections` are open. At the cap, a new connection is taken
//!   and the *oldest connection with no request in flight* is closed to make room:
//!   slow clients that never finish their headers are the oldest idle ones, so a
//!   worker's claim on a fresh connection is answered while they come and go. Only
//!   when every connection has a request in flight is the new one refused.
//! - An accept that fails (out of descriptors) closes an idle connection too, and the
//!   loop goes on after a short pause, logging at most once a second.

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{oneshot, watch};

/// Descriptors kept back from the connection cap for the database, uploads and renders.
const RESERVED_FDS: u64 = 128;

/// The default cap: the open-file limit less `RESERVED_FDS` (at least 16).
pub fn default_max_connections() -> usize {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit fills the struct it is given.
    let soft = if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) } == 0 { r.rlim_cur } else { 1024 };
    soft.saturating_sub(RESERVED_FDS).clamp(16, 65_536) as usize
}

struct Entry {
    busy: Arc<AtomicUsize>,
    kill: Option<oneshot::Sender<()>>,
}

/// The open connections, oldest first (ids grow).
#[derive(Default)]
struct Conns {
    next: AtomicUsize,
    open: Mutex<BTreeMap<usize, Entry>>,
}

impl Conns {
    /// Close the oldest connection with nothing in flight; false when there is none.
    fn evict_one(&self) -> bool {
        let mut open = self.open.lock().unwrap();
        let oldest = open.iter().find(|(_, e)| e.busy.load(Ordering::Acquire) == 0).map(|(id, _)| *id);
        match oldest.and_then(|id| open.remove(&id)) {
            Some(mut e) => {
                if let Some(k) = e.kill.take() {
                    let _ = k.send(());
                }
                true
            }
            None => false,
        }
    }

    fn len(&self) -> usize {
        self.open.lock().unwrap().len()
    }
}

/// Counts a request in flight on its connection while it lives (also when the
/// connection is dropped mid-request).
struct InFlight(Arc<AtomicUsize>);

impl InFlight {
    fn new(busy: &Arc<AtomicUsize>) -> InFlight {
        busy.fetch_add(1, Ordering::AcqRel);
        InFlight(busy.clone())
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A log line at most once a second.
struct Every(Option<Instant>);

impl Every {
    fn due(&mut self) -> bool {
        let due = self.0.is_none_or(|t| t.elapsed() > Duration::from_secs(1));
        if due {
            self.0 = Some(Instant::now());
        }
        due
    }
}

/// Serve `app` on `listener` until `signal`; then `on_signal`, graceful shutdown of every
/// connection, and a return within `grace` even if a client holds one open.
pub async fn run(
    listener: tokio::net::TcpListener,
    app: Router,
    cap: usize,
    header_timeout: Duration,
    signal: impl std::future::Future<Output = ()> + Send + 'static,
    on_signal: impl FnOnce(),
    grace: Duration,
) -> std::io::Result<()> {
    let conns = Arc::new(Conns::default());
    let (close_tx, close_rx) = watch::channel(false);
    let mut log_accept = Every(None);
    let mut log_full = Every(None);
    let cap = cap.max(1);
    tokio::pin!(signal);
    loop {
        let stream = tokio::select! {
            r = listener.accept() => match r {
                Ok((s, _)) => s,
                Err(e) => {
                    // Out of descriptors (or a connection reset before it was taken):
                    // make room and go on; never spin, never stop serving.
                    let freed = conns.evict_one();
                    if log_accept.due() {
                        tracing::warn!("accept: {e} ({} open; an idle one closed: {freed})", conns.len());
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            },
            _ = &mut signal => break,
        };
        if conns.len() >= cap && !conns.evict_one() {
            if log_full.due() {
                tracing::warn!("{cap} connections open, each with a request in flight: refusing a new one");
            }
            drop(stream);
            continue;
        }
        let _ = stream.set_nodelay(true);
        let id = conns.next.fetch_add(1, Ordering::Relaxed);
        let busy = Arc::new(AtomicUsize::new(0));
        let (kill_tx, kill_rx) = oneshot::channel::<()>();
        conns.open.lock().unwrap().insert(id, Entry { busy: busy.clone(), kill: Some(kill_tx) });
        let app = app.clone();
        let service = hyper::service::service_fn(move |req: hyper::Request<hyper::body::Incoming>| {
            let guard = InFlight::new(&busy);
            let app = app.clone();
            async move {
                let r = tower::ServiceExt::oneshot(app, req.map(axum::body::Body::new)).await;
                drop(guard);
                r
            }
        });
        let mut close = close_rx.clone();
        let conns = conns.clone();
        tokio::spawn(async move {
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder.timer(TokioTimer::new()).header_read_timeout(header_timeout).keep_alive(true);
            let conn = builder.serve_connection(TokioIo::new(stream), service);
            tokio::pin!(conn);
            tokio::select! {
                r = conn.as_mut() => {
                    if let Err(e) = r {
                        tracing::debug!("connection: {e}");
                    }
                }
                _ = kill_rx => {} // closed to make room: dropping it closes the socket
                _ = async { let _ = close.wait_for(|v| *v).await; } => {
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
            conns.open.lock().unwrap().remove(&id);
        });
    }
    on_signal();
    let _ = close_tx.send(true);
    let t0 = Instant::now();
    while conns.len() > 0 {
        if t0.elapsed() > grace {
            tracing::warn!("shutdown: {} connection(s) still open after {grace:?}; closing them", conns.len());
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}
