//! [`Manifest::validate`]: every check that needs nothing but the manifest itself.

use super::*;
use crate::field::check;
use crate::frame::{CROP_EXPECTED, crop_is_valid};

impl Manifest {
    /// Every check that needs nothing but the manifest itself.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(
            (OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&self.format_version),
            "format_version",
            format!(
                "{OLDEST_FORMAT_VERSION}..={FORMAT_VERSION} (this runtime reads formats \
                 {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION}, the bundle says {})",
                self.format_version
            ),
        )?;
        check(
            !self.model.name.is_empty(),
            "model.name",
            "a non-empty name",
        )?;
        check(
            !self.model.version.is_empty(),
            "model.version",
            "a non-empty version",
        )?;
        let im = &self.image;
        check(
            (8..=1024).contains(&im.width),
            "image.width",
            "8..=1024 pixels",
        )?;
        check(
            (8..=1024).contains(&im.height),
            "image.height",
            "8..=1024 pixels",
        )?;
        check(
            im.std.iter().all(|s| s.is_finite() && *s > 0.0),
            "image.std",
            "three finite values > 0",
        )?;
        check(
            im.mean.iter().all(|m| m.is_finite()),
            "image.mean",
            "three finite values",
        )?;
        check(crop_is_valid(im.crop), "image.crop", CROP_EXPECTED)?;
        check(
            (1..=4096).contains(&self.encoder.latent_size),
            "encoder.latent_size",
            "1..=4096",
        )?;
        let held = &self.encoder.latched;
        if !held.is_empty() {
            check(
                self.format_version >= 4,
                "encoder.latched",
                "format_version 4 or later (a runtime reading format 3 would not hold them)",
            )?;
            let n = self.encoder.latent_size;
            check(
                held.len() <= n / 4
                    && held.windows(2).all(|w| w[0] < w[1])
                    && held.iter().all(|&d| d < n),
                "encoder.latched",
                format!(
                    "ascending latent dimensions, each below encoder.latent_size {n}, at most {} \
                     of them (got {held:?})",
                    n / 4
                ),
            )?;
        }
        check(
            !self.tasks.is_empty() && self.tasks.len() <= MAX_TASKS,
            "tasks",
            format!("1..={MAX_TASKS} task names"),
        )?;
        for (i, t) in self.tasks.iter().enumerate() {
            check(
                !t.trim().is_empty(),
                &format!("tasks[{i}]"),
                "a non-empty task name",
            )?;
            check(
                !self.tasks[..i].contains(t),
                &format!("tasks[{i}]"),
                format!("a name not used by another task ({t:?} is listed twice)"),
            )?;
        }
        check(
            !self.joints.is_empty() && self.joints.len() <= MAX_JOINTS,
            "joints",
            format!("1..={MAX_JOINTS} joints"),
        )?;
        for (i, j) in self.joints.iter().enumerate() {
            let field = format!("joints[{i}].pulse_scale");
            check(
                j.pulse_scale.is_finite() && j.pulse_scale != 0.0,
                &field,
                "a finite, non-zero scale",
            )?;
            check(
                j.pulse_offset.is_finite(),
                &format!("joints[{i}].pulse_offset"),
                "a finite offset",
            )?;
            for k in 0..i {
                check(
                    self.joints[k].name != j.name,
                    &format!("joints[{i}].name"),
                    "a name not used by another joint",
                )?;
            }
        }
        let c = &self.controller;
        check(
            !c.features.is_empty(),
            "controller.features",
            "at least one feature block",
        )?;
        for (i, b) in c.features.iter().enumerate() {
            check(
                !c.features[..i].contains(b),
                &format!("controller.features[{i}]"),
                "each block at most once",
            )?;
        }
        check(
            c.features.contains(&FeatureBlock::Latent),
            "controller.features",
            "a list containing \"latent\" (the controller must see the camera)",
        )?;
        if !c.autoregressive {
            check(
                !c.features.contains(&FeatureBlock::PrevJoint)
                    && c.features.contains(&FeatureBlock::JointIndex),
                "controller.autoregressive",
                "false only with features that have no \"prev_joint\" block (no joint sees \
                 another's sample) and a \"joint_index\" block (it picks each joint's mixture)",
            )?;
        }
        for (i, s) in c.state.iter().enumerate() {
            check(
                (1..=4096).contains(&s.size),
                &format!("controller.state[{i}].size"),
                "1..=4096",
            )?;
        }
        check(
            (1..=MAX_COMPONENTS).contains(&self.mdn.components),
            "mdn.components",
            format!("1..={MAX_COMPONENTS}"),
        )?;
        check(
            self.mdn.default_bias.is_finite() && (0.0..=10.0).contains(&self.mdn.default_bias),
            "mdn.default_bias",
            "a bias b in 0..=10",
        )?;
        check(
            self.control.rate_hz.is_finite()
                && self.control.rate_hz > 0.0
                && self.control.rate_hz <= 100.0,
            "control.rate_hz",
            "a rate in (0, 100] Hz",
        )?;
        let feature_names = c.features_input.names();
        if let FeaturesInput::PerBlock(names) = &c.features_input {
            check(
                self.format_version >= 3,
                "controller.features_input",
                "one name (a list of per-block inputs needs format_version 3 or later)",
            )?;
            check(
                names.len() == c.features.len(),
                "controller.features_input",
                format!(
                    "one input name per block of controller.features ({} names for {} blocks)",
                    names.len(),
                    c.features.len()
                ),
            )?;
        }
        let per_block = matches!(c.features_input, FeaturesInput::PerBlock(_));
        for (i, n) in feature_names.iter().enumerate() {
            let others = [&c.mu, &c.sigma, &c.alpha];
            let field = match per_block {
                true => format!("controller.features_input[{i}]"),
                false => "controller.features_input".to_string(),
            };
            check(
                !n.is_empty()
                    && !feature_names[..i].contains(n)
                    && !others.contains(&n)
                    && !c.state.iter().any(|s| &s.input == n || &s.output == n),
                &field,
                format!("\"{n}\": a non-empty name used once, no state, mu, sigma or alpha name"),
            )?;
        }
        if let Some(x) = &c.context {
            check(
                self.format_version >= 3,
                "controller.context",
                "format_version 3 or later (a runtime reading format 2 would ignore the context \
                 graph and run the step without it)",
            )?;
            check(
                (1..=65536).contains(&x.size),
                "controller.context.size",
                "1..=65536",
            )?;
            let taken = [&c.mu, &c.sigma, &c.alpha];
            check(
                !x.output.is_empty()
                    && !taken.contains(&&x.output)
                    && !feature_names.contains(&x.output)
                    && !c
                        .state
                        .iter()
                        .any(|s| s.input == x.output || s.output == x.output),
                "controller.context.output",
                "a non-empty name that is no other input or output of the controller",
            )?;
            check(
                x.file != c.file && x.file != self.encoder.file,
                "controller.context.file",
                "a file of its own (not the encoder's or the step's)",
            )?;
        }
        let context_file = c.context.as_ref().map(|x| &x.file);
        for f in [&self.encoder.file, &self.controller.file]
            .into_iter()
            .chain(context_file)
        {
            check(
                self.files.contains_key(f),
                "files",
                format!("a sha256 entry for \"{f}\""),
            )?;
        }
        for (name, h) in &self.files {
            check(
                h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()),
                &format!("files.\"{name}\""),
                "a 64-digit hex sha256",
            )?;
            check(
                !name.contains('/')
                    && !name.contains('\\')
                    && name != ".."
                    && name != "."
                    && name != "manifest.toml",
                &format!("files.\"{name}\""),
                "a plain file name inside the bundle directory",
            )?;
        }
        if let Some(g) = &self.golden {
            check(
                self.files.contains_key(&g.file),
                "files",
                format!("a sha256 entry for \"{}\"", g.file),
            )?;
            check(
                g.tolerance.is_finite() && g.tolerance > 0.0,
                "golden.tolerance",
                "a finite value > 0",
            )?;
            if self.format_version >= 2 {
                let raw = g.raw_image.as_deref().unwrap_or_default();
                check(
                    !raw.is_empty() && self.files.contains_key(raw),
                    "golden.raw_image",
                    "format 2: the raw-image golden case, a PNG listed in [files] (re-export \
                     with tools/armpilot_export)",
                )?;
                check(
                    g.raw_task.is_some_and(|t| t < self.tasks.len()),
                    "golden.raw_task",
                    format!("a task index below {}", self.tasks.len()),
                )?;
            }
            for (i, t) in g.tensors.iter().enumerate() {
                let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                check(
                    n.is_some_and(|n| n <= 1 << 28),
                    &format!("golden.tensors[{i}].shape"),
                    "a shape of at most 2^28 values",
                )?;
            }
        }
        Ok(())
    }
}
