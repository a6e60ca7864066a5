//! Buttons for machines without GPIO: keys from standard input or from a named pipe.
//!
//! # Operator's manual
//! - Keys: `1`..`9` start task 0..8 (the model's task order), `s` (or `stop`) stops.
//!   Several keys may share a line (`2 s`); anything else is logged and ignored. A key
//!   beyond the model's tasks is the control loop's to refuse.
//! - `buttons.backend = "stdin"`: type a key and Enter in the terminal running armpilot.
//! - `buttons.backend = "fifo"`, `buttons.fifo = "/run/armpilot/buttons"`: the named pipe
//!   is created if missing (mode 0620) and read non-blocking; writers come and go
//!   (`echo 2 > /run/armpilot/buttons`), and the pipe is reopened after each one leaves
//!   (new descriptor first, so a writer never finds the pipe without a reader).
//! - LEDs: without `[buttons.leds]` state changes are written to the log instead.
//!
//! Both feed the same [`Selector`](super::logic::Selector) as the GPIO buttons.

use super::logic::{Batch, Edge, EdgeQueue, EdgeSource, PinRole, SelectorButtons};
use super::throttle::{Throttle, suppressed_note};
use super::{ButtonError, ButtonEvent, ButtonsConfig, TaskButtons};
use std::io::{BufRead, Read};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Keys one line may hold.
pub const MAX_KEYS: usize = 16;
/// Longest line read from the FIFO (longer ones are discarded).
const MAX_LINE: usize = 256;

/// Most bytes one `drain` reads from the FIFO: a flood is consumed over several ticks
/// instead of stalling one (the rest stays in the pipe; the writer blocks or gets EAGAIN).
pub const MAX_DRAIN_BYTES: usize = 1024;
/// Parse one line of keys: `1`..`9` → task 0..8, `s`/`S`/`stop` → stop; blanks separate.
/// `Err` names the first thing that is not a key (the whole line is then ignored).
pub fn parse_line(line: &str) -> Result<heapless::Vec<PinRole, MAX_KEYS>, String> {
    let mut keys = heapless::Vec::new();
    for word in line.split(|c: char| c.is_whitespace() || c == ',') {
        if word.eq_ignore_ascii_case("stop") {
            keys.push(PinRole::Stop)
                .map_err(|_| format!("more than {MAX_KEYS} keys on one line"))?;
            continue;
        }
        for c in word.chars() {
            let key = match c {
                '1'..='9' => PinRole::Task(c as u8 - b'1'),
                's' | 'S' => PinRole::Stop,
                _ => return Err(format!("{c:?} is not a key (1..9 = task, s = stop)")),
            };
            keys.push(key)
                .map_err(|_| format!("more than {MAX_KEYS} keys on one line"))?;
        }
    }
    Ok(keys)
}

/// Key presses as edges (a key is a press; there are no releases to debounce).
/// Warnings go through `throttle`.
fn push_keys(
    line: &str,
    at: Duration,
    mut push: impl FnMut(Edge) -> bool,
    source: &dyn std::fmt::Display,
    throttle: &mut Throttle,
) {
    match parse_line(line) {
        Ok(keys) => {
            for role in keys {
                if !push(Edge {
                    role,
                    pressed: true,
                    at,
                }) && let Some(n) = throttle.allow(at)
                {
                    log::warn!(
                        "buttons {source}: too many keys at once; {role} dropped{}",
                        suppressed_note(n)
                    );
                }
            }
        }
        Err(e) => {
            if let Some(n) = throttle.allow(at) {
                let shown: String = line.chars().take(40).collect();
                log::warn!(
                    "buttons {source}: ignored line {shown:?}: {e}{}",
                    suppressed_note(n)
                );
            }
        }
    }
}

/// The named-pipe reader (non-blocking, polled by `poll`).
pub struct FifoSource {
    path: PathBuf,
    file: Option<std::fs::File>,
    line: heapless::Vec<u8, MAX_LINE>,
    overlong: bool,
    warned: bool,
    dropped: u64,
    throttle: Throttle,
}

fn dev_err(path: &Path, what: impl Into<String>) -> ButtonError {
    ButtonError::Dev {
        path: path.display().to_string(),
        what: what.into(),
    }
}

