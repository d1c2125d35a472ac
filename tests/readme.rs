//! The README's examples, run: its curl walk-through (bash, curl and jq) and its Python snippet
//! (requests and numpy) against a real `hycbf serve` started by the test kit's harness on a
//! temporary store, each output compared with what the README shows under the command.
//!
//! How the README is read. In the walk-through's ```sh block a command is a line that is not a
//! comment (with the lines it continues onto: a trailing `\` or an open single quote); the comment
//! lines right under it are what it prints (a line starting `#  ` continues the one above, the text
//! after those two spaces appended as it is; one
//! starting `# e.g.` is an example whose values vary from run to run, compared by its JSON keys
//! only). A command under which the README shows nothing must print nothing. `cargo build` is not
//! run (the test has built the binary), the `hycbf serve ... &` line is the harness's server, and
//! the README's address `http://127.0.0.1:46199` stands for the harness's. The ```python block
//! under "From Python" runs as it is (with that address replaced) and its output is compared with
//! the block after it.
//!
//! How outputs are compared: token by token (strings, words, numbers, punctuation). Strings,
//! words, punctuation and whole numbers must be equal: ids, field names, statuses, counts. A job id
//! (`j` and 20 hex digits) is new for every job and matches any job id. Numbers with a fraction or
//! an exponent, which depend on the solver's floating point, match within a relative 1e-6 (or 1e-9
//! absolute near zero): the last digits may differ from machine to machine, a drifted example does
//! not. A failure names the README line that drifted, the command, and both texts.
//!
//! curl, jq, python3, requests and numpy are the README's prerequisites: missing, the test says so
//! loudly and skips what needs them, unless HYCBF_REQUIRE_PY=1 (as `.ci/run` sets), which makes it
//! fail instead.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::BIN;
use hycbf_testkit::server::ServerProcess;

/// The server address the README shows (what `hycbf serve --addr 127.0.0.1:0` printed once).
const README_ADDR: &str = "http://127.0.0.1:46199";

/// Relative tolerance for numbers with a fraction or an exponent.
const REL_TOL: f64 = 1e-6;
/// Absolute tolerance for such numbers near zero.
const ABS_TOL: f64 = 1e-9;

/// How long the whole walk-through (the synthesis included) or the Python snippet may take.
const RUN_LIMIT: Duration = Duration::from_secs(900);

fn readme() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).expect("README.md is readable")
}

// ------------------------------------------------------------------------------------------------
// Reading the README
// ------------------------------------------------------------------------------------------------

/// A fenced block: its first line's number (1-based, the line after the fence) and its lines.
#[derive(Debug)]
struct Block {
    first_line: usize,
    lines: Vec<String>,
}

/// The first fenced block of `lang` (`sh`, `python`, or `` for a bare fence) after the heading
/// `heading`, and the block right after that one.
fn blocks_after(text: &str, heading: &str, lang: &str) -> (Block, Option<Block>) {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.iter().position(|l| l.starts_with('#') && l.trim_start_matches('#').trim() == heading);
    let start = start.unwrap_or_else(|| panic!("README.md has no heading `{heading}`"));
    let mut found: Vec<Block> = Vec::new();
    let mut i = start + 1;
    while i < lines.len() && found.len() < 2 {
        let l = lines[i].trim_end();
        if let Some(tag) = l.strip_prefix("```") {
            let wanted = if found.is_empty() { tag == lang } else { true };
            let mut body = Vec::new();
            let first_line = i + 2;
            i += 1;
            while i < lines.len() && lines[i].trim_end() != "```" {
                body.push(lines[i].to_string());
                i += 1;
            }
            if wanted {
                found.push(Block { first_line, lines: body });
            }
        }
        i += 1;
    }
    let mut found = found.into_iter();
    let first = found.next().unwrap_or_else(|| panic!("README.md has no ```{lang} block after `{heading}`"));
    (first, found.next())
}

