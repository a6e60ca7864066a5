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
//! - [`SimBus`] is the [`ServoBus`] over an emulator (`Arc<Mutex<..>>`, so the simulator can
//!   draw [`Emulator::pulse_at`] while the loop commands). Its [`SimLink`] yanks the virtual
//!   USB cable: every call fails with `ServoError::Write` until the link is restored *and*
//!   `reconnect()` has been called, as with a real re-plug.
//! - [`PtyServer`] serves an emulator on a pty master in a thread, so the real
//!   `serial::SerialBus` (and the `armpilot` binary, `--port <slave path>`) can talk to it.

use super::protocol::{self, Command, Request};
use super::{CHANNELS, MoveStatus, ServoBus, ServoError, ServoTarget};
use crate::clock::Clock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

mod pty;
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

#[derive(Debug, Default)]
struct LinkState {
    down: AtomicBool,
    unplugs: AtomicU64,
}

/// The virtual USB cable of a [`SimBus`]; clone it to yank the cable from a test while the
/// bus is inside an `Arm`.
#[derive(Debug, Clone, Default)]
pub struct SimLink(Arc<LinkState>);

impl SimLink {
    /// `true`: unplug (every bus call fails). `false`: plug back in; the bus works again
    /// after its `reconnect()`.
    pub fn set_link_down(&self, down: bool) {
        if down {
            self.0.unplugs.fetch_add(1, Ordering::SeqCst);
        }
        self.0.down.store(down, Ordering::SeqCst);
    }
    pub fn is_down(&self) -> bool {
        self.0.down.load(Ordering::SeqCst)
    }
}

/// [`ServoBus`] over an [`Emulator`]: encodes with [`protocol`] and feeds it the bytes.
pub struct SimBus {
    emu: Arc<Mutex<Emulator>>,
    link: SimLink,
    seen_unplugs: u64,
    cmd: Command,
}

/// Named in the errors of a [`SimBus`].
pub const SIM_BUS_NAME: &str = "ssc32-emulator";

impl SimBus {
    pub fn new(emu: Arc<Mutex<Emulator>>) -> SimBus {
        SimBus {
            emu,
            link: SimLink::default(),
            seen_unplugs: 0,
            cmd: Command::new(),
        }
    }
    /// The emulator, for the simulator to draw from.
    pub fn emulator(&self) -> Arc<Mutex<Emulator>> {
        self.emu.clone()
    }
    /// A handle on the virtual cable.
    pub fn link(&self) -> SimLink {
        self.link.clone()
    }
    /// Shorthand for `self.link().set_link_down(down)`.
    pub fn set_link_down(&self, down: bool) {
        self.link.set_link_down(down)
    }

    fn check(&self, op: &'static str) -> Result<(), ServoError> {
        if self.link.is_down() || self.link.0.unplugs.load(Ordering::SeqCst) != self.seen_unplugs {
            return Err(ServoError::Write {
                port: SIM_BUS_NAME.into(),
                op,
                source: std::io::Error::new(
                    std::io::ErrorKind::BrokenPipe,
                    "emulated USB cable unplugged",
                ),
            });
        }
        Ok(())
    }

    /// Send `self.cmd`; with `answer`, flush stale output first and return up to 64 answer bytes.
    fn send(
        &mut self,
        op: &'static str,
        answer: bool,
    ) -> Result<heapless::Vec<u8, 64>, ServoError> {
        self.check(op)?;
        let mut emu = lock(&self.emu);
        if answer {
            emu.clear_output();
        }
        emu.feed(&self.cmd);
        let mut buf = [0u8; 64];
        let n = if answer { emu.read_output(&mut buf) } else { 0 };
        if answer && n == 0 {
            return Err(ServoError::Timeout {
                port: SIM_BUS_NAME.into(),
                op,
                timeout: Duration::ZERO,
            });
        }
        Ok(heapless::Vec::from_slice(&buf[..n]).unwrap_or_default())
    }
}

impl ServoBus for SimBus {
    fn name(&self) -> &str {
        SIM_BUS_NAME
    }
    fn version(&mut self) -> Result<heapless::String<64>, ServoError> {
        protocol::encode_version(&mut self.cmd);
        let a = self.send("VER", true)?;
        let text = a.split(|b| *b == b'\r').next().unwrap_or_default();
        let mut s = heapless::String::new();
        let _ = s.push_str(&String::from_utf8_lossy(text));
        Ok(s)
    }
    fn group_move(
        &mut self,
        targets: &[ServoTarget],
        time_ms: Option<u16>,
    ) -> Result<(), ServoError> {
        protocol::encode_group_move(targets, time_ms, &mut self.cmd)?;
        self.send("group move", false).map(drop)
    }
    fn move_status(&mut self) -> Result<MoveStatus, ServoError> {
        protocol::encode_query_status(&mut self.cmd);
        let a = self.send("Q", true)?;
        protocol::decode_move_status(a[0]).ok_or_else(|| ServoError::BadAnswer {
            port: SIM_BUS_NAME.into(),
            op: "Q",
            answer: String::from_utf8_lossy(&a).into_owned(),
        })
    }
    fn query_pulse(&mut self, channel: u8) -> Result<u16, ServoError> {
        protocol::encode_query_pulse(channel, &mut self.cmd)?;
        Ok(protocol::decode_pulse_byte(self.send("QP", true)?[0]))
    }
    fn stop(&mut self, channel: u8) -> Result<(), ServoError> {
        protocol::encode_stop(channel, &mut self.cmd)?;
        self.send("STOP", false).map(drop)
    }
    fn release(&mut self, channel: u8) -> Result<(), ServoError> {
        protocol::encode_release(channel, &mut self.cmd)?;
        self.send("release", false).map(drop)
    }
    fn reconnect(&mut self) -> Result<(), ServoError> {
        if self.link.is_down() {
            return Err(ServoError::Open {
                port: SIM_BUS_NAME.into(),
                source: serialport::Error::new(
                    serialport::ErrorKind::NoDevice,
                    "emulated USB cable unplugged",
                ),
            });
        }
        self.seen_unplugs = self.link.0.unplugs.load(Ordering::SeqCst);
        Ok(())
    }
}
