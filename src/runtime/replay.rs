//! Replaying a flight-recorder episode (`armpilot replay`): the policy is put in the
//! recorded state before the first tick, then runs every recorded tick on the recorded
//! network input; each sample must equal the recorded one bit for bit, and the state
//! before each tick must be what the previous tick left (or a task start: zero LSTM state
//! and previous value). The first difference is reported with its tick and joint.

use crate::model::manifest::MAX_JOINTS;
use crate::model::{Bundle, BundleError};
use crate::policy::{Policy, PolicyError, Snapshot};
use crate::rng::Rng;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a flight episode cannot be replayed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// A file of the episode is missing or malformed.
    #[error("{path}: {what}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The bundle cannot be opened.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// The policy failed in a way the recording did not.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// Where the replay first differs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The tick (0 = the oldest in the episode).
    pub tick: usize,
    /// What differs.
    pub what: String,
}

/// The outcome of a replay.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// Ticks replayed (up to and including a divergence).
    pub ticks: usize,
    /// Why the recorder wrote the episode.
    pub reason: String,
    /// The bundle replayed.
    pub bundle: PathBuf,
    /// `None`: every sample matched bit for bit.
    pub divergence: Option<Divergence>,
}

struct Row {
    task: Option<usize>,
    prev: f32,
    rng: Rng,
    fault: bool,
    y: Vec<f32>,
    pose: [f32; MAX_JOINTS],
}

