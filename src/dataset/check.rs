//! Reading episodes back, `armpilot dataset check` (every frame decodes, times increase,
//! pulses within the limits, metadata consistent) and `dataset info`.

use super::meta::{EpisodeMeta, Meta, Outcome};
use super::{Dataset, DatasetError, flags, io_err};
use std::path::{Path, PathBuf};

/// One row of `steps.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// The step's number.
    pub step: u32,
    /// Seconds since the episode started.
    pub t_s: f64,
    /// The task, 1-based.
    pub task: u8,
    /// [`flags`] bits.
    pub flags: u8,
    /// The JPEG's offset in `frames.mjpg`.
    pub frame_offset: u64,
    /// The JPEG's length.
    pub frame_len: u64,
    /// Commanded pulses, µs, in the dataset's joint order.
    pub pulses: Vec<u16>,
    /// The same as model values.
    pub y: Vec<f32>,
}

/// A finished episode read back.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// `episode.json`.
    pub meta: EpisodeMeta,
    /// `steps.csv`.
    pub steps: Vec<StepRow>,
    /// `frames.mjpg`.
    pub frames: Vec<u8>,
}

impl EpisodeData {
    /// The JPEG bytes of step `i`.
    pub fn jpeg(&self, i: usize) -> Option<&[u8]> {
        let s = self.steps.get(i)?;
        let (a, b) = (
            s.frame_offset as usize,
            (s.frame_offset + s.frame_len) as usize,
        );
        self.frames.get(a..b)
    }
}

fn invalid(episode: &Path, step: usize, what: String) -> DatasetError {
    DatasetError::Invalid {
        episode: episode.to_path_buf(),
        step,
        what,
    }
}

/// Read episode directory `dir` of a dataset with metadata `meta` (its files parse; the
/// values are checked by [`check`]).
pub fn read_episode(meta: &Meta, dir: &Path) -> Result<EpisodeData, DatasetError> {
    let path = dir.join("episode.json");
    let text = std::fs::read_to_string(&path).map_err(io_err(&path, "reading"))?;
    let em: EpisodeMeta = serde_json::from_str(&text)
        .map_err(|e| invalid(dir, 0, format!("episode.json does not parse: {e}")))?;
    let path = dir.join("steps.csv");
    let text = std::fs::read_to_string(&path).map_err(io_err(&path, "reading"))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    let nj = meta.joints.len();
    let mut want = String::from("step,t_s,task,flags,frame_offset,frame_len");
    for pre in ["pulse", "y"] {
        for j in &meta.joints {
            want.push_str(&format!(",{pre}_{}", j.name));
        }
    }
    if header != want {
        return Err(invalid(
            dir,
            0,
            format!("steps.csv header {header:?}: expected {want:?} (the dataset's joints)"),
        ));
    }
    let mut steps = Vec::new();
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 + 2 * nj {
            return Err(invalid(
                dir,
                i,
                format!("steps.csv has {} fields, expected {}", f.len(), 6 + 2 * nj),
            ));
        }
        let num = |k: usize| -> Result<f64, DatasetError> {
            f[k].parse::<f64>().map_err(|_| {
                invalid(
                    dir,
                    i,
                    format!("steps.csv field {k} {:?} is not a number", f[k]),
                )
            })
        };
        let int = |k: usize, max: f64| -> Result<u64, DatasetError> {
            let v = num(k)?;
            if v.fract() != 0.0 || !(0.0..=max).contains(&v) {
                return Err(invalid(
                    dir,
                    i,
                    format!("steps.csv field {k} {v}: expected an integer 0..={max}"),
                ));
            }
            Ok(v as u64)
        };
        steps.push(StepRow {
            step: int(0, u32::MAX as f64)? as u32,
            t_s: num(1)?,
            task: int(2, 255.0)? as u8,
            flags: int(3, 255.0)? as u8,
            frame_offset: int(4, 1e15)?,
            frame_len: int(5, 1e9)?,
            pulses: (0..nj)
                .map(|j| int(6 + j, u16::MAX as f64).map(|v| v as u16))
                .collect::<Result<_, _>>()?,
            y: (0..nj)
                .map(|j| num(6 + nj + j).map(|v| v as f32))
                .collect::<Result<_, _>>()?,
        });
    }
    let path = dir.join("frames.mjpg");
    let frames = std::fs::read(&path).map_err(io_err(&path, "reading"))?;
    Ok(EpisodeData {
        meta: em,
        steps,
        frames,
    })
}

