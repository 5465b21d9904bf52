//! The server behind the rig's HTTP/1.1 endpoints (the Prometheus metrics and the viewer
//! control endpoint): hyper's request parser, bounded in everything a client sends, on a
//! single-threaded tokio runtime of its own thread, so that a slow or hostile client costs one
//! connection slot and never the service.
//!
//! The bounds ([`Limits`]): the request head (request line and headers together) in bytes and
//! the number of headers (hyper answers 431 beyond them), the body in bytes (413, refused from
//! its `Content-Length` before any of it is read), the time for the head to arrive and for the
//! whole exchange (the connection is closed at either), and the connections served at once (one
//! more is answered 503 at once and closed). One request per connection: no keep-alive, so a
//! connection's time is its request's.
//!
//! A handler ([`Handler`]) is synchronous and short: it runs on the server's thread.

use bytes::Bytes;
use http_body_util::{BodyExt, Full, Limited};
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::{Notify, Semaphore};

/// What one client may send and take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Connections served at once; one more is answered 503 and closed.
    pub max_connections: usize,
    /// Request line and headers together, bytes (at least 8192, hyper's smallest buffer).
    pub max_head_bytes: usize,
    /// Headers in one request.
    pub max_headers: usize,
    /// Request body, bytes.
    pub max_body_bytes: usize,
    /// Time for the request head to arrive.
    pub head_timeout: Duration,
    /// Time for the whole exchange, request and response.
    pub request_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_connections: 32,
            max_head_bytes: 8192,
            max_headers: 32,
            max_body_bytes: 16 * 1024,
            head_timeout: Duration::from_secs(2),
            request_timeout: Duration::from_secs(5),
        }
    }
}

/// Smallest head bound hyper takes (its least read buffer).
pub const MIN_HEAD_BYTES: usize = 8192;

/// Where a server listens.
pub enum Listener {
    /// A TCP socket.
    Tcp(std::net::TcpListener),
    /// A Unix stream socket.
    Unix(std::os::unix::net::UnixListener),
}

/// One request as the handler sees it, its body read whole (within the limit).
#[derive(Debug)]
pub struct Request {
    /// `GET`, `POST`, ...
    pub method: String,
    /// The path, without the query.
    pub path: String,
    /// The headers (names in lower case, values as sent).
    pub headers: hyper::HeaderMap,
    /// The body.
    pub body: Bytes,
}

impl Request {
    /// A header's value as text, `None` when absent or not visible ASCII.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }
}

/// A handler's answer.
#[derive(Clone, Debug, PartialEq)]
pub struct Response {
    /// Status code, e.g. 200.
    pub status: u16,
    /// The body's media type.
    pub content_type: &'static str,
    /// More headers (name, value).
    pub headers: Vec<(&'static str, String)>,
    /// The body.
    pub body: Vec<u8>,
}

impl Response {
    /// A response with `status`, `content_type` and `body`.
    pub fn new(status: u16, content_type: &'static str, body: impl Into<Vec<u8>>) -> Self {
        Self {
            status,
            content_type,
            headers: Vec::new(),
            body: body.into(),
        }
    }

    /// A plain-text response.
    pub fn text(status: u16, body: impl Into<String>) -> Self {
        Self::new(status, "text/plain; charset=utf-8", body.into())
    }
}

/// What answers the requests (on the server's thread: keep it short).
pub trait Handler: Send + Sync + 'static {
    /// The answer to `request`.
    fn handle(&self, request: &Request) -> Response;

    /// The answer to a request the server refused before the handler saw it (413: the body
    /// over its limit; 400: a body that did not arrive whole), `message` saying why. Default:
    /// plain text.
    fn refusal(&self, status: u16, message: &str) -> Response {
        Response::text(status, format!("{message}\n"))
    }
}

impl<F: Fn(&Request) -> Response + Send + Sync + 'static> Handler for F {
    fn handle(&self, request: &Request) -> Response {
        self(request)
    }
}

/// Counts of what the server met, since it started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServerFigures {
    /// Connections accepted.
    pub accepted: u64,
    /// Requests answered by the handler.
    pub answered: u64,
    /// Requests refused for their size (431 head, 413 body) or form (400).
    pub refused: u64,
    /// Connections answered 503 because every slot was taken.
    pub busy: u64,
    /// Connections closed at the head or whole-request time limit.
    pub timed_out: u64,
}

