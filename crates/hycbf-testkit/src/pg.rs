//! A throw-away PostgreSQL for tests: the server named by `HYCBF_TEST_PG_URL`, or a cluster of
//! our own started on a free loopback port in a temporary directory.
//!
//! Owns: finding the PostgreSQL binaries (`HYCBF_PG_BINDIR`, else the newest
//! `/usr/lib/postgresql/*/bin`, else `pg_config --bindir`, else `PATH`), `initdb` and `postgres`
//! run as the `postgres` user when the tests run as root (initdb refuses root), the cluster's life
//! (it stops and its directory is deleted when the test process exits, however it exits: a shell
//! beside it waits for the end of a pipe from this process), one fresh database per test, and the
//! decision to skip or fail when there is no PostgreSQL (`HYCBF_REQUIRE_PG=1`: fail). The cluster
//! trades durability for speed (fsync off): the tests kill hycbf, never PostgreSQL. It must not
//! know what the tests do with a database.

use std::io::{Read as _, Write as _};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use sqlx::Connection as _;

/// The variable naming a PostgreSQL server to use instead of starting one: a URL of a role that
/// may create databases, e.g. `postgres://postgres@127.0.0.1:5433/postgres`.
pub const URL_VAR: &str = "HYCBF_TEST_PG_URL";
/// The variable that turns a missing PostgreSQL into a failure instead of a skip (CI sets it).
pub const REQUIRE_VAR: &str = "HYCBF_REQUIRE_PG";

/// A PostgreSQL server the tests may create databases on.
pub struct Cluster {
    /// A URL of the maintenance database, as a role that may create databases.
    admin_url: String,
    /// The write end of the pipe the cluster's shell waits on (ours only).
    _alive: Option<Mutex<ChildStdin>>,
}

static CLUSTER: OnceLock<Result<Cluster, String>> = OnceLock::new();
static DATABASES: AtomicU64 = AtomicU64::new(0);

/// Whether a missing PostgreSQL fails the tests (`HYCBF_REQUIRE_PG` set to anything but `0`).
pub fn required() -> bool {
    std::env::var(REQUIRE_VAR).is_ok_and(|v| !v.is_empty() && v != "0")
}

/// The cluster of this test process, started on first use; `Err` says why there is none.
pub fn cluster() -> Result<&'static Cluster, String> {
    CLUSTER
        .get_or_init(|| match std::env::var(URL_VAR) {
            Ok(url) if !url.is_empty() => Ok(Cluster { admin_url: url, _alive: None }),
            _ => start_cluster(),
        })
        .as_ref()
        .map_err(Clone::clone)
}

impl Cluster {
    /// Creates an empty database and returns its URL. The name carries `tag` (the test's name),
    /// the process id and a counter.
    pub async fn create_database(&self, tag: &str) -> Result<String, String> {
        let clean: String =
            tag.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect();
        let n = DATABASES.fetch_add(1, Ordering::Relaxed);
        let mut name = format!("hycbf_{}_{n}_{clean}", std::process::id());
        name.truncate(63);
        let mut conn = self.admin().await?;
        sqlx::query(&format!("CREATE DATABASE \"{name}\""))
            .execute(&mut conn)
            .await
            .map_err(|e| format!("CREATE DATABASE {name}: {e}"))?;
        let _ = conn.close().await;
        Ok(with_database(&self.admin_url, &name))
    }

    /// Drops a database made by `create_database`, closing its connections first.
    pub async fn drop_database(&self, url: &str) -> Result<(), String> {
        let name = database_of(url).ok_or_else(|| format!("no database in {url}"))?;
        let mut conn = self.admin().await?;
        sqlx::query(&format!("DROP DATABASE IF EXISTS \"{name}\" WITH (FORCE)"))
            .execute(&mut conn)
            .await
            .map_err(|e| format!("DROP DATABASE {name}: {e}"))?;
        let _ = conn.close().await;
        Ok(())
    }

    /// A connection to the maintenance database; a server still starting up is waited for.
    async fn admin(&self) -> Result<sqlx::PgConnection, String> {
        let started = Instant::now();
        loop {
            match sqlx::PgConnection::connect(&self.admin_url).await {
                Ok(c) => return Ok(c),
                Err(e) if started.elapsed() < Duration::from_secs(30) => {
                    let _ = e;
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(e) => return Err(format!("cannot connect to {}: {e}", self.admin_url)),
            }
        }
    }
}

/// `url` with its database replaced by `name` (the query string kept).
pub fn with_database(url: &str, name: &str) -> String {
    let (base, query) = match url.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (url, None),
    };
    let scheme_end = base.find("://").map(|i| i + 3).unwrap_or(0);
    let host_part = match base[scheme_end..].find('/') {
        Some(i) => &base[..scheme_end + i],
        None => base,
    };
    match query {
        Some(q) => format!("{host_part}/{name}?{q}"),
        None => format!("{host_part}/{name}"),
    }
}

fn database_of(url: &str) -> Option<String> {
    let base = url.split('?').next()?;
    let scheme_end = base.find("://")? + 3;
    let slash = base[scheme_end..].find('/')?;
    Some(base[scheme_end + slash + 1..].to_string()).filter(|s| !s.is_empty())
}

