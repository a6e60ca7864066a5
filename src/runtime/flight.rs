//! The flight recorder: the last `recorder.seconds` of acting ticks, kept in a ring
//! allocated at start, written as a dataset episode when something goes wrong.
//!
//! Per acting tick a [`Slot`] holds the loop time, the policy's [`Snapshot`] *before*
//! the tick (task, previous joint value, the `pose` block, sampler RNG, LSTM state), the network input
//! exactly as the encoder got it (normalised floats), the sampled model values, the
//! commanded pulses after the safety stage and the stage timings. Filling a slot copies
//! into preallocated buffers: no allocation on the control thread.
//!
//! A dump is asked for on a model fault, a lost servo link, a camera stall, `clamp_burst`
//! acting ticks in a row with safety corrections, or SIGUSR1 (`armpilot run`). The loop
//! swaps the full ring for the spare one (a pointer swap) and hands it to the writer
//! thread (a bounded channel, `try_send`: never blocks); the writer appends one episode
//! to the dataset at `recorder.dir` (source `flight-recorder`; the standard files plus
//! `flight.json`, `inputs.f32`, `lstm.f32`, `policy.csv`) and hands the ring back. While
//! a dump is being written a second one is skipped (counted); with less than
//! [`MIN_FREE_BYTES`] free on the recorder's disk a dump is not written (logged).
//!
//! `armpilot replay EPISODE` runs the policy again on the recorded inputs from the
//! recorded states and reports the first tick whose samples differ (`cli/replay.rs`).

use crate::board::BoardConfig;
use crate::dataset::{Dataset, Meta, Outcome, Step, flags};
use crate::model::manifest::{ChannelOrder, MAX_JOINTS};
use crate::pipeline::Pipeline;
use crate::policy::{Policy, Snapshot};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

/// One acting tick.
#[derive(Debug, Clone)]
pub struct Slot {
    /// Loop clock time of the tick.
    pub t: Duration,
    /// The policy's state before the tick.
    pub snap: Snapshot,
    /// The network input (normalised, CHW).
    pub input: Vec<f32>,
    /// Sampled model values (manifest joint order; NaN after a model fault).
    pub y: [f32; MAX_JOINTS],
    /// Commanded pulses after the safety stage (board joint order).
    pub pulses: [u16; MAX_JOINTS],
    /// Stage timings, µs, in [`Stage`] order.
    pub stage_us: [u32; 6],
    /// The model faulted on this tick.
    pub fault: bool,
}

/// The ring of slots.
#[derive(Debug)]
pub struct Ring {
    slots: Vec<Slot>,
    next: usize,
    len: usize,
}

impl Ring {
    fn new(n: usize, proto: &Slot) -> Ring {
        Ring {
            slots: vec![proto.clone(); n.max(1)],
            next: 0,
            len: 0,
        }
    }
    /// The slots, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Slot> {
        let n = self.slots.len();
        let first = (self.next + n - self.len) % n;
        (0..self.len).map(move |k| &self.slots[(first + k) % n])
    }
    /// Ticks held.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Nothing held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// What the writer needs besides the ring; rebuilt (allocating) at start and on a reload.
#[derive(Debug)]
pub struct DumpInfo {
    bundle: PathBuf,
    bias: f32,
    seed: u64,
    mean: [f32; 3],
    std: [f32; 3],
    bgr: bool,
    meta: Meta,
    board_order: Vec<usize>,
}

struct Dump {
    ring: Ring,
    reason: &'static str,
    info: Arc<DumpInfo>,
}

/// The recorder the runtime owns (`None` when `recorder.seconds` is 0).
pub struct Flight {
    active: Ring,
    spare: Option<Ring>,
    tx: Option<SyncSender<Dump>>,
    back: Receiver<Ring>,
    info: Arc<DumpInfo>,
    clamp_run: u32,
    clamp_burst: u32,
    /// Dumps handed to the writer.
    pub dumps: u64,
    /// Dumps skipped because one was still being written.
    pub skipped: u64,
    thread: Option<JoinHandle<()>>,
}

fn dump_info(board: &BoardConfig, pipe: &Pipeline) -> DumpInfo {
    let m = pipe.policy().bundle().manifest();
    let tasks: Vec<&str> = m.tasks.iter().map(String::as_str).collect();
    let crop = board.camera.crop.unwrap_or(m.image.crop);
    let meta = Meta::new(
        &board.arm,
        &tasks,
        1.0 / pipe.settings().period.as_secs_f32(),
        (m.image.width as u32, m.image.height as u32),
        (board.camera.width, board.camera.height),
        crop,
        String::new(),
    );
    let board_order = m
        .joints
        .iter()
        .map(|j| board.arm.joint_index(&j.name).unwrap_or(0))
        .collect();
    DumpInfo {
        bundle: std::fs::canonicalize(pipe.dir()).unwrap_or_else(|_| pipe.dir().to_path_buf()),
        bias: pipe.settings().bias,
        seed: pipe.settings().seed,
        mean: m.image.mean,
        std: m.image.std,
        bgr: m.image.channel_order == ChannelOrder::Bgr,
        meta,
        board_order,
    }
}

