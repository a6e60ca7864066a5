//! A folder of recorded frames played back as a camera (`camera.backend = "replay"`).
//!
//! # Operator's manual
//! - `camera.replay_dir`: a folder of `.png` / `.jpg` / `.jpeg` files, played in file-name
//!   order (name them `000123.png`), looping forever. Other files are ignored.
//! - All frames must have one size, and it must be `camera.width`×`camera.height`.
//! - Frames are decoded once at `start` and served as RGB24 at `camera.fps` on the control
//!   loop's clock (a stepped clock in tests and the simulator replays faster than real
//!   time). Frames nobody read before the next one was due count as dropped, as with a
//!   real camera.

use super::{Camera, CameraConfig, CameraError, CameraStats, FrameBuf, FrameMeta, PixelFormat};
use crate::clock::Clock;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Plays a folder of images as a camera.
pub struct ReplayCamera {
    dir: PathBuf,
    name: String,
    fps: u32,
    expect: Option<(u32, u32)>,
    clock: Arc<dyn Clock>,
    frames: Vec<Vec<u8>>,
    size: Option<(u32, u32)>,
    started: Option<Duration>,
    last: Option<u64>,
    stats: CameraStats,
}

fn err(path: &Path, what: impl Into<String>) -> CameraError {
    CameraError::Replay {
        path: path.display().to_string(),
        what: what.into(),
    }
}

impl ReplayCamera {
    /// Frames from `dir` at `fps` on `clock` (nothing is read before [`Camera::start`]).
    pub fn new(dir: impl Into<PathBuf>, fps: u32, clock: Arc<dyn Clock>) -> ReplayCamera {
        let dir = dir.into();
        ReplayCamera {
            name: dir.display().to_string(),
            dir,
            fps: fps.max(1),
            expect: None,
            clock,
            frames: Vec::new(),
            size: None,
            started: None,
            last: None,
            stats: CameraStats::default(),
        }
    }

    /// Require every frame to be `width`×`height`.
    pub fn expect_size(mut self, width: u32, height: u32) -> ReplayCamera {
        self.expect = Some((width, height));
        self
    }

    /// From `[camera]` with `backend = "replay"`: `replay_dir`, `fps`, `width`×`height`.
    pub fn from_config(
        cfg: &CameraConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<ReplayCamera, CameraError> {
        let dir = cfg
            .replay_dir
            .as_deref()
            .ok_or_else(|| CameraError::Replay {
                path: "camera.replay_dir".into(),
                what: "not set (a folder of PNG/JPEG frames is needed for backend = \"replay\")"
                    .into(),
            })?;
        Ok(ReplayCamera::new(dir, cfg.fps, clock).expect_size(cfg.width, cfg.height))
    }

    /// Frames loaded (after `start`).
    pub fn len(&self) -> usize {
        self.frames.len()
    }
    /// True if no frames are loaded (always before `start`).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
    /// Frame size (after `start`).
    pub fn size(&self) -> Option<(u32, u32)> {
        self.size
    }

    fn load(&mut self) -> Result<(), CameraError> {
        let rd = std::fs::read_dir(&self.dir)
            .map_err(|e| err(&self.dir, format!("cannot read the folder: {e}")))?;
        let mut files = Vec::new();
        for entry in rd {
            let path = entry
                .map_err(|e| err(&self.dir, format!("cannot list the folder: {e}")))?
                .path();
            let ext = path
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) && path.is_file() {
                files.push(path);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(err(&self.dir, "no .png/.jpg/.jpeg frames in the folder"));
        }
        let mut frames = Vec::with_capacity(files.len());
        let mut size: Option<(u32, u32, &Path)> = None;
        for path in &files {
            let img = image::open(path)
                .map_err(|e| err(path, format!("cannot decode the frame: {e}")))?
                .to_rgb8();
            let (w, h) = img.dimensions();
            match size {
                None => {
                    if let Some((ew, eh)) = self.expect
                        && (ew, eh) != (w, h)
                    {
                        return Err(err(
                            path,
                            format!("frame is {w}x{h}, but camera.width/height are {ew}x{eh}"),
                        ));
                    }
                    size = Some((w, h, path));
                }
                Some((fw, fh, first)) if (fw, fh) != (w, h) => {
                    let first = first.file_name().unwrap_or_default().to_string_lossy();
                    return Err(err(
                        path,
                        format!("frame is {w}x{h}, but the first frame ({first}) is {fw}x{fh}"),
                    ));
                }
                Some(_) => {}
            }
            frames.push(img.into_raw());
        }
        self.size = size.map(|(w, h, _)| (w, h));
        self.frames = frames;
        Ok(())
    }
}

impl Camera for ReplayCamera {
    fn name(&self) -> &str {
        &self.name
    }

