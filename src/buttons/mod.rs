//! Buttons and LEDs: the person at the robot picks the task.
//!
//! # Operator's manual
//! - Wiring: one momentary push button per task and one stop button, each between a BCM
//!   GPIO pin and GND (internal pull-ups, active low). Optional LEDs, each through a 330 Ω
//!   resistor from a GPIO pin to GND: one per task, or a single status LED with blink codes.
//! - Device: `/dev/gpiochip0` through rppal; the service user must be in group `gpio`.
//! - Without GPIO (a laptop, CI): `buttons.backend = "stdin"` reads keys `1`..`9` (task) and
//!   `s` (stop) from standard input, or `"fifo"` reads the same from a named pipe
//!   (`echo 2 > /run/armpilot/buttons`).
//! - States: idle (at home) — running task k — fault. Per-task LEDs: the running task's LED
//!   is lit, all blink together on fault, all off when idle. Status LED: slow blink idle,
//!   steady on running, fast blink fault.
//!
//! # Layers
//! - [`TaskButtons`] / [`StatusLeds`]: what the control loop reads and drives (never blocking).
//! - [`logic::Selector`]: debounce, double presses, stop wins — shared by every backend.
//! - Backends: [`gpio`] (rppal), [`dev`] (stdin / FIFO), and [`ScriptedButtons`] for tests
//!   and the simulator; [`open`] makes the configured buttons and LEDs.

pub mod dev;
pub mod gpio;
pub mod logic;
pub mod throttle;

use crate::field::FieldError;
use serde::Deserialize;
use std::time::Duration;
use thiserror::Error;

/// Most task buttons the config may have.
pub const MAX_TASK_BUTTONS: usize = 8;

/// What the person asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ButtonEvent {
    /// Start (or switch to) task k (0-based, in the model's task order).
    Task(u8),
    /// The stop button: stop the running task.
    Stop,
}

/// What the LEDs show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LedState {
    /// No task running (at home).
    Idle,
    /// Task k (0-based) is running.
    Running(u8),
    /// A fault.
    Fault,
}

/// Task selection as the control loop sees it.
pub trait TaskButtons: Send {
    /// The next pending event, if any. Never blocks. `now` is the loop's clock.
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent>;
}

/// The LEDs. `show` is called every tick (blink codes advance with `now`).
pub trait StatusLeds: Send {
    /// Show `state` at time `now` (the loop's clock).
    fn show(&mut self, state: LedState, now: Duration) -> Result<(), ButtonError>;
}

/// A button or LED backend failure.
#[derive(Debug, Error)]
pub enum ButtonError {
    /// The GPIO controller could not be opened.
    #[error("gpio: cannot open the GPIO controller: {0} (on a Raspberry Pi? user in group gpio?)")]
    Gpio(#[source] rppal::gpio::Error),
    /// A GPIO pin could not be claimed or set up.
    #[error("gpio pin {pin} ({role}): {what}")]
    Pin {
        /// BCM pin number.
        pin: u8,
        /// What the pin is for (e.g. "stop button", "task 0 LED").
        role: String,
        /// What went wrong.
        what: String,
    },
    /// A stdin, FIFO or scripted source failed.
    #[error("buttons {path}: {what}")]
    Dev {
        /// The source: the FIFO path, `stdin`, `buttons.fifo` or `script`.
        path: String,
        /// What went wrong.
        what: String,
    },
}

/// Which backend `[buttons]` selects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ButtonBackend {
    /// Push buttons on the Raspberry Pi's GPIO pins.
    Gpio,
    /// Keys from standard input.
    Stdin,
    /// Keys from the named pipe `buttons.fifo`.
    Fifo,
    /// No buttons (the simulator scripts presses).
    None,
}

/// `[buttons.leds]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum LedConfig {
    /// One LED per task, in task order.
    PerTask {
        /// BCM pins of the LEDs, in task order.
        pins: Vec<u8>,
    },
    /// One status LED with blink codes.
    Status {
        /// BCM pin of the LED.
        pin: u8,
    },
}

/// `[buttons]` in the board config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ButtonsConfig {
    /// Where presses come from.
    pub backend: ButtonBackend,
    /// BCM pins of the task buttons, in task order.
    #[serde(default)]
    pub task_pins: Vec<u8>,
    /// BCM pin of the stop button (required for `backend = "gpio"`).
    #[serde(default)]
    pub stop_pin: Option<u8>,
    /// Debounce time in ms (0..=1000, default 30).
    #[serde(default = "default_debounce")]
    pub debounce_ms: u64,
    /// Named pipe for `backend = "fifo"`.
    #[serde(default)]
    pub fifo: Option<String>,
    /// `[buttons.leds]`, if the board has LEDs.
    #[serde(default)]
    pub leds: Option<LedConfig>,
}

fn default_debounce() -> u64 {
    30
}