impl FifoSource {
    /// Create the FIFO if missing; error if `path` exists and is not one.
    pub fn new(path: impl Into<PathBuf>) -> Result<FifoSource, ButtonError> {
        let path = path.into();
        match std::fs::metadata(&path) {
            Ok(m) if m.file_type().is_fifo() => {}
            Ok(_) => {
                return Err(dev_err(
                    &path,
                    "exists but is not a named pipe (FIFO); remove it or pick another path",
                ));
            }
            Err(_) => {
                let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes())
                    .map_err(|_| dev_err(&path, "path contains a NUL byte"))?;
                // SAFETY: `c` is a valid NUL-terminated path.
                if unsafe { libc::mkfifo(c.as_ptr(), 0o620) } != 0 {
                    let e = std::io::Error::last_os_error();
                    return Err(dev_err(
                        &path,
                        format!("cannot create the named pipe: {e} (does its folder exist?)"),
                    ));
                }
            }
        }
        let mut s = FifoSource {
            path,
            file: None,
            line: heapless::Vec::new(),
            overlong: false,
            warned: false,
            dropped: 0,
            throttle: Throttle::default(),
        };
        s.file = Some(
            s.open()
                .map_err(|e| dev_err(&s.path, format!("cannot open the named pipe: {e}")))?,
        );
        Ok(s)
    }

    fn open(&self) -> std::io::Result<std::fs::File> {
        std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(&self.path)
    }

    fn end_line(&mut self, at: Duration, out: &mut Batch) {
        if !self.overlong {
            let text = String::from_utf8_lossy(&self.line);
            let dropped = &mut self.dropped;
            push_keys(
                &text,
                at,
                |e| {
                    out.push(e).is_ok() || {
                        *dropped += 1;
                        false
                    }
                },
                &self.path.display(),
                &mut self.throttle,
            );
        }
        self.line.clear();
        self.overlong = false;
    }
}

impl EdgeSource for FifoSource {
    fn drain(&mut self, now: Duration, out: &mut Batch) {
        if self.file.is_none() {
            match self.open() {
                Ok(f) => self.file = Some(f),
                Err(e) => {
                    if !self.warned {
                        log::warn!(
                            "buttons {}: cannot reopen the named pipe: {e}",
                            self.path.display()
                        );
                        self.warned = true;
                    }
                    return;
                }
            }
        }
        let mut buf = [0u8; 128];
        let mut budget = MAX_DRAIN_BYTES;
        loop {
            let Some(file) = self.file.as_mut() else {
                return;
            };
            if budget == 0 {
                return; // the rest next poll
            }
            match file.read(&mut buf) {
                Ok(0) => {
                    // Every writer has gone: finish an unterminated line and reopen. The new
                    // descriptor is opened before the old one closes, so the pipe always has
                    // a reader: writers neither block in open nor get EPIPE.
                    if !self.line.is_empty() {
                        self.end_line(now, out);
                    }
                    if let Ok(f) = self.open() {
                        self.file = Some(f);
                    }
                    return;
                }
                Ok(n) => {
                    budget = budget.saturating_sub(n);
                    for &b in &buf[..n] {
                        if b == b'\n' {
                            self.end_line(now, out);
                        } else if self.line.push(b).is_err() && !self.overlong {
                            if let Some(n) = self.throttle.allow(now) {
                                log::warn!(
                                    "buttons {}: line longer than {MAX_LINE} bytes ignored{}",
                                    self.path.display(),
                                    suppressed_note(n)
                                );
                            }
                            self.overlong = true;
                        }
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    log::warn!(
                        "buttons {}: read failed: {e}; reopening",
                        self.path.display()
                    );
                    self.file = None;
                    return;
                }
            }
        }
    }
    fn dropped(&self) -> u64 {
        self.dropped
    }
}

enum Source {
    Stdin(Arc<EdgeQueue>),
    Fifo(Box<FifoSource>),
}

impl EdgeSource for Source {
    fn drain(&mut self, now: Duration, out: &mut Batch) {
        match self {
            Source::Stdin(q) => q.drain(now, out),
            Source::Fifo(f) => f.drain(now, out),
        }
    }
    fn dropped(&self) -> u64 {
        match self {
            Source::Stdin(q) => q.dropped(),
            Source::Fifo(f) => f.dropped(),
        }
    }
}

/// Development buttons (stdin or FIFO).
pub struct DevButtons {
    inner: SelectorButtons<Source>,
}

impl DevButtons {
    /// Keys from standard input, read by a background thread (poll never blocks).
    pub fn stdin(cfg: &ButtonsConfig) -> Result<DevButtons, ButtonError> {
        let q = Arc::new(EdgeQueue::new());
        let (tq, origin) = (q.clone(), Instant::now());
        std::thread::Builder::new()
            .name("buttons-stdin".into())
            .spawn(move || {
                let mut throttle = Throttle::default();
                for line in std::io::stdin().lock().lines() {
                    match line {
                        Ok(l) => push_keys(
                            &l,
                            origin.elapsed(),
                            |e| {
                                tq.push(e);
                                true
                            },
                            &"stdin",
                            &mut throttle,
                        ),
                        Err(e) => {
                            log::warn!("buttons stdin: {e}");
                            break;
                        }
                    }
                }
                log::info!("buttons stdin: end of input; no more key presses");
            })
            .map_err(|e| {
                dev_err(
                    Path::new("stdin"),
                    format!("cannot start the reader thread: {e}"),
                )
            })?;
        log::info!("buttons: keys from stdin (1..9 = task, s = stop, then Enter)");
        Ok(DevButtons {
            inner: SelectorButtons::new(Source::Stdin(q), Duration::from_millis(cfg.debounce_ms)),
        })
    }

