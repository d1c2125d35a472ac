//! The store a test runs on, SQLite or PostgreSQL, and raw SQL against either.
//!
//! Owns: [`TestDb`] (a SQLite file in a temporary directory, or a fresh database on the test
//! cluster of [`crate::pg`], dropped with the value), the loud skip of a PostgreSQL variant where
//! there is no PostgreSQL (a failure under `HYCBF_REQUIRE_PG=1`), [`execute`] and [`scalar`]
//! for the statements a test runs behind the store's back (`$1`-style placeholders, which both
//! databases take), and [`store_tests!`](crate::store_tests), which runs each listed test once on
//! each store. It must not decide what a test asserts.

use std::io::Write as _;

use hycbf::store::{Backend, Store, StoreKind, StoreLocation};

/// A database for one test.
pub struct TestDb {
    location: StoreLocation,
    _dir: Option<tempfile::TempDir>,
    /// The URL to drop when the test ends (PostgreSQL).
    dropped: Option<String>,
}

impl TestDb {
    /// A SQLite file in a fresh temporary directory.
    pub fn sqlite() -> TestDb {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let location = StoreLocation::Sqlite(dir.path().join("hycbf.db"));
        TestDb { location, _dir: Some(dir), dropped: None }
    }

    /// A SQLite file at `path` (kept by the caller).
    pub fn sqlite_at(path: impl Into<std::path::PathBuf>) -> TestDb {
        TestDb { location: StoreLocation::Sqlite(path.into()), _dir: None, dropped: None }
    }

    /// A fresh PostgreSQL database, or `None` (said loudly on standard error) when there is no
    /// PostgreSQL; under `HYCBF_REQUIRE_PG=1` the test fails instead.
    pub async fn postgres(test: &str) -> Option<TestDb> {
        let cluster = match crate::pg::cluster() {
            Ok(c) => c,
            Err(why) => {
                if crate::pg::required() {
                    panic!("{} is set but there is no PostgreSQL for {test}: {why}", crate::pg::REQUIRE_VAR);
                }
                let mut err = std::io::stderr();
                let _ = writeln!(
                    err,
                    "\n*** SKIPPED {test} on PostgreSQL: {why}. Install PostgreSQL or set {} to a server's URL; \
                     {}=1 makes this a failure. ***\n",
                    crate::pg::URL_VAR,
                    crate::pg::REQUIRE_VAR
                );
                return None;
            }
        };
        let url = cluster.create_database(test).await.unwrap_or_else(|e| panic!("{e}"));
        Some(TestDb { location: StoreLocation::Postgres(url.clone()), _dir: None, dropped: Some(url) })
    }

    /// A second, distinct database of the same kind (for a test that compares two stores).
    pub async fn another(&self, test: &str) -> Option<TestDb> {
        match self.kind() {
            StoreKind::Sqlite => Some(TestDb::sqlite()),
            StoreKind::Postgres => TestDb::postgres(test).await,
        }
    }

    pub fn location(&self) -> &StoreLocation {
        &self.location
    }

    pub fn kind(&self) -> StoreKind {
        self.location.kind()
    }

    /// The value of `--db` for a server on this database.
    pub fn arg(&self) -> String {
        match &self.location {
            StoreLocation::Sqlite(p) => p.display().to_string(),
            StoreLocation::Postgres(url) => url.clone(),
        }
    }

    /// Opens the store (migrating it).
    pub async fn open(&self) -> Store {
        Store::open(&self.location).await.unwrap_or_else(|e| panic!("cannot open {}: {e}", self.location))
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        let Some(url) = self.dropped.take() else { return };
        let Ok(cluster) = crate::pg::cluster() else { return };
        // Drop may run inside a runtime: the database is dropped on a thread with its own.
        let _ = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a runtime");
            if let Err(e) = rt.block_on(cluster.drop_database(&url)) {
                let _ = writeln!(std::io::stderr(), "hycbf-testkit: {e}");
            }
        })
        .join();
    }
}

/// An argument of [`execute`] and [`scalar`].
#[derive(Debug, Clone)]
pub enum Arg {
    Text(String),
    Int(i64),
    Bytes(Vec<u8>),
}

impl From<&str> for Arg {
    fn from(s: &str) -> Arg {
        Arg::Text(s.to_string())
    }
}

impl From<&String> for Arg {
    fn from(s: &String) -> Arg {
        Arg::Text(s.clone())
    }
}

impl From<i64> for Arg {
    fn from(n: i64) -> Arg {
        Arg::Int(n)
    }
}

impl From<&Vec<u8>> for Arg {
    fn from(b: &Vec<u8>) -> Arg {
        Arg::Bytes(b.clone())
    }
}

macro_rules! bound {
    ($q:expr, $args:expr) => {{
        let mut q = $q;
        for a in $args {
            q = match a {
                Arg::Text(s) => q.bind(s.clone()),
                Arg::Int(n) => q.bind(*n),
                Arg::Bytes(b) => q.bind(b.clone()),
            };
        }
        q
    }};
}

/// Runs one statement (`$1`, `$2`, ... placeholders) on the store's database; the rows it
/// changed.
pub async fn execute(store: &Store, sql: &str, args: &[Arg]) -> u64 {
    let r = match store.backend() {
        Backend::Sqlite(pool) => bound!(sqlx::query(sql), args).execute(pool).await.map(|r| r.rows_affected()),
        Backend::Postgres(pool) => bound!(sqlx::query(sql), args).execute(pool).await.map(|r| r.rows_affected()),
    };
    r.unwrap_or_else(|e| panic!("{sql}: {e}"))
}

/// The one integer a query answers (`$1`-style placeholders).
pub async fn scalar(store: &Store, sql: &str, args: &[Arg]) -> i64 {
    let r: Result<i64, sqlx::Error> = match store.backend() {
        Backend::Sqlite(pool) => bound!(sqlx::query_scalar(sql), args).fetch_one(pool).await,
        Backend::Postgres(pool) => bound!(sqlx::query_scalar(sql), args).fetch_one(pool).await,
    };
    r.unwrap_or_else(|e| panic!("{sql}: {e}"))
}

/// Runs each listed test, an `async fn NAME(db: TestDb)`, once on each store: as `sqlite::NAME`
/// on a SQLite file and as `postgres::NAME` on a fresh PostgreSQL database (skipped loudly
/// without PostgreSQL, failed under `HYCBF_REQUIRE_PG=1`).
#[macro_export]
macro_rules! store_tests {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    super::$name($crate::db::TestDb::sqlite()).await
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    if let Some(db) = $crate::db::TestDb::postgres(concat!(module_path!(), "::", stringify!($name))).await {
                        super::$name(db).await
                    }
                }
            )*
        }
    };
}