#[derive(Default)]
struct Counters {
    accepted: AtomicU64,
    answered: AtomicU64,
    refused: AtomicU64,
    busy: AtomicU64,
    timed_out: AtomicU64,
}

impl Counters {
    fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }
}

/// Why a server could not start.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    /// A limit cannot be used.
    #[error("{name}: {field}: {message}")]
    Limit {
        /// The server's name.
        name: String,
        /// The limit.
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The runtime, the thread or the listener could not be set up.
    #[error("{name}: {what}: {source}")]
    Io {
        /// The server's name.
        name: String,
        /// What was being done.
        what: &'static str,
        /// Why it failed.
        source: std::io::Error,
    },
}

/// A running server, stopped when dropped (connections in progress are closed).
pub struct Server {
    stop: Arc<Notify>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
}

/// The fixed answer to a connection beyond [`Limits::max_connections`].
const BUSY: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\nRetry-After: 1\r\nContent-Length: 0\r\nConnection: close\r\n\r\n";

impl Server {
    /// Serve `listener` with `handler` within `limits`, on a thread named `name`.
    pub fn start(
        name: &str,
        listener: Listener,
        limits: Limits,
        handler: Arc<dyn Handler>,
    ) -> Result<Self, HttpError> {
        let limit = |field, message: String| HttpError::Limit {
            name: name.to_string(),
            field,
            message,
        };
        if limits.max_head_bytes < MIN_HEAD_BYTES {
            return Err(limit(
                "max_head_bytes",
                format!("{} bytes: at least {MIN_HEAD_BYTES}", limits.max_head_bytes),
            ));
        }
        if limits.max_connections == 0 || limits.max_headers == 0 {
            return Err(limit(
                "max_connections",
                "connections and headers must be at least 1".into(),
            ));
        }
        if limits.head_timeout.is_zero() || limits.request_timeout.is_zero() {
            return Err(limit(
                "request_timeout",
                "time limits must be above 0".into(),
            ));
        }
        let io = |what| {
            let name = name.to_string();
            move |source| HttpError::Io { name, what, source }
        };
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(io("starting its runtime"))?;
        match &listener {
            Listener::Tcp(l) => l.set_nonblocking(true),
            Listener::Unix(l) => l.set_nonblocking(true),
        }
        .map_err(io("making the listener non-blocking"))?;
        let stop = Arc::new(Notify::new());
        let counters = Arc::new(Counters::default());
        let (s, c) = (Arc::clone(&stop), Arc::clone(&counters));
        let thread_name = name.to_string();
        let thread = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                runtime.block_on(async move {
                    let served = accept_loop(listener, limits, handler, &c, &s).await;
                    if let Err(e) = served {
                        tracing::error!(server = %thread_name, "stopped taking connections: {e}");
                    }
                });
            })
            .map_err(io("spawning its thread"))?;
        Ok(Self {
            stop,
            counters,
            thread: Some(thread),
        })
    }

    /// What the server met so far.
    pub fn figures(&self) -> ServerFigures {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ServerFigures {
            accepted: get(&c.accepted),
            answered: get(&c.answered),
            refused: get(&c.refused),
            busy: get(&c.busy),
            timed_out: get(&c.timed_out),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The HTTP/1.1 parser's settings for `limits`.
fn builder(limits: Limits) -> http1::Builder {
    let mut b = http1::Builder::new();
    b.keep_alive(false)
        .max_buf_size(limits.max_head_bytes)
        .max_header_size(limits.max_head_bytes)
        .max_headers(limits.max_headers)
        .timer(TokioTimer::new())
        .header_read_timeout(limits.head_timeout);
    b
}

/// A server's request handling without sockets, one exchange at a time on a runtime of its
/// own: the same parser, limits and handler as [`Server`] (for fuzzing and tests).
pub struct InMemory {
    runtime: tokio::runtime::Runtime,
    builder: Arc<http1::Builder>,
    limits: Limits,
    handler: Arc<dyn Handler>,
    counters: Arc<Counters>,
}

impl InMemory {
    /// Handling as [`Server::start`] would set it up.
    pub fn new(limits: Limits, handler: Arc<dyn Handler>) -> Result<Self, HttpError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .map_err(|source| HttpError::Io {
                name: "in-memory".into(),
                what: "starting its runtime",
                source,
            })?;
        let mut b = builder(limits);
        // The client's side closes after its request: its answer still goes out.
        b.half_close(true);
        Ok(Self {
            runtime,
            builder: Arc::new(b),
            limits,
            handler,
            counters: Arc::default(),
        })
    }

    /// `request`'s bytes sent whole (then the client's side closed): what came back.
    pub fn exchange(&self, request: &[u8]) -> Vec<u8> {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        self.runtime.block_on(async {
            let (mut client, server) = tokio::io::duplex(self.limits.max_head_bytes * 2);
            let service = service(
                Arc::clone(&self.handler),
                self.limits,
                Arc::clone(&self.counters),
            );
            let serving =
                tokio::spawn(run(Arc::clone(&self.builder), server, service, self.limits));
            let mut answer = Vec::new();
            let (mut rx, mut tx) = tokio::io::split(&mut client);
            let send = async {
                let _ = tx.write_all(request).await;
                let _ = tx.shutdown().await;
            };
            let receive = rx.read_to_end(&mut answer);
            let _ = tokio::join!(send, receive);
            let _ = serving.await;
            answer
        })
    }
}

/// The service answering one connection's requests through `handler`.
fn service(
    handler: Arc<dyn Handler>,
    limits: Limits,
    counters: Arc<Counters>,
) -> impl hyper::service::Service<
    hyper::Request<Incoming>,
    Response = hyper::Response<Full<Bytes>>,
    Error = Infallible,
    Future = impl Future<Output = Result<hyper::Response<Full<Bytes>>, Infallible>> + Send,
> + Send
+ 'static {
    service_fn(move |req| {
        let (h, c) = (Arc::clone(&handler), Arc::clone(&counters));
        async move { Ok::<_, Infallible>(respond(req, limits, h.as_ref(), &c).await) }
    })
}

