//! The harness: `hycbf serve` as a child process on a temporary store.
//!
//! Owns: the command line of a child `hycbf --db DB serve --addr 127.0.0.1:0 ARGS` (the binary's
//! path is the caller's), which variables of the caller's environment it keeps, where its standard
//! error goes, the address it listens on (read from its first line of output), waiting until it
//! answers `/healthz`, and stopping it: SIGTERM with a deadline, or SIGKILL. A server still running
//! when its handle is dropped is killed, and a temporary store is deleted with it. It must not
//! choose the server's settings beyond the address: the flags are the caller's.

use std::ffi::{OsStr, OsString};
use std::io::{BufRead as _, BufReader, Read as _};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The line `hycbf serve` prints first, before the address it listens on.
const LISTENING: &str = "hycbf listening on http://";

/// Where the child's standard error goes.
#[derive(Debug, Clone)]
pub enum Stderr {
    /// Kept in memory: [`ChildServer::stderr`], [`ChildServer::wait_log`].
    Capture,
    /// Appended to this file (created if missing), which outlives restarts of the server.
    Append(PathBuf),
    /// The caller's own standard error.
    Inherit,
    /// Discarded.
    Null,
}

/// Why a child server could not be started, reached or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("cannot create a temporary directory for the store: {0}")]
    TempDir(#[source] std::io::Error),
    #[error("cannot open the log file {}: {source}", path.display())]
    LogFile { path: PathBuf, source: std::io::Error },
    #[error("cannot start {} serve: {source}", bin.display())]
    Spawn { bin: PathBuf, source: std::io::Error },
    #[error("the child server did not print its address within {} s{}", within.as_secs_f64(), tail(stderr))]
    NoAddress { within: Duration, stderr: String },
    #[error("the child server exited ({status}) before printing its address{}", tail(stderr))]
    ExitedEarly { status: String, stderr: String },
    #[error("unexpected first line from the child server: {0}")]
    UnexpectedLine(String),
    #[error("the child server did not answer GET /healthz with 200 within {} s{}", within.as_secs_f64(), tail(stderr))]
    NotHealthy { within: Duration, stderr: String },
    #[error("the child server had already exited ({0})")]
    AlreadyExited(ExitStatus),
    #[error("the child server exited with {0}")]
    ExitedWith(ExitStatus),
    #[error("the child server did not stop within {} s of SIGTERM and was killed", within.as_secs_f64())]
    StopTimeout { within: Duration },
    #[error("cannot signal the child server: {0}")]
    Signal(#[source] std::io::Error),
}

/// The captured standard error as the end of an error message (nothing when none was captured).
fn tail(stderr: &str) -> String {
    if stderr.trim().is_empty() {
        String::new()
    } else {
        format!("; its standard error:\n{stderr}")
    }
}

/// How to start `hycbf serve`: the binary, the store, the flags and the environment.
#[derive(Debug, Clone)]
pub struct Serve {
    bin: PathBuf,
    db: Option<PathBuf>,
    args: Vec<OsString>,
    envs: Vec<(OsString, OsString)>,
    removed: Vec<OsString>,
    clear_hycbf_env: bool,
    stderr: Stderr,
    startup: Duration,
}

impl Serve {
    /// `bin serve` on a fresh temporary store, standard error captured, at most 60 s to start.
    pub fn new(bin: impl Into<PathBuf>) -> Serve {
        Serve {
            bin: bin.into(),
            db: None,
            args: Vec::new(),
            envs: Vec::new(),
            removed: Vec::new(),
            clear_hycbf_env: false,
            stderr: Stderr::Capture,
            startup: Duration::from_secs(60),
        }
    }

    /// The database file to serve (kept by the caller) instead of a temporary one.
    pub fn db(mut self, db: impl Into<PathBuf>) -> Serve {
        self.db = Some(db.into());
        self
    }

    /// A flag of `hycbf serve` (or a global one such as `--log`), after those given before.
    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> Serve {
        self.args.push(arg.as_ref().to_owned());
        self
    }

    /// Flags, after those given before (a later value of the same flag wins).
    pub fn args<I, S>(mut self, args: I) -> Serve
    where
        I: IntoIterator<Item = S>,
        S: AsRef<OsStr>,
    {
        self.args.extend(args.into_iter().map(|a| a.as_ref().to_owned()));
        self
    }

    /// Sets a variable in the child's environment.
    pub fn env(mut self, key: impl AsRef<OsStr>, value: impl AsRef<OsStr>) -> Serve {
        self.envs.push((key.as_ref().to_owned(), value.as_ref().to_owned()));
        self
    }

    /// Removes a variable of the caller's environment from the child's.
    pub fn env_remove(mut self, key: impl AsRef<OsStr>) -> Serve {
        self.removed.push(key.as_ref().to_owned());
        self
    }

    /// Removes every `HYCBF_` variable of the caller's environment from the child's (those set
    /// with [`Serve::env`] are kept).
    pub fn clear_hycbf_env(mut self) -> Serve {
        self.clear_hycbf_env = true;
        self
    }

    /// Where the child's standard error goes.
    pub fn stderr(mut self, stderr: Stderr) -> Serve {
        self.stderr = stderr;
        self
    }

    /// How long the child may take to print its address.
    pub fn startup_timeout(mut self, within: Duration) -> Serve {
        self.startup = within;
        self
    }

    /// The command `bin --db DB serve [--addr 127.0.0.1:0] ARGS` with the environment applied
    /// (`--addr` only when the flags have none). Standard input is closed; the other streams are
    /// the caller's to set, for a run that is not expected to start a server.
    pub fn command(&self, db: &Path) -> Command {
        let mut cmd = Command::new(&self.bin);
        if self.clear_hycbf_env {
            for (k, _) in std::env::vars_os() {
                if k.to_string_lossy().starts_with("HYCBF_") {
                    cmd.env_remove(k);
                }
            }
        }
        for k in &self.removed {
            cmd.env_remove(k);
        }
        for (k, v) in &self.envs {
            cmd.env(k, v);
        }
        cmd.arg("--db").arg(db).arg("serve");
        if !self.args.iter().any(|a| a == "--addr") {
            cmd.args(["--addr", "127.0.0.1:0"]);
        }
        cmd.args(&self.args);
        cmd.stdin(Stdio::null());
        cmd
    }

    /// Starts the server and waits until it prints the address it listens on.
    pub fn spawn(self) -> Result<ChildServer, ServerError> {
        let (dir, db) = match &self.db {
            Some(db) => (None, db.clone()),
            None => {
                let dir = tempfile::Builder::new().prefix("hycbf-serve-").tempdir().map_err(ServerError::TempDir)?;
                let db = dir.path().join("hycbf.db");
                (Some(dir), db)
            }
        };
        let mut cmd = self.command(&db);
        cmd.stdout(Stdio::piped());
        match &self.stderr {
            Stderr::Capture => cmd.stderr(Stdio::piped()),
            Stderr::Append(path) => {
                let file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .map_err(|source| ServerError::LogFile { path: path.clone(), source })?;
                cmd.stderr(file)
            }
            Stderr::Inherit => cmd.stderr(Stdio::inherit()),
            Stderr::Null => cmd.stderr(Stdio::null()),
        };
        let mut child = cmd.spawn().map_err(|source| ServerError::Spawn { bin: self.bin.clone(), source })?;
        let captured = child.stderr.take().map(|mut pipe| {
            let sink = Arc::new(Mutex::new(String::new()));
            let writer = sink.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 8192];
                while let Ok(n) = pipe.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    writer.lock().unwrap_or_else(|e| e.into_inner()).push_str(&String::from_utf8_lossy(&buf[..n]));
                }
            });
            sink
        });
        let stdout = child.stdout.take().expect("the child's stdout is piped");
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            if let Some(Ok(first)) = lines.next() {
                let _ = tx.send(first);
            }
            // Keep the pipe drained so the server never writes into a closed one.
            for _ in lines {}
        });
        let mut server = ChildServer { child, addr: SocketAddr::from(([127, 0, 0, 1], 0)), db, captured, _dir: dir };
        let line = match rx.recv_timeout(self.startup) {
            Ok(line) => line,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                server.kill_and_reap();
                return Err(ServerError::NoAddress { within: self.startup, stderr: server.stderr() });
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                let status = server.child.wait().map(|s| s.to_string()).unwrap_or_else(|e| e.to_string());
                // The standard error is complete once the child has exited and its pipe is read.
                std::thread::sleep(Duration::from_millis(50));
                return Err(ServerError::ExitedEarly { status, stderr: server.stderr() });
            }
        };
        let Some(addr) = line.strip_prefix(LISTENING).and_then(|a| a.trim().parse::<SocketAddr>().ok()) else {
            server.kill_and_reap();
            return Err(ServerError::UnexpectedLine(line));
        };
        server.addr = reachable(addr);
        Ok(server)
    }
}

