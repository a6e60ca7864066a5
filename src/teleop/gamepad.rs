//! A gamepad through evdev (`/dev/input/event*`), hot-plugged.
//!
//! Axes are normalised with the device's own ranges (EVIOCGABS) and a dead zone of
//! [`DEAD_ZONE`]; see the module docs of [`crate::teleop`] for the layout. A stick held
//! still sends no events, so the pad counts as "alive" (fresh input) while it is
//! connected and readable; unplugged, the arm holds and the pad is looked for again every
//! [`RETRY`].

use super::{Action, Input, TeleopError, TeleopInput};
use evdev::{AbsoluteAxisCode as Abs, Device, EventSummary, InputEvent, KeyCode as Key};
use std::path::PathBuf;
use std::time::Duration;

/// Stick travel (fraction of the range from the centre) that counts as no motion.
pub const DEAD_ZONE: f32 = 0.12;
/// How often an absent pad is looked for.
pub const RETRY: Duration = Duration::from_secs(1);

/// The pad's axes and buttons as the teleoperation reads them, fed with evdev events.
#[derive(Debug, Clone, Default)]
pub struct PadState {
    /// (min, max) of each axis this pad reports, by `ABS_*` code (< 64).
    ranges: Vec<Option<(i32, i32)>>,
    velocity: [f32; 5],
    close: bool,
    open: bool,
    actions: heapless::Vec<Action, 8>,
}

impl PadState {
    /// A pad whose axes have these ranges (`(code, min, max)`).
    pub fn new(ranges: impl IntoIterator<Item = (u16, i32, i32)>) -> PadState {
        let mut s = PadState {
            ranges: vec![None; 64],
            ..PadState::default()
        };
        for (code, lo, hi) in ranges {
            if let Some(r) = s.ranges.get_mut(usize::from(code))
                && hi > lo
            {
                *r = Some((lo, hi));
            }
        }
        s
    }

    fn norm(&self, code: u16, value: i32) -> f32 {
        let (lo, hi) = self
            .ranges
            .get(usize::from(code))
            .copied()
            .flatten()
            .unwrap_or((-1, 1));
        let x = (2.0 * (value - lo) as f32 / (hi - lo) as f32 - 1.0).clamp(-1.0, 1.0);
        if x.abs() < DEAD_ZONE { 0.0 } else { x }
    }

    /// Apply one event (the kernel's own types: `EV_ABS`, `EV_KEY`; others ignored).
    pub fn apply(&mut self, ev: &InputEvent) {
        match ev.destructure() {
            EventSummary::AbsoluteAxis(_, code, value) => {
                let v = self.norm(code.0, value);
                match code {
                    // Screen-style axes: stick up is negative.
                    Abs::ABS_Y => self.velocity[0] = -v,
                    Abs::ABS_X => self.velocity[1] = -v,
                    Abs::ABS_RY => self.velocity[2] = -v,
                    Abs::ABS_RX => self.velocity[4] = v,
                    Abs::ABS_HAT0Y => self.velocity[3] = -(value.signum() as f32),
                    _ => {}
                }
            }
            EventSummary::Key(_, code, value) => {
                let down = value != 0;
                let action = match code {
                    Key::BTN_TL => {
                        self.close = down;
                        None
                    }
                    Key::BTN_TR => {
                        self.open = down;
                        None
                    }
                    Key::BTN_SOUTH => Some(Action::StartStop),
                    Key::BTN_EAST => Some(Action::Discard),
                    Key::BTN_NORTH => Some(Action::MarkSuccess),
                    Key::BTN_WEST => Some(Action::MarkFailure),
                    Key::BTN_SELECT => Some(Action::NextTask),
                    Key::BTN_START => Some(Action::Home),
                    Key::BTN_MODE => Some(Action::Quit),
                    _ => None,
                };
                // Presses only (value 1); releases (0) and autorepeat (2) do nothing.
                if let Some(a) = action
                    && value == 1
                {
                    let _ = self.actions.push(a);
                }
            }
            _ => {}
        }
    }

