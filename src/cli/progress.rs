//! A synthesis's progress on standard error, as `hycbf synth` and `hycbf demo` show it: on a
//! terminal a bar with the stage, the percent and the time left; otherwise (a log file, a pipe, CI)
//! one line when it starts, one every 4 s (so at least every 5 s on a busy machine), and one when it
//! ends, so that a long run is never silent.
//!
//! Owns: choosing between the two, the estimate of the time left, and the wording of the lines. It
//! must not run anything: the caller reports the fraction and the stage as the job advances.

use std::io::{IsTerminal as _, Write as _};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How often a line is written when standard error is not a terminal: every 4 s, so that a line
/// comes at least every 5 s even when the machine is slow to wake the thread that writes it.
pub const LINE_EVERY: Duration = Duration::from_secs(4);

#[derive(Debug, Default)]
struct State {
    fraction: f64,
    stage: String,
    done: bool,
}

/// Where the job stands, shared with the thread that writes the lines.
struct Shared {
    state: Mutex<State>,
    wake: Condvar,
}

/// The progress of one synthesis on standard error.
pub struct Progress {
    label: String,
    started: Instant,
    shared: Arc<Shared>,
    bar: Option<indicatif::ProgressBar>,
    lines: Option<std::thread::JoinHandle<()>>,
}

impl Progress {
    /// Starts showing the progress of `label` (a bar on a terminal, lines otherwise).
    pub fn start(label: impl Into<String>) -> Progress {
        let terminal = std::io::stderr().is_terminal();
        Progress::with_bar(label, terminal)
    }

    /// As `start`, with the choice made by the caller.
    pub fn with_bar(label: impl Into<String>, bar: bool) -> Progress {
        let label = label.into();
        let shared = Arc::new(Shared { state: Mutex::new(State::default()), wake: Condvar::new() });
        let started = Instant::now();
        let (bar, lines) = if bar {
            (Some(progress_bar(&label)), None)
        } else {
            line(&format!("{label}: started"));
            let (shared, label) = (shared.clone(), label.clone());
            (None, Some(std::thread::spawn(move || write_lines(&label, started, &shared))))
        };
        Progress { label, started, shared, bar, lines }
    }

    /// The job reached `fraction` (0 to 1) in `stage`.
    pub fn update(&self, fraction: f64, stage: &str) {
        let fraction = if fraction.is_finite() { fraction.clamp(0.0, 1.0) } else { 0.0 };
        if let Some(bar) = &self.bar {
            bar.set_position((fraction * 1000.0) as u64);
            bar.set_message(format!("{stage}{}", left_words(self.started.elapsed(), fraction)));
        }
        let mut s = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        s.fraction = fraction;
        s.stage.clear();
        s.stage.push_str(stage);
    }

    /// Ends the display with a last line (`succeeded`, `interrupted: ...`).
    pub fn finish(mut self, outcome: &str) {
        self.stop();
        line(&format!("{}: {outcome} after {}", self.label, duration_words(self.started.elapsed())));
    }

    fn stop(&mut self) {
        {
            let mut s = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
            s.done = true;
        }
        self.shared.wake.notify_all();
        if let Some(t) = self.lines.take() {
            let _ = t.join();
        }
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Writes a line at least every `LINE_EVERY` until the job is done.
fn write_lines(label: &str, started: Instant, shared: &Shared) {
    let mut state = shared.state.lock().unwrap_or_else(|e| e.into_inner());
    loop {
        let (next, timeout) = shared.wake.wait_timeout(state, LINE_EVERY).unwrap_or_else(|e| e.into_inner());
        state = next;
        if state.done {
            return;
        }
        if timeout.timed_out() {
            line(&status_line(label, started.elapsed(), state.fraction, &state.stage));
        }
    }
}

/// `acc-dry-ice: 42% (refine dry-ice), 25 s in, about 35 s left`.
pub fn status_line(label: &str, elapsed: Duration, fraction: f64, stage: &str) -> String {
    let stage = if stage.is_empty() { String::new() } else { format!(" ({stage})") };
    format!("{label}: {:.0}%{stage}, {} in{}", fraction * 100.0, duration_words(elapsed), left_words(elapsed, fraction))
}

/// ", about 35 s left", once enough is done to tell (nothing before 2%).
fn left_words(elapsed: Duration, fraction: f64) -> String {
    if !(0.02..1.0).contains(&fraction) || elapsed < Duration::from_millis(500) {
        return String::new();
    }
    let left = elapsed.as_secs_f64() * (1.0 - fraction) / fraction;
    format!(", about {} left", duration_words(Duration::from_secs_f64(left.min(1e7))))
}

/// `0.4 s`, `35 s`, `2 min 5 s`.
pub fn duration_words(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 10.0 {
        format!("{s:.1} s")
    } else if s < 120.0 {
        format!("{s:.0} s")
    } else {
        format!("{} min {} s", (s / 60.0).floor(), (s % 60.0).floor())
    }
}

fn line(text: &str) {
    let mut err = std::io::stderr().lock();
    let _ = writeln!(err, "{text}");
}

fn progress_bar(label: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(1000), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} {prefix} [{elapsed_precise}] {bar:30} {percent:>3}% {wide_msg}",
    ) {
        bar.set_style(style);
    }
    bar.set_prefix(label.to_string());
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_say_the_stage_the_percent_and_the_time_left() {
        let s = Duration::from_secs;
        assert_eq!(
            status_line("acc-dry-ice", s(25), 0.42, "refine dry-ice"),
            "acc-dry-ice: 42% (refine dry-ice), 25 s in, about 35 s left"
        );
        assert_eq!(status_line("acc", s(1), 0.01, ""), "acc: 1%, 1.0 s in");
        assert_eq!(status_line("acc", s(300), 0.5, "x"), "acc: 50% (x), 5 min 0 s in, about 5 min 0 s left");
        assert_eq!(duration_words(Duration::from_millis(400)), "0.4 s");
    }

    #[test]
    fn without_a_terminal_a_line_comes_at_start_and_end() {
        // The lines go to standard error; here only that updates and finishing do not block.
        let p = Progress::with_bar("test", false);
        p.update(0.5, "half");
        p.update(f64::NAN, "bad");
        p.finish("succeeded");
    }
}
