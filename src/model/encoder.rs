//! The VAE encoder: a `[1, 3, H, W]` normalised image → the latent mean `[1, latent]`.

use super::BundleError;
use super::manifest::Manifest;
use super::net::{Net, Port, as_f32};
use std::path::Path;

/// The loaded encoder network.
#[derive(Debug)]
pub struct Encoder {
    net: Net,
    image_len: usize,
    latent: usize,
}

impl Encoder {
    /// Load the manifest's encoder file from `dir`, checked against the manifest.
    pub fn load(dir: &Path, m: &Manifest, max_tensor_bytes: u64) -> Result<Encoder, BundleError> {
        let (h, w) = (m.image.height, m.image.width);
        let latent = m.encoder.latent_size;
        let net = Net::load(
            &dir.join(&m.encoder.file),
            "encoder",
            &[Port::new(&m.encoder.input, &[1, 3, h, w])],
            &[Port::new(&m.encoder.output, &[1, latent])],
            max_tensor_bytes,
        )?;
        Ok(Encoder {
            net,
            image_len: 3 * h * w,
            latent,
        })
    }

    /// Run under `t` (see [`super::Bundle::set_threads`]).
    pub(crate) fn set_threads(&mut self, t: super::net::Threads) {
        self.net.set_threads(t);
    }
    /// The thread count runs use.
    pub fn threads(&self) -> usize {
        self.net.threads()
    }

    /// Values in one input image (`3 * height * width`).
    pub fn image_len(&self) -> usize {
        self.image_len
    }
    /// Values in the latent mean it outputs.
    pub fn latent_len(&self) -> usize {
        self.latent
    }

    /// Encode a normalised CHW image (`image_len()` values) into `latent` (`latent_len()`).
    pub fn encode(&mut self, image: &[f32], latent: &mut [f32]) -> Result<(), BundleError> {
        if image.len() != self.image_len || latent.len() != self.latent {
            return Err(BundleError::Run {
                file: self.net.file().to_string(),
                what: format!(
                    "encode: image of {} values and latent of {} expected, got {} and {}",
                    self.image_len,
                    self.latent,
                    image.len(),
                    latent.len()
                ),
            });
        }
        self.net.write_input(0, |buf| buf.copy_from_slice(image))?;
        let out = self.net.run(1, &[])?;
        latent.copy_from_slice(as_f32(self.net.file(), &out[0])?);
        Ok(())
    }

    /// Per-node wall time of `runs` encodes of the last written image (`armpilot bench
    /// --profile`): `(node, op, total)`, largest first.
    pub fn profile(
        &mut self,
        runs: usize,
    ) -> Result<Vec<(String, String, std::time::Duration)>, BundleError> {
        self.net.profile(1, &[], runs)
    }
}