/// A command of the walk-through and what the README shows it prints.
#[derive(Debug, Clone)]
struct Step {
    /// The README line the command starts on.
    line: usize,
    command: String,
    /// (README line, text) of each output line, continuations joined.
    expected: Vec<(usize, String)>,
}

/// The commands of a shell block, each with the comment lines right under it as its output.
fn steps(block: &Block) -> Vec<Step> {
    let mut out: Vec<Step> = Vec::new();
    let mut i = 0;
    let lines = &block.lines;
    while i < lines.len() {
        let l = &lines[i];
        if l.trim().is_empty() || l.trim_start().starts_with('#') {
            i += 1;
            continue;
        }
        let line = block.first_line + i;
        let mut command = l.clone();
        while (command.ends_with('\\') || command.matches('\'').count() % 2 == 1) && i + 1 < lines.len() {
            i += 1;
            command.push('\n');
            command.push_str(&lines[i]);
        }
        i += 1;
        let mut expected: Vec<(usize, String)> = Vec::new();
        while i < lines.len() && lines[i].starts_with('#') {
            let text = &lines[i];
            if let (Some(rest), Some(last)) = (text.strip_prefix("#  "), expected.last_mut()) {
                last.1.push_str(rest);
            } else {
                expected.push((block.first_line + i, text.trim_start_matches('#').trim_start().to_string()));
            }
            i += 1;
        }
        out.push(Step { line, command, expected });
    }
    out
}

// ------------------------------------------------------------------------------------------------
// Comparing outputs
// ------------------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq)]
enum Token {
    /// A quoted string (double or single quotes), without its quotes.
    Str(String),
    Word(String),
    Number(String),
    Punct(char),
}

fn tokens(s: &str) -> Vec<Token> {
    let chars: Vec<char> = s.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
        } else if c == '"' || c == '\'' {
            let mut j = i + 1;
            let mut text = String::new();
            while j < chars.len() && chars[j] != c {
                if chars[j] == '\\' && j + 1 < chars.len() {
                    text.push(chars[j]);
                    j += 1;
                }
                text.push(chars[j]);
                j += 1;
            }
            out.push(Token::Str(text));
            i = j + 1;
        } else if c.is_ascii_digit() || (c == '-' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit())) {
            let mut j = i + 1;
            while j < chars.len()
                && (chars[j].is_ascii_digit()
                    || chars[j] == '.'
                    || chars[j] == 'e'
                    || chars[j] == 'E'
                    || ((chars[j] == '-' || chars[j] == '+') && matches!(chars[j - 1], 'e' | 'E')))
            {
                j += 1;
            }
            out.push(Token::Number(chars[i..j].iter().collect()));
            i = j;
        } else if c.is_alphanumeric() || c == '_' {
            let mut j = i + 1;
            while j < chars.len() && (chars[j].is_alphanumeric() || matches!(chars[j], '_' | '-' | '.')) {
                j += 1;
            }
            // A word does not end in a dot (`bytes.` is the word `bytes` and a full stop).
            while j > i + 1 && chars[j - 1] == '.' {
                j -= 1;
            }
            out.push(Token::Word(chars[i..j].iter().collect()));
            i = j;
        } else {
            out.push(Token::Punct(c));
            i += 1;
        }
    }
    out
}

fn is_job_id(s: &str) -> bool {
    s.len() == 21 && s.starts_with('j') && s[1..].bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
}

fn numbers_match(expected: &str, actual: &str) -> bool {
    if !(expected.contains(['.', 'e', 'E'])) {
        return expected == actual;
    }
    match (expected.parse::<f64>(), actual.parse::<f64>()) {
        (Ok(e), Ok(a)) => (e - a).abs() <= ABS_TOL.max(REL_TOL * e.abs()),
        _ => false,
    }
}

