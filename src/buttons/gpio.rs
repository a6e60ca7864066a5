//! Push buttons and LEDs on the Raspberry Pi's GPIO header (rppal 0.22, `/dev/gpiochip*`).
//!
//! # Operator's manual
//! - Buttons: `buttons.task_pins` (task order of the model) and `buttons.stop_pin`, BCM
//!   numbers, each a momentary button to GND. The internal pull-ups are enabled: no
//!   resistors needed. The kernel's line debounce is set to `buttons.debounce_ms` and the
//!   [`Selector`](super::logic::Selector) debounces once more (see `board/WIRING.md`).
//! - LEDs (`buttons.leds`): per-task LEDs (the running task's is lit, all blink 5 Hz on
//!   fault, all off idle) or one status LED (1 Hz idle, on running, 5 Hz fault), each
//!   through 330 Ω to GND.
//! - Permissions: the service user must be in group `gpio`. Errors name the pin and its
//!   role; "pin N is already in use" means another program (or a second armpilot) has it.
//!
//! Edges arrive on rppal's interrupt thread, go through a mutex-protected `heapless`
//! queue, and are drained by `poll` — nothing blocks the control loop.

use super::logic::{Edge, EdgeQueue, PinRole, SelectorButtons, status_led_on, task_led_on};
use super::{
    ButtonError, ButtonEvent, ButtonsConfig, LedConfig, LedState, StatusLeds, TaskButtons,
};
use rppal::gpio::{Event, Gpio, InputPin, Level, OutputPin, Trigger};
use std::sync::Arc;
use std::time::Duration;

fn gpio() -> Result<Gpio, ButtonError> {
    Gpio::new().map_err(ButtonError::Gpio)
}

fn pin_err(pin: u8, role: impl std::fmt::Display, what: impl std::fmt::Display) -> ButtonError {
    ButtonError::Pin {
        pin,
        role: role.to_string(),
        what: what.to_string(),
    }
}

/// Task and stop buttons on GPIO pins.
pub struct GpioButtons {
    inner: SelectorButtons<Arc<EdgeQueue>>,
    /// Kept alive: dropping a pin stops its interrupt thread.
    _pins: Vec<InputPin>,
}

impl GpioButtons {
    /// Claim `task_pins` and `stop_pin` as pulled-up inputs watched on both edges.
    pub fn open(cfg: &ButtonsConfig) -> Result<GpioButtons, ButtonError> {
        let gpio = gpio()?;
        let queue = Arc::new(EdgeQueue::new());
        let stop = cfg
            .stop_pin
            .ok_or_else(|| pin_err(0, PinRole::Stop, "buttons.stop_pin is not set"))?;
        let roles = cfg
            .task_pins
            .iter()
            .enumerate()
            .map(|(k, p)| (*p, PinRole::Task(k as u8)));
        let debounce = (cfg.debounce_ms > 0).then(|| Duration::from_millis(cfg.debounce_ms));
        let mut pins = Vec::new();
        for (pin, role) in roles.chain([(stop, PinRole::Stop)]) {
            let mut input = gpio
                .get(pin)
                .map_err(|e| pin_err(pin, role, format!("cannot claim it as an input: {e}")))?
                .into_input_pullup();
            let q = queue.clone();
            input
                .set_async_interrupt(Trigger::Both, debounce, move |ev: Event| {
                    q.push(Edge {
                        role,
                        pressed: ev.trigger == Trigger::FallingEdge,
                        at: ev.timestamp,
                    });
                })
                .map_err(|e| pin_err(pin, role, format!("cannot watch its edges: {e}")))?;
            if input.is_low() {
                log::warn!(
                    "gpio pin {pin} ({role}) reads pressed at start: stuck button or missing pull-up?"
                );
            }
            pins.push(input);
        }
        log::info!(
            "buttons: GPIO task pins {:?}, stop pin {stop}, debounce {} ms",
            cfg.task_pins,
            cfg.debounce_ms
        );
        Ok(GpioButtons {
            inner: SelectorButtons::new(queue, Duration::from_millis(cfg.debounce_ms)),
            _pins: pins,
        })
    }

    /// The selector's counters (see [`SelectorButtons::stats`]).
    pub fn stats(&self) -> super::logic::SelectorStats {
        self.inner.stats()
    }
}

impl TaskButtons for GpioButtons {
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent> {
        self.inner.poll(now)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    PerTask,
    Status,
}

/// LEDs on GPIO outputs (per-task or one status LED).
pub struct GpioLeds {
    kind: Kind,
    pins: Vec<OutputPin>,
    lit: Vec<bool>,
}

impl GpioLeds {
    /// Claim the `[buttons.leds]` pins as outputs, all off.
    pub fn open(cfg: &LedConfig) -> Result<GpioLeds, ButtonError> {
        let gpio = gpio()?;
        let (kind, list) = match cfg {
            LedConfig::PerTask { pins } => (Kind::PerTask, pins.clone()),
            LedConfig::Status { pin } => (Kind::Status, vec![*pin]),
        };
        let mut pins = Vec::new();
        for (i, pin) in list.iter().enumerate() {
            let role = match kind {
                Kind::PerTask => format!("task {i} LED"),
                Kind::Status => "status LED".to_string(),
            };
            let p = gpio
                .get(*pin)
                .map_err(|e| pin_err(*pin, &role, format!("cannot claim it as an output: {e}")))?;
            pins.push(p.into_output_low());
        }
        Ok(GpioLeds {
            kind,
            lit: vec![false; pins.len()],
            pins,
        })
    }
}

impl StatusLeds for GpioLeds {
    fn show(&mut self, state: LedState, now: Duration) -> Result<(), ButtonError> {
        for (i, (pin, lit)) in self.pins.iter_mut().zip(&mut self.lit).enumerate() {
            let on = match self.kind {
                Kind::PerTask => task_led_on(i, state, now),
                Kind::Status => status_led_on(state, now),
            };
            if on != *lit {
                pin.write(if on { Level::High } else { Level::Low });
                *lit = on;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::buttons::ButtonBackend;

    #[test]
    fn without_a_gpio_controller_open_fails_with_a_clear_error() {
        // CI machines and laptops have no Raspberry Pi GPIO: the error must say so, not panic.
        if std::path::Path::new("/dev/gpiomem").exists() {
            return; // on a Pi this test has nothing to show
        }
        let cfg = ButtonsConfig {
            backend: ButtonBackend::Gpio,
            task_pins: vec![5, 6],
            stop_pin: Some(21),
            debounce_ms: 30,
            fifo: None,
            leds: None,
        };
        let e = GpioButtons::open(&cfg).err().expect("no GPIO here");
        assert!(matches!(e, ButtonError::Gpio(_)), "{e}");
        assert!(e.to_string().contains("gpio"), "{e}");
        let e = GpioLeds::open(&LedConfig::Status { pin: 12 })
            .err()
            .expect("no GPIO here");
        assert!(matches!(e, ButtonError::Gpio(_)), "{e}");
    }
}