/// Check every value of episode `n` against the dataset's metadata.
fn check_episode(ds: &Dataset, n: u32) -> Result<EpisodeData, DatasetError> {
    let meta = ds.meta();
    let dir = ds.episode_dir(n);
    let ep = read_episode(meta, &dir)?;
    let em = &ep.meta;
    if em.index != n {
        return Err(invalid(
            &dir,
            0,
            format!("episode.json index {} in directory {n:06}", em.index),
        ));
    }
    if em.task == 0 || em.task as usize > meta.tasks.len() {
        return Err(invalid(
            &dir,
            0,
            format!(
                "episode.json task {}: expected 1..={}",
                em.task,
                meta.tasks.len()
            ),
        ));
    }
    if meta.tasks[em.task as usize - 1] != em.task_name {
        return Err(invalid(
            &dir,
            0,
            format!(
                "episode.json task_name {:?}: task {} is {:?}",
                em.task_name,
                em.task,
                meta.tasks[em.task as usize - 1]
            ),
        ));
    }
    for (k, o) in em.objects.iter().enumerate() {
        if !super::OBJECT_KINDS.contains(&o.kind.as_str()) {
            return Err(invalid(
                &dir,
                0,
                format!(
                    "episode.json objects[{k}].kind {:?}: expected one of {}",
                    o.kind,
                    super::OBJECT_KINDS.join(", ")
                ),
            ));
        }
        if !o.at_mm.iter().chain([&o.yaw_deg]).all(|v| v.abs() < 1e4) {
            return Err(invalid(
                &dir,
                0,
                format!(
                    "episode.json objects[{k}] at_mm {:?}, yaw_deg {}: expected mm and degrees \
                     on a table (each below 10,000 in size)",
                    o.at_mm, o.yaw_deg
                ),
            ));
        }
    }
    if em.steps as usize != ep.steps.len() || ep.steps.is_empty() {
        return Err(invalid(
            &dir,
            0,
            format!(
                "episode.json says {} steps, steps.csv has {}",
                em.steps,
                ep.steps.len()
            ),
        ));
    }
    let (w, h) = (meta.image.width, meta.image.height);
    let mut offset = 0u64;
    let mut last_t = f64::NEG_INFINITY;
    let mut rgb = vec![0u8; (3 * w * h) as usize];
    for (i, s) in ep.steps.iter().enumerate() {
        let bad = |what: String| invalid(&dir, i, what);
        if s.step as usize != i {
            return Err(bad(format!("numbered {}", s.step)));
        }
        if !(s.t_s.is_finite() && s.t_s > last_t) {
            return Err(bad(format!(
                "time {} s does not increase (previous {last_t} s)",
                s.t_s
            )));
        }
        last_t = s.t_s;
        if s.task != em.task {
            return Err(bad(format!(
                "task {}, the episode's is {}",
                s.task, em.task
            )));
        }
        if (i == 0) != (s.flags & flags::START != 0) {
            return Err(bad("the start flag is set on the first step only".into()));
        }
        for (j, (p, y)) in s.pulses.iter().zip(&s.y).enumerate() {
            let jm = &meta.joints[j];
            if !(jm.min_us..=jm.max_us).contains(p) {
                return Err(bad(format!(
                    "{} pulse {p} µs outside the board's limits {}..={}",
                    jm.name, jm.min_us, jm.max_us
                )));
            }
            let want = meta.y_of(j, f32::from(*p));
            if (want - y).abs() > 1e-4 {
                return Err(bad(format!(
                    "{} y {y} does not map to pulse {p} (expected {want})",
                    jm.name
                )));
            }
        }
        if s.frame_offset != offset {
            return Err(bad(format!(
                "frame at offset {}, expected {offset}",
                s.frame_offset
            )));
        }
        offset += s.frame_len;
        let jpeg = ep.jpeg(i).ok_or_else(|| {
            bad(format!(
                "frame {}+{} past the end of frames.mjpg ({} bytes)",
                s.frame_offset,
                s.frame_len,
                ep.frames.len()
            ))
        })?;
        crate::frame::convert::decode_jpeg_into(jpeg, w, h, &mut rgb)
            .map_err(|e| bad(format!("frame does not decode as a {w}x{h} JPEG: {e}")))?;
    }
    if offset != ep.frames.len() as u64 {
        return Err(invalid(
            &dir,
            ep.steps.len(),
            format!(
                "frames.mjpg has {} bytes, the steps use {offset}",
                ep.frames.len()
            ),
        ));
    }
    Ok(ep)
}

