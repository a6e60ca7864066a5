//! The SSC-32U command grammar, both ways: encoding into a fixed buffer (for the drivers) and
//! parsing one line (for the emulator).
//!
//! # Operator's manual
//! Every command is plain ASCII ending in a carriage return (`\r`); the board ignores a line
//! it cannot parse. What armpilot sends:
//!
//! | command              | meaning                                    | answer                     |
//! |----------------------|--------------------------------------------|----------------------------|
//! | `#0P1500S300#1P900T250\r` | group move: all servos arrive together after T ms; `S` caps one servo's speed (µs/s) | none |
//! | `Q\r`                | is a move still running?                   | `+` moving, `.` done       |
//! | `QP0\r`              | pulse on channel 0 now                     | one byte: pulse / 10       |
//! | `VER\r`              | firmware version                           | e.g. `SSC32-V2.50USB\r`    |
//! | `STOP 0\r`           | stop channel 0 where it is                 | none                       |
//! | `#0P0\r`             | release channel 0 (no pulses: servo limp)  | none                       |
//!
//! To try a command by hand: `picocom -b 115200 --omap crlf /dev/ssc32`, type `VER`, Enter.
//!
//! # For maintainers
//! Encoding never allocates: commands go into a [`Command`] (a `heapless::Vec`) with
//! integers formatted by hand. Ranges are checked here (channel 0..=31, pulse 500..=2500,
//! speed ≥ 1), so no driver can put an out-of-range number on the wire.

use super::{CHANNELS, ServoError, ServoTarget};

/// Room for the longest command: a group move of all 32 channels with speeds and a time.
pub const COMMAND_CAPACITY: usize = 512;
/// One encoded command.
pub type Command = heapless::Vec<u8, COMMAND_CAPACITY>;

/// Narrowest and widest pulse the SSC-32U outputs, in µs.
pub const PULSE_MIN_US: u16 = 500;
/// Widest pulse the SSC-32U outputs, in µs.
pub const PULSE_MAX_US: u16 = 2500;

/// One parsed line (what the board would execute).
// Lives on the stack for one line; boxing the big variant would allocate per command.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// A group move; a target with `pulse_us == 0` releases its channel.
    GroupMove {
        /// The servos to move, in command order.
        targets: heapless::Vec<ServoTarget, CHANNELS>,
        /// `T`: time for the whole move in ms, if given.
        time_ms: Option<u16>,
    },
    /// `Q`: is a move still in progress?
    Query,
    /// `QP<ch>`: the pulse on this channel now.
    QueryPulse(u8),
    /// `VER`: the firmware version.
    Version,
    /// `STOP <ch>`: stop this channel where it is.
    Stop(u8),
}

fn invalid(op: &'static str, what: String) -> ServoError {
    ServoError::Invalid { op, what }
}

fn push(out: &mut Command, bytes: &[u8], op: &'static str) -> Result<(), ServoError> {
    out.extend_from_slice(bytes)
        .map_err(|_| invalid(op, format!("command longer than {COMMAND_CAPACITY} bytes")))
}