fn token_matches(expected: &Token, actual: &Token) -> bool {
    match (expected, actual) {
        (Token::Str(e), Token::Str(a)) | (Token::Word(e), Token::Word(a)) if is_job_id(e) => is_job_id(a),
        (Token::Number(e), Token::Number(a)) => numbers_match(e, a),
        (e, a) => e == a,
    }
}

fn shown(t: &Token) -> String {
    match t {
        Token::Str(s) => format!("\"{s}\""),
        Token::Word(s) | Token::Number(s) => s.clone(),
        Token::Punct(c) => c.to_string(),
    }
}

/// Tokens written back as text: a space between two words or numbers, none around punctuation.
fn spaced(tokens: &[Token]) -> String {
    let mut s = String::new();
    for (k, t) in tokens.iter().enumerate() {
        let word = |t: &Token| matches!(t, Token::Word(_) | Token::Number(_));
        if k > 0 && word(t) && word(&tokens[k - 1]) {
            s.push(' ');
        }
        s.push_str(&shown(t));
    }
    s
}

/// The JSON keys of a value, recursively, in order (`status`, `progress.fraction`, ...).
fn key_paths(v: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
    if let serde_json::Value::Object(map) = v {
        for (k, v) in map {
            let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
            out.push(path.clone());
            key_paths(v, &path, out);
        }
    }
}

/// Why `actual` does not match the README's `expected` line, if it does not.
fn mismatch(expected: &str, actual: &str) -> Option<String> {
    if let Some(example) = expected.strip_prefix("e.g.") {
        let (e, a) = (serde_json::from_str::<serde_json::Value>(example.trim()), serde_json::from_str(actual));
        return match (e, a) {
            (Ok(e), Ok(a)) => {
                let (mut ek, mut ak) = (Vec::new(), Vec::new());
                key_paths(&e, "", &mut ek);
                key_paths(&a, "", &mut ak);
                // An example's nested objects may be null in a run (a job not yet started).
                let missing: Vec<&String> = ek.iter().filter(|k| !ak.contains(k) && !k.contains('.')).collect();
                let extra: Vec<&String> = ak.iter().filter(|k| !ek.contains(k)).collect();
                (!missing.is_empty() || !extra.is_empty())
                    .then(|| format!("the example's keys differ: missing {missing:?}, not shown {extra:?}"))
            }
            (Ok(_), Err(_)) => Some("the README shows a JSON example, the command printed something else".into()),
            _ => actual.trim().is_empty().then(|| "the command printed nothing".into()),
        };
    }
    let (e, a) = (tokens(expected), tokens(actual));
    for (k, (te, ta)) in e.iter().zip(&a).enumerate() {
        if !token_matches(te, ta) {
            let context = spaced(&e[k.saturating_sub(4)..k]);
            let tolerance = if matches!(te, Token::Number(n) if n.contains(['.', 'e', 'E'])) {
                format!(" (beyond a relative {REL_TOL:e})")
            } else {
                String::new()
            };
            return Some(format!(
                "after `{}` the README shows `{}`, the command printed `{}`{tolerance}",
                context,
                shown(te),
                shown(ta)
            ));
        }
    }
    match e.len().cmp(&a.len()) {
        std::cmp::Ordering::Equal => None,
        std::cmp::Ordering::Less => Some(format!("the command printed more: `{}`", spaced(&a[e.len()..]))),
        std::cmp::Ordering::Greater => {
            Some(format!("the command printed less: `{}` is missing", spaced(&e[a.len()..])))
        }
    }
}

