//! The keyboard of a plain terminal, in raw mode: works over SSH, without a display.
//!
//! The terminal sends a key once when pressed and then repeats it while it is held (after
//! its repeat delay, ~0.5 s). Each press of a motion key moves for [`KEY_HOLD`], longer
//! than that delay, so a held key moves continuously and a tap nudges; space stops all
//! motion at once. Arrow keys move in x (up/down) and y (left/right) too. The terminal's
//! settings are restored when the keyboard is dropped.

use super::{Action, Input, TeleopError, TeleopInput};
use std::fs::File;
use std::io::Read;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::time::Duration;

/// How long one key press keeps its motion going.
pub const KEY_HOLD: Duration = Duration::from_millis(550);

/// Key → what it does, for the bytes that are not escape sequences.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Key {
    /// Axis `0..5` (x, y, z, pitch, roll) or 5 (fingers), direction ±1.
    Move(usize, f32),
    Stop,
    Act(Action),
}

fn key_of(b: u8) -> Option<Key> {
    Some(match b {
        b'w' => Key::Move(0, 1.0),
        b's' => Key::Move(0, -1.0),
        b'a' => Key::Move(1, 1.0),
        b'd' => Key::Move(1, -1.0),
        b'r' => Key::Move(2, 1.0),
        b'f' => Key::Move(2, -1.0),
        b't' => Key::Move(3, 1.0),
        b'g' => Key::Move(3, -1.0),
        b'q' => Key::Move(4, -1.0),
        b'e' => Key::Move(4, 1.0),
        b'z' => Key::Move(5, -1.0),
        b'c' => Key::Move(5, 1.0),
        b' ' => Key::Stop,
        b'\r' | b'\n' => Key::Act(Action::StartStop),
        0x7f | 0x08 => Key::Act(Action::Discard),
        b'y' => Key::Act(Action::MarkSuccess),
        b'n' => Key::Act(Action::MarkFailure),
        b'h' => Key::Act(Action::Home),
        b'1'..=b'9' => Key::Act(Action::Task(b - b'0')),
        0x03 | 0x1b => Key::Act(Action::Quit),
        _ => return None,
    })
}

/// The keys' effect over time: which motions run until when.
#[derive(Debug, Clone, Default)]
pub struct KeyState {
    until: [Option<(f32, Duration)>; 6],
    actions: heapless::Vec<Action, 8>,
    last: Option<Duration>,
}

impl KeyState {
    /// Apply the bytes `bytes` typed at `now`.
    pub fn feed(&mut self, bytes: &[u8], now: Duration) {
        if bytes.is_empty() {
            return;
        }
        self.last = Some(now);
        let mut i = 0;
        while i < bytes.len() {
            // Arrow keys: ESC [ A/B/C/D.
            if bytes[i] == 0x1b && bytes.get(i + 1) == Some(&b'[') {
                let k = match bytes.get(i + 2) {
                    Some(b'A') => Some(Key::Move(0, 1.0)),
                    Some(b'B') => Some(Key::Move(0, -1.0)),
                    Some(b'D') => Some(Key::Move(1, 1.0)),
                    Some(b'C') => Some(Key::Move(1, -1.0)),
                    _ => None,
                };
                if let Some(k) = k {
                    self.key(k, now);
                }
                i += 3;
                continue;
            }
            if let Some(k) = key_of(bytes[i].to_ascii_lowercase()) {
                self.key(k, now);
            }
            i += 1;
        }
    }

    fn key(&mut self, k: Key, now: Duration) {
        match k {
            Key::Move(axis, dir) => self.until[axis] = Some((dir, now + KEY_HOLD)),
            Key::Stop => self.until = [None; 6],
            Key::Act(a) => {
                let _ = self.actions.push(a);
            }
        }
    }

    /// The input at `now`, taking the actions since the last call.
    pub fn take(&mut self, now: Duration) -> Input {
        let mut v = [0.0f32; 6];
        for (out, u) in v.iter_mut().zip(&self.until) {
            if let Some((dir, until)) = u
                && now < *until
            {
                *out = *dir;
            }
        }
        Input {
            velocity: [v[0], v[1], v[2], v[3], v[4]],
            grip: v[5],
            actions: std::mem::take(&mut self.actions),
            // Fresh while a key's motion runs (or just after any key).
            last_event: self
                .until
                .iter()
                .flatten()
                .map(|(_, u)| u.saturating_sub(KEY_HOLD))
                .chain(self.last)
                .max(),
        }
    }
}

/// A terminal in raw mode, read without blocking.
pub struct Keyboard {
    tty: File,
    saved: libc::termios,
    name: String,
    state: KeyState,
}

impl Keyboard {
    /// Put the terminal at `path` (default `/dev/tty`, the one the command runs in) into
    /// raw mode.
    pub fn open(path: Option<&Path>) -> Result<Keyboard, TeleopError> {
        use std::os::unix::fs::OpenOptionsExt;
        let path = path.unwrap_or(Path::new("/dev/tty"));
        let name = path.display().to_string();
        let err = |what, source| TeleopError::Device {
            device: name.clone(),
            what,
            source,
            hint: "run it in a terminal (ssh -t), or use a gamepad",
        };
        let tty = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
            .open(path)
            .map_err(|e| err("opening", e))?;
        let fd = tty.as_raw_fd();
        // SAFETY: termios calls on a descriptor we own, into a zeroed struct they fill.
        let saved = unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(fd, &mut t) != 0 {
                return Err(err(
                    "reading its settings (not a terminal?)",
                    std::io::Error::last_os_error(),
                ));
            }
            let saved = t;
            libc::cfmakeraw(&mut t);
            // Keep output processing: the progress line's "\r\n" still works.
            t.c_oflag |= libc::OPOST;
            if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
                return Err(err("setting raw mode", std::io::Error::last_os_error()));
            }
            saved
        };
        Ok(Keyboard {
            tty,
            saved,
            name: format!("keyboard ({name})"),
            state: KeyState::default(),
        })
    }
}

impl Drop for Keyboard {
    fn drop(&mut self) {
        // SAFETY: restores the settings read in `open` on the same descriptor.
        unsafe {
            libc::tcsetattr(self.tty.as_raw_fd(), libc::TCSANOW, &self.saved);
        }
    }
}

impl TeleopInput for Keyboard {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self, now: Duration) -> Result<Input, TeleopError> {
        let mut buf = [0u8; 64];
        loop {
            match self.tty.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => self.state.feed(&buf[..n], now),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(TeleopError::Device {
                        device: self.name.clone(),
                        what: "reading",
                        source: e,
                        hint: "the terminal went away",
                    });
                }
            }
        }
        Ok(self.state.take(now))
    }
}
