//! Progress on stderr: an indicatif bar on a terminal, plain periodic lines otherwise (logs,
//! batch jobs), nothing with --quiet.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use epicycle::error::Error;
use std::time::{Duration, Instant};

pub struct Progress {
    bar: Option<ProgressBar>,
    log: Option<Log>,
    started: bool,
    count: Count,
}

/// What is known of the work: inputs are counted up front, their records only as each is
/// opened (opening every input once more just to count would start a reader per file).
#[derive(Default)]
struct Count {
    files: u64,
    files_seen: u64,
    /// Records of the inputs seen so far, and how many of them an earlier run did.
    records_seen: u64,
    before: u64,
    done: u64,
}

impl Count {
    /// The records of all inputs: those seen, and the rest at the seen inputs' mean.
    fn estimate(&self) -> u64 {
        if self.files_seen == 0 || self.files_seen >= self.files {
            return self.records_seen;
        }
        let left = self.files - self.files_seen;
        self.records_seen
            + (left as f64 * self.records_seen as f64 / self.files_seen as f64).round() as u64
    }

    fn exact(&self) -> bool {
        self.files_seen >= self.files
    }
}

struct Log {
    every: Duration,
    start: Instant,
    last: Instant,
}

impl Progress {
    pub fn off() -> Progress {
        Progress {
            bar: None,
            log: None,
            started: false,
            count: Count::default(),
        }
    }

