//! A small HTTP/1.1 client for load: keep-alive connections over raw TCP.
//!
//! Owns: pre-built request bytes (with an optional Bearer key), one request in flight per
//! connection, reading a response by its `Content-Length`, with no allocation beyond the read
//! buffer. It must not interpret what it reads (status and body go back to the caller), and it
//! speaks plain HTTP only: no TLS, no chunked responses.

use std::net::SocketAddr;

use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// A keep-alive HTTP/1.1 connection.
pub struct Conn {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Conn {
    pub async fn open(addr: SocketAddr) -> Result<Conn, String> {
        let stream = TcpStream::connect(addr).await.map_err(|e| format!("cannot connect to {addr}: {e}"))?;
        let _ = stream.set_nodelay(true);
        Ok(Conn { stream, buf: Vec::with_capacity(64 << 10) })
    }

    /// Sends a pre-built request and reads the response: (status, body).
    pub async fn send(&mut self, request: &[u8]) -> Result<(u16, Vec<u8>), String> {
        self.stream.write_all(request).await.map_err(|e| format!("write: {e}"))?;
        self.buf.clear();
        let header_end = loop {
            if let Some(i) = find(&self.buf, b"\r\n\r\n") {
                break i + 4;
            }
            self.read_more().await?;
        };
        let head = std::str::from_utf8(&self.buf[..header_end]).map_err(|_| "response head is not text".to_string())?;
        let status: u16 = head.get(9..12).and_then(|s| s.parse().ok()).ok_or("no status code in the response")?;
        let mut length = None;
        for line in head.split("\r\n") {
            if let Some((k, v)) = line.split_once(':') {
                if k.eq_ignore_ascii_case("content-length") {
                    length = v.trim().parse::<usize>().ok();
                } else if k.eq_ignore_ascii_case("transfer-encoding") {
                    return Err("chunked responses are not supported by this client".into());
                }
            }
        }
        let length = length.unwrap_or(0);
        while self.buf.len() < header_end + length {
            self.read_more().await?;
        }
        let body = self.buf[header_end..header_end + length].to_vec();
        self.buf.drain(..header_end + length);
        Ok((status, body))
    }

    async fn read_more(&mut self) -> Result<(), String> {
        let mut chunk = [0u8; 16 << 10];
        let n = self.stream.read(&mut chunk).await.map_err(|e| format!("read: {e}"))?;
        if n == 0 {
            return Err("the server closed the connection".into());
        }
        self.buf.extend_from_slice(&chunk[..n]);
        Ok(())
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The bytes of one HTTP/1.1 request without a key.
pub fn request(method: &str, addr: SocketAddr, path: &str, body: Option<&[u8]>) -> Vec<u8> {
    request_with_key(method, addr, path, body, None)
}

/// The bytes of one HTTP/1.1 request, with a Bearer key when one is given.
pub fn request_with_key(method: &str, addr: SocketAddr, path: &str, body: Option<&[u8]>, key: Option<&str>) -> Vec<u8> {
    let mut r = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\n");
    if let Some(key) = key {
        r.push_str(&format!("Authorization: Bearer {key}\r\n"));
    }
    if let Some(b) = body {
        r.push_str(&format!("Content-Type: application/json\r\nContent-Length: {}\r\n", b.len()));
    }
    r.push_str("\r\n");
    let mut bytes = r.into_bytes();
    if let Some(b) = body {
        bytes.extend_from_slice(b);
    }
    bytes
}

/// One request without a key on a fresh connection: (status, JSON body or Null).
pub async fn call(addr: SocketAddr, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Value), String> {
    let mut c = Conn::open(addr).await?;
    let (status, body) = c.send(&request(method, addr, path, body)).await?;
    let v = if body.is_empty() { Value::Null } else { serde_json::from_slice(&body).unwrap_or(Value::Null) };
    Ok((status, v))
}
