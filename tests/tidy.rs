//! Repository tidiness, checked on every `cargo test`: the repository stands alone (no path that
//! points outside it), every Rust source file stays under 1,000 lines, and the README stays a front
//! door of at most 12 KB. Each test names the files that break its rule.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The files under `dirs` (relative to the root) whose name ends in one of `exts`.
fn files(dirs: &[&str], exts: &[&str]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack: Vec<PathBuf> = dirs.iter().map(|d| Path::new(ROOT).join(d)).collect();
    while let Some(p) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&p) else { continue };
        for e in entries.flatten() {
            let path = e.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if path.is_dir() {
                if !matches!(name, "target" | "node_modules" | "corpus" | ".venv" | "out") {
                    stack.push(path);
                }
            } else if exts.iter().any(|x| name.ends_with(x)) {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

fn rel(p: &Path) -> String {
    p.strip_prefix(ROOT).unwrap_or(p).display().to_string()
}

#[test]
fn no_file_points_outside_the_repository() {
    let outside = [concat!("../sha", "red"), concat!("/wo", "rk/")];
    let mut bad = Vec::new();
    let dirs = ["src", "crates", "tests", "benches", "examples", "bench", "docs", "api", "assets", "fuzz", ".ci"];
    let exts = [".rs", ".md", ".py", ".sh", ".json", ".js", ".toml", ".yaml", ".html", ".css", "run"];
    let mut all = files(&dirs, &exts);
    all.extend(
        ["README.md", "ARCHITECTURE.md", "Cargo.toml", "Dockerfile", "compose.yaml"]
            .iter()
            .map(|f| Path::new(ROOT).join(f)),
    );
    for f in all {
        let Ok(text) = std::fs::read_to_string(&f) else { continue };
        for (i, line) in text.lines().enumerate() {
            if outside.iter().any(|o| line.contains(o)) {
                bad.push(format!("{}:{}: {}", rel(&f), i + 1, line.trim()));
            }
        }
    }
    assert!(bad.is_empty(), "paths outside the repository:\n{}", bad.join("\n"));
}

#[test]
fn every_rust_source_file_is_under_a_thousand_lines() {
    let long: Vec<String> = files(&["src", "crates", "tests", "benches", "examples", "fuzz/fuzz_targets"], &[".rs"])
        .into_iter()
        .filter_map(|f| {
            let n = std::fs::read_to_string(&f).ok()?.lines().count();
            (n >= 1000).then(|| format!("{} has {n} lines", rel(&f)))
        })
        .collect();
    assert!(long.is_empty(), "split these by concept:\n{}", long.join("\n"));
}

#[test]
fn the_readme_is_a_front_door() {
    let readme = std::fs::read_to_string(Path::new(ROOT).join("README.md")).unwrap();
    assert!(readme.len() <= 12_000, "README.md is {} bytes; reference material belongs in docs/", readme.len());
    assert!(readme.contains("cargo run --release -- demo") && readme.contains("cargo test"), "the two commands");
}
