//! Writing one episode: a hidden directory filled step by step, fsynced and renamed into
//! place when it ends.

use super::meta::{EpisodeMeta, Outcome};
use super::{Dataset, DatasetError, JPEG_QUALITY, flags, io_err};
use image::ExtendedColorType;
use image::codecs::jpeg::JpegEncoder;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// One step as the recorder sees it.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Monotonic time since the episode started.
    pub t: Duration,
    /// The commanded pulses after the safety stage, µs, in the dataset's joint order.
    pub pulses: &'a [u16],
    /// The network's view: RGB, row-major, `3·width·height` bytes of the dataset's size.
    pub rgb: &'a [u8],
    /// Extra [`flags`] (the writer sets [`flags::START`] on the first step itself).
    pub flags: u8,
}

/// An episode being recorded. Dropped without [`finish`](Self::finish) (an error, a
/// discard), it removes its hidden directory: nothing of it is counted.
pub struct EpisodeWriter {
    tmp: PathBuf,
    dest: PathBuf,
    episodes_dir: PathBuf,
    meta: super::Meta,
    task: u8,
    index: u32,
    source: String,
    seed: Option<u64>,
    objects: Vec<super::ObjectPlace>,
    started: SystemTime,
    csv: BufWriter<File>,
    frames: BufWriter<File>,
    offset: u64,
    steps: u32,
    last_t: Option<Duration>,
    jpeg: Vec<u8>,
    line: String,
    bytes: u64,
    done: bool,
}

