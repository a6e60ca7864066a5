//! `armpilot camera snapshot OUT.png`: what the camera sees and what the network sees.
//!
//! For aiming the camera: grabs a few frames from the configured camera (the last one
//! counts — auto exposure settles meanwhile), and writes one PNG with the raw frame on the
//! left (the crop outlined in yellow) and the network input on the right (de-normalised,
//! scaled to the raw frame's height with nearest-neighbour so its pixels stay visible).
//! The image spec (size, crop, channel order, normalisation) is read from the bundle's
//! `manifest.toml`; the board's `camera.crop` overrides the crop, as in the control loop.

use anyhow::{Context, anyhow, bail};
use armpilot::board::BoardConfig;
use armpilot::camera::{self, FrameBuf};
use armpilot::clock::{Clock, MonotonicClock};
use armpilot::frame::convert::to_rgb_image;
use armpilot::model::image::Preprocessor;
use armpilot::model::manifest::{ChannelOrder, ImageSpec};
use image::{Rgb, RgbImage};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// `armpilot camera …`.
#[derive(clap::Parser, Debug)]
pub struct CameraArgs {
    #[command(subcommand)]
    pub command: CameraCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum CameraCommand {
    /// Save a frame and the network's view of it side by side (for aiming the camera).
    Snapshot(SnapshotArgs),
}

#[derive(clap::Args, Debug)]
pub struct SnapshotArgs {
    /// The PNG to write.
    pub out: PathBuf,
    /// Board config (its [camera] section picks the camera).
    #[arg(long, default_value = "/etc/armpilot/al5d.toml")]
    pub config: PathBuf,
    /// Model bundle whose image spec (size, crop, normalisation) is shown (default: the
    /// bundled model).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Frames to grab; the last one is saved.
    #[arg(long, default_value_t = 10)]
    pub frames: u32,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f32,
}

pub fn run(args: CameraArgs) -> anyhow::Result<()> {
    match args.command {
        CameraCommand::Snapshot(a) => snapshot(a),
    }
}

fn snapshot(a: SnapshotArgs) -> anyhow::Result<()> {
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0 && a.timeout_s <= 3600.0) {
        bail!(
            "--timeout-s {}: expected a time in (0, 3600] seconds",
            a.timeout_s
        );
    }
    let board = BoardConfig::load(&a.config)?;
    let bundle = a
        .bundle
        .clone()
        .unwrap_or_else(crate::cli::model::default_bundle_dir);
    let manifest = armpilot::model::read_manifest(&bundle)?;

    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let mut cam = camera::open(&board.camera, clock.clone())?;
    cam.start()?;
    let mut frame = FrameBuf::with_capacity(cam.max_frame_bytes());
    let want = a.frames.max(1);
    let deadline = clock.now() + Duration::from_secs_f32(a.timeout_s);
    let (mut got, mut last_err) = (0, None);
    while got < want {
        if clock.now() > deadline {
            cam.stop();
            let why = last_err
                .map(|e| format!(" (last error: {e})"))
                .unwrap_or_default();
            bail!(
                "camera {}: {got} of {want} frames in {} s{why}",
                cam.name(),
                a.timeout_s
            );
        }
        match cam.latest(&mut frame) {
            Ok(Some(_)) => got += 1,
            Ok(None) => {}
            Err(e) => {
                log::warn!("{e}");
                last_err = Some(e.to_string());
            }
        }
        clock.sleep(Duration::from_millis(5));
    }
    let stats = cam.stats();
    cam.stop();
    let meta = frame.meta.ok_or_else(|| anyhow!("no frame"))?;

    let mut pre = Preprocessor::new(&manifest.image, board.camera.crop, meta.width, meta.height)?;
    let mut input = vec![0.0; pre.output_len()];
    pre.run(&frame, &mut input)?;
    let raw = to_rgb_image(&frame)?;
    let out = compose(&raw, &input, &manifest.image, pre.crop());
    out.save(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "{}: {} {}x{} {:?} frame (age {:?}), crop {:?} → {}x{} network input; {} frames, {} dropped",
        a.out.display(),
        cam.name(),
        meta.width,
        meta.height,
        meta.format,
        meta.age,
        pre.crop(),
        manifest.image.width,
        manifest.image.height,
        stats.frames,
        stats.dropped,
    );
    Ok(())
}

/// Gap between the two halves, in pixels.
const GAP: u32 = 8;

/// Raw frame (crop outlined) | gap | network input de-normalised, at the raw height.
pub fn compose(raw: &RgbImage, input: &[f32], spec: &ImageSpec, crop: [f32; 4]) -> RgbImage {
    let (rw, rh) = raw.dimensions();
    let (nw, nh) = (spec.width as u32, spec.height as u32);
    let vw = (nw as u64 * rh as u64 / nh as u64).max(1) as u32;
    let mut out = RgbImage::from_pixel(rw + GAP + vw, rh, Rgb([40, 40, 40]));
    image::imageops::replace(&mut out, raw, 0, 0);
    outline(&mut out, crop, rw, rh);
    let order = match spec.channel_order {
        ChannelOrder::Rgb => [0, 1, 2],
        ChannelOrder::Bgr => [2, 1, 0],
    };
    let plane = (nw * nh) as usize;
    for y in 0..rh {
        let ny = (y as u64 * nh as u64 / rh as u64) as usize;
        for x in 0..vw {
            let nx = (x as u64 * nw as u64 / vw as u64) as usize;
            let mut px = [0u8; 3];
            for c in 0..3 {
                let v = input[c * plane + ny * nw as usize + nx] * spec.std[c] + spec.mean[c];
                px[order[c]] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
            }
            out.put_pixel(rw + GAP + x, y, Rgb(px));
        }
    }
    out
}

/// Draw the crop's outline (2 px, yellow) on the raw half, unless it is the whole frame.
fn outline(img: &mut RgbImage, crop: [f32; 4], w: u32, h: u32) {
    if crop == [0.0, 0.0, 1.0, 1.0] {
        return;
    }
    let px = |f: f32, n: u32| ((f * n as f32).round() as u32).min(n - 1);
    let (x0, y0, x1, y1) = (
        px(crop[0], w),
        px(crop[1], h),
        px(crop[2], w),
        px(crop[3], h),
    );
    let yellow = Rgb([255, 220, 0]);
    for t in 0..2 {
        for x in x0..=x1 {
            img.put_pixel(x, (y0 + t).min(h - 1), yellow);
            img.put_pixel(x, y1.saturating_sub(t), yellow);
        }
        for y in y0..=y1 {
            img.put_pixel((x0 + t).min(w - 1), y, yellow);
            img.put_pixel(x1.saturating_sub(t), y, yellow);
        }
    }
}
