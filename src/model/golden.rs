//! Golden vectors: inputs and onnxruntime outputs written by the exporter, replayed
//! through tract to prove both runtimes compute the same numbers (`armpilot check`).
//!
//! Format: `golden.file` holds raw little-endian f32; each `[[golden.tensors]]` entry names
//! a tensor, its `offset` (in floats) and `shape`. Names (see tools/README.md):
//! `encoder.{k}.input|mean`, `step.{k}.<input or output name>`, `rollout.{t}.features|mu|
//! sigma_raw|alpha_logits` and `rollout.final.<state output name>`.

use super::controller::MdnParams;
use super::manifest::{GoldenSpec, Manifest};
use super::{Bundle, BundleError};
use std::collections::BTreeMap;
use std::path::Path;

/// The golden file, read and indexed.
pub struct Golden {
    file: String,
    data: Vec<f32>,
    index: BTreeMap<String, (usize, usize)>,
}

impl Golden {
    /// Read `spec.file` from `dir` and index its tensors; errors if any runs past the file.
    pub fn read(dir: &Path, spec: &GoldenSpec) -> Result<Golden, BundleError> {
        let path = dir.join(&spec.file);
        let file = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|e| BundleError::Missing {
            path: file.clone(),
            what: e.to_string(),
        })?;
        if bytes.len() % 4 != 0 {
            return Err(BundleError::Golden {
                file,
                tensor: "-".into(),
                what: "length is not a multiple of 4 bytes".into(),
            });
        }
        let data: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let mut index = BTreeMap::new();
        for t in &spec.tensors {
            let end = t.offset.checked_add(t.len()).filter(|e| *e <= data.len());
            let Some(end) = end else {
                return Err(BundleError::Golden {
                    file,
                    tensor: t.name.clone(),
                    what: format!(
                        "offset {} + {} floats runs past the file's {} floats",
                        t.offset,
                        t.len(),
                        data.len()
                    ),
                });
            };
            index.insert(t.name.clone(), (t.offset, end));
        }
        Ok(Golden { file, data, index })
    }

    /// The floats of tensor `name`; an error if it is not listed.
    pub fn get(&self, name: &str) -> Result<&[f32], BundleError> {
        self.index
            .get(name)
            .map(|&(a, b)| &self.data[a..b])
            .ok_or_else(|| BundleError::Golden {
                file: self.file.clone(),
                tensor: name.to_string(),
                what: "not listed in [golden].tensors".into(),
            })
    }

    /// Whether tensor `name` is listed.
    pub fn has(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// Max abs error between `got` and tensor `name`; a size mismatch is an error that
    /// names the tensor (not an infinite error).
    fn diff(&self, name: &str, got: &[f32]) -> Result<f32, BundleError> {
        let want = self.get(name)?;
        if want.len() != got.len() {
            return Err(BundleError::Golden {
                file: self.file.clone(),
                tensor: name.to_string(),
                what: format!(
                    "holds {} values, the model's output has {} (its shape in [golden].tensors \
                     does not match the manifest)",
                    want.len(),
                    got.len()
                ),
            });
        }
        Ok(max_abs(got, want))
    }
}

/// Max abs error per output group, from a replay.
#[derive(Debug, Clone, Default)]
pub struct GoldenReport {
    /// Largest allowed abs error (the manifest's `golden.tolerance`).
    pub tolerance: f32,
    /// (what, cases compared, max abs error)
    pub rows: Vec<(String, usize, f32)>,
}

impl GoldenReport {
    /// The largest error over all rows (0 with no rows).
    pub fn max_error(&self) -> f32 {
        self.rows.iter().map(|r| r.2).fold(0.0, f32::max)
    }
    /// At least one row, each with a case compared and within the tolerance.
    pub fn passed(&self) -> bool {
        !self.rows.is_empty() && self.rows.iter().all(|r| r.1 > 0 && r.2 <= self.tolerance)
    }
    fn add(&mut self, what: &str, err: f32) {
        match self.rows.iter_mut().find(|r| r.0 == what) {
            Some(r) => {
                r.1 += 1;
                r.2 = r.2.max(err);
            }
            None => self.rows.push((what.to_string(), 1, err)),
        }
    }
}

