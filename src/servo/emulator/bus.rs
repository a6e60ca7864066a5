//! [`SimBus`]: the emulator behind the [`ServoBus`] trait, through the real protocol
//! encoder, with fault injection ([`SimLink`]) for tests and the simulator.

use super::{Emulator, lock};
use crate::servo::protocol::{self, Command};
use crate::servo::{MoveStatus, ServoBus, ServoError, ServoTarget};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
    /// True while the cable is unplugged.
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
    /// A bus on `emu`, its cable plugged in.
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
        Ok(protocol::decode_version(&a))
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