/// Per task: episodes, steps and simulated/recorded minutes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TaskInfo {
    /// Episodes of the task.
    pub episodes: usize,
    /// Of which marked a success.
    pub successes: usize,
    /// Steps (frames).
    pub steps: usize,
    /// Seconds of recording.
    pub seconds: f64,
}

/// `dataset info`: what a dataset holds.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetInfo {
    /// The metadata.
    pub meta: Meta,
    /// Per task, in one-hot order.
    pub tasks: Vec<TaskInfo>,
    /// Bytes of the finished episodes.
    pub bytes: u64,
    /// Numbers missing between the first and the last episode (discarded or lost).
    pub gaps: Vec<u32>,
    /// Hidden leftovers of unfinished recordings.
    pub unfinished: Vec<PathBuf>,
    /// Episodes that could not be read, with why.
    pub unreadable: Vec<String>,
}

/// Check every episode of the dataset at `dir`; the first problem is the error (naming
/// the episode and the step). Returns the number of episodes checked.
pub fn check(dir: &Path) -> Result<usize, DatasetError> {
    let ds = Dataset::open(dir)?;
    let eps = ds.episodes()?;
    for n in &eps {
        check_episode(&ds, *n)?;
    }
    Ok(eps.len())
}

/// What the dataset at `dir` holds (episodes that do not read are listed, not fatal).
pub fn info(dir: &Path) -> Result<DatasetInfo, DatasetError> {
    let ds = Dataset::open(dir)?;
    let meta = ds.meta().clone();
    let mut tasks = vec![TaskInfo::default(); meta.tasks.len()];
    let (mut bytes, mut unreadable) = (0, Vec::new());
    let eps = ds.episodes()?;
    for n in &eps {
        let d = ds.episode_dir(*n);
        match read_episode(&meta, &d) {
            Ok(ep) if (1..=tasks.len()).contains(&(ep.meta.task as usize)) => {
                let t = &mut tasks[ep.meta.task as usize - 1];
                t.episodes += 1;
                t.successes += usize::from(ep.meta.outcome == Outcome::Success);
                t.steps += ep.steps.len();
                t.seconds += ep.meta.duration_s;
                for f in ["episode.json", "steps.csv", "frames.mjpg"] {
                    bytes += std::fs::metadata(d.join(f)).map_or(0, |m| m.len());
                }
            }
            Ok(ep) => unreadable.push(format!("{n:06}: task {}", ep.meta.task)),
            Err(e) => unreadable.push(format!("{n:06}: {e}")),
        }
    }
    let gaps = match (eps.first(), eps.last()) {
        (Some(a), Some(b)) => (*a..*b).filter(|k| eps.binary_search(k).is_err()).collect(),
        _ => Vec::new(),
    };
    let edir = dir.join("episodes");
    let unfinished = std::fs::read_dir(&edir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with(".recording-"))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    Ok(DatasetInfo {
        meta,
        tasks,
        bytes,
        gaps,
        unfinished,
        unreadable,
    })
}
