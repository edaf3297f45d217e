//! Progress on stderr, one stage at a time.
//!
//! On a terminal each stage gets its own bar (or a spinner when its size is unknown) with its
//! unit, rate and ETA. When stderr is not a terminal (a log file, CI, `nohup`), bars would be
//! invisible, so each stage prints plain lines instead: one when it starts, one at most every
//! [`plain_interval`] with done/total, rate and ETA, and one when it ends.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Seconds between two plain progress lines (`GEOFF3D_PROGRESS_SECS`, default 10).
pub fn plain_interval() -> Duration {
    let secs = std::env::var("GEOFF3D_PROGRESS_SECS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(10.0);
    Duration::from_secs_f64(secs)
}

struct Plain {
    started: Instant,
    last_line: Instant,
    interval: Duration,
    done: u64,
    total: u64,
}

/// One stage of a command: `label` names it, `unit` what it counts ("images", "views").
pub struct Stage {
    label: String,
    unit: &'static str,
    bar: Option<ProgressBar>,
    plain: Option<Mutex<Plain>>,
}

/// `12 s`, `3 min 05 s`, `1 h 02 min`.
pub fn human_duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

impl Stage {
    /// Start a stage of `total` steps (0 = not known yet).
    pub fn new(label: &str, unit: &'static str, total: u64) -> Stage {
        if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            let template = format!(
                "{{msg:>12}} [{{bar:30}}] {{pos}}/{{len}} {unit} ({{per_sec}}, ETA {{eta}})"
            );
            bar.set_style(
                ProgressStyle::with_template(&template)
                    .expect("static template")
                    .progress_chars("=> "),
            );
            bar.set_message(label.to_string());
            if total == 0 {
                bar.set_style(
                    ProgressStyle::with_template("{msg:>12} {spinner} {elapsed}")
                        .expect("static template"),
                );
                bar.enable_steady_tick(Duration::from_millis(200));
            }
            return Stage {
                label: label.into(),
                unit,
                bar: Some(bar),
                plain: None,
            };
        }
        eprintln!("[{label}] started");
        let now = Instant::now();
        Stage {
            label: label.into(),
            unit,
            bar: None,
            plain: Some(Mutex::new(Plain {
                started: now,
                last_line: now,
                interval: plain_interval(),
                done: 0,
                total,
            })),
        }
    }

    /// `done` of `total` steps are finished.
    pub fn update(&self, done: u64, total: u64) {
        if let Some(bar) = &self.bar {
            if bar.length() != Some(total) && total > 0 {
                bar.set_length(total);
                bar.set_style(
                    ProgressStyle::with_template(&format!(
                        "{{msg:>12}} [{{bar:30}}] {{pos}}/{{len}} {} ({{per_sec}}, ETA {{eta}})",
                        self.unit
                    ))
                    .expect("static template")
                    .progress_chars("=> "),
                );
            }
            bar.set_position(done);
            return;
        }
        let Some(plain) = &self.plain else { return };
        let mut p = plain.lock().expect("progress lock");
        p.done = done;
        p.total = total;
        if p.last_line.elapsed() >= p.interval && done < total {
            p.last_line = Instant::now();
            eprintln!("{}", self.plain_line(&p));
        }
    }

    /// A message beside the bar (e.g. the current chunk).
    pub fn message(&self, msg: &str) {
        if let Some(bar) = &self.bar {
            bar.set_message(format!("{} {msg}", self.label));
        }
    }

    fn plain_line(&self, p: &Plain) -> String {
        let elapsed = p.started.elapsed().as_secs_f64();
        let rate = p.done as f64 / elapsed.max(1e-9);
        let eta = if p.done > 0 && p.total > p.done {
            human_duration((p.total - p.done) as f64 / rate)
        } else {
            "unknown".into()
        };
        let pct = if p.total > 0 {
            100.0 * p.done as f64 / p.total as f64
        } else {
            0.0
        };
        format!(
            "[{}] {}/{} {} ({pct:.0}%), {rate:.1} {}/s, elapsed {}, ETA {eta}",
            self.label,
            p.done,
            p.total,
            self.unit,
            self.unit,
            human_duration(elapsed)
        )
    }

    /// End the stage (clears the bar; a plain line with the time taken).
    pub fn finish(self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        if let Some(plain) = &self.plain {
            let p = plain.lock().expect("progress lock");
            let count = if p.total > 0 {
                format!("{}/{} {}, ", p.done, p.total, self.unit)
            } else {
                String::new()
            };
            eprintln!(
                "[{}] done: {count}{}",
                self.label,
                human_duration(p.started.elapsed().as_secs_f64())
            );
        }
    }
}

/// Stages that follow each other (a run's inference, alignment, fusion, export): starting
/// one ends the previous one.
#[derive(Default)]
pub struct Stages {
    current: Mutex<Option<Stage>>,
}

impl Stages {
    pub fn start(&self, label: &str, unit: &'static str, total: u64) {
        let mut cur = self.current.lock().expect("progress lock");
        if let Some(s) = cur.take() {
            s.finish();
        }
        *cur = Some(Stage::new(label, unit, total));
    }

    pub fn update(&self, done: u64, total: u64, msg: Option<&str>) {
        if let Some(s) = self.current.lock().expect("progress lock").as_ref() {
            s.update(done, total);
            if let Some(m) = msg {
                s.message(m);
            }
        }
    }

    pub fn finish(&self) {
        if let Some(s) = self.current.lock().expect("progress lock").take() {
            s.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_like_a_person_writes_them() {
        assert_eq!(human_duration(0.4), "0 s");
        assert_eq!(human_duration(59.0), "59 s");
        assert_eq!(human_duration(185.0), "3 min 05 s");
        assert_eq!(human_duration(3720.0), "1 h 02 min");
        assert_eq!(human_duration(-3.0), "0 s");
    }
}