    /// The input now, taking the actions gathered since the last call.
    pub fn take(&mut self, alive: Option<Duration>) -> Input {
        let grip = f32::from(i8::from(self.open) - i8::from(self.close));
        Input {
            velocity: self.velocity,
            grip,
            actions: std::mem::take(&mut self.actions),
            last_event: alive,
        }
    }

    /// No motion (the pad is gone).
    pub fn release(&mut self) {
        self.velocity = [0.0; 5];
        self.close = false;
        self.open = false;
    }
}

/// A gamepad on evdev: `device` (a `/dev/input/event*` path, or the first gamepad found).
pub struct Gamepad {
    wanted: Option<PathBuf>,
    dev: Option<(Device, String)>,
    state: PadState,
    retry_at: Duration,
    name: String,
}

fn is_gamepad(d: &Device) -> bool {
    d.supported_keys()
        .is_some_and(|k| k.contains(Key::BTN_SOUTH))
        && d.supported_absolute_axes()
            .is_some_and(|a| a.contains(Abs::ABS_X))
}

impl Gamepad {
    /// Open `device` (or find the first gamepad); an error says why none is usable.
    pub fn open(device: Option<PathBuf>) -> Result<Gamepad, TeleopError> {
        let mut g = Gamepad {
            name: device
                .as_ref()
                .map_or("gamepad".into(), |p| p.display().to_string()),
            wanted: device,
            dev: None,
            state: PadState::default(),
            retry_at: Duration::ZERO,
        };
        g.connect()?;
        Ok(g)
    }

    fn connect(&mut self) -> Result<(), TeleopError> {
        let (dev, path) = match &self.wanted {
            Some(p) => {
                let d = Device::open(p).map_err(|source| TeleopError::Device {
                    device: p.display().to_string(),
                    what: "opening",
                    source,
                    hint: "is it plugged in, and is the user in the input group?",
                })?;
                (d, p.display().to_string())
            }
            None => evdev::enumerate()
                .find(|(_, d)| is_gamepad(d))
                .map(|(p, d)| (d, p.display().to_string()))
                .ok_or(TeleopError::NoGamepad)?,
        };
        let device_err = |what, source| TeleopError::Device {
            device: path.clone(),
            what,
            source,
            hint: "a gamepad reports ABS_X and BTN_SOUTH",
        };
        dev.set_nonblocking(true)
            .map_err(|e| device_err("setting non-blocking", e))?;
        let ranges: Vec<(u16, i32, i32)> = dev
            .get_absinfo()
            .map_err(|e| device_err("reading its axes", e))?
            .map(|(c, i)| (c.0, i.minimum(), i.maximum()))
            .collect();
        self.state = PadState::new(ranges);
        self.name = format!("{} ({path})", dev.name().unwrap_or("gamepad"));
        log::info!("teleoperation: gamepad {}", self.name);
        self.dev = Some((dev, path));
        Ok(())
    }
}

impl TeleopInput for Gamepad {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self, now: Duration) -> Result<Input, TeleopError> {
        if self.dev.is_none() && now >= self.retry_at {
            self.retry_at = now + RETRY;
            if self.connect().is_err() {
                return Ok(self.state.take(None));
            }
        }
        let Some((dev, path)) = self.dev.as_mut() else {
            return Ok(self.state.take(None));
        };
        let gone = match dev.fetch_events() {
            Ok(events) => {
                for ev in events {
                    self.state.apply(&ev);
                }
                None
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => None,
            Err(e) => Some(e),
        };
        if let Some(e) = gone {
            log::warn!(
                "teleoperation: gamepad {path} lost ({e}); holding, looking for it every second"
            );
            self.dev = None;
            self.state.release();
            self.retry_at = now + RETRY;
            return Ok(self.state.take(None));
        }
        Ok(self.state.take(Some(now)))
    }
}