async fn accept_loop(
    listener: Listener,
    limits: Limits,
    handler: Arc<dyn Handler>,
    counters: &Arc<Counters>,
    stop: &Notify,
) -> std::io::Result<()> {
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let builder = Arc::new(builder(limits));
    let serve = |io| serve_connection(io, &slots, &builder, &handler, limits, Arc::clone(counters));
    match listener {
        Listener::Tcp(l) => {
            let l = tokio::net::TcpListener::from_std(l)?;
            loop {
                tokio::select! {
                    () = stop.notified() => return Ok(()),
                    got = l.accept() => match got {
                        Ok((s, _)) => {
                            // Small answers: send them at once.
                            let _ = s.set_nodelay(true);
                            serve(Conn::Tcp(s));
                        }
                        Err(e) => accept_error(e).await?,
                    },
                }
            }
        }
        Listener::Unix(l) => {
            let l = tokio::net::UnixListener::from_std(l)?;
            loop {
                tokio::select! {
                    () = stop.notified() => return Ok(()),
                    got = l.accept() => match got {
                        Ok((s, _)) => serve(Conn::Unix(s)),
                        Err(e) => accept_error(e).await?,
                    },
                }
            }
        }
    }
}

/// An accept that failed: out of descriptors and the like pass (after a pause, so that the
/// loop does not spin); anything else ends the server.
async fn accept_error(e: std::io::Error) -> std::io::Result<()> {
    use std::io::ErrorKind::*;
    match e.kind() {
        ConnectionAborted | ConnectionReset | Interrupted | WouldBlock => Ok(()),
        _ if e.raw_os_error().is_some_and(|c| c == 24 || c == 23) => {
            tracing::warn!("accept: {e}; pausing 100 ms");
            tokio::time::sleep(Duration::from_millis(100)).await;
            Ok(())
        }
        _ => Err(e),
    }
}

enum Conn {
    Tcp(tokio::net::TcpStream),
    Unix(tokio::net::UnixStream),
}

