//! Progress on stderr: an indicatif bar on a terminal, plain periodic lines otherwise (logs,
//! batch jobs), nothing with --quiet.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

pub struct Progress {
    bar: Option<ProgressBar>,
    log: Option<Log>,
    started: bool,
}

struct Log {
    every: Duration,
    start: Instant,
    last: Instant,
    /// Records done before this run (a resumed one) and in it.
    before: u64,
    done: u64,
    total: u64,
}

impl Progress {
    pub fn off() -> Progress {
        Progress {
            bar: None,
            log: None,
            started: false,
        }
    }

    /// `total` records, `already` of them done by an earlier run.
    pub fn new(total: u64, already: u64, every: Duration) -> Progress {
        if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{wide_bar}] {pos}/{len} records, {per_sec}, ETA {eta}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_position(already);
            bar.reset_eta();
            return Progress {
                bar: Some(bar),
                log: None,
                started: false,
            };
        }
        let now = Instant::now();
        Progress {
            bar: None,
            log: Some(Log {
                every,
                start: now,
                last: now,
                before: already,
                done: 0,
                total,
            }),
            started: false,
        }
    }

    pub fn inc(&mut self) {
        if let Some(b) = &self.bar {
            // The rate counts from the first row, not from the baseline's measurement.
            if !self.started {
                self.started = true;
                b.reset_eta();
            }
            b.inc(1);
        }
        if let Some(l) = &mut self.log {
            if l.done == 0 {
                l.start = Instant::now();
            }
            l.done += 1;
            if l.last.elapsed() >= l.every {
                l.last = Instant::now();
                eprintln!("{}", l.line());
            }
        }
    }

    /// Prints a line without tearing the bar.
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }

    pub fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}

impl Log {
    fn line(&self) -> String {
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        let rate = self.done as f64 / secs;
        let pos = self.before + self.done;
        let left = self.total.saturating_sub(pos);
        let eta = if rate > 0.0 {
            format!("{:.0} s", left as f64 / rate)
        } else {
            "?".into()
        };
        format!(
            "epicycle: progress: {pos}/{} records ({:.0} %), {rate:.1} records/s, ETA {eta}",
            self.total,
            100.0 * pos as f64 / self.total.max(1) as f64
        )
    }
}
