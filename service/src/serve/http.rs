//! The operations endpoint (`--metrics-listen`, SPEC §8.2, `docs/DEPLOY.md`,
//! "Metrics and probes"): a minimal HTTP/1.1 responder on a tokio `TcpListener`, no
//! web framework. One request per connection, answered and closed:
//!
//! | request | answer |
//! |---|---|
//! | `GET /metrics` | 200, the [`Metrics`] text |
//! | `GET /livez` | 200 while the process runs |
//! | `GET /readyz` | 200 once the checkpoints are read and the intake subscriber is declared; 503 before and while shutting down |
//! | another path | 404 |
//! | another method | 405 (`HEAD` is answered as `GET`, without the body) |
//! | not an HTTP/1.x request line | 400 |
//! | headers over [`MAX_REQUEST`] bytes | 431 |
//! | nothing complete within [`READ_TIMEOUT`] | 408 |
//!
//! Network input never panics the service: a bad request gets its status
//! and the connection is closed; at most [`MAX_CONNECTIONS`] are served at
//! once (the next wait to be accepted).

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;
use tokio::task::JoinHandle;

use super::error::ServeError;
use super::metrics::{Metrics, CONTENT_TYPE as METRICS_CONTENT_TYPE};

/// The largest request line plus headers read, bytes.
pub const MAX_REQUEST: usize = 8 * 1024;

/// How long a client has to send its request, and then to take the answer.
pub const READ_TIMEOUT: Duration = Duration::from_secs(5);

/// The most connections served at once.
pub const MAX_CONNECTIONS: usize = 32;

/// Whether the service takes samples: `/readyz` answers 200 only while set.
#[derive(Debug, Default)]
pub struct Readiness(AtomicBool);

impl Readiness {
    /// Marks the service ready (`true`) or not.
    pub fn set(&self, ready: bool) {
        self.0.store(ready, Ordering::Relaxed);
    }

    /// Whether the service is ready.
    pub fn get(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// What the endpoint answers from.
#[derive(Debug)]
pub struct Site {
    /// The metrics of `/metrics`.
    pub metrics: Arc<Metrics>,
    /// The state of `/readyz`.
    pub readiness: Arc<Readiness>,
}

/// One answer: status, content type and body.
#[derive(Debug, PartialEq, Eq)]
pub struct Response {
    /// The HTTP status code.
    pub status: u16,
    /// The `Content-Type` header.
    pub content_type: &'static str,
    /// The body (sent unless the request was `HEAD`).
    pub body: String,
    /// Whether the request was `HEAD`.
    pub head: bool,
}

const TEXT: &str = "text/plain; charset=utf-8";

impl Response {
    fn text(status: u16, body: impl Into<String>) -> Self {
        Self {
            status,
            content_type: TEXT,
            body: body.into(),
            head: false,
        }
    }

    fn reason(&self) -> &'static str {
        match self.status {
            200 => "OK",
            400 => "Bad Request",
            404 => "Not Found",
            405 => "Method Not Allowed",
            408 => "Request Timeout",
            431 => "Request Header Fields Too Large",
            500 => "Internal Server Error",
            503 => "Service Unavailable",
            _ => "",
        }
    }

    /// The bytes on the wire: status line, headers, body.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = format!(
            "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n",
            self.status,
            self.reason(),
            self.content_type,
            self.body.len()
        );
        if self.status == 405 {
            out.push_str("Allow: GET, HEAD\r\n");
        }
        out.push_str("\r\n");
        let mut bytes = out.into_bytes();
        if !self.head {
            bytes.extend_from_slice(self.body.as_bytes());
        }
        bytes
    }
}