impl Conn {
    fn try_write(&self, b: &[u8]) -> std::io::Result<usize> {
        match self {
            Self::Tcp(s) => s.try_write(b),
            Self::Unix(s) => s.try_write(b),
        }
    }
}

fn serve_connection(
    conn: Conn,
    slots: &Arc<Semaphore>,
    builder: &Arc<http1::Builder>,
    handler: &Arc<dyn Handler>,
    limits: Limits,
    counters: Arc<Counters>,
) {
    Counters::bump(&counters.accepted);
    let Ok(slot) = Arc::clone(slots).try_acquire_owned() else {
        // Every slot taken: a fresh socket's send buffer is empty, so the fixed answer goes
        // out without waiting; the connection closes when dropped.
        Counters::bump(&counters.busy);
        let _ = conn.try_write(BUSY);
        return;
    };
    let builder = Arc::clone(builder);
    let service = service(Arc::clone(handler), limits, Arc::clone(&counters));
    tokio::spawn(async move {
        let _slot = slot;
        let done = match conn {
            Conn::Tcp(s) => run(builder, s, service, limits).await,
            Conn::Unix(s) => run(builder, s, service, limits).await,
        };
        match done {
            Err(()) => Counters::bump(&counters.timed_out),
            Ok(Err(e)) => {
                if e.is_timeout() {
                    Counters::bump(&counters.timed_out);
                } else if e.is_parse() || e.is_parse_too_large() {
                    Counters::bump(&counters.refused);
                }
                tracing::debug!("connection ended: {e}");
            }
            Ok(Ok(())) => {}
        }
    });
}

/// One connection within the whole-request time; `Err(())` when that ran out.
async fn run<S, F>(
    builder: Arc<http1::Builder>,
    stream: S,
    service: F,
    limits: Limits,
) -> Result<hyper::Result<()>, ()>
where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
    F: hyper::service::Service<
            hyper::Request<Incoming>,
            Response = hyper::Response<Full<Bytes>>,
            Error = Infallible,
        >,
    F::Future: Send + 'static,
{
    let conn = builder.serve_connection(TokioIo::new(stream), service);
    tokio::time::timeout(limits.request_timeout, conn)
        .await
        .map_err(|_| ())
}

async fn respond(
    req: hyper::Request<Incoming>,
    limits: Limits,
    handler: &dyn Handler,
    counters: &Counters,
) -> hyper::Response<Full<Bytes>> {
    let (parts, body) = req.into_parts();
    let declared = parts
        .headers
        .get(hyper::header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    let too_large = || {
        let message = format!("request body: at most {} bytes", limits.max_body_bytes);
        handler.refusal(413, &message)
    };
    let answer = if declared.is_some_and(|n| n > limits.max_body_bytes as u64) {
        Counters::bump(&counters.refused);
        too_large()
    } else {
        match Limited::new(body, limits.max_body_bytes).collect().await {
            Err(e) if e.is::<http_body_util::LengthLimitError>() => {
                Counters::bump(&counters.refused);
                too_large()
            }
            Err(e) => {
                Counters::bump(&counters.refused);
                handler.refusal(400, &format!("request body: {e}"))
            }
            Ok(b) => {
                let request = Request {
                    method: parts.method.as_str().to_string(),
                    path: parts.uri.path().to_string(),
                    headers: parts.headers,
                    body: b.to_bytes(),
                };
                Counters::bump(&counters.answered);
                handler.handle(&request)
            }
        }
    };
    into_hyper(answer)
}

fn into_hyper(r: Response) -> hyper::Response<Full<Bytes>> {
    let mut out = hyper::Response::new(Full::new(Bytes::from(r.body)));
    *out.status_mut() =
        hyper::StatusCode::from_u16(r.status).unwrap_or(hyper::StatusCode::INTERNAL_SERVER_ERROR);
    let h = out.headers_mut();
    h.insert(
        hyper::header::CONTENT_TYPE,
        hyper::header::HeaderValue::from_static(r.content_type),
    );
    for (name, value) in r.headers {
        if let Ok(v) = hyper::header::HeaderValue::from_str(&value) {
            h.insert(name, v);
        }
    }
    out
}

#[cfg(test)]
mod tests;
