//! Building the loop's devices from the board config: the real ones on the robot
//! (`armpilot run`), or the simulated board (`armpilot sim`, tests: see `crate::sim`).

use super::{Devices, RuntimeError};
use crate::board::BoardConfig;
use crate::clock::{Clock, MonotonicClock};
use crate::servo::arm::Arm;
use crate::servo::serial::SerialBus;
use crate::servo::{MoveStatus, ServoBus, ServoError, ServoTarget};
use std::sync::Arc;

/// The loop holds its servo bus as a trait object (real port or emulator).
impl ServoBus for Box<dyn ServoBus> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn version(&mut self) -> Result<heapless::String<64>, ServoError> {
        (**self).version()
    }
    fn group_move(
        &mut self,
        targets: &[ServoTarget],
        time_ms: Option<u16>,
    ) -> Result<(), ServoError> {
        (**self).group_move(targets, time_ms)
    }
    fn move_status(&mut self) -> Result<MoveStatus, ServoError> {
        (**self).move_status()
    }
    fn query_pulse(&mut self, channel: u8) -> Result<u16, ServoError> {
        (**self).query_pulse(channel)
    }
    fn stop(&mut self, channel: u8) -> Result<(), ServoError> {
        (**self).stop(channel)
    }
    fn release(&mut self, channel: u8) -> Result<(), ServoError> {
        (**self).release(channel)
    }
    fn reconnect(&mut self) -> Result<(), ServoError> {
        (**self).reconnect()
    }
}

/// The robot's devices: the SSC-32U on `serial.port`, the camera and buttons as configured.
/// `camera.backend = "sim"` is refused here (use `armpilot sim`).
pub fn open_real(board: &BoardConfig) -> Result<Devices, RuntimeError> {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let bus: Box<dyn ServoBus> = Box::new(SerialBus::open(&board.serial)?);
    let arm = Arm::new(bus, board.arm.clone())?;
    let camera = crate::camera::open(&board.camera, clock.clone())?;
    let (buttons, leds) = crate::buttons::open(&board.buttons)?;
    Ok(Devices {
        camera,
        arm,
        buttons,
        leds,
        clock,
    })
}
