//! Animated pictures of episodes (`armpilot eval --gif DIR`): what the camera saw, with the
//! task, the time and the outcome drawn on it.
//!
//! One GIF per episode, [`WIDTH`]×[`HEIGHT`] at [`FPS`] frames per simulated second: the
//! webcam's view of the table (drawn without sensor noise, which GIFs compress badly), a
//! caption strip at the top (`T1 pick_place   12.3 s`), and at the end the last
//! view held for [`HOLD`] with the outcome (`SUCCESS at 12.6 s` in green, or `FAILED` in
//! red). The picture is encoded in memory while the episode runs, then written under a
//! hidden temporary name and renamed to `T1-pick_place-seed123-success.gif` (or `-failure`)
//! when the episode ends, so a directory never holds half a picture under a final name. Text is font8x8's public-domain
//! 8×8 glyphs.

use super::EvalError;
use super::episode::Outcome;
use crate::servo::kinematics::ArmPoints;
use crate::sim::render::Renderer;
use crate::sim::scene::{Object, Scene};
use crate::sim::task::Task;
use crate::sim::yuv::Look;
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use std::cell::RefCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;

/// Picture width, pixels.
pub const WIDTH: u32 = 320;
/// Picture height, pixels.
pub const HEIGHT: u32 = 240;
/// Frames per simulated second.
pub const FPS: u32 = 10;
/// How long the last view is held with the outcome.
pub const HOLD: Duration = Duration::from_secs(2);
/// GIF quantiser speed (1 best … 30 fastest).
const SPEED: i32 = 10;
const CAPTION_H: u32 = 12;

/// Writes one episode's GIF, a frame at a time.
pub struct EpisodeGif {
    task: Task,
    seed: u64,
    dir: PathBuf,
    renderer: Renderer,
    bytes: Rc<RefCell<Vec<u8>>>,
    encoder: Option<GifEncoder<Shared>>,
    /// The first write error (frames come through a hook that cannot return one).
    error: Option<image::ImageError>,
    frames: usize,
}

fn gif_err(path: &Path, source: image::ImageError) -> EvalError {
    EvalError::Gif {
        path: path.to_path_buf(),
        source,
    }
}

impl EpisodeGif {
    /// Start the picture of episode (`task`, `seed`) in `dir`; `scene` is the table with
    /// the trial's marks.
    pub fn new(dir: &Path, task: Task, seed: u64, scene: Scene) -> Result<EpisodeGif, EvalError> {
        if !dir.is_dir() {
            let e = std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory");
            return Err(gif_err(
                &dir.join(format!("{}-….gif", stem(task, seed))),
                e.into(),
            ));
        }
        let bytes = Rc::new(RefCell::new(Vec::new()));
        let mut encoder = GifEncoder::new_with_speed(Shared(bytes.clone()), SPEED);
        encoder
            .set_repeat(Repeat::Infinite)
            .map_err(|e| gif_err(dir, e))?;
        let mut renderer = Renderer::new(WIDTH, HEIGHT, scene)?;
        renderer.set_look(Look::CLEAN);
        Ok(EpisodeGif {
            task,
            seed,
            dir: dir.to_path_buf(),
            renderer,
            bytes,
            encoder: Some(encoder),
            error: None,
            frames: 0,
        })
    }

    /// The time between frames.
    pub fn every() -> Duration {
        Duration::from_secs(1) / FPS
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Draw and append the view at simulated time `t`.
    pub fn frame(&mut self, t: Duration, arm: &ArmPoints, objects: &[Object]) {
        self.renderer.set_objects(objects);
        self.renderer.draw(arm);
        // The seed is in the file name and on the last frame; 40 glyphs fit the width.
        let caption = format!(
            "T{} {}  {:5.1} s",
            self.task.number(),
            self.task.name(),
            t.as_secs_f32()
        );
        let mut img = self.image();
        caption_strip(&mut img, 0, &caption, [255, 255, 255]);
        self.push(img, Self::every());
    }

    fn image(&self) -> RgbaImage {
        let px = self.renderer.pixmap();
        RgbaImage::from_raw(px.width(), px.height(), px.data().to_vec())
            .expect("a pixmap holds width × height RGBA pixels")
    }

    fn push(&mut self, img: RgbaImage, delay: Duration) {
        if self.error.is_some() {
            return;
        }
        let Some(enc) = self.encoder.as_mut() else {
            return;
        };
        let delay = Delay::from_saturating_duration(delay);
        match enc.encode_frame(Frame::from_parts(img, 0, 0, delay)) {
            Ok(()) => self.frames += 1,
            Err(e) => self.error = Some(e),
        }
    }

    /// Hold the last view with the outcome, close the file and give it its final name.
    pub fn finish(mut self, o: &Outcome) -> Result<PathBuf, EvalError> {
        let (text, colour) = match o.time_to_success {
            Some(t) if o.success => (format!("SUCCESS at {t:.1} s"), [90, 230, 90]),
            _ => (format!("FAILED ({:.1} s)", o.seconds), [255, 90, 80]),
        };
        let mut img = self.image();
        let caption = format!(
            "T{} {}  seed {}",
            self.task.number(),
            self.task.name(),
            self.seed
        );
        caption_strip(&mut img, 0, &caption, [255, 255, 255]);
        caption_strip(&mut img, HEIGHT - CAPTION_H * 2, &text, colour);
        self.push(img, HOLD);
        let verdict = if o.success { "success" } else { "failure" };
        let path = self
            .dir
            .join(format!("{}-{verdict}.gif", stem(self.task, self.seed)));
        if let Some(e) = self.error.take() {
            return Err(gif_err(&path, e));
        }
        // Dropping the encoder writes the GIF trailer into the buffer.
        drop(self.encoder.take());
        let bytes = std::mem::take(&mut *self.bytes.borrow_mut());
        let tmp = self
            .dir
            .join(format!(".{}.gif.tmp", stem(self.task, self.seed)));
        let written = std::fs::write(&tmp, &bytes).and_then(|()| std::fs::rename(&tmp, &path));
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(gif_err(&path, e.into()));
        }
        Ok(path)
    }
}

/// The encoder's output: a buffer the writer keeps a handle on (the encoder does not
/// give its writer back).
struct Shared(Rc<RefCell<Vec<u8>>>);

impl Write for Shared {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn stem(task: Task, seed: u64) -> String {
    format!("T{}-{}-seed{seed}", task.number(), task.name())
}

/// A dark translucent strip at row `y` with `text` in `colour` (8×8 glyphs; 2× high when
/// the strip is at the bottom, for the outcome).
fn caption_strip(img: &mut RgbaImage, y: u32, text: &str, colour: [u8; 3]) {
    let scale = if y == 0 { 1 } else { 2 };
    let h = CAPTION_H * scale;
    for yy in y..(y + h).min(img.height()) {
        for x in 0..img.width() {
            let p = img.get_pixel_mut(x, yy);
            for c in 0..3 {
                p.0[c] = (p.0[c] as u16 * 2 / 5) as u8;
            }
        }
    }
    let mut x = 4;
    for ch in text.chars() {
        let glyph = font8x8::legacy::BASIC_LEGACY
            .get(ch as usize)
            .copied()
            .unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8u32 {
                if bits >> col & 1 == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (
                            x + col * scale + dx,
                            y + 2 * scale + row as u32 * scale + dy,
                        );
                        if px < img.width() && py < img.height() {
                            img.put_pixel(
                                px,
                                py,
                                image::Rgba([colour[0], colour[1], colour[2], 255]),
                            );
                        }
                    }
                }
            }
        }
        x += 8 * scale;
    }
}
