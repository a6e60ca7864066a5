//! The real SSC-32U driver: a serial port through the `serialport` crate (termios).
//!
//! # Operator's manual
//! - The port is opened 8N1, no flow control, at `serial.baud`, exclusively (a second
//!   armpilot, or a `picocom` left open, gets "cannot open"). Stop the service before using
//!   `armpilot servo` by hand: `systemctl stop armpilot`.
//! - Every error names the port and what was being done. "no answer to VER" nearly always
//!   means the board's baud rate (its BAUD LEDs) does not match `serial.baud`; "write …
//!   failed" means the USB link is gone (cable, hub, or the board lost VL power).
//! - After a USB re-plug the kernel may give the board a new ttyUSB number; the udev name
//!   `/dev/ssc32` follows it, which is why `reconnect()` reopens the *path*.
//!
//! # For maintainers
//! Commands are written whole (`write_all`) from a fixed buffer; answers are read with the
//! port's timeout (`serial.timeout_ms`, wall-clock: this is the one place real time is
//! waited on outside a `Clock`, because the board answers in real time). Stale input is
//! flushed before each query so an old answer is never taken for a new one.

use super::protocol::{self, Command};
use super::{MoveStatus, SerialConfig, ServoBus, ServoError, ServoTarget};
use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

/// An SSC-32U on a serial port.
pub struct SerialBus {
    path: String,
    baud: u32,
    timeout: Duration,
    port: Option<TTYPort>,
    cmd: Command,
}

impl SerialBus {
    /// Open `cfg.port` at `cfg.baud` with `cfg.timeout_ms`.
    pub fn open(cfg: &SerialConfig) -> Result<SerialBus, ServoError> {
        SerialBus::open_path(&cfg.port, cfg.baud, Duration::from_millis(cfg.timeout_ms))
    }

    /// Open a device path (a ttyUSB, the udev name, or a pty slave in tests).
    pub fn open_path(path: &str, baud: u32, timeout: Duration) -> Result<SerialBus, ServoError> {
        let port = open_port(path, baud, timeout)?;
        Ok(SerialBus::from_port(port, path, baud, timeout))
    }

    /// Use an already-open port; `path` is named in errors and reopened by `reconnect()`.
    pub fn from_port(mut port: TTYPort, path: &str, baud: u32, timeout: Duration) -> SerialBus {
        let _ = port.set_timeout(timeout);
        SerialBus {
            path: path.to_string(),
            baud,
            timeout,
            port: Some(port),
            cmd: Command::new(),
        }
    }

    /// The device path (named in errors, reopened by `reconnect()`).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Write raw bytes as they are (bring-up and tests: e.g. a line the board must ignore).
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), ServoError> {
        let port = open_or_err(&mut self.port, &self.path, "raw write")?;
        port.write_all(bytes).map_err(|source| ServoError::Write {
            port: self.path.clone(),
            op: "raw write",
            source,
        })
    }

    /// Write `self.cmd` whole; with `flush_input`, drop stale input first (before a query).
    fn send(&mut self, op: &'static str, flush_input: bool) -> Result<(), ServoError> {
        let port = open_or_err(&mut self.port, &self.path, op)?;
        if flush_input {
            port.clear(ClearBuffer::Input)
                .map_err(|e| ServoError::Read {
                    port: self.path.clone(),
                    op,
                    source: e.into(),
                })?;
        }
        port.write_all(&self.cmd)
            .map_err(|source| ServoError::Write {
                port: self.path.clone(),
                op,
                source,
            })
    }

    /// Read answer bytes into `buf` until `done(bytes so far)` or the timeout.
    fn read_answer(
        &mut self,
        op: &'static str,
        buf: &mut [u8],
        done: impl Fn(&[u8]) -> bool,
    ) -> Result<usize, ServoError> {
        let (path, timeout) = (self.path.clone(), self.timeout);
        let port = open_or_err(&mut self.port, &self.path, op)?;
        let deadline = Instant::now() + timeout;
        let mut n = 0;
        while n < buf.len() && !done(&buf[..n]) {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(ServoError::Timeout {
                    port: path,
                    op,
                    timeout,
                });
            }
            let _ = port.set_timeout(left);
            match port.read(&mut buf[n..]) {
                Ok(0) => {
                    let source =
                        io::Error::new(io::ErrorKind::UnexpectedEof, "end of file (device gone?)");
                    return Err(ServoError::Read {
                        port: path,
                        op,
                        source,
                    });
                }
                Ok(k) => n += k,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                    return Err(ServoError::Timeout {
                        port: path,
                        op,
                        timeout,
                    });
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(ServoError::Read {
                        port: path,
                        op,
                        source,
                    });
                }
            }
        }
        let _ = port.set_timeout(timeout);
        Ok(n)
    }

    fn query_byte(&mut self, op: &'static str) -> Result<u8, ServoError> {
        self.send(op, true)?;
        let mut b = [0u8; 1];
        self.read_answer(op, &mut b, |got| !got.is_empty())?;
        Ok(b[0])
    }
}