/// Largest abs difference (infinite for different lengths or a NaN).
pub fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(
            0.0,
            |m, e| if e.is_nan() { f32::INFINITY } else { m.max(e) },
        )
}

/// Replay every golden case through the bundle's models.
pub fn replay(bundle: &mut Bundle) -> Result<GoldenReport, BundleError> {
    let m: Manifest = bundle.manifest().clone();
    let Some(spec) = &m.golden else {
        return Err(BundleError::Field {
            path: bundle.dir().join("manifest.toml").display().to_string(),
            source: super::FieldError::new(
                "golden",
                "a [golden] table (the bundle has no golden vectors to check)",
            ),
        });
    };
    let g = Golden::read(bundle.dir(), spec)?;
    let mut report = GoldenReport {
        tolerance: spec.tolerance,
        rows: vec![],
    };
    let mut latent = vec![0.0; m.encoder.latent_size];
    let mut k = 0;
    while g.has(&format!("encoder.{k}.input")) {
        bundle
            .encoder
            .encode(g.get(&format!("encoder.{k}.input"))?, &mut latent)?;
        report.add(
            "encoder mean",
            g.diff(&format!("encoder.{k}.mean"), &latent)?,
        );
        k += 1;
    }
    let c = &m.controller;
    let mut out = MdnParams::new(m.mdn.components);
    let compare = |report: &mut GoldenReport,
                   what: &str,
                   out: &MdnParams,
                   prefix: &str|
     -> Result<(), BundleError> {
        report.add(
            &format!("{what} mu"),
            g.diff(&format!("{prefix}.{}", c.mu), out.mu())?,
        );
        report.add(
            &format!("{what} sigma"),
            g.diff(&format!("{prefix}.{}", c.sigma), out.sigma_raw())?,
        );
        report.add(
            &format!("{what} alpha"),
            g.diff(&format!("{prefix}.{}", c.alpha), out.alpha_logits())?,
        );
        Ok(())
    };
    let mut k = 0;
    while g.has(&format!("step.{k}.features")) {
        let p = format!("step.{k}");
        let states: Vec<&[f32]> = c
            .state
            .iter()
            .map(|s| g.get(&format!("{p}.{}", s.input)))
            .collect::<Result<_, _>>()?;
        bundle.controller.set_state(&states)?;
        let features = g.get(&format!("{p}.features"))?;
        // Format 3: each case's own context (from its features, per-step blocks zeroed).
        bundle.controller.begin_tick(features)?;
        bundle.controller.step(features, &mut out)?;
        compare(&mut report, "step", &out, &p)?;
        for (i, s) in c.state.iter().enumerate() {
            let err = g.diff(&format!("{p}.{}", s.output), bundle.controller.state(i)?)?;
            report.add("step state", err);
        }
        k += 1;
    }
    bundle.controller.reset();
    let mut t = 0;
    while g.has(&format!("rollout.{t}.features")) {
        let p = format!("rollout.{t}");
        let features = g.get(&format!("{p}.features"))?;
        // A context for every step: the same as once a tick, since it reads only the
        // blocks that hold still within a tick (and proves that it does).
        bundle.controller.begin_tick(features)?;
        bundle.controller.step(features, &mut out)?;
        compare(&mut report, "rollout", &out, &p)?;
        t += 1;
    }
    if t > 0 {
        for (i, s) in c.state.iter().enumerate() {
            let err = g.diff(
                &format!("rollout.final.{}", s.output),
                bundle.controller.state(i)?,
            )?;
            report.add("rollout final state", err);
        }
    }
    bundle.controller.reset();
    // A bundle must prove both models: cases for the encoder and for controller steps
    // (deleting them would otherwise leave a check that checks nothing).
    for (what, case) in [
        ("encoder mean", "encoder.0.input"),
        ("step mu", "step.0.features"),
    ] {
        if !report.rows.iter().any(|r| r.0 == what && r.1 > 0) {
            return Err(BundleError::Golden {
                file: g.file.clone(),
                tensor: case.into(),
                what: "missing: every bundle needs golden cases for the encoder \
                       (encoder.K.input/mean) and the controller (step.K.*); re-export it with \
                       tools/armpilot_export"
                    .into(),
            });
        }
    }
    Ok(report)
}