/// The address to connect to: a server listening on every interface is reached on loopback.
fn reachable(addr: SocketAddr) -> SocketAddr {
    match addr.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => SocketAddr::new(Ipv4Addr::LOCALHOST.into(), addr.port()),
        IpAddr::V6(ip) if ip.is_unspecified() => SocketAddr::new(Ipv6Addr::LOCALHOST.into(), addr.port()),
        _ => addr,
    }
}

/// A running child `hycbf serve`.
pub struct ChildServer {
    child: Child,
    addr: SocketAddr,
    db: PathBuf,
    captured: Option<Arc<Mutex<String>>>,
    _dir: Option<tempfile::TempDir>,
}

impl ChildServer {
    /// The address to send requests to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://HOST:PORT`.
    pub fn base(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// `http://HOST:PORT` followed by `path`.
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    /// The database file the server runs on.
    pub fn db(&self) -> &Path {
        &self.db
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Everything the server wrote to standard error so far (empty unless it is captured).
    pub fn stderr(&self) -> String {
        self.captured.as_ref().map(|s| s.lock().unwrap_or_else(|e| e.into_inner()).clone()).unwrap_or_default()
    }

    /// Waits (at most `timeout`) until the captured standard error contains `needle`; true if it
    /// did.
    pub async fn wait_log(&self, needle: &str, timeout: Duration) -> bool {
        let started = Instant::now();
        while !self.stderr().contains(needle) {
            if started.elapsed() > timeout {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        true
    }

    /// Waits (at most `within`) until `GET /healthz` answers 200.
    pub async fn wait_healthy(&self, within: Duration) -> Result<(), ServerError> {
        let client =
            reqwest::Client::builder().timeout(Duration::from_secs(10)).build().expect("a plain HTTP client builds");
        let url = self.url("/healthz");
        let started = Instant::now();
        while client.get(&url).send().await.map(|r| r.status() != 200).unwrap_or(true) {
            if started.elapsed() > within {
                return Err(ServerError::NotHealthy { within, stderr: self.stderr() });
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        Ok(())
    }

    /// SIGKILL: no shutdown code runs. Returns once the process is reaped.
    pub fn kill(&mut self) -> Result<ExitStatus, ServerError> {
        self.child.kill().map_err(ServerError::Signal)?;
        self.child.wait().map_err(ServerError::Signal)
    }

    /// SIGTERM, then waits (at most `within`) for the graceful shutdown, which must exit 0; a
    /// server still running then is killed.
    pub fn stop(&mut self, within: Duration) -> Result<(), ServerError> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return Err(ServerError::AlreadyExited(status));
        }
        // SAFETY: kill(2) on the pid of a child this process started and has not reaped.
        if unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) } != 0 {
            return Err(ServerError::Signal(std::io::Error::last_os_error()));
        }
        let started = Instant::now();
        while started.elapsed() < within {
            if let Ok(Some(status)) = self.child.try_wait() {
                return if status.success() { Ok(()) } else { Err(ServerError::ExitedWith(status)) };
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_and_reap();
        Err(ServerError::StopTimeout { within })
    }

    fn kill_and_reap(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Drop for ChildServer {
    /// A failing test or tool must not leave its server running (it would keep the store open).
    fn drop(&mut self) {
        self.kill_and_reap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_on_every_interface_is_reached_on_loopback() {
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert_eq!(reachable(any), "127.0.0.1:8080".parse().unwrap());
        let any6: SocketAddr = "[::]:8080".parse().unwrap();
        assert_eq!(reachable(any6), "[::1]:8080".parse().unwrap());
        let local: SocketAddr = "192.168.1.2:80".parse().unwrap();
        assert_eq!(reachable(local), local);
    }
}