/// The directory holding `initdb` and `postgres`.
fn bindir() -> Result<PathBuf, String> {
    if let Ok(dir) = std::env::var("HYCBF_PG_BINDIR") {
        return Ok(PathBuf::from(dir));
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let v: u32 = e.file_name().to_str()?.parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").exists().then_some((v, bin))
        })
        .collect();
    versions.sort();
    if let Some((_, bin)) = versions.pop() {
        return Ok(bin);
    }
    if let Ok(out) = Command::new("pg_config").arg("--bindir").output() {
        let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        if out.status.success() && dir.join("initdb").exists() {
            return Ok(dir);
        }
    }
    std::env::var_os("PATH")
        .and_then(|p| std::env::split_paths(&p).find(|d| d.join("initdb").exists()))
        .ok_or_else(|| "no PostgreSQL installation found (initdb is not in /usr/lib/postgresql/*/bin or PATH)".into())
}

/// The uid and gid of the `postgres` user, when the tests run as root.
fn run_as() -> Result<Option<(u32, u32)>, String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Ok(None);
    }
    // SAFETY: getpwnam gets a NUL-terminated name; the record is read before any other call.
    let pw = unsafe { libc::getpwnam(c"postgres".as_ptr()) };
    if pw.is_null() {
        return Err("running as root, and there is no `postgres` user to run initdb as".into());
    }
    // SAFETY: a non-null record from getpwnam.
    Ok(Some(unsafe { ((*pw).pw_uid, (*pw).pw_gid) }))
}

fn free_port() -> Result<u16, String> {
    let l = TcpListener::bind("127.0.0.1:0").map_err(|e| format!("cannot find a free port: {e}"))?;
    l.local_addr().map(|a| a.port()).map_err(|e| e.to_string())
}

fn start_cluster() -> Result<Cluster, String> {
    let bin = bindir()?;
    let owner = run_as()?;
    let root = tempfile::Builder::new()
        .prefix("hycbf-pg-")
        .tempdir()
        .map_err(|e| format!("cannot create a directory for the cluster: {e}"))?
        .keep();
    let as_owner = |cmd: &mut Command| {
        if let Some((uid, gid)) = owner {
            cmd.uid(uid).gid(gid);
        }
    };
    if let Some((uid, gid)) = owner {
        let c = std::ffi::CString::new(root.as_os_str().as_encoded_bytes()).map_err(|e| e.to_string())?;
        // SAFETY: chown on a NUL-terminated path this process created.
        if unsafe { libc::chown(c.as_ptr(), uid, gid) } != 0 {
            return Err(format!(
                "cannot give {} to the postgres user: {}",
                root.display(),
                std::io::Error::last_os_error()
            ));
        }
    }
    let data = root.join("data");
    let mut initdb = Command::new(bin.join("initdb"));
    initdb.arg("-D").arg(&data).args(["-U", "postgres", "--auth=trust", "-E", "UTF8", "--locale=C", "--no-sync"]);
    initdb.stdin(Stdio::null());
    as_owner(&mut initdb);
    let out = initdb.output().map_err(|e| format!("cannot run {}: {e}", bin.join("initdb").display()))?;
    if !out.status.success() {
        let _ = std::fs::remove_dir_all(&root);
        return Err(format!(
            "initdb failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let port = free_port()?;
    // The shell starts the server, waits for the end of its standard input (this process's end of
    // the pipe closes when this process exits, however it exits), then stops the server and
    // deletes the cluster.
    let script = r#"
"$1/postgres" -D "$2" -p "$3" -k "$4" -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off \
    -c full_page_writes=off -c max_connections=400 -c shared_buffers=64MB </dev/null >"$4/postgres.log" 2>&1 &
pg=$!
trap '' INT TERM
read -r _ || true
kill -INT "$pg" 2>/dev/null
wait "$pg"
rm -rf "$4"
"#;
    let mut shell = Command::new("sh");
    shell.arg("-c").arg(script).arg("hycbf-pg").arg(&bin).arg(&data).arg(port.to_string()).arg(&root);
    shell.stdin(Stdio::piped()).stdout(Stdio::null()).stderr(Stdio::null());
    as_owner(&mut shell);
    let mut child = shell.spawn().map_err(|e| format!("cannot start postgres: {e}"))?;
    let alive = child.stdin.take().expect("the shell's stdin is piped");
    // The shell is not waited for (dropping a child neither kills nor reaps it): it outlives this
    // process by the time the server takes to stop.
    drop(child);
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let started = Instant::now();
    while TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        if started.elapsed() > Duration::from_secs(30) {
            return Err(format!("postgres did not listen on {addr} within 30 s; its log:\n{}", log_tail(&root)));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut note = std::io::stderr();
    let _ = writeln!(note, "hycbf-testkit: PostgreSQL cluster on {addr} in {} (deleted at exit)", root.display());
    Ok(Cluster { admin_url: format!("postgres://postgres@127.0.0.1:{port}/postgres"), _alive: Some(Mutex::new(alive)) })
}

fn log_tail(root: &Path) -> String {
    let mut s = String::new();
    if let Ok(mut f) = std::fs::File::open(root.join("postgres.log")) {
        let _ = f.read_to_string(&mut s);
    }
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(20)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_database_is_swapped_into_a_url() {
        assert_eq!(with_database("postgres://u@h:1/postgres", "t1"), "postgres://u@h:1/t1");
        assert_eq!(
            with_database("postgres://u@h:1/postgres?sslmode=disable", "t1"),
            "postgres://u@h:1/t1?sslmode=disable"
        );
        assert_eq!(with_database("postgres://u@h:1", "t1"), "postgres://u@h:1/t1");
        assert_eq!(database_of("postgres://u@h:1/t1?x=y").as_deref(), Some("t1"));
        assert_eq!(database_of("postgres://u@h:1"), None);
    }
}