    fn start(&mut self) -> Result<(), CameraError> {
        if self.frames.is_empty() {
            self.load()?;
        }
        self.started = Some(self.clock.now());
        self.last = None;
        log::info!(
            "camera replay {}: {} frames at {} fps, looping",
            self.name,
            self.frames.len(),
            self.fps
        );
        Ok(())
    }

    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError> {
        let (Some(t0), Some((width, height))) = (self.started, self.size) else {
            return Err(err(&self.dir, "not started"));
        };
        let now = self.clock.now();
        let index = (now.saturating_sub(t0).as_nanos() * self.fps as u128 / 1_000_000_000) as u64;
        if self.last == Some(index) {
            return Ok(None);
        }
        let due =
            t0 + Duration::from_nanos((index as u128 * 1_000_000_000 / self.fps as u128) as u64);
        let meta = FrameMeta {
            sequence: index as u32,
            age: now.saturating_sub(due),
            width,
            height,
            format: PixelFormat::Rgb24,
        };
        let frame = &self.frames[(index % self.frames.len() as u64) as usize];
        if let Err(e) = out.fill(frame, meta) {
            self.stats.errors += 1;
            return Err(e.into());
        }
        if let Some(last) = self.last {
            self.stats.dropped += index.saturating_sub(last + 1);
        }
        self.last = Some(index);
        self.stats.frames += 1;
        Ok(Some(meta))
    }

    fn max_frame_bytes(&self) -> usize {
        self.size
            .or(self.expect)
            .map_or(0, |(w, h)| w as usize * h as usize * 3)
    }

    fn stats(&self) -> CameraStats {
        self.stats
    }

    fn stop(&mut self) {
        self.started = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SteppedClock;

    fn write_png(dir: &Path, name: &str, w: u32, h: u32, v: u8) {
        image::RgbImage::from_pixel(w, h, image::Rgb([v, v / 2, 255 - v]))
            .save(dir.join(name))
            .unwrap();
    }

    #[test]
    fn serves_frames_in_name_order_at_fps_and_loops() {
        let dir = tempfile::tempdir().unwrap();
        write_png(dir.path(), "b.png", 8, 4, 20);
        write_png(dir.path(), "a.png", 8, 4, 10);
        write_png(dir.path(), "c.png", 8, 4, 30);
        std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
        let clock = SteppedClock::new();
        let mut cam = ReplayCamera::new(dir.path(), 10, Arc::new(clock.clone())).expect_size(8, 4);
        cam.start().unwrap();
        assert_eq!(cam.len(), 3);
        assert_eq!(cam.max_frame_bytes(), 8 * 4 * 3);
        let mut buf = FrameBuf::with_capacity(cam.max_frame_bytes());
        let m = cam.latest(&mut buf).unwrap().unwrap();
        assert_eq!(
            (m.sequence, m.format, m.width, m.height),
            (0, PixelFormat::Rgb24, 8, 4)
        );
        assert_eq!(buf.bytes()[0], 10);
        assert_eq!(
            cam.latest(&mut buf).unwrap(),
            None,
            "the same frame is not returned twice"
        );
        clock.advance(Duration::from_millis(130));
        let m = cam.latest(&mut buf).unwrap().unwrap();
        assert_eq!((m.sequence, buf.bytes()[0]), (1, 20));
        assert_eq!(m.age, Duration::from_millis(30));
        clock.advance(Duration::from_millis(200)); // frame 3 due; frame 2 was never read
        let m = cam.latest(&mut buf).unwrap().unwrap();
        assert_eq!(
            (m.sequence, buf.bytes()[0]),
            (3, 10),
            "wraps to the first frame"
        );
        assert_eq!(
            cam.stats(),
            CameraStats {
                frames: 3,
                dropped: 1,
                reopens: 0,
                errors: 0
            }
        );
    }

    #[test]
    fn errors_name_the_folder_or_file() {
        let clock: Arc<dyn Clock> = Arc::new(SteppedClock::new());
        let dir = tempfile::tempdir().unwrap();
        let e = ReplayCamera::new(dir.path(), 10, clock.clone())
            .start()
            .unwrap_err();
        assert!(
            e.to_string().contains(&dir.path().display().to_string())
                && e.to_string().contains("no .png"),
            "{e}"
        );

        write_png(dir.path(), "0.png", 8, 4, 1);
        write_png(dir.path(), "1.png", 6, 4, 1);
        let e = ReplayCamera::new(dir.path(), 10, clock.clone())
            .start()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1.png") && e.contains("6x4") && e.contains("(0.png) is 8x4"),
            "{e}"
        );

        std::fs::remove_file(dir.path().join("1.png")).unwrap();
        let e = ReplayCamera::new(dir.path(), 10, clock.clone())
            .expect_size(640, 480)
            .start()
            .unwrap_err();
        assert!(
            e.to_string().contains("640x480") && e.to_string().contains("0.png"),
            "{e}"
        );

        std::fs::write(dir.path().join("2.jpg"), b"not a jpeg").unwrap();
        let e = ReplayCamera::new(dir.path(), 10, clock.clone())
            .start()
            .unwrap_err()
            .to_string();
        assert!(e.contains("2.jpg") && e.contains("cannot decode"), "{e}");

        let e = ReplayCamera::new(dir.path().join("missing"), 10, clock.clone())
            .start()
            .unwrap_err();
        assert!(
            e.to_string().contains("missing") && e.to_string().contains("cannot read"),
            "{e}"
        );
        let mut cam = ReplayCamera::new(dir.path(), 10, clock);
        assert!(
            cam.latest(&mut FrameBuf::with_capacity(8)).is_err(),
            "not started"
        );
    }
}