/// Compares what `step` printed with what the README shows; the failures, one per drifted line.
fn compare(step: &Step, printed: &str, what: &str) -> Vec<String> {
    let actual: Vec<&str> = printed.trim_end_matches('\n').lines().collect();
    let actual: Vec<&str> = if printed.trim().is_empty() { Vec::new() } else { actual };
    let mut failures = Vec::new();
    let command = step.command.lines().next().unwrap_or("");
    for (k, (line, expected)) in step.expected.iter().enumerate() {
        let got = actual.get(k).copied().unwrap_or("");
        if let Some(why) = mismatch(expected, got) {
            failures.push(format!(
                "README.md line {line} drifted ({what} of line {}: `{command}`): {why}\n    README:  {expected}\n    printed: {got}",
                step.line
            ));
        }
    }
    if actual.len() > step.expected.len() {
        let extra = actual[step.expected.len()..].join("\n             ");
        failures.push(format!(
            "README.md line {} drifted ({what}: `{command}`): it printed lines the README does not show:\n    printed: {extra}",
            step.line
        ));
    }
    failures
}

// ------------------------------------------------------------------------------------------------
// The tools the README needs
// ------------------------------------------------------------------------------------------------

fn required() -> bool {
    std::env::var("HYCBF_REQUIRE_PY").is_ok_and(|v| v == "1")
}

/// Ok, or what is missing.
fn have(program: &str, args: &[&str]) -> Result<(), String> {
    match Command::new(program).args(args).stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => Ok(()),
        Ok(_) => Err(format!("`{program} {}` failed", args.join(" "))),
        Err(e) => Err(format!("`{program}` cannot run ({e})")),
    }
}

/// Whether the part that needs `what` can run: yes, or a loud skip, or (required) a failure.
fn prerequisite(what: &str, check: Result<(), String>) -> bool {
    match check {
        Ok(()) => true,
        Err(why) if required() => panic!(
            "the README's {what} cannot run: {why}. HYCBF_REQUIRE_PY=1 makes this a failure; install the README's \
             prerequisites (curl, jq, python3 with `pip install requests numpy`)"
        ),
        Err(why) => {
            // Straight to standard error, past the test harness's capture: a skip must be seen.
            use std::io::Write as _;
            let _ = writeln!(
                std::io::stderr(),
                "\n*** SKIPPED: the README's {what} ({why}); install the README's prerequisites to run it \
                 (HYCBF_REQUIRE_PY=1 makes this a failure) ***\n"
            );
            false
        }
    }
}

/// A directory to run the examples in: `api/` of the repository linked in, so the README's paths
/// work, and the files the examples download land here.
fn workdir() -> tempfile::TempDir {
    let dir = tempfile::Builder::new().prefix("hycbf-readme-").tempdir().unwrap();
    std::os::unix::fs::symlink(Path::new(env!("CARGO_MANIFEST_DIR")).join("api"), dir.path().join("api")).unwrap();
    dir
}

