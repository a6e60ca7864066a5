//! An SSC-32U in software: the simulator's servo bus, and the board on the far side of a
//! pseudo-terminal in the tests.
//!
//! # Operator's manual
//! `armpilot sim` drives this instead of a board: the same bytes as on the wire go into
//! [`Emulator::feed`], which moves 32 virtual channels the way the SSC-32U does:
//! - a group move with `T` brings all its servos in together after T ms (longer if a servo's
//!   own `S` speed is slower);
//! - with only `S`, each servo moves at its own speed; with neither, it jumps;
//! - the first pulse on a channel that had none (never set, or released with `P0`) jumps;
//! - `Q` answers `+` while any servo moves and `.` when all have arrived, `QP<ch>` one byte
//!   (pulse / 10), `VER` [`VERSION`]; lines it cannot parse are ignored, as the board does.
//!
//! Time is the [`Clock`] it is given: share the loop's `SteppedClock` and moves take
//! simulated time.
//!
//! # For maintainers
//! - [`SimBus`] is the [`ServoBus`](crate::servo::ServoBus) over an emulator (`Arc<Mutex<..>>`, so the simulator can
//!   draw [`Emulator::pulse_at`] while the loop commands). Its [`SimLink`] yanks the virtual
//!   USB cable: every call fails with `ServoError::Write` until the link is restored *and*
//!   `reconnect()` has been called, as with a real re-plug.
//! - [`PtyServer`] serves an emulator on a pty master in a thread, so the real
//!   `serial::SerialBus` (and the `armpilot` binary, `--port <slave path>`) can talk to it.

use super::protocol::{self, Request};
use super::{CHANNELS, MoveStatus, ServoTarget};
use crate::clock::Clock;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

mod bus;
mod pty;
pub use bus::{SimBus, SimLink};
pub use pty::{PtyServer, open_pty};

/// What `VER` answers (without the `\r`).
pub const VERSION: &str = "SSC32-V2.50USB";
/// Longest line kept; longer ones are dropped as malformed.
pub const LINE_CAPACITY: usize = 1024;

#[derive(Debug, Clone, Copy, Default)]
struct Channel {
    on: bool,
    from: f32,
    to: f32,
    start: Duration,
    dur: Duration,
}

impl Channel {
    fn at(&self, now: Duration) -> Option<f32> {
        if !self.on {
            return None;
        }
        let el = now.saturating_sub(self.start);
        if el >= self.dur {
            return Some(self.to);
        }
        Some(self.from + (self.to - self.from) * (el.as_secs_f32() / self.dur.as_secs_f32()))
    }
    fn moving(&self, now: Duration) -> bool {
        self.on && now < self.start + self.dur
    }
}

/// Counters, for tests and the simulator's overlay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Lines executed.
    pub commands: u64,
    /// Lines ignored as malformed (or too long).
    pub malformed: u64,
    /// Group moves among `commands`.
    pub moves: u64,
}

/// The emulated board. Feed it bytes, read its answers.
pub struct Emulator {
    clock: Arc<dyn Clock>,
    channels: [Channel; CHANNELS],
    line: heapless::Vec<u8, LINE_CAPACITY>,
    overflow: bool,
    last_line: heapless::Vec<u8, LINE_CAPACITY>,
    out: heapless::Deque<u8, 256>,
    stats: EmulatorStats,
    deaf: bool,
}

impl Emulator {
    /// A board with every channel off (no pulses), timed by `clock`.
    pub fn new(clock: Arc<dyn Clock>) -> Emulator {
        Emulator {
            clock,
            channels: [Channel::default(); CHANNELS],
            line: heapless::Vec::new(),
            overflow: false,
            last_line: heapless::Vec::new(),
            out: heapless::Deque::new(),
            stats: EmulatorStats::default(),
            deaf: false,
        }
    }

    /// A new emulator behind the `Arc<Mutex<..>>` that [`SimBus`] and [`PtyServer`] share.
    pub fn shared(clock: Arc<dyn Clock>) -> Arc<Mutex<Emulator>> {
        Arc::new(Mutex::new(Emulator::new(clock)))
    }

