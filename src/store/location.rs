//! Where the store lives: a SQLite file or a PostgreSQL database, as `--db` / `HYCBF_DB` name it.
//!
//! Owns: the parsing of that value (`postgres://` and `postgresql://` URLs are PostgreSQL;
//! `sqlite://PATH`, `sqlite:PATH` and anything else is a SQLite file path) and its display with
//! any password hidden. It must not connect: `Store::open` does.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The database a store opens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreLocation {
    /// A SQLite file (created if missing): the default, one machine.
    Sqlite(PathBuf),
    /// A PostgreSQL connection URL: any number of processes on any number of machines.
    Postgres(String),
}

/// Which kind of database a store is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoreKind {
    Sqlite,
    Postgres,
}

impl StoreKind {
    pub fn as_str(self) -> &'static str {
        match self {
            StoreKind::Sqlite => "sqlite",
            StoreKind::Postgres => "postgres",
        }
    }
}

impl StoreLocation {
    pub fn kind(&self) -> StoreKind {
        match self {
            StoreLocation::Sqlite(_) => StoreKind::Sqlite,
            StoreLocation::Postgres(_) => StoreKind::Postgres,
        }
    }

    /// The SQLite file, if this is one.
    pub fn sqlite_path(&self) -> Option<&Path> {
        match self {
            StoreLocation::Sqlite(p) => Some(p),
            StoreLocation::Postgres(_) => None,
        }
    }

    /// The location as it can be shown in logs and errors: a URL's password is replaced by `***`.
    pub fn redacted(&self) -> String {
        match self {
            StoreLocation::Sqlite(p) => p.display().to_string(),
            StoreLocation::Postgres(url) => redact_url(url),
        }
    }
}

/// `scheme://user:secret@host/db` becomes `scheme://user:***@host/db`; a `password=` query
/// parameter is hidden the same way.
fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return url.to_string() };
    let (authority, tail) = match rest.find(['/', '?']) {
        Some(i) => rest.split_at(i),
        None => (rest, ""),
    };
    let authority = match authority.rsplit_once('@') {
        Some((userinfo, host)) => match userinfo.split_once(':') {
            Some((user, _)) => format!("{user}:***@{host}"),
            None => authority.to_string(),
        },
        None => authority.to_string(),
    };
    let tail = match tail.split_once('?') {
        Some((path, query)) => {
            let query: Vec<String> = query
                .split('&')
                .map(|kv| match kv.split_once('=') {
                    Some((k, _)) if k.eq_ignore_ascii_case("password") => format!("{k}=***"),
                    _ => kv.to_string(),
                })
                .collect();
            format!("{path}?{}", query.join("&"))
        }
        None => tail.to_string(),
    };
    format!("{scheme}://{authority}{tail}")
}

impl FromStr for StoreLocation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.is_empty() {
            return Err("the database must be a file path, a sqlite:// path or a postgres:// URL".into());
        }
        let lower = s.get(..13).unwrap_or(s).to_ascii_lowercase();
        if lower.starts_with("postgres://") || lower.starts_with("postgresql://") {
            return Ok(StoreLocation::Postgres(s.to_string()));
        }
        if let Some(path) = s.strip_prefix("sqlite://").or_else(|| s.strip_prefix("sqlite:")) {
            if path.is_empty() {
                return Err(format!("`{s}` names no SQLite file; write sqlite://PATH or just PATH"));
            }
            return Ok(StoreLocation::Sqlite(PathBuf::from(path)));
        }
        Ok(StoreLocation::Sqlite(PathBuf::from(s)))
    }
}

impl fmt::Display for StoreLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.redacted())
    }
}

impl From<PathBuf> for StoreLocation {
    fn from(p: PathBuf) -> Self {
        StoreLocation::Sqlite(p)
    }
}

impl From<&Path> for StoreLocation {
    fn from(p: &Path) -> Self {
        StoreLocation::Sqlite(p.to_path_buf())
    }
}

impl From<&PathBuf> for StoreLocation {
    fn from(p: &PathBuf) -> Self {
        StoreLocation::Sqlite(p.clone())
    }
}

impl From<&StoreLocation> for StoreLocation {
    fn from(l: &StoreLocation) -> Self {
        l.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_and_paths_are_told_apart() {
        assert_eq!("hycbf.db".parse::<StoreLocation>().unwrap(), StoreLocation::Sqlite("hycbf.db".into()));
        assert_eq!("sqlite:///var/x.db".parse::<StoreLocation>().unwrap(), StoreLocation::Sqlite("/var/x.db".into()));
        assert_eq!("sqlite:x.db".parse::<StoreLocation>().unwrap(), StoreLocation::Sqlite("x.db".into()));
        let pg = "postgres://u:p@h:5432/db".parse::<StoreLocation>().unwrap();
        assert_eq!(pg.kind(), StoreKind::Postgres);
        assert_eq!("PostgreSQL://h/db".parse::<StoreLocation>().unwrap().kind(), StoreKind::Postgres);
        assert!("".parse::<StoreLocation>().is_err());
        assert!("sqlite://".parse::<StoreLocation>().is_err());
    }

    #[test]
    fn passwords_are_hidden() {
        let l: StoreLocation = "postgres://hycbf:s3cret@db:5432/hycbf?sslmode=require".parse().unwrap();
        assert_eq!(l.to_string(), "postgres://hycbf:***@db:5432/hycbf?sslmode=require");
        let l: StoreLocation = "postgres://db/hycbf?user=a&password=s3cret".parse().unwrap();
        assert_eq!(l.to_string(), "postgres://db/hycbf?user=a&password=***");
        let l: StoreLocation = "postgres://hycbf@db/hycbf".parse().unwrap();
        assert_eq!(l.to_string(), "postgres://hycbf@db/hycbf");
    }
}
