//! The server under soak: one given by `--url`, or a child `hycbf serve` the soak starts itself.
//!
//! Owns: where the soak's requests go and the key they carry, reading `--url`, finding the `hycbf`
//! binary (`--hycbf`, else the one beside this executable) and starting it through the test kit's
//! server harness on a temporary database, and the size of that database. It must not judge what
//! the server answers: the load phase, the memory sampler and the verdict do.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hycbf_testkit::server::{ChildServer, Serve, Stderr};
use serde_json::Value;

use crate::client::{request_with_key, Conn};

/// Where requests go, and the key they carry.
pub struct Target {
    pub addr: SocketAddr,
    pub auth: Option<String>,
}

impl Target {
    pub fn request(&self, method: &str, path: &str, body: Option<&[u8]>) -> Vec<u8> {
        request_with_key(method, self.addr, path, body, self.auth.as_deref())
    }

    /// One request on a fresh connection: (status, body).
    pub async fn call_raw(&self, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Vec<u8>), String> {
        let mut c = Conn::open(self.addr).await?;
        c.send(&self.request(method, path, body)).await.map_err(|e| format!("{method} {path}: {e}"))
    }

    /// One request on a fresh connection: (status, JSON body or Null).
    pub async fn call(&self, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Value), String> {
        let (status, body) = self.call_raw(method, path, body).await?;
        let v = if body.is_empty() { Value::Null } else { serde_json::from_slice(&body).unwrap_or(Value::Null) };
        Ok((status, v))
    }

    /// Waits for a job to succeed; any other end is an error.
    pub async fn wait_job(&self, job_id: &str, timeout: Duration) -> Result<(), String> {
        let started = Instant::now();
        loop {
            let (_, job) = self.call("GET", &format!("/v1/jobs/{job_id}"), None).await?;
            match job["status"].as_str().unwrap_or("") {
                "succeeded" => return Ok(()),
                s @ ("failed" | "cancelled") => return Err(format!("job {job_id} ended {s}: {}", job["error"])),
                s if started.elapsed() > timeout => return Err(format!("job {job_id} is still {s} after {timeout:?}")),
                _ => tokio::time::sleep(Duration::from_millis(200)).await,
            }
        }
    }
}

/// Resolves `http://HOST:PORT[/]` to an address.
pub fn parse_url(url: &str) -> Result<SocketAddr, String> {
    if url.starts_with("https://") {
        return Err(format!("--url {url}: this client speaks plain HTTP only; give an http:// address"));
    }
    let rest = url.strip_prefix("http://").unwrap_or(url);
    let hostport = rest.split('/').next().unwrap_or("");
    hostport
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| format!("--url {url}: expected http://HOST:PORT, and `{hostport}` does not resolve"))
}

/// The `hycbf` binary: `given`, else `hycbf` in this executable's directory (the same target
/// directory when both are built by cargo).
pub fn hycbf_binary(given: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(path) = given {
        if !path.is_file() {
            return Err(format!("--hycbf {}: there is no such file", path.display()));
        }
        return Ok(path.to_path_buf());
    }
    let exe = std::env::current_exe().map_err(|e| format!("cannot find this executable to look beside it: {e}"))?;
    let beside = exe.with_file_name(format!("hycbf{}", std::env::consts::EXE_SUFFIX));
    if beside.is_file() {
        Ok(beside)
    } else {
        Err(format!(
            "there is no hycbf binary beside {} to start a server with: build it (`cargo build --release --bin hycbf`), \
             give its path with --hycbf PATH, or soak a running server with --url",
            exe.display()
        ))
    }
}

/// Starts `bin serve` (warnings only in its log, which goes to this process's standard error) on
/// a temporary database and waits until it answers; the server is stopped when dropped.
pub async fn start_child(bin: &Path, workers: Option<usize>) -> Result<ChildServer, String> {
    let mut serve = Serve::new(bin).args(["--log", "warn"]).stderr(Stderr::Inherit);
    if let Some(w) = workers {
        serve = serve.arg("--workers").arg(w.to_string());
    }
    // The child serves this soak only: no keys, whatever the environment says.
    serve = serve.env_remove("HYCBF_API_KEYS").env_remove("HYCBF_API_KEYS_FILE").env_remove("HYCBF_ADDR");
    let child = serve.spawn().map_err(|e| e.to_string())?;
    child.wait_healthy(Duration::from_secs(60)).await.map_err(|e| e.to_string())?;
    Ok(child)
}

/// The size of a database file with its write-ahead log.
pub fn file_size(path: &Path) -> u64 {
    let wal = PathBuf::from(format!("{}-wal", path.display()));
    [path, wal.as_path()].iter().filter_map(|p| std::fs::metadata(p).ok()).map(|m| m.len()).sum()
}