    /// Bytes from the host, in any split: a command runs when its `\r` arrives.
    pub fn feed(&mut self, bytes: &[u8]) {
        if self.deaf {
            return;
        }
        for &b in bytes {
            match b {
                b'\r' => {
                    let line = std::mem::take(&mut self.line);
                    if std::mem::take(&mut self.overflow) {
                        self.stats.malformed += 1;
                    } else {
                        self.execute(&line);
                    }
                }
                b'\n' => {}
                0x1b => {
                    // ESC cancels the line being typed, as on the board.
                    self.line.clear();
                    self.overflow = false;
                }
                _ => {
                    if self.line.push(b).is_err() {
                        self.overflow = true;
                    }
                }
            }
        }
    }

    /// Move answers into `buf`; returns how many bytes.
    pub fn read_output(&mut self, buf: &mut [u8]) -> usize {
        let mut n = 0;
        while n < buf.len() {
            match self.out.pop_front() {
                Some(b) => buf[n] = b,
                None => break,
            }
            n += 1;
        }
        n
    }

    /// Drop unread answers (what a host's input flush does).
    pub fn clear_output(&mut self) {
        self.out.clear();
    }

    /// The pulse channel `channel` outputs now, in µs (interpolated); `None` if released,
    /// never set, or not a channel.
    pub fn pulse_at(&self, channel: u8) -> Option<f32> {
        self.channels
            .get(usize::from(channel))?
            .at(self.clock.now())
    }

    /// What `Q` would answer.
    pub fn move_status(&self) -> MoveStatus {
        let now = self.clock.now();
        if self.channels.iter().any(|c| c.moving(now)) {
            MoveStatus::Moving
        } else {
            MoveStatus::Done
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// The last line executed, without its `\r`.
    pub fn last_command(&self) -> &[u8] {
        &self.last_line
    }

    /// Ignore all input from now on (a board at the wrong baud rate, or a hung one).
    pub fn set_deaf(&mut self, deaf: bool) {
        self.deaf = deaf;
    }

    fn answer(&mut self, bytes: &[u8]) {
        for &b in bytes {
            let _ = self.out.push_back(b);
        }
    }

    fn execute(&mut self, line: &[u8]) {
        let Some(req) = protocol::parse_line(line) else {
            self.stats.malformed += 1;
            return;
        };
        self.stats.commands += 1;
        self.last_line.clear();
        let _ = self.last_line.extend_from_slice(line);
        let now = self.clock.now();
        match req {
            Request::Version => {
                self.answer(VERSION.as_bytes());
                self.answer(b"\r");
            }
            Request::Query => {
                let b = if self.move_status() == MoveStatus::Moving {
                    b'+'
                } else {
                    b'.'
                };
                self.answer(&[b]);
            }
            Request::QueryPulse(ch) => {
                let p = self.pulse_at(ch).unwrap_or(0.0);
                self.answer(&[(p / 10.0).round().clamp(0.0, 255.0) as u8]);
            }
            Request::Stop(ch) => {
                let c = &mut self.channels[usize::from(ch)];
                if let Some(p) = c.at(now) {
                    *c = Channel {
                        on: true,
                        from: p,
                        to: p,
                        start: now,
                        dur: Duration::ZERO,
                    };
                }
            }
            Request::GroupMove { targets, time_ms } => {
                self.stats.moves += 1;
                self.group_move(&targets, time_ms, now);
            }
        }
    }

    fn group_move(&mut self, targets: &[ServoTarget], time_ms: Option<u16>, now: Duration) {
        let travel = |c: &Channel, t: &ServoTarget| -> Option<Duration> {
            let (from, speed) = (c.at(now)?, t.speed_us_per_s?);
            let dist = (f32::from(t.pulse_us) - from).abs();
            Some(Duration::from_secs_f32(dist / f32::from(speed.max(1))))
        };
        // With T, the whole group takes T, or longer if a servo's own speed is slower.
        let group = time_ms.map(|ms| {
            targets
                .iter()
                .filter(|t| t.pulse_us != 0)
                .filter_map(|t| travel(&self.channels[usize::from(t.channel)], t))
                .fold(Duration::from_millis(ms.into()), Duration::max)
        });
        for t in targets {
            let c = &mut self.channels[usize::from(t.channel)];
            if t.pulse_us == 0 {
                *c = Channel::default();
                continue;
            }
            let to = f32::from(t.pulse_us);
            let (from, dur) = match c.at(now) {
                None => (to, Duration::ZERO),
                Some(p) => (p, group.or_else(|| travel(c, t)).unwrap_or(Duration::ZERO)),
            };
            *c = Channel {
                on: true,
                from,
                to,
                start: now,
                dur,
            };
        }
    }
}

fn lock(emu: &Mutex<Emulator>) -> MutexGuard<'_, Emulator> {
    emu.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