    /// Keys from the named pipe `buttons.fifo`.
    pub fn fifo(cfg: &ButtonsConfig) -> Result<DevButtons, ButtonError> {
        let path = cfg
            .fifo
            .as_deref()
            .ok_or_else(|| dev_err(Path::new("buttons.fifo"), "not set (backend = \"fifo\")"))?;
        let f = FifoSource::new(path)?;
        log::info!("buttons: keys from the named pipe {path} (echo 1 > {path}; s = stop)");
        Ok(DevButtons {
            inner: SelectorButtons::new(
                Source::Fifo(Box::new(f)),
                Duration::from_millis(cfg.debounce_ms),
            ),
        })
    }

    /// The selector's counters (see [`SelectorButtons::stats`]).
    pub fn stats(&self) -> super::logic::SelectorStats {
        self.inner.stats()
    }
}

impl TaskButtons for DevButtons {
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent> {
        self.inner.poll(now)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_parser() {
        let p = |s: &str| parse_line(s).map(|v| v.to_vec());
        assert_eq!(p("2"), Ok(vec![PinRole::Task(1)]));
        assert_eq!(p(" 1 s\r"), Ok(vec![PinRole::Task(0), PinRole::Stop]));
        assert_eq!(p("STOP"), Ok(vec![PinRole::Stop]));
        assert_eq!(p("9,S"), Ok(vec![PinRole::Task(8), PinRole::Stop]));
        assert_eq!(p("12"), Ok(vec![PinRole::Task(0), PinRole::Task(1)]));
        assert_eq!(p(""), Ok(vec![]));
        assert!(p("0").unwrap_err().contains("'0'"));
        assert!(p("2 x").unwrap_err().contains("'x'"));
        assert!(p(&"1".repeat(MAX_KEYS + 1)).is_err());
    }

    #[test]
    fn fifo_keys_reopen_after_each_writer() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("buttons");
        let cfg = ButtonsConfig {
            backend: super::super::ButtonBackend::Fifo,
            task_pins: vec![],
            stop_pin: None,
            debounce_ms: 30,
            fifo: Some(path.display().to_string()),
            leds: None,
        };
        let mut b = DevButtons::fifo(&cfg).unwrap();
        assert!(
            std::fs::metadata(&path).unwrap().file_type().is_fifo(),
            "created"
        );
        let t = Duration::from_secs;
        assert_eq!(
            b.poll(t(1)),
            None,
            "no writer yet: nothing, and no blocking"
        );
        let write = |s: &str| {
            std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .unwrap()
                .write_all(s.as_bytes())
                .unwrap()
        };
        write("3\n");
        assert_eq!(b.poll(t(2)), Some(ButtonEvent::Task(2)));
        assert_eq!(b.poll(t(3)), None);
        write("oops\n1");
        assert_eq!(
            b.poll(t(4)),
            Some(ButtonEvent::Task(0)),
            "bad line skipped, unterminated line read at EOF"
        );
        write("s\n");
        assert_eq!(
            b.poll(t(5)),
            Some(ButtonEvent::Stop),
            "reopened after the writer left"
        );
        std::fs::write(dir.path().join("plain"), "").unwrap();
        let e = FifoSource::new(dir.path().join("plain")).err().unwrap();
        assert!(
            e.to_string().contains("plain") && e.to_string().contains("not a named pipe"),
            "{e}"
        );
    }
}
