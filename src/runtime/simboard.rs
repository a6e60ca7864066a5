//! The simulated board behind the same [`Devices`] as the robot: the SSC-32U emulator as
//! the servo bus (the real protocol encoder feeds it bytes), the rendered webcam
//! (`crate::sim`) fed by the emulator's interpolated pulses, scripted button presses and
//! recording LEDs, all on one clock — stepped (faster than real time) or real.

use super::{Devices, RuntimeError};
use crate::board::BoardConfig;
use crate::buttons::{ButtonEvent, RecordingLeds, ScriptedButtons};
use crate::clock::{Clock, MonotonicClock, SteppedClock};
use crate::servo::ServoBus;
use crate::servo::arm::Arm;
use crate::servo::emulator::{Emulator, SimBus, SimLink};
use crate::sim::scene::Scene;
use crate::sim::{SimCamera, SimCameraHandle};
use std::sync::{Arc, Mutex};

/// Handles on the simulated hardware, for fault injection and inspection.
#[derive(Clone)]
pub struct SimBoard {
    /// `Some` when time is stepped (the default); `None` with `--realtime`.
    pub stepped: Option<SteppedClock>,
    /// The SSC-32U emulator behind the servo bus.
    pub emulator: Arc<Mutex<Emulator>>,
    /// The servo bus's virtual USB cable (unplug it to inject a link fault).
    pub link: SimLink,
    /// Fault injection for the simulated camera.
    pub camera: SimCameraHandle,
}

impl SimBoard {
    /// The emulator's current pulse on `channel` (what the servo is doing now).
    pub fn pulse(&self, channel: u8) -> Option<f32> {
        self.emulator
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pulse_at(channel)
    }
}

/// Build the simulated devices for `board` with scripted `presses`.
pub fn open_sim(
    board: &BoardConfig,
    presses: &[(std::time::Duration, ButtonEvent)],
    realtime: bool,
) -> Result<(Devices, SimBoard), RuntimeError> {
    let stepped = (!realtime).then(SteppedClock::new);
    let clock: Arc<dyn Clock> = match &stepped {
        Some(s) => Arc::new(s.clone()),
        None => Arc::new(MonotonicClock::new()),
    };
    let emulator = Emulator::shared(clock.clone());
    let bus = SimBus::new(emulator.clone());
    let link = bus.link();
    let bus: Box<dyn ServoBus> = Box::new(bus);
    let arm = Arm::new(bus, board.arm.clone())?;
    let cam = SimCamera::new(
        &board.camera,
        &board.arm,
        Scene::default(),
        clock.clone(),
        Box::new(emulator.clone()),
    )?;
    let camera = cam.handle();
    let buttons = ScriptedButtons::new(presses)?;
    let devices = Devices {
        camera: Box::new(cam),
        arm,
        buttons: Box::new(buttons),
        leds: Box::new(RecordingLeds::default()),
        clock,
    };
    Ok((
        devices,
        SimBoard {
            stepped,
            emulator,
            link,
            camera,
        },
    ))
}

/// The simulated board config compiled into the binary (`board/sim.toml`).
pub const SIM_TOML: &str = include_str!("../../board/sim.toml");

/// Parse the embedded simulated board config.
pub fn sim_board_config() -> Result<BoardConfig, crate::board::ConfigError> {
    BoardConfig::parse(SIM_TOML, "board/sim.toml (embedded)")
}