impl Flight {
    /// The recorder for `board` and the running `pipe`, or `None` when it is off.
    pub fn new(board: &BoardConfig, pipe: &Pipeline) -> Option<Flight> {
        let cfg = &board.recorder;
        if cfg.seconds <= 0.0 {
            return None;
        }
        let n = (f64::from(cfg.seconds) / pipe.settings().period.as_secs_f64()).ceil() as usize;
        let proto = Slot {
            t: Duration::ZERO,
            snap: pipe.policy().new_snapshot(),
            input: vec![0.0; pipe.policy().image_len()],
            y: [0.0; MAX_JOINTS],
            pulses: [0; MAX_JOINTS],
            stage_us: [0; 6],
            fault: false,
        };
        let (tx, rx) = sync_channel::<Dump>(1);
        let (back_tx, back) = sync_channel::<Ring>(1);
        let dir = cfg.dir.clone();
        let thread = std::thread::Builder::new()
            .name("armpilot-flight".into())
            .spawn(move || {
                for mut d in rx {
                    match write_dump(&dir, &d) {
                        Ok(at) => log::warn!(
                            "flight recorder ({}): {} ticks written to {} (`armpilot replay {}`)",
                            d.reason,
                            d.ring.len(),
                            at.display(),
                            at.display()
                        ),
                        Err(e) => log::error!("flight recorder ({}): not written: {e}", d.reason),
                    }
                    d.ring.len = 0;
                    d.ring.next = 0;
                    if back_tx.send(d.ring).is_err() {
                        return;
                    }
                }
            })
            .ok();
        Some(Flight {
            active: Ring::new(n, &proto),
            spare: Some(Ring::new(n, &proto)),
            tx: Some(tx),
            back,
            info: Arc::new(dump_info(board, pipe)),
            clamp_run: 0,
            clamp_burst: cfg.clamp_burst,
            dumps: 0,
            skipped: 0,
            thread,
        })
    }

    /// After a reload: the bundle the next dumps name.
    pub fn set_pipeline(&mut self, board: &BoardConfig, pipe: &Pipeline) {
        self.info = Arc::new(dump_info(board, pipe));
    }

    /// Start a tick's slot: its time, the policy's state and the network input.
    pub fn begin(&mut self, t: Duration, policy: &Policy, input: &[f32]) {
        let slot = &mut self.active.slots[self.active.next];
        slot.t = t;
        slot.fault = false;
        slot.y = [f32::NAN; MAX_JOINTS];
        let _ = policy.snapshot_into(&mut slot.snap);
        if slot.input.len() == input.len() {
            slot.input.copy_from_slice(input);
        }
    }

    /// End the slot: samples (or a fault), the commanded pulses, the stage timings.
    pub fn end(&mut self, y: Option<&[f32]>, pulses: &[u16], stages: &[Duration; 6]) {
        let slot = &mut self.active.slots[self.active.next];
        match y {
            Some(y) => slot.y[..y.len()].copy_from_slice(y),
            None => slot.fault = true,
        }
        let n = pulses.len().min(MAX_JOINTS);
        slot.pulses[..n].copy_from_slice(&pulses[..n]);
        for (d, s) in slot.stage_us.iter_mut().zip(stages) {
            *d = s.as_micros().min(u128::from(u32::MAX)) as u32;
        }
        let r = &mut self.active;
        r.next = (r.next + 1) % r.slots.len();
        r.len = (r.len + 1).min(r.slots.len());
    }

    /// Count an acting tick with (or without) safety corrections; `true` when this one
    /// completes a burst of `clamp_burst`.
    pub fn clamped(&mut self, corrected: bool) -> bool {
        self.clamp_run = if corrected { self.clamp_run + 1 } else { 0 };
        self.clamp_burst > 0 && self.clamp_run == self.clamp_burst
    }

    /// Hand the ring to the writer (if it is free and holds ticks). Allocates nothing.
    pub fn dump(&mut self, reason: &'static str) {
        if let Ok(r) = self.back.try_recv() {
            self.spare = Some(r);
        }
        if self.active.is_empty() {
            return;
        }
        let (Some(spare), Some(tx)) = (self.spare.take(), self.tx.as_ref()) else {
            self.skipped += 1;
            return;
        };
        let full = std::mem::replace(&mut self.active, spare);
        let d = Dump {
            ring: full,
            reason,
            info: Arc::clone(&self.info),
        };
        match tx.try_send(d) {
            Ok(()) => self.dumps += 1,
            Err(
                std::sync::mpsc::TrySendError::Full(d)
                | std::sync::mpsc::TrySendError::Disconnected(d),
            ) => {
                // Cannot happen (the spare was back, so the writer is idle); keep the ticks.
                self.spare = Some(std::mem::replace(&mut self.active, d.ring));
                self.skipped += 1;
            }
        }
    }
}

