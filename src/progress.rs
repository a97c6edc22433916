//! Progress of long commands on stderr (`submit`, `demo`, `collide`, `simulate`,
//! `generate sc`, the benches): an `indicatif` bar on a terminal; elsewhere (a log, a
//! pipe, CI) no bar, only a plain line when the message changes, at most one every
//! `LOG_EVERY`, so logs stay short and greppable.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Off a terminal: at most one line this often (and one on each `stage`).
const LOG_EVERY: Duration = Duration::from_secs(5);

pub struct Progress {
    bar: Option<ProgressBar>,
    last_line: Option<Instant>,
    last_message: String,
}

impl Progress {
    /// A bar of `total` units named `unit` (steps, collisions); `prefix` says what runs.
    pub fn new(total: u64, unit: &str, prefix: &str) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let style = ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:30.cyan/blue}}] {{pos}}/{{len}} {unit}  {{msg}}  ({{elapsed}}, ETA {{eta}})"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("#>-");
            let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr()).with_style(style);
            b.set_prefix(prefix.to_string());
            b
        });
        Progress { bar, last_line: None, last_message: String::new() }
    }

    /// A spinner for work of unknown length (static compaction's stages).
    pub fn spinner(prefix: &str) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let style = ProgressStyle::with_template("{prefix} {spinner} {msg}  ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_spinner());
            let b = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr()).with_style(style);
            b.set_prefix(prefix.to_string());
            b
        });
        Progress { bar, last_line: None, last_message: String::new() }
    }

    /// A new total (a sweep that grows: refinement rounds, stability probes).
    pub fn set_total(&mut self, total: u64) {
        if let Some(b) = &self.bar {
            b.set_length(total);
        }
    }

    /// The position and a message (the bar's, or a log line off a terminal).
    pub fn set(&mut self, pos: u64, message: String) {
        match &self.bar {
            Some(b) => {
                b.set_position(pos);
                b.set_message(message);
            }
            None => {
                let due = self.last_line.is_none_or(|t| t.elapsed() >= LOG_EVERY);
                if due && message != self.last_message {
                    eprintln!("{message}");
                    self.last_line = Some(Instant::now());
                    self.last_message = message;
                }
            }
        }
    }

    /// A line that always goes out (a new stage, a finished cell), above the bar on a
    /// terminal.
    pub fn note(&mut self, pos: u64, message: String) {
        self.last_line = None;
        self.last_message.clear();
        if let Some(b) = &self.bar {
            b.println(&message);
        }
        self.set(pos, message);
    }

    /// The end: the bar stays with its final message; off a terminal, the last line.
    pub fn finish(&mut self, message: String) {
        match &self.bar {
            Some(b) => b.finish_with_message(message),
            None => {
                if message != self.last_message {
                    eprintln!("{message}");
                }
                self.last_message = message;
            }
        }
    }
}
