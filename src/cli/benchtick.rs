//! `armpilot bench`'s `full tick` figure: the tick the robot runs, minus only the V4L2
//! dequeue and the serial write — a synthetic 640×480 YUYV frame handed over by a
//! camera that has it ready → preprocessing → encoder → one controller step and one
//! biased sample per joint → pulse mapping → safety stage → SSC-32U group-move bytes
//! encoded into a buffer (a bus that keeps them instead of writing a port).
//!
//! It is `Runtime::tick` itself on such devices with the board config (`--config`, else
//! the simulated board's, whose camera is 640×480), so the stage split is the runtime's
//! own (frame, preprocess, encoder, controller, servo).

use anyhow::{Context, Result};
use armpilot::board::BoardConfig;
use armpilot::buttons::{ButtonEvent, ScriptedButtons};
use armpilot::camera::{Camera, CameraError, CameraStats};
use armpilot::clock::{Clock, SteppedClock};
use armpilot::frame::{FrameBuf, FrameMeta, PixelFormat};
use armpilot::pipeline::{self, Origin};
use armpilot::runtime::{Devices, Runtime, TickOutcome};
use armpilot::servo::arm::Arm;
use armpilot::servo::protocol::{self, Command};
use armpilot::servo::{MoveStatus, ServoBus, ServoError, ServoTarget};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A camera whose frame is always ready (the capture thread's work is done).
struct ReadyFrame {
    bytes: Vec<u8>,
    width: u32,
    height: u32,
    seq: u32,
}

impl Camera for ReadyFrame {
    fn name(&self) -> &str {
        "bench-frame"
    }
    fn start(&mut self) -> Result<(), CameraError> {
        Ok(())
    }
    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError> {
        self.seq = self.seq.wrapping_add(1);
        let meta = FrameMeta {
            sequence: self.seq,
            age: Duration::ZERO,
            width: self.width,
            height: self.height,
            format: PixelFormat::Yuyv,
        };
        out.fill(&self.bytes, meta)?;
        Ok(Some(meta))
    }
    fn max_frame_bytes(&self) -> usize {
        self.bytes.len()
    }
    fn stats(&self) -> CameraStats {
        CameraStats::default()
    }
    fn stop(&mut self) {}
}

/// A bus that encodes every command (as the serial driver does) and keeps the bytes.
struct BufferBus {
    cmd: Command,
    bytes: u64,
}

impl ServoBus for BufferBus {
    fn name(&self) -> &str {
        "bench-buffer"
    }
    fn version(&mut self) -> Result<heapless::String<64>, ServoError> {
        Ok(heapless::String::try_from("SSC32-BENCH").unwrap_or_default())
    }
    fn group_move(
        &mut self,
        targets: &[ServoTarget],
        time_ms: Option<u16>,
    ) -> Result<(), ServoError> {
        protocol::encode_group_move(targets, time_ms, &mut self.cmd)?;
        self.bytes += self.cmd.len() as u64;
        Ok(())
    }
    fn move_status(&mut self) -> Result<MoveStatus, ServoError> {
        Ok(MoveStatus::Done)
    }
    fn query_pulse(&mut self, _channel: u8) -> Result<u16, ServoError> {
        Ok(1500)
    }
    fn stop(&mut self, _channel: u8) -> Result<(), ServoError> {
        Ok(())
    }
    fn release(&mut self, _channel: u8) -> Result<(), ServoError> {
        Ok(())
    }
    fn reconnect(&mut self) -> Result<(), ServoError> {
        Ok(())
    }
}

/// A YUYV frame with some structure (gradients in Y, slow chroma changes).
fn synthetic_yuyv(w: u32, h: u32) -> Vec<u8> {
    let mut v = Vec::with_capacity((w * h * 2) as usize);
    for y in 0..h {
        for x in (0..w).step_by(2) {
            let luma = |x: u32| (16 + (x * 219 / w + y * 37 / h) % 220) as u8;
            v.extend_from_slice(&[
                luma(x),
                (128 + y % 64) as u8,
                luma(x + 1),
                (100 + x % 64) as u8,
            ]);
        }
    }
    v
}

/// The full tick's median and p99 over `n` ticks, with the runtime's stage summary.
pub fn full_tick(
    board: &BoardConfig,
    dir: &Path,
    n: usize,
) -> Result<(Duration, Duration, String)> {
    let (w, h) = (board.camera.width, board.camera.height);
    let clock = SteppedClock::new();
    let clock_dyn: Arc<dyn Clock> = Arc::new(clock.clone());
    let bus: Box<dyn ServoBus> = Box::new(BufferBus {
        cmd: Command::new(),
        bytes: 0,
    });
    let dev = Devices {
        camera: Box::new(ReadyFrame {
            bytes: synthetic_yuyv(w, h),
            width: w,
            height: h,
            seq: 0,
        }),
        arm: Arm::new(bus, board.arm.clone())?,
        buttons: Box::new(ScriptedButtons::new(&[(
            Duration::ZERO,
            ButtonEvent::Task(0),
        )])?),
        leds: Box::new(armpilot::buttons::RecordingLeds::default()),
        clock: clock_dyn,
    };
    let mut board = board.clone();
    board.control.task_time_limit_s = 86_400.0;
    let pipe = pipeline::prepare(&board, dir, Origin::CommandLine)
        .with_context(|| format!("bundle {}", dir.display()))?;
    let mut rt = Runtime::new(board, pipe, dev)?;
    rt.start()?;
    let mut times = Vec::with_capacity(n);
    let mut warm = 0;
    while times.len() < n {
        let t = Instant::now();
        let o = rt.tick()?;
        let took = t.elapsed();
        clock.sleep_until(rt.next_deadline());
        if o != TickOutcome::Commanded {
            continue;
        }
        warm += 1;
        if warm > 5 {
            times.push(took);
        }
    }
    let summary = rt.summary();
    rt.stop()?;
    let (p50, p99) = super::model::percentiles(&mut times);
    Ok((p50, p99, summary))
}