/// Append `n` in decimal, no allocation.
fn push_uint(out: &mut Command, mut n: u32, op: &'static str) -> Result<(), ServoError> {
    let mut digits = [0u8; 10];
    let mut i = digits.len();
    loop {
        i -= 1;
        digits[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    push(out, &digits[i..], op)
}

fn check_channel(channel: u8, op: &'static str) -> Result<(), ServoError> {
    if usize::from(channel) >= CHANNELS {
        return Err(invalid(
            op,
            format!("channel {channel} is not in 0..={}", CHANNELS - 1),
        ));
    }
    Ok(())
}

/// `#<ch>P<pw>[S<spd>]…[T<ms>]\r`. Pulses must be 500..=2500 (release with [`encode_release`]).
pub fn encode_group_move(
    targets: &[ServoTarget],
    time_ms: Option<u16>,
    out: &mut Command,
) -> Result<(), ServoError> {
    const OP: &str = "group move";
    out.clear();
    if targets.is_empty() {
        return Err(invalid(OP, "no servos in the move".into()));
    }
    for t in targets {
        check_channel(t.channel, OP)?;
        if !(PULSE_MIN_US..=PULSE_MAX_US).contains(&t.pulse_us) {
            return Err(invalid(
                OP,
                format!(
                    "channel {}: pulse {} µs is not in {PULSE_MIN_US}..={PULSE_MAX_US}",
                    t.channel, t.pulse_us
                ),
            ));
        }
        push(out, b"#", OP)?;
        push_uint(out, t.channel.into(), OP)?;
        push(out, b"P", OP)?;
        push_uint(out, t.pulse_us.into(), OP)?;
        if let Some(s) = t.speed_us_per_s {
            if s == 0 {
                return Err(invalid(
                    OP,
                    format!("channel {}: speed 0 µs/s would never arrive", t.channel),
                ));
            }
            push(out, b"S", OP)?;
            push_uint(out, s.into(), OP)?;
        }
    }
    if let Some(t) = time_ms {
        push(out, b"T", OP)?;
        push_uint(out, t.into(), OP)?;
    }
    push(out, b"\r", OP)
}

/// `Q\r`.
pub fn encode_query_status(out: &mut Command) {
    out.clear();
    let _ = out.extend_from_slice(b"Q\r");
}

/// `VER\r`.
pub fn encode_version(out: &mut Command) {
    out.clear();
    let _ = out.extend_from_slice(b"VER\r");
}

/// `QP<ch>\r`.
pub fn encode_query_pulse(channel: u8, out: &mut Command) -> Result<(), ServoError> {
    out.clear();
    check_channel(channel, "QP")?;
    push(out, b"QP", "QP")?;
    push_uint(out, channel.into(), "QP")?;
    push(out, b"\r", "QP")
}

/// `STOP <ch>\r`.
pub fn encode_stop(channel: u8, out: &mut Command) -> Result<(), ServoError> {
    out.clear();
    check_channel(channel, "STOP")?;
    push(out, b"STOP ", "STOP")?;
    push_uint(out, channel.into(), "STOP")?;
    push(out, b"\r", "STOP")
}

/// `#<ch>P0\r`.
pub fn encode_release(channel: u8, out: &mut Command) -> Result<(), ServoError> {
    out.clear();
    check_channel(channel, "release")?;
    push(out, b"#", "release")?;
    push_uint(out, channel.into(), "release")?;
    push(out, b"P0\r", "release")
}

/// Decode the one-byte answer to `QP` (pulse / 10) into µs.
/// The `VER` answer: its first line, trimmed, cut to 64 characters (a longer or garbled
/// answer still yields a string the handshake can reject by name).
pub fn decode_version(answer: &[u8]) -> heapless::String<64> {
    let text = answer.split(|b| *b == b'\r').next().unwrap_or_default();
    let mut s = heapless::String::new();
    for c in String::from_utf8_lossy(text).trim().chars() {
        if s.push(c).is_err() {
            break;
        }
    }
    s
}

/// Decode the one-byte answer to `QP` (pulse / 10) into µs.
pub fn decode_pulse_byte(b: u8) -> u16 {
    u16::from(b) * 10
}

/// Decode the answer to `Q`.
pub fn decode_move_status(b: u8) -> Option<super::MoveStatus> {
    match b {
        b'.' => Some(super::MoveStatus::Done),
        b'+' => Some(super::MoveStatus::Moving),
        _ => None,
    }
}

/// A cursor over one line, case-insensitive, skipping spaces between tokens.
struct Cursor<'a> {
    s: &'a [u8],
    i: usize,
}

impl Cursor<'_> {
    fn skip_spaces(&mut self) {
        while self
            .s
            .get(self.i)
            .is_some_and(|b| *b == b' ' || *b == b'\t')
        {
            self.i += 1;
        }
    }
    fn peek(&mut self) -> Option<u8> {
        self.skip_spaces();
        self.s.get(self.i).map(|b| b.to_ascii_uppercase())
    }
    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn eat_word(&mut self, w: &[u8]) -> bool {
        self.skip_spaces();
        let end = self.i + w.len();
        if self.s.len() >= end && self.s[self.i..end].eq_ignore_ascii_case(w) {
            self.i = end;
            true
        } else {
            false
        }
    }
    fn number(&mut self) -> Option<u32> {
        self.skip_spaces();
        let start = self.i;
        let mut n: u32 = 0;
        while let Some(d) = self.s.get(self.i).filter(|b| b.is_ascii_digit()) {
            n = n.checked_mul(10)?.checked_add(u32::from(d - b'0'))?;
            self.i += 1;
        }
        (self.i > start).then_some(n)
    }
    fn done(&mut self) -> bool {
        self.peek().is_none()
    }
}

/// Parse one line (without its `\r`). `None` for anything the board would ignore: unknown
/// words, out-of-range numbers (pulse other than 0 or 500..=2500, channel > 31), trailing junk.
pub fn parse_line(line: &[u8]) -> Option<Request> {
    let mut c = Cursor { s: line, i: 0 };
    let req = if c.peek() == Some(b'#') {
        let mut targets = heapless::Vec::new();
        while c.eat(b'#') {
            let channel = u8::try_from(c.number()?)
                .ok()
                .filter(|ch| usize::from(*ch) < CHANNELS)?;
            if !c.eat(b'P') {
                return None;
            }
            let pulse = u16::try_from(c.number()?).ok()?;
            if pulse != 0 && !(PULSE_MIN_US..=PULSE_MAX_US).contains(&pulse) {
                return None;
            }
            let speed = if c.eat(b'S') {
                Some(u16::try_from(c.number()?).ok()?)
            } else {
                None
            };
            targets
                .push(ServoTarget {
                    channel,
                    pulse_us: pulse,
                    speed_us_per_s: speed,
                })
                .ok()?;
        }
        let time_ms = if c.eat(b'T') {
            Some(u16::try_from(c.number()?).ok()?)
        } else {
            None
        };
        Request::GroupMove { targets, time_ms }
    } else if c.eat_word(b"VER") {
        Request::Version
    } else if c.eat_word(b"STOP") {
        Request::Stop(
            u8::try_from(c.number()?)
                .ok()
                .filter(|ch| usize::from(*ch) < CHANNELS)?,
        )
    } else if c.eat_word(b"QP") {
        Request::QueryPulse(
            u8::try_from(c.number()?)
                .ok()
                .filter(|ch| usize::from(*ch) < CHANNELS)?,
        )
    } else if c.eat_word(b"Q") {
        Request::Query
    } else {
        return None;
    };
    c.done().then_some(req)
}

#[cfg(test)]
mod tests;