fn open_or_err<'a>(
    port: &'a mut Option<TTYPort>,
    path: &str,
    op: &'static str,
) -> Result<&'a mut TTYPort, ServoError> {
    port.as_mut().ok_or_else(|| ServoError::Write {
        port: path.to_string(),
        op,
        source: io::Error::new(
            io::ErrorKind::NotConnected,
            "port is closed (reconnect failed)",
        ),
    })
}

fn open_port(path: &str, baud: u32, timeout: Duration) -> Result<TTYPort, ServoError> {
    serialport::new(path, baud)
        .data_bits(DataBits::Eight)
        .parity(Parity::None)
        .stop_bits(StopBits::One)
        .flow_control(FlowControl::None)
        .timeout(timeout)
        .open_native()
        .map_err(|source| ServoError::Open {
            port: path.to_string(),
            source,
        })
}

fn close(port: TTYPort) {
    // TIOCEXCL outlives the fd on some ttys (ptys): clear it so the next open is not refused.
    let mut port = port;
    let _ = port.set_exclusive(false);
}

impl Drop for SerialBus {
    fn drop(&mut self) {
        if let Some(p) = self.port.take() {
            close(p);
        }
    }
}

impl ServoBus for SerialBus {
    fn name(&self) -> &str {
        &self.path
    }

    fn version(&mut self) -> Result<heapless::String<64>, ServoError> {
        protocol::encode_version(&mut self.cmd);
        self.send("VER", true)?;
        let mut buf = [0u8; 64];
        let n = self.read_answer("VER", &mut buf, |got| got.contains(&b'\r'))?;
        Ok(protocol::decode_version(&buf[..n]))
    }

    fn group_move(
        &mut self,
        targets: &[ServoTarget],
        time_ms: Option<u16>,
    ) -> Result<(), ServoError> {
        protocol::encode_group_move(targets, time_ms, &mut self.cmd)?;
        self.send("group move", false)
    }

    fn move_status(&mut self) -> Result<MoveStatus, ServoError> {
        protocol::encode_query_status(&mut self.cmd);
        let b = self.query_byte("Q")?;
        protocol::decode_move_status(b).ok_or_else(|| ServoError::BadAnswer {
            port: self.path.clone(),
            op: "Q",
            answer: String::from_utf8_lossy(&[b]).into_owned(),
        })
    }

    fn query_pulse(&mut self, channel: u8) -> Result<u16, ServoError> {
        protocol::encode_query_pulse(channel, &mut self.cmd)?;
        Ok(protocol::decode_pulse_byte(self.query_byte("QP")?))
    }

    fn stop(&mut self, channel: u8) -> Result<(), ServoError> {
        protocol::encode_stop(channel, &mut self.cmd)?;
        self.send("STOP", false)
    }

    fn release(&mut self, channel: u8) -> Result<(), ServoError> {
        protocol::encode_release(channel, &mut self.cmd)?;
        self.send("release", false)
    }

    fn reconnect(&mut self) -> Result<(), ServoError> {
        if let Some(p) = self.port.take() {
            close(p);
        }
        let port = open_port(&self.path, self.baud, self.timeout)?;
        self.port = Some(port);
        Ok(())
    }
}