/// The end of the request head (request line and headers) in `buffer`: the
/// index after the blank line (`\r\n\r\n` or a bare `\n\n`).
fn head_end(buffer: &[u8]) -> Option<usize> {
    let crlf = buffer.windows(4).position(|w| w == b"\r\n\r\n").map(|i| i + 4);
    let lf = buffer.windows(2).position(|w| w == b"\n\n").map(|i| i + 2);
    match (crlf, lf) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

impl Site {
    /// The answer to a complete request head.
    pub fn respond(&self, head: &[u8]) -> Response {
        let line = head.split(|&b| b == b'\n').next().unwrap_or_default();
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        let Ok(line) = std::str::from_utf8(line) else {
            return Response::text(400, "the request line is not text\n");
        };
        let parts: Vec<&str> = line.split(' ').collect();
        let [method, target, version] = parts[..] else {
            return Response::text(400, "expected METHOD PATH HTTP/1.1\n");
        };
        let is_token = !method.is_empty() && method.bytes().all(|b| b.is_ascii_uppercase());
        if !is_token || !target.starts_with('/') || !matches!(version, "HTTP/1.0" | "HTTP/1.1") {
            return Response::text(400, "expected METHOD PATH HTTP/1.1\n");
        }
        let head = match method {
            "GET" => false,
            "HEAD" => true,
            _ => return Response::text(405, "only GET and HEAD\n"),
        };
        let path = target.split('?').next().unwrap_or(target);
        let response = match path {
            "/metrics" => match self.metrics.render() {
                Ok(body) => Response {
                    status: 200,
                    content_type: METRICS_CONTENT_TYPE,
                    body,
                    head: false,
                },
                Err(_) => Response::text(500, "the metrics could not be written\n"),
            },
            "/livez" => Response::text(200, "live\n"),
            "/readyz" if self.readiness.get() => Response::text(200, "ready\n"),
            "/readyz" => Response::text(503, "not ready: starting or shutting down\n"),
            _ => Response::text(404, "not found; try /metrics, /livez or /readyz\n"),
        };
        Response { head, ..response }
    }

    /// Reads one request head from `stream` (at most [`MAX_REQUEST`]
    /// bytes, within [`READ_TIMEOUT`]) and answers it; `None` if the client
    /// went away without sending anything.
    async fn answer(&self, stream: &mut TcpStream) -> Option<Response> {
        let mut buffer = Vec::with_capacity(1024);
        let mut chunk = [0u8; 1024];
        let read = tokio::time::timeout(READ_TIMEOUT, async {
            loop {
                if let Some(end) = head_end(&buffer) {
                    return Some(self.respond(&buffer[..end]));
                }
                if buffer.len() >= MAX_REQUEST {
                    return Some(Response::text(431, "request head too large\n"));
                }
                match stream.read(&mut chunk).await {
                    Ok(0) | Err(_) if buffer.is_empty() => return None,
                    Ok(0) | Err(_) => return Some(Response::text(400, "incomplete request\n")),
                    Ok(n) => buffer.extend_from_slice(&chunk[..n]),
                }
            }
        })
        .await;
        read.unwrap_or_else(|_| Some(Response::text(408, "no complete request in time\n")))
    }

    /// Serves one connection: one request, one answer, close.
    async fn serve(&self, mut stream: TcpStream) {
        let Some(response) = self.answer(&mut stream).await else {
            return;
        };
        let written = tokio::time::timeout(READ_TIMEOUT, async {
            stream.write_all(&response.to_bytes()).await?;
            stream.shutdown().await
        })
        .await;
        if let Ok(Err(e)) = written {
            tracing::debug!("cannot answer a metrics request: {e}");
        }
    }
}

/// The running endpoint: its address and its accept loop, stopped on drop.
#[derive(Debug)]
pub struct HttpServer {
    addr: SocketAddr,
    task: JoinHandle<()>,
}

impl HttpServer {
    /// Binds `addr` and serves `site` on it until dropped.
    pub async fn start(addr: SocketAddr, site: Site) -> Result<HttpServer, ServeError> {
        let bind_error = |source| ServeError::MetricsBind { addr, source };
        let listener = TcpListener::bind(addr).await.map_err(bind_error)?;
        let bound = listener.local_addr().map_err(bind_error)?;
        let task = tokio::spawn(accept_loop(listener, Arc::new(site)));
        Ok(HttpServer { addr: bound, task })
    }

    /// The address bound (the real port when asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops accepting and returns once the listening socket is closed
    /// (connections being answered finish on their own, within their
    /// timeouts).
    pub async fn stop(mut self) {
        self.task.abort();
        let _ = (&mut self.task).await;
    }
}

impl Drop for HttpServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Accepts connections, each served in its own task, at most
/// [`MAX_CONNECTIONS`] at once.
async fn accept_loop(listener: TcpListener, site: Arc<Site>) {
    let permits = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    loop {
        let Ok(permit) = permits.clone().acquire_owned().await else {
            return;
        };
        match listener.accept().await {
            Ok((stream, _)) => {
                let site = site.clone();
                tokio::spawn(async move {
                    site.serve(stream).await;
                    drop(permit);
                });
            }
            Err(e) => {
                // Out of file descriptors, usually: wait rather than spin.
                tracing::warn!("metrics endpoint cannot accept a connection: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::stats::Stats;

    fn site(ready: bool) -> Site {
        let stats = Arc::new(Stats::new("i".into(), 1, Duration::from_secs(1)));
        let readiness = Arc::new(Readiness::default());
        readiness.set(ready);
        Site {
            metrics: Arc::new(Metrics::new(stats)),
            readiness,
        }
    }

    #[test]
    fn paths_methods_and_malformed_lines_get_their_status() {
        let site = site(false);
        let status = |head: &[u8]| site.respond(head).status;
        assert_eq!(status(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n"), 200);
        assert_eq!(status(b"GET /metrics?x=1 HTTP/1.0\n\n"), 200);
        assert_eq!(status(b"GET /livez HTTP/1.1\r\n\r\n"), 200);
        assert_eq!(status(b"GET /readyz HTTP/1.1\r\n\r\n"), 503);
        assert_eq!(status(b"GET /nope HTTP/1.1\r\n\r\n"), 404);
        assert_eq!(status(b"POST /metrics HTTP/1.1\r\n\r\n"), 405);
        for bad in [
            &b"\r\n\r\n"[..],
            b"garbage\r\n\r\n",
            b"GET  /metrics HTTP/1.1\r\n\r\n",
            b"GET metrics HTTP/1.1\r\n\r\n",
            b"GET /metrics HTTP/2\r\n\r\n",
            b"get /metrics HTTP/1.1\r\n\r\n",
            b"\xff\xfe /metrics HTTP/1.1\r\n\r\n",
        ] {
            assert_eq!(status(bad), 400, "{}", String::from_utf8_lossy(bad));
        }
        assert_eq!(
            self::site(true).respond(b"GET /readyz HTTP/1.1\r\n\r\n").status,
            200
        );
    }

    #[test]
    fn head_sends_the_headers_without_the_body() {
        let response = site(true).respond(b"HEAD /livez HTTP/1.1\r\n\r\n");
        let text = String::from_utf8(response.to_bytes()).expect("text");
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
        assert!(text.contains("Content-Length: 5\r\n"), "{text}");
        assert!(text.ends_with("\r\n\r\n"), "{text}");
    }

    #[test]
    fn the_head_ends_at_the_first_blank_line() {
        assert_eq!(head_end(b"GET / HTTP/1.1\r\nA: b\r\n\r\nbody"), Some(24));
        assert_eq!(head_end(b"GET / HTTP/1.1\n\n"), Some(16));
        assert_eq!(head_end(b"GET / HTTP/1.1\r\nA: b\r\n"), None);
    }
}