impl EpisodeWriter {
    pub(super) fn begin(
        ds: &Dataset,
        index: u32,
        task: u8,
        source: &str,
        seed: Option<u64>,
    ) -> Result<EpisodeWriter, DatasetError> {
        let meta = ds.meta().clone();
        let episodes_dir = ds.dir().join("episodes");
        let dest = ds.episode_dir(index);
        if task == 0 || task as usize > meta.tasks.len() {
            return Err(DatasetError::Step {
                path: dest,
                step: 0,
                what: format!("task {task}: expected 1..={}", meta.tasks.len()),
            });
        }
        if dest.exists() {
            return Err(DatasetError::Step {
                path: dest,
                step: 0,
                what: "an episode of this number exists already".into(),
            });
        }
        let tmp = episodes_dir.join(format!(".recording-{index:06}"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp, "removing a leftover"))?;
        }
        std::fs::create_dir(&tmp).map_err(io_err(&tmp, "creating"))?;
        let create = |name: &str| {
            let p = tmp.join(name);
            File::create(&p)
                .map(BufWriter::new)
                .map_err(io_err(&p, "creating"))
        };
        let mut csv = create("steps.csv")?;
        let frames = create("frames.mjpg")?;
        let mut header = String::from("step,t_s,task,flags,frame_offset,frame_len");
        for j in &meta.joints {
            let _ = write!(header, ",pulse_{}", j.name);
        }
        for j in &meta.joints {
            let _ = write!(header, ",y_{}", j.name);
        }
        header.push('\n');
        csv.write_all(header.as_bytes())
            .map_err(io_err(&tmp.join("steps.csv"), "writing"))?;
        Ok(EpisodeWriter {
            tmp,
            dest,
            episodes_dir,
            meta,
            task,
            index,
            source: source.to_string(),
            seed,
            objects: Vec::new(),
            started: SystemTime::now(),
            csv,
            frames,
            offset: 0,
            steps: 0,
            last_t: None,
            jpeg: Vec::with_capacity(16 * 1024),
            line: String::with_capacity(256),
            bytes: header.len() as u64,
            done: false,
        })
    }

    /// Say where the objects stood at the start (`episode.json`'s `objects`; the
    /// simulator's recordings). Called before [`finish`](Self::finish), at any step.
    pub fn set_objects(&mut self, objects: Vec<super::ObjectPlace>) {
        self.objects = objects;
    }

    /// Steps written so far.
    pub fn steps(&self) -> u32 {
        self.steps
    }
    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
    /// The episode's number.
    pub fn index(&self) -> u32 {
        self.index
    }

    /// Append a step: its JPEG to `frames.mjpg`, its row to `steps.csv`.
    pub fn push(&mut self, step: &Step) -> Result<(), DatasetError> {
        let n = self.steps as usize;
        let bad = |what: String| DatasetError::Step {
            path: self.tmp.clone(),
            step: n,
            what,
        };
        let (w, h) = (self.meta.image.width, self.meta.image.height);
        if step.rgb.len() != (3 * w * h) as usize {
            return Err(bad(format!(
                "image of {} bytes: expected {w}x{h} RGB ({} bytes)",
                step.rgb.len(),
                3 * w * h
            )));
        }
        if step.pulses.len() != self.meta.joints.len() {
            return Err(bad(format!(
                "{} pulses: the dataset has {} joints",
                step.pulses.len(),
                self.meta.joints.len()
            )));
        }
        if self.last_t.is_some_and(|t| step.t <= t) {
            return Err(bad(format!(
                "time {:?} does not follow the previous step's",
                step.t
            )));
        }
        self.jpeg.clear();
        JpegEncoder::new_with_quality(&mut self.jpeg, JPEG_QUALITY)
            .encode(step.rgb, w, h, ExtendedColorType::Rgb8)
            .map_err(|source| DatasetError::Encode {
                path: self.tmp.clone(),
                step: n,
                source,
            })?;
        let flags = step.flags | if n == 0 { flags::START } else { 0 };
        let line = &mut self.line;
        line.clear();
        let _ = write!(
            line,
            "{n},{:.6},{},{flags},{},{}",
            step.t.as_secs_f64(),
            self.task,
            self.offset,
            self.jpeg.len()
        );
        for p in step.pulses {
            let _ = write!(line, ",{p}");
        }
        for (j, p) in step.pulses.iter().enumerate() {
            let _ = write!(line, ",{:.6}", self.meta.y_of(j, f32::from(*p)));
        }
        line.push('\n');
        self.frames
            .write_all(&self.jpeg)
            .map_err(io_err(&self.tmp.join("frames.mjpg"), "writing"))?;
        self.csv
            .write_all(line.as_bytes())
            .map_err(io_err(&self.tmp.join("steps.csv"), "writing"))?;
        self.offset += self.jpeg.len() as u64;
        self.bytes += (self.jpeg.len() + line.len()) as u64;
        self.steps += 1;
        self.last_t = Some(step.t);
        Ok(())
    }

    /// Add a file of the recorder's own beside the standard ones (the flight recorder's
    /// inputs and policy states); written and fsynced now, renamed with the episode.
    pub fn add_file(&mut self, name: &str, bytes: &[u8]) -> Result<(), DatasetError> {
        if name.contains('/') || name.starts_with('.') || name.is_empty() {
            return Err(DatasetError::Step {
                path: self.tmp.join(name),
                step: self.steps as usize,
                what: "an extra file needs a plain name".into(),
            });
        }
        write_atomic(&self.tmp.join(name), bytes)?;
        self.bytes += bytes.len() as u64;
        Ok(())
    }

    /// End the episode with the operator's (or the judge's) `outcome`: fsync its files,
    /// write `episode.json` and rename the episode into place. An episode without steps
    /// is refused. (A mark made during the episode is also in that step's `flags`.)
    pub fn finish(mut self, outcome: Outcome) -> Result<EpisodeMeta, DatasetError> {
        if self.steps == 0 {
            return Err(DatasetError::Step {
                path: self.tmp.clone(),
                step: 0,
                what: "an episode without steps is not kept".into(),
            });
        }
        let flush = |w: &mut BufWriter<File>, p: PathBuf| -> Result<(), DatasetError> {
            w.flush().map_err(io_err(&p, "writing"))?;
            w.get_ref().sync_all().map_err(io_err(&p, "fsync"))
        };
        flush(&mut self.csv, self.tmp.join("steps.csv"))?;
        flush(&mut self.frames, self.tmp.join("frames.mjpg"))?;
        let meta = EpisodeMeta {
            index: self.index,
            task: self.task,
            task_name: self.meta.tasks[self.task as usize - 1].clone(),
            steps: self.steps,
            duration_s: self.last_t.unwrap_or_default().as_secs_f64(),
            outcome,
            source: self.source.clone(),
            seed: self.seed,
            started_unix_s: self
                .started
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            objects: std::mem::take(&mut self.objects),
        };
        let text = serde_json::to_string_pretty(&meta).expect("episode metadata serialises");
        write_atomic(&self.tmp.join("episode.json"), text.as_bytes())?;
        fsync_dir(&self.tmp)?;
        std::fs::rename(&self.tmp, &self.dest)
            .map_err(io_err(&self.dest, "renaming into place"))?;
        self.done = true;
        fsync_dir(&self.episodes_dir)?;
        Ok(meta)
    }
}

impl Drop for EpisodeWriter {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Write `bytes` to `path` through a temporary file, fsync, rename.
pub(super) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(io_err(&tmp, "creating"))?;
    f.write_all(bytes).map_err(io_err(&tmp, "writing"))?;
    f.sync_all().map_err(io_err(&tmp, "fsync"))?;
    std::fs::rename(&tmp, path).map_err(io_err(path, "renaming into place"))
}

/// fsync a directory (its entries: a rename into it survives a power cut).
pub(super) fn fsync_dir(dir: &Path) -> Result<(), DatasetError> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io_err(dir, "fsync directory"))
}