/// Runs `program` with `stdin` in `dir`, at most `RUN_LIMIT`; its standard output and error.
fn run(program: &str, args: &[&str], stdin: &str, dir: &Path) -> (String, String) {
    use std::io::Write as _;
    let mut child = Command::new(program)
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {program}: {e}"));
    child.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(RUN_LIMIT) {
        Ok(Ok(out)) => {
            (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
        }
        Ok(Err(e)) => panic!("{program} failed: {e}"),
        Err(_) => {
            // SAFETY: kill(2) on the child this test started.
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
            panic!("{program} ran longer than {} s", RUN_LIMIT.as_secs());
        }
    }
}

/// The walk-through as one bash script: each command between markers, with its exit status.
fn script(steps: &[(usize, &Step)], base: &str) -> String {
    let mut s = String::from("set -u\n");
    for (k, step) in steps {
        let command = step.command.replace(README_ADDR, base);
        s.push_str(&format!(
            "printf '\\n@@begin {k}\\n'\n{{\n{command}\n}} 2>&1\nprintf '\\n@@end {k} %s\\n' \"$?\"\n"
        ));
    }
    s
}

/// What command `k` printed and its exit status, from the script's output.
fn section(output: &str, k: usize) -> Option<(String, String)> {
    let begin = format!("\n@@begin {k}\n");
    let start = output.find(&begin)? + begin.len();
    let end_marker = format!("\n@@end {k} ");
    let end = start + output[start..].find(&end_marker)?;
    let status_start = end + end_marker.len();
    let status = output[status_start..].lines().next().unwrap_or("").to_string();
    Some((output[start..end].to_string(), status))
}

// ------------------------------------------------------------------------------------------------
// The test
// ------------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_walk_through_and_python_example_print_what_the_readme_shows() {
    let text = readme();
    let (walk, _) = blocks_after(&text, "A walk-through with curl", "sh");
    let all = steps(&walk);
    assert!(all.len() >= 10, "the walk-through has {} commands: the README was not read", all.len());
    let curl_ok = prerequisite("curl walk-through", have("curl", &["--version"]).and(have("jq", &["--version"])));
    let (python, printed) = blocks_after(&text, "From Python", "python");
    let python_ok = prerequisite(
        "Python example",
        have("python3", &["-c", "import requests, numpy"]).map_err(|e| format!("{e}: python3 with requests and numpy")),
    );
    if !curl_ok && !python_ok {
        return;
    }

    let s = ServerProcess::start(BIN, &[], &[]).await;
    let dir = workdir();
    let mut failures = Vec::new();

    // The commands the test runs: not the build, not the server (the harness started it).
    let mut runnable: Vec<(usize, &Step)> = Vec::new();
    for (k, step) in all.iter().enumerate() {
        let first = step.command.trim_start();
        if first.starts_with("cargo ") {
            continue;
        }
        if first.contains("hycbf serve") && first.trim_end().ends_with('&') {
            let shows = step.expected.first().map(|e| e.1.as_str()).unwrap_or("");
            if !shows.starts_with("hycbf listening on http://") {
                failures.push(format!(
                    "README.md line {}: `hycbf serve` prints `hycbf listening on http://ADDR` first, the README shows `{shows}`",
                    step.line
                ));
            }
            continue;
        }
        runnable.push((k, step));
    }
    if curl_ok {
        let (output, stderr) = run("bash", &[], &script(&runnable, &s.base), dir.path());
        for (k, step) in &runnable {
            let Some((printed, status)) = section(&output, *k) else {
                failures.push(format!(
                    "README.md line {}: the walk-through stopped before `{}`:\n{output}\n{stderr}",
                    step.line, step.command
                ));
                break;
            };
            if status != "0" {
                failures.push(format!(
                    "README.md line {}: `{}` exited with status {status}; it printed:\n{printed}",
                    step.line, step.command
                ));
            }
            failures.extend(compare(step, &printed, "the output"));
        }
    }
    if python_ok {
        let shows = printed.expect("a block after the Python example shows what it prints");
        let code = python.lines.join("\n").replace(README_ADDR, &s.base);
        let (out, err) = run("python3", &["-"], &code, dir.path());
        let expected: Vec<(usize, String)> =
            shows.lines.iter().enumerate().map(|(i, l)| (shows.first_line + i, l.clone())).collect();
        let step = Step { line: python.first_line, command: "python3 (the From Python example)".into(), expected };
        let mut python_failures = compare(&step, &out, "the output of the Python example");
        if !python_failures.is_empty() && !err.trim().is_empty() {
            python_failures.push(format!("the Python example's standard error:\n{err}"));
        }
        failures.extend(python_failures);
    }
    assert!(
        failures.is_empty(),
        "the README no longer shows what the binary prints ({} lines); update README.md where it drifted:\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

// ------------------------------------------------------------------------------------------------
// The comparison itself
// ------------------------------------------------------------------------------------------------

#[test]
fn outputs_match_on_ids_words_and_counts_and_within_the_tolerance_on_floats() {
    let shown = r#"{"id":"bfe383c9328901b492e208ae","job_id":"j49d27046d13b3f3ecde2","status":"queued","count":30473,"h":7.216615597407016} 202"#;
    assert_eq!(mismatch(shown, shown), None);
    let other_job = shown.replace("j49d27046d13b3f3ecde2", "jffffffffffffffffffff");
    assert_eq!(mismatch(shown, &other_job), None, "a job id matches any job id");
    let last_digit = shown.replace("7.216615597407016", "7.216615597407019");
    assert_eq!(mismatch(shown, &last_digit), None, "the last digits of a float may differ");
    for drifted in [
        shown.replace("bfe383c9328901b492e208ae", "bfe383c9328901b492e208af"),
        shown.replace("30473", "30474"),
        shown.replace("7.216615597407016", "7.2167"),
        shown.replace("queued", "running"),
        shown.replace(" 202", " 200"),
        shown.replace("\"count\"", "\"counts\""),
        shown.replace(" 202", ""),
        format!("{shown} extra"),
    ] {
        let why = mismatch(shown, &drifted);
        assert!(why.is_some(), "`{drifted}` should not match");
    }
    assert!(mismatch(shown, &shown.replace("30473", "30474")).unwrap().contains("`30473`"));
    // Python's dict repr and plain text compare the same way.
    let py = "200 {'id': 'bfe383c9328901b492e208ae', 'existing': True}";
    assert_eq!(mismatch(py, py), None);
    assert!(mismatch(py, &py.replace("True", "False")).is_some());
    assert_eq!(mismatch("dry-ice.refined.npy: 374672 bytes", "dry-ice.refined.npy: 374672 bytes"), None);
    assert!(mismatch("dry-ice.refined.npy: 374672 bytes", "dry-ice.refined.npy: 374671 bytes").is_some());
    assert_eq!(mismatch("(36, 51, 51) float32 h: -4.860", "(36, 51, 51) float32 h: -4.860"), None);
    assert!(mismatch("(36, 51, 51) float32 h: -4.860", "(36, 51, 51) float32 h: -4.861").is_some());
}

#[test]
fn an_example_line_is_compared_by_its_keys() {
    let shown = r#"e.g. {"status":"running","progress":{"fraction":0.2,"stage":"refine dry-ice","step":166}}"#;
    assert_eq!(mismatch(shown, r#"{"status":"queued","progress":{"fraction":0,"stage":"starting","step":0}}"#), None);
    assert_eq!(mismatch(shown, r#"{"status":"queued","progress":null}"#), None);
    assert!(mismatch(shown, r#"{"status":"queued"}"#).is_some());
    assert!(mismatch(shown, r#"{"status":"queued","progress":{},"error":null}"#).is_some());
    assert!(mismatch(shown, "").is_some());
}

#[test]
fn commands_and_their_outputs_are_read_from_a_shell_block() {
    let block = Block {
        first_line: 10,
        lines: [
            "# 1. Narration.",
            "curl -s $H/x \\",
            "     -d '{\"a\": 1}'",
            "# {\"long\":1,",
            "#  \"rest\":2}",
            "# 200",
            "",
            "ID=abc; jq -c '{a,",
            "    b}' f",
            "H=x",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    };
    let s = steps(&block);
    assert_eq!(s.len(), 3, "{s:?}");
    assert_eq!((s[0].line, s[0].command.lines().count()), (11, 2));
    assert_eq!(s[0].expected, vec![(13, "{\"long\":1,\"rest\":2}".to_string()), (15, "200".to_string())]);
    assert_eq!((s[1].line, s[1].command.lines().count(), s[1].expected.len()), (17, 2, 0));
    assert_eq!(s[2].command, "H=x");
    let out = "\n@@begin 0\n{\"a\":1}\n@@end 0 0\n\n@@begin 2\n\n@@end 2 3\n";
    assert_eq!(section(out, 0), Some(("{\"a\":1}".to_string(), "0".to_string())));
    assert_eq!(section(out, 2), Some((String::new(), "3".to_string())));
    assert_eq!(section(out, 1), None);
}
