//! Plain-HTTP side of the port: `GET /healthz` → `200 OK` (like openpi's
//! `process_request` hook), busy/oversize-header refusals, and a stream
//! wrapper that replays the already-read request head to tungstenite.

use std::io::{self, Read, Write};
use std::net::TcpStream;

/// Upper bound on an HTTP request head (request line + headers).
pub const MAX_HEAD_BYTES: usize = 16 * 1024;

pub enum Head {
    /// Complete head (and anything read after it).
    Complete(Vec<u8>),
    /// Peer closed or timed out before finishing the head.
    Incomplete,
    TooLarge,
}

/// Read until the end of the HTTP request head (`\r\n\r\n`).
pub fn read_head(stream: &mut TcpStream) -> io::Result<Head> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = match stream.read(&mut chunk) {
            Ok(0) => return Ok(Head::Incomplete),
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(Head::Incomplete)
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        let scan_from = buf.len().saturating_sub(3);
        buf.extend_from_slice(&chunk[..n]);
        if buf[scan_from..].windows(4).any(|w| w == b"\r\n\r\n") {
            return Ok(Head::Complete(buf));
        }
        if buf.len() > MAX_HEAD_BYTES {
            return Ok(Head::TooLarge);
        }
    }
}

/// Is this a `GET /healthz` (or `HEAD /healthz`), query string ignored?
pub fn is_health_check(head: &[u8]) -> bool {
    let line_end = head.iter().position(|&b| b == b'\r').unwrap_or(head.len());
    let line = String::from_utf8_lossy(&head[..line_end]);
    let mut parts = line.split(' ');
    let method = parts.next().unwrap_or("");
    let path = parts.next().unwrap_or("");
    let path = path.split('?').next().unwrap_or("");
    matches!(method, "GET" | "HEAD") && path == "/healthz"
}

/// Does the request ask for a websocket upgrade (`Upgrade: websocket`)?
pub fn is_websocket_upgrade(head: &[u8]) -> bool {
    String::from_utf8_lossy(head).split("\r\n").any(|line| {
        let mut kv = line.splitn(2, ':');
        let k = kv.next().unwrap_or("").trim();
        let v = kv.next().unwrap_or("").trim();
        k.eq_ignore_ascii_case("upgrade") && v.to_ascii_lowercase().contains("websocket")
    })
}

/// Write a minimal HTTP/1.1 response and close.
pub fn respond(stream: &mut TcpStream, status: &str, body: &str) {
    let msg = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(msg.as_bytes());
    let _ = stream.flush();
    let _ = stream.shutdown(std::net::Shutdown::Write);
}

/// A `TcpStream` that first yields bytes already read from it.
pub struct PrefixedStream {
    prefix: Vec<u8>,
    pos: usize,
    pub inner: TcpStream,
}

impl PrefixedStream {
    pub fn new(prefix: Vec<u8>, inner: TcpStream) -> Self {
        PrefixedStream {
            prefix,
            pos: 0,
            inner,
        }
    }
}

impl Read for PrefixedStream {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.pos < self.prefix.len() {
            let n = buf.len().min(self.prefix.len() - self.pos);
            buf[..n].copy_from_slice(&self.prefix[self.pos..self.pos + n]);
            self.pos += n;
            if self.pos == self.prefix.len() {
                self.prefix = Vec::new();
                self.pos = 0;
            }
            return Ok(n);
        }
        self.inner.read(buf)
    }
}

impl Write for PrefixedStream {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_path_detection() {
        assert!(is_health_check(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"));
        assert!(is_health_check(b"GET /healthz?probe=1 HTTP/1.1\r\n\r\n"));
        assert!(!is_health_check(b"GET / HTTP/1.1\r\n\r\n"));
        assert!(!is_health_check(b"POST /healthz HTTP/1.1\r\n\r\n"));
        assert!(!is_health_check(b"GET /healthzz HTTP/1.1\r\n\r\n"));
        assert!(is_websocket_upgrade(
            b"GET / HTTP/1.1\r\nupgrade: WebSocket\r\n\r\n"
        ));
        assert!(!is_websocket_upgrade(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"));
    }
}
