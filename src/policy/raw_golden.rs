//! The raw-image golden case (bundle format 2): the exporter's 8-bit frame
//! (`golden.raw_image`, a PNG) through the runtime's own preprocessing and feature
//! assembly, compared with what the exporter computed with onnxruntime.
//!
//! The other golden cases feed ready-made tensors, so they cannot see a manifest whose
//! `channel_order`, `mean`/`std`, `crop` or `controller.features` order differs from what
//! the network was trained and exported with. This one starts from pixels: the frame is
//! cropped and area-averaged by [`Preprocessor`] with the manifest's own crop, encoded,
//! and the first controller step of `golden.raw_task` is assembled by the policy exactly
//! as on the robot; `raw.0.mean`, `raw.0.<mu|sigma|alpha>` must match within the
//! golden tolerance. A controller with a `pose` block gets the case's own non-zero pose,
//! `raw.0.pose` (required for such a bundle): the `prev_joint` block is zero in a first
//! step, so without it a `pose`/`prev_joint` swap in `controller.features` would pass.

use super::{Policy, PolicyError};
use crate::frame::{FrameBuf, FrameMeta, PixelFormat};
use crate::model::BundleError;
use crate::model::golden::{Golden, max_abs};
use crate::model::image::Preprocessor;
use std::time::Duration;

/// One row of the raw case's report: what, max abs error.
pub type RawRow = (&'static str, f32);

fn golden_err(file: &str, tensor: &str, what: String) -> PolicyError {
    PolicyError::Model(BundleError::Golden {
        file: file.to_string(),
        tensor: tensor.to_string(),
        what,
    })
}

/// Run the raw case of `policy`'s bundle. `Ok(None)` for a format-1 bundle (it has
/// none); the rows otherwise (the caller compares them with the tolerance).
pub fn replay_raw(policy: &mut Policy) -> Result<Option<Vec<RawRow>>, PolicyError> {
    let m = policy.bundle().manifest().clone();
    let Some(spec) = &m.golden else {
        return Ok(None);
    };
    let (Some(png), Some(task)) = (&spec.raw_image, spec.raw_task) else {
        return Ok(None);
    };
    let dir = policy.bundle().dir().to_path_buf();
    let path = dir.join(png);
    let file = path.display().to_string();
    let img = image::open(&path)
        .map_err(|e| golden_err(&file, "raw", format!("not a readable PNG: {e}")))?
        .into_rgb8();
    let (w, h) = img.dimensions();
    let mut frame = FrameBuf::with_capacity(img.as_raw().len());
    frame
        .fill(
            img.as_raw(),
            FrameMeta {
                sequence: 0,
                age: Duration::ZERO,
                width: w,
                height: h,
                format: PixelFormat::Rgb24,
            },
        )
        .map_err(|e| golden_err(&file, "raw", e.to_string()))?;
    let mut pre = Preprocessor::new(&m.image, None, w, h)
        .map_err(|e| golden_err(&file, "raw", e.to_string()))?;
    let mut input = vec![0.0; pre.output_len()];
    pre.run(&frame, &mut input)
        .map_err(|e| golden_err(&file, "raw", e.to_string()))?;
    let g = Golden::read(&dir, spec)?;
    let pose = if policy.wants_pose() {
        let p = g.get("raw.0.pose")?;
        if p.len() != policy.joints() {
            return Err(golden_err(
                &dir.join(&spec.file).display().to_string(),
                "raw.0.pose",
                format!(
                    "holds {} values, the bundle has {} joints",
                    p.len(),
                    policy.joints()
                ),
            ));
        }
        Some(p.to_vec())
    } else {
        None
    };
    let (latent, params) = policy.first_step(task, &input, pose.as_deref())?;
    let c = &m.controller;
    let mut rows = Vec::new();
    for (what, name, got) in [
        ("raw image: latent", "raw.0.mean".to_string(), latent),
        ("raw image: step mu", format!("raw.0.{}", c.mu), params.mu()),
        (
            "raw image: step sigma",
            format!("raw.0.{}", c.sigma),
            params.sigma_raw(),
        ),
        (
            "raw image: step alpha",
            format!("raw.0.{}", c.alpha),
            params.alpha_logits(),
        ),
    ] {
        let want = g.get(&name)?;
        if want.len() != got.len() {
            return Err(golden_err(
                &file,
                &name,
                format!("holds {} values, the model gives {}", want.len(), got.len()),
            ));
        }
        rows.push((what, max_abs(got, want)));
    }
    Ok(Some(rows))
}