impl ButtonsConfig {
    /// Check pins, FIFO path and debounce against the model's number of `tasks`.
    pub fn validate(&self, tasks: usize) -> Result<(), FieldError> {
        if self.backend == ButtonBackend::Gpio {
            if self.task_pins.len() != tasks {
                return Err(FieldError::new(
                    "buttons.task_pins",
                    format!("one pin per task ({tasks})"),
                ));
            }
            if self.stop_pin.is_none() {
                return Err(FieldError::new(
                    "buttons.stop_pin",
                    "a stop button pin for backend = \"gpio\"",
                ));
            }
        }
        if self.task_pins.len() > MAX_TASK_BUTTONS {
            return Err(FieldError::new(
                "buttons.task_pins",
                format!("at most {MAX_TASK_BUTTONS} pins"),
            ));
        }
        let mut pins: Vec<u8> = self.task_pins.clone();
        pins.extend(self.stop_pin);
        match &self.leds {
            Some(LedConfig::PerTask { pins: l }) => {
                if l.len() != tasks {
                    return Err(FieldError::new(
                        "buttons.leds.pins",
                        format!("one LED pin per task ({tasks})"),
                    ));
                }
                pins.extend(l)
            }
            Some(LedConfig::Status { pin }) => pins.push(*pin),
            None => {}
        }
        for (i, p) in pins.iter().enumerate() {
            if *p > 27 {
                return Err(FieldError::new(
                    "buttons",
                    format!("BCM pins 0..=27, got {p}"),
                ));
            }
            if pins[..i].contains(p) {
                return Err(FieldError::new(
                    "buttons",
                    format!("each pin used once, pin {p} is used twice"),
                ));
            }
        }
        if self.backend == ButtonBackend::Fifo && self.fifo.is_none() {
            return Err(FieldError::new(
                "buttons.fifo",
                "a FIFO path for backend = \"fifo\"",
            ));
        }
        if self.debounce_ms > 1000 {
            return Err(FieldError::new("buttons.debounce_ms", "0..=1000"));
        }
        Ok(())
    }
}

/// Presses at given times, for tests and the simulator (`armpilot sim --press 2@1.0`).
#[derive(Debug, Clone, Default)]
pub struct ScriptedButtons {
    events: heapless::Deque<(Duration, ButtonEvent), 32>,
}

impl ScriptedButtons {
    /// `script` must be in time order; at most 32 events.
    pub fn new(script: &[(Duration, ButtonEvent)]) -> Result<Self, ButtonError> {
        let mut events = heapless::Deque::new();
        for (i, e) in script.iter().enumerate() {
            if i > 0 && script[i - 1].0 > e.0 {
                return Err(ButtonError::Dev {
                    path: "script".into(),
                    what: "presses must be in time order".into(),
                });
            }
            events.push_back(*e).map_err(|_| ButtonError::Dev {
                path: "script".into(),
                what: "at most 32 scripted presses".into(),
            })?;
        }
        Ok(ScriptedButtons { events })
    }
}

impl TaskButtons for ScriptedButtons {
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent> {
        match self.events.front() {
            Some((t, _)) if *t <= now => self.events.pop_front().map(|(_, e)| e),
            _ => None,
        }
    }
}

/// LEDs that remember what they were told (simulator, tests, boards without LEDs).
#[derive(Debug, Clone, Default)]
pub struct RecordingLeds {
    /// The state last shown (`None` before the first `show`).
    pub last: Option<LedState>,
    /// How many times the shown state changed.
    pub changes: u32,
}

impl StatusLeds for RecordingLeds {
    fn show(&mut self, state: LedState, _now: Duration) -> Result<(), ButtonError> {
        if self.last != Some(state) {
            self.changes += 1;
            self.last = Some(state);
        }
        Ok(())
    }
}

/// Buttons that never fire (`backend = "none"`).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoButtons;

impl TaskButtons for NoButtons {
    fn poll(&mut self, _now: Duration) -> Option<ButtonEvent> {
        None
    }
}

/// LEDs written to the log (development backends without `[buttons.leds]`).
#[derive(Debug, Clone, Default)]
pub struct LogLeds {
    last: Option<LedState>,
}

impl StatusLeds for LogLeds {
    fn show(&mut self, state: LedState, _now: Duration) -> Result<(), ButtonError> {
        if self.last != Some(state) {
            log::info!("LEDs: {state:?}");
            self.last = Some(state);
        }
        Ok(())
    }
}

/// What [`open`] makes: the task buttons and the LEDs.
pub type ButtonsAndLeds = (Box<dyn TaskButtons>, Box<dyn StatusLeds>);

/// The buttons and LEDs `[buttons]` selects.
///
/// - `gpio`: [`gpio::GpioButtons`]; LEDs on GPIO if `[buttons.leds]` is set, else none.
/// - `stdin` / `fifo`: [`dev::DevButtons`]; LEDs on GPIO if configured, else the log.
/// - `none`: [`NoButtons`] and [`RecordingLeds`] (the simulator scripts its presses).
pub fn open(cfg: &ButtonsConfig) -> Result<ButtonsAndLeds, ButtonError> {
    if cfg.backend == ButtonBackend::None {
        return Ok((Box::new(NoButtons), Box::new(RecordingLeds::default())));
    }
    // LEDs first: a failure then leaves no button reader thread behind.
    let leds: Box<dyn StatusLeds> = match (&cfg.leds, cfg.backend) {
        (Some(l), _) => Box::new(gpio::GpioLeds::open(l)?),
        (None, ButtonBackend::Gpio) => Box::new(RecordingLeds::default()),
        (None, _) => Box::new(LogLeds::default()),
    };
    let buttons: Box<dyn TaskButtons> = match cfg.backend {
        ButtonBackend::Gpio => Box::new(gpio::GpioButtons::open(cfg)?),
        ButtonBackend::Stdin => Box::new(dev::DevButtons::stdin(cfg)?),
        ButtonBackend::Fifo => Box::new(dev::DevButtons::fifo(cfg)?),
        ButtonBackend::None => Box::new(NoButtons),
    };
    Ok((buttons, leds))
}