fn read_err(path: &Path, what: impl Into<String>) -> ReplayError {
    ReplayError::Read {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

fn floats(path: &Path, n: usize) -> Result<Vec<f32>, ReplayError> {
    let b = std::fs::read(path).map_err(|e| read_err(path, e.to_string()))?;
    if b.len() != n * 4 {
        return Err(read_err(
            path,
            format!("{} bytes, expected {}", b.len(), n * 4),
        ));
    }
    Ok(b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

fn rows(path: &Path, joints: usize) -> Result<Vec<Row>, ReplayError> {
    let text = std::fs::read_to_string(path).map_err(|e| read_err(path, e.to_string()))?;
    let mut out = Vec::new();
    // The pose columns (dumps before them: zeros, what a bundle without a pose block has).
    let pose_at = text
        .lines()
        .next()
        .and_then(|h| h.split(',').position(|c| c == "pose0"));
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| read_err(path, format!("line {}: {what}", i + 1));
        if f.len() < 10 + joints {
            return Err(bad("too few fields"));
        }
        let u = |k: usize| f[k].parse::<u64>().map_err(|_| bad("rng word"));
        let task = match f[2] {
            "none" => None,
            t => Some(t.parse().map_err(|_| bad("task"))?),
        };
        let spare = match f[8] {
            "none" => None,
            v => Some(v.parse::<f64>().map_err(|_| bad("spare"))?),
        };
        let y = (0..joints)
            .map(|j| f[10 + j].parse::<f32>().map_err(|_| bad("sample")))
            .collect::<Result<Vec<_>, _>>()?;
        let mut pose = [0.0f32; MAX_JOINTS];
        if let Some(at) = pose_at {
            for (j, p) in pose.iter_mut().enumerate().take(joints) {
                *p = f
                    .get(at + j)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad("pose"))?;
            }
        }
        out.push(Row {
            task,
            prev: f[3].parse().map_err(|_| bad("prev"))?,
            rng: Rng::from_state([u(4)?, u(5)?, u(6)?, u(7)?], spare),
            fault: f[9] == "1",
            y,
            pose,
        });
    }
    Ok(out)
}

/// Replay the flight episode in `dir` with its recorded bundle, or `bundle`.
pub fn replay(dir: &Path, bundle: Option<&Path>) -> Result<ReplayReport, ReplayError> {
    let meta_path = dir.join("flight.json");
    let text = std::fs::read_to_string(&meta_path).map_err(|e| {
        read_err(
            &meta_path,
            format!("{e} (is this a flight-recorder episode?)"),
        )
    })?;
    let meta: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| read_err(&meta_path, e.to_string()))?;
    let num = |k: &str| {
        meta[k]
            .as_u64()
            .map(|v| v as usize)
            .ok_or_else(|| read_err(&meta_path, format!("field {k}: expected a number")))
    };
    let (ticks, input_len, lstm_len, joints) = (
        num("ticks")?,
        num("input_len")?,
        num("lstm_len")?,
        num("joints")?,
    );
    if joints == 0 || joints > MAX_JOINTS {
        return Err(read_err(
            &meta_path,
            format!("field joints: 1..={MAX_JOINTS}"),
        ));
    }
    let recorded_bundle = PathBuf::from(meta["bundle"].as_str().unwrap_or_default());
    let bundle_dir = bundle.map_or(recorded_bundle, Path::to_path_buf);
    let bias = meta["bias"].as_f64().unwrap_or(1.0) as f32;
    let inputs = floats(&dir.join("inputs.f32"), ticks * input_len)?;
    let lstm = floats(&dir.join("lstm.f32"), ticks * lstm_len)?;
    let rows = rows(&dir.join("policy.csv"), joints)?;
    if rows.len() != ticks {
        return Err(read_err(
            &dir.join("policy.csv"),
            format!("{} ticks, flight.json says {ticks}", rows.len()),
        ));
    }
    let mut policy = Policy::new(Bundle::open(&bundle_dir)?, bias, 0);
    if policy.image_len() != input_len {
        return Err(read_err(
            &meta_path,
            format!(
                "the inputs hold {input_len} values a tick, bundle {} takes {}",
                bundle_dir.display(),
                policy.image_len()
            ),
        ));
    }
    let mut evolved = policy.new_snapshot();
    let mut report = ReplayReport {
        ticks: 0,
        reason: meta["reason"].as_str().unwrap_or_default().to_string(),
        bundle: bundle_dir,
        divergence: None,
    };
    let mut y = [0.0f32; MAX_JOINTS];
    for (k, r) in rows.iter().enumerate() {
        report.ticks = k + 1;
        let recorded = Snapshot {
            task: r.task,
            prev: r.prev,
            pose: r.pose,
            rng: r.rng,
            lstm: lstm[k * lstm_len..(k + 1) * lstm_len].to_vec(),
        };
        let task_start = r.prev == 0.0 && recorded.lstm.iter().all(|v| *v == 0.0);
        // The pose is an input the runtime sets before each tick, like the picture.
        evolved.pose = recorded.pose;
        if k == 0 || task_start || evolved.task != recorded.task {
            policy.restore(&recorded)?;
        } else if evolved != recorded {
            report.divergence = Some(Divergence {
                tick: k,
                what: "the policy state before this tick is not what the previous tick left".into(),
            });
            return Ok(report);
        }
        if recorded.task.is_none() {
            continue;
        }
        policy.set_pose(&r.pose);
        let out = policy.tick(&inputs[k * input_len..(k + 1) * input_len], &mut y);
        match (out, r.fault) {
            (Err(_), true) => {}
            (Ok(()), true) => {
                report.divergence = Some(Divergence {
                    tick: k,
                    what: "the recording faulted here, the replay did not".into(),
                });
                return Ok(report);
            }
            (Err(e), false) => {
                report.divergence = Some(Divergence {
                    tick: k,
                    what: format!("the replay faulted: {e}"),
                });
                return Ok(report);
            }
            (Ok(()), false) => {
                if let Some(j) = (0..joints).find(|&j| y[j].to_bits() != r.y[j].to_bits()) {
                    report.divergence = Some(Divergence {
                        tick: k,
                        what: format!("joint {j}: recorded {:?}, replayed {:?}", r.y[j], y[j]),
                    });
                    return Ok(report);
                }
            }
        }
        policy.snapshot_into(&mut evolved)?;
    }
    Ok(report)
}