    /// Progress over `files` inputs.
    pub fn new(files: u64, every: Duration) -> Progress {
        let count = Count {
            files,
            ..Count::default()
        };
        if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{wide_bar}] {pos}/{len} records ({msg}), {per_sec}, ETA {eta}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_message(format!("0/{files} files"));
            return Progress {
                bar: Some(bar),
                log: None,
                started: false,
                count,
            };
        }
        let now = Instant::now();
        Progress {
            bar: None,
            log: Some(Log {
                every,
                start: now,
                last: now,
            }),
            started: false,
            count,
        }
    }

    /// An input was opened: `records` records, `already` of them done by an earlier run.
    pub fn file_opened(&mut self, records: u64, already: u64) {
        self.count.files_seen += 1;
        self.count.records_seen += records;
        self.count.before += already;
        if let Some(b) = &self.bar {
            b.set_length(self.count.estimate());
            b.set_message(format!(
                "{}/{} files",
                self.count.files_seen, self.count.files
            ));
            if already > 0 {
                b.inc(already);
                b.reset_eta();
            }
        }
    }

    /// An input that could not be opened: it holds no records to count.
    pub fn file_failed(&mut self) {
        self.file_opened(0, 0);
    }

    pub fn inc(&mut self) {
        self.count.done += 1;
        if let Some(b) = &self.bar {
            // The rate counts from the first row, not from the baseline's measurement.
            if !self.started {
                self.started = true;
                b.reset_eta();
            }
            b.inc(1);
        }
        if let Some(l) = &mut self.log {
            if let Some(line) = l.row(&self.count) {
                eprintln!("{line}");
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
    /// A row went out (`c.done` counts it): the line to print, when one is due. The clock
    /// and the interval both start at the first row, so the time spent before it (device
    /// start-up, the baseline) neither counts in the rate nor brings a line with a rate of
    /// one row over no time.
    fn row(&mut self, c: &Count) -> Option<String> {
        if c.done == 1 {
            self.start = Instant::now();
            self.last = self.start;
        }
        if self.last.elapsed() < self.every {
            return None;
        }
        self.last = Instant::now();
        Some(self.line(c))
    }

    fn line(&self, c: &Count) -> String {
        let secs = self.start.elapsed().as_secs_f64();
        // Rows after the first, over the time since it: the first row ends the start-up.
        let timed = c.done.saturating_sub(1);
        let rate = (timed > 0 && secs > 0.0).then(|| timed as f64 / secs);
        let pos = c.before + c.done;
        let total = c.estimate();
        let left = total.saturating_sub(pos);
        let eta = match rate {
            Some(r) => format!("{:.0} s", left as f64 / r),
            None => "?".into(),
        };
        let rate = rate.map_or("?".into(), |r| format!("{r:.1}"));
        format!(
            "epicycle: progress: {pos}/{}{total} records ({:.0} %), {}/{} files opened, \
             {rate} records/s, ETA {eta}",
            if c.exact() { "" } else { "~" },
            100.0 * pos as f64 / total.max(1) as f64,
            c.files_seen,
            c.files
        )
    }
}

/// Error lines on stderr. A file's records that fail for the same reason, numbers aside
/// (`sample 17 is NaN` and `sample 912 is NaN` are one reason), are shown the first
/// [`ErrorLines::SHOWN`] times, then counted; the count is said once the file's rows end. The
/// report still has every row.
#[derive(Default)]
pub struct ErrorLines {
    file: Option<PathBuf>,
    /// The current file's record-error reasons, folded by [`masked_numbers`], in order of
    /// first appearance: the first reason, whether every one was that very text, and how many
    /// came.
    reasons: Vec<(String, bool, usize)>,
    index: std::collections::HashMap<String, usize>,
}

impl ErrorLines {
    pub const SHOWN: usize = 5;

    /// A row of `file` went out, failed with `error` or not.
    pub fn row(&mut self, progress: &Progress, file: &Path, error: Option<&Error>) {
        if self.file.as_deref() != Some(file) {
            self.end_file(progress);
            self.file = Some(file.to_path_buf());
        }
        let Some(error) = error else { return };
        let Error::Record { reason, .. } = error else {
            progress.println(&format!("epicycle: error: {error}"));
            return;
        };
        let i = *self.index.entry(masked_numbers(reason)).or_insert_with(|| {
            self.reasons.push((reason.clone(), true, 0));
            self.reasons.len() - 1
        });
        let (first, same, n) = &mut self.reasons[i];
        *n += 1;
        *same &= first == reason;
        if *n <= Self::SHOWN {
            progress.println(&format!("epicycle: error: {error}"));
        }
    }

    /// Says how many lines of the current file were left out, with the reason as it came
    /// or, where the numbers differed, masked.
    pub fn end_file(&mut self, progress: &Progress) {
        let Some(file) = self.file.take() else { return };
        self.index.clear();
        for (reason, same, n) in self.reasons.drain(..) {
            if n > Self::SHOWN {
                let reason = if same {
                    reason
                } else {
                    masked_numbers(&reason)
                };
                progress.println(&format!(
                    "epicycle: error: {}: … and {} more records: {reason}",
                    file.display(),
                    thousands(n - Self::SHOWN)
                ));
            }
        }
    }
}

/// A reason with each run of digits as `#`: reasons that differ only by a sample index, a
/// row or a count fold together.
fn masked_numbers(reason: &str) -> String {
    let mut out = String::with_capacity(reason.len());
    let mut in_number = false;
    for c in reason.chars() {
        if c.is_ascii_digit() {
            if !in_number {
                out.push('#');
            }
            in_number = true;
        } else {
            in_number = false;
            out.push(c);
        }
    }
    out
}

/// 9995 as "9,995".
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A first row after a slow start (device, baseline) brings no line, and no line rates
    /// one row over the nanoseconds since it.
    #[test]
    fn the_rate_counts_from_the_first_row() {
        let long_ago = Instant::now() - Duration::from_secs(5);
        let mut log = Log {
            every: Duration::from_millis(200),
            start: long_ago,
            last: long_ago,
        };
        let mut c = Count {
            files: 1,
            files_seen: 1,
            records_seen: 11,
            done: 1,
            ..Count::default()
        };
        assert_eq!(log.row(&c), None, "a line at the first row");
        // Due at once: the line has no rate yet.
        log.every = Duration::ZERO;
        let line = log.row(&c).unwrap();
        assert!(line.contains("? records/s, ETA ?"), "{line}");
        // Ten rows over about a second since the first.
        log.start = Instant::now() - Duration::from_secs(1);
        c.done = 11;
        let line = log.row(&c).unwrap();
        let rate: f64 = line
            .split(", ")
            .find_map(|p| p.strip_suffix(" records/s"))
            .unwrap()
            .parse()
            .unwrap();
        assert!((9.0..=10.5).contains(&rate), "{line}");
    }

    #[test]
    fn reasons_fold_with_their_numbers_masked() {
        assert_eq!(
            masked_numbers("sample 17 is NaN (non-finite samples)"),
            masked_numbers("sample 9120 is NaN (non-finite samples)")
        );
        assert_eq!(
            masked_numbers("chunk at row 40 stores 100 of 2.5 bytes"),
            "chunk at row # stores # of #.# bytes"
        );
        assert_ne!(
            masked_numbers("the record is constant"),
            masked_numbers("sample 1 is NaN")
        );
    }

    #[test]
    fn counts_are_written_with_thousands_separators() {
        assert_eq!(thousands(7), "7");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(9_995), "9,995");
        assert_eq!(thousands(1_234_567), "1,234,567");
    }

    #[test]
    fn the_total_is_estimated_from_the_inputs_seen_until_all_are() {
        let mut c = Count {
            files: 4,
            ..Count::default()
        };
        assert_eq!(c.estimate(), 0);
        c.files_seen = 1;
        c.records_seen = 10;
        assert_eq!(c.estimate(), 40);
        assert!(!c.exact());
        c.files_seen = 4;
        c.records_seen = 31;
        assert_eq!(c.estimate(), 31);
        assert!(c.exact());
    }
}