impl Drop for Flight {
    fn drop(&mut self) {
        self.tx = None; // ends the writer after the dump in progress
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A dump is not written when less than this is free on the recorder's disk.
pub const MIN_FREE_BYTES: u64 = 512 << 20;

fn write_dump(dir: &std::path::Path, d: &Dump) -> Result<PathBuf, crate::dataset::DatasetError> {
    let info = &d.info;
    // A model that faults at every task start must not fill the robot's disk with dumps.
    let free = crate::dataset::free_bytes(dir).unwrap_or(u64::MAX);
    if free < MIN_FREE_BYTES {
        return Err(crate::dataset::DatasetError::Meta {
            path: dir.to_path_buf(),
            what: format!(
                "only {} MiB free (the recorder keeps {} MiB free): dump skipped; remove old \
                 dumps from this directory",
                free >> 20,
                MIN_FREE_BYTES >> 20
            ),
        });
    }
    let ds = Dataset::create_or_append(dir, info.meta.clone())?;
    let first = d.ring.iter().next().map_or(Duration::ZERO, |s| s.t);
    let task = d
        .ring
        .iter()
        .find_map(|s| s.snap.task)
        .map_or(1, |t| t as u8 + 1);
    let index = ds.next_index()?;
    let mut w = ds.begin(index, task, "flight-recorder", None)?;
    let (h, wd) = (
        info.meta.image.height as usize,
        info.meta.image.width as usize,
    );
    let mut rgb = vec![0u8; 3 * h * wd];
    let mut inputs = Vec::with_capacity(d.ring.len() * 3 * h * wd * 4);
    let mut lstm = Vec::new();
    let stages: Vec<&str> = super::stats::STAGES.iter().map(|s| s.name()).collect();
    let mut csv = String::from("tick,t_s,task,prev,rng0,rng1,rng2,rng3,spare,fault");
    let joints = info.board_order.len();
    for j in 0..joints {
        let _ = write!(csv, ",y{j}");
    }
    for s in &stages {
        let _ = write!(csv, ",{s}_us");
    }
    for j in 0..joints {
        let _ = write!(csv, ",pose{j}");
    }
    csv.push('\n');
    for (k, s) in d.ring.iter().enumerate() {
        // The picture the network saw, back to 8 bits for the dataset's JPEG.
        for y in 0..h {
            for x in 0..wd {
                for c in 0..3 {
                    let v = s.input[(c * h + y) * wd + x] * info.std[c] + info.mean[c];
                    let out_c = if info.bgr { 2 - c } else { c };
                    rgb[(y * wd + x) * 3 + out_c] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let n = info.meta.joints.len().min(MAX_JOINTS);
        w.push(&Step {
            t: s.t.saturating_sub(first),
            pulses: &s.pulses[..n],
            rgb: &rgb,
            flags: if s.fault { flags::FAILURE } else { 0 },
        })?;
        for v in &s.input {
            inputs.extend_from_slice(&v.to_le_bytes());
        }
        for v in &s.snap.lstm {
            lstm.extend_from_slice(&v.to_le_bytes());
        }
        let (rs, spare) = s.snap.rng.state();
        let spare = spare.map_or("none".to_string(), |v| format!("{v:?}"));
        let task = s.snap.task.map_or("none".to_string(), |t| t.to_string());
        let _ = write!(
            csv,
            "{k},{:?},{task},{:?},{},{},{},{},{spare},{}",
            s.t.as_secs_f64(),
            s.snap.prev,
            rs[0],
            rs[1],
            rs[2],
            rs[3],
            u8::from(s.fault)
        );
        for y in &s.y[..joints] {
            let _ = write!(csv, ",{y:?}");
        }
        for us in s.stage_us {
            let _ = write!(csv, ",{us}");
        }
        for p in &s.snap.pose[..joints.min(MAX_JOINTS)] {
            let _ = write!(csv, ",{p:?}");
        }
        csv.push('\n');
    }
    let meta = serde_json::json!({
        "reason": d.reason,
        "bundle": info.bundle.display().to_string(),
        "bias": info.bias,
        "seed": info.seed,
        "ticks": d.ring.len(),
        "input_len": d.ring.iter().next().map_or(0, |s| s.input.len()),
        "lstm_len": d.ring.iter().next().map_or(0, |s| s.snap.lstm.len()),
        "joints": joints,
        "stages": stages,
    });
    w.add_file(
        "flight.json",
        serde_json::to_string_pretty(&meta)
            .unwrap_or_default()
            .as_bytes(),
    )?;
    w.add_file("inputs.f32", &inputs)?;
    w.add_file("lstm.f32", &lstm)?;
    w.add_file("policy.csv", csv.as_bytes())?;
    w.finish(Outcome::Failure)?;
    Ok(ds.episode_dir(index))
}
