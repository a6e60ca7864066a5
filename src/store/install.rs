//! `armpilot install`: receive, validate, activate (see the module docs of `store`).

use super::fsio::{StoreLock, fsync_dir, io_err, pause_point, random_name, remove_tree, touch};
use super::unpack::{copy_dir, unpack_tar};
use super::{Activation, Store, StoreError, verify_bundle_dir};
use crate::board::BoardConfig;
use crate::model::Manifest;
use crate::pipeline::{self, Origin};
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Default limit on a bundle's total size (`--max-size-mib`).
pub const DEFAULT_MAX_BYTES: u64 = 512 << 20;

/// Where a bundle comes from.
pub enum Source {
    /// A bundle directory (its manifest, signature and listed files are copied).
    Dir(PathBuf),
    /// A tar stream: a file, or stdin for `armpilot install -`. `label` names it in errors.
    Tar {
        /// The file's path, or `<stdin>`.
        label: String,
        /// The tar bytes.
        reader: Box<dyn Read>,
    },
}

impl Source {
    /// `-` → stdin; an existing directory → `Dir`; anything else → a tar file.
    pub fn from_arg(arg: &Path) -> Result<Source, StoreError> {
        if arg == Path::new("-") {
            return Ok(Source::Tar {
                label: "<stdin>".into(),
                reader: Box::new(std::io::stdin()),
            });
        }
        if arg.is_dir() {
            return Ok(Source::Dir(arg.to_path_buf()));
        }
        let f = fs::File::open(arg).map_err(io_err("open bundle archive", arg))?;
        Ok(Source::Tar {
            label: arg.display().to_string(),
            reader: Box::new(std::io::BufReader::new(f)),
        })
    }

    /// What to call it in messages: the directory or file path, or `<stdin>`.
    pub fn label(&self) -> String {
        match self {
            Source::Dir(p) => p.display().to_string(),
            Source::Tar { label, .. } => label.clone(),
        }
    }
}

/// What install checks against.
#[derive(Debug, Clone)]
pub struct InstallOptions {
    /// The board config: the compatibility check and `store.trusted_keys`.
    pub board: BoardConfig,
    /// Its path, for messages.
    pub config_path: String,
    /// Refuse bundles whose files add up to more than this.
    pub max_bytes: u64,
}

impl InstallOptions {
    /// Options for `board` (read from `config_path`), with the default size limit.
    pub fn new(board: BoardConfig, config_path: impl Into<String>) -> InstallOptions {
        InstallOptions {
            board,
            config_path: config_path.into(),
            max_bytes: DEFAULT_MAX_BYTES,
        }
    }
}

/// What an install did.
#[derive(Debug, Clone)]
pub struct InstallReport {
    /// Directory name under `versions/`.
    pub dir_name: String,
    /// `model.name` from its manifest.
    pub model_name: String,
    /// `model.version` from its manifest.
    pub model_version: String,
    /// What the activation did to `current` and `previous`.
    pub activation: Activation,
    /// The same bytes were already installed; that copy was re-verified and reused.
    pub reused: bool,
    /// The trusted key that verified `manifest.sig`, if keys are configured.
    pub signed_by: Option<String>,
    /// Largest abs error of the golden-vector replay.
    pub golden_max_error: f32,
    /// Stale staging directories removed first (left by killed installs).
    pub cleaned_staging: usize,
    /// Receiving + fsync; `pipeline::prepare` (hashes, signature, models, golden
    /// vectors, board fit, warm-up).
    pub timings: [Duration; 2],
}

impl Store {
    /// Receive `source` into staging, validate it fully, and make it `current` (the old
    /// current becomes `previous`). On any error nothing outside `staging/` has changed.
    pub fn install(
        &self,
        source: Source,
        opts: &InstallOptions,
    ) -> Result<InstallReport, StoreError> {
        let store = Store::create(&self.root)?;
        let _lock = StoreLock::acquire(&store.root)?;
        // Before staging anything: reinstalling an installed version needs no space.
        if let Source::Dir(src) = &source
            && let Some(r) = store.reinstall_in_place(src, opts, 0)?
        {
            return Ok(r);
        }
        let cleaned_staging = store.clean_staging()?;
        let stage = store.staging_dir().join(random_name());
        fs::create_dir(&stage).map_err(io_err("create directory", &stage))?;
        store.share(&stage);
        fsync_dir(&store.staging_dir())?;
        let result = store.install_staged(source, &stage, opts, cleaned_staging);
        // Leftovers are harmless (the next install removes them); try to tidy now.
        let _ = remove_tree(&stage);
        result
    }

    /// A directory whose manifest is byte for byte that of an installed version: that
    /// version is re-verified and prepared in place and activated, nothing is copied (so
    /// reinstalling the current bundle works on a full disk). `None` when no installed
    /// version has this manifest. The caller holds the store lock.
    fn reinstall_in_place(
        &self,
        src: &Path,
        opts: &InstallOptions,
        cleaned_staging: usize,
    ) -> Result<Option<InstallReport>, StoreError> {
        let t0 = Instant::now();
        let path = src.join("manifest.toml");
        let Ok(meta) = fs::symlink_metadata(&path) else {
            return Ok(None);
        };
        if !meta.is_file() || meta.len() > crate::model::MAX_MANIFEST_BYTES {
            return Ok(None); // the normal path reports it
        }
        let Ok(bytes) = fs::read(&path) else {
            return Ok(None);
        };
        let Ok(manifest) = Manifest::parse(&String::from_utf8_lossy(&bytes)) else {
            return Ok(None);
        };
        let name = version_dir_name(&manifest, &bytes);
        let dest = self.versions_dir().join(&name);
        if !dest.is_dir()
            || fs::read(dest.join("manifest.toml")).ok().as_deref() != Some(&bytes[..])
        {
            return Ok(None);
        }
        if verify_bundle_dir(&dest, &name).is_err() {
            return Ok(None); // damaged: install a fresh copy beside it (the normal path)
        }
        let t1 = Instant::now();
        let pipe = pipeline::prepare(&opts.board, &dest, Origin::Store).map_err(|source| {
            StoreError::Prepare {
                bundle: src.display().to_string(),
                config: opts.config_path.clone(),
                source: Box::new(source),
            }
        })?;
        let signed_by = pipe.signed_by().map(str::to_string);
        let golden_max_error = pipe.golden().max_error();
        drop(pipe);
        let t2 = Instant::now();
        touch(&dest);
        let activation = self.activate_locked(&name)?;
        Ok(Some(InstallReport {
            dir_name: name,
            model_name: manifest.model.name.clone(),
            model_version: manifest.model.version.clone(),
            activation,
            reused: true,
            signed_by,
            golden_max_error,
            cleaned_staging,
            timings: [t1 - t0, t2 - t1],
        }))
    }

    fn install_staged(
        &self,
        source: Source,
        stage: &Path,
        opts: &InstallOptions,
        cleaned_staging: usize,
    ) -> Result<InstallReport, StoreError> {
        let label = source.label();
        let bundle = stage.join("bundle");
        let t0 = Instant::now();
        match source {
            Source::Dir(dir) => copy_dir(&dir, &bundle, &label, opts.max_bytes)?,
            Source::Tar { mut reader, .. } => {
                unpack_tar(&mut reader, stage, &bundle, &label, opts.max_bytes)?
            }
        }
        self.share(&bundle);
        fsync_dir(stage)?;
        pause_point("received");
        let t1 = Instant::now();
        // Everything below reads what is on disk now, not what was received: the same
        // checks `armpilot run` and live reload make (hashes, signature, models, golden
        // vectors, fit to this board, a warm-up tick).
        let pipe = pipeline::prepare(&opts.board, &bundle, Origin::Store).map_err(|source| {
            StoreError::Prepare {
                bundle: label.clone(),
                config: opts.config_path.clone(),
                source: Box::new(source),
            }
        })?;
        let manifest = pipe.policy().bundle().manifest().clone();
        let signed_by = pipe.signed_by().map(str::to_string);
        let golden_max_error = pipe.golden().max_error();
        drop(pipe);
        let t2 = Instant::now();
        pause_point("validated");

        let manifest_bytes =
            fs::read(bundle.join("manifest.toml")).map_err(io_err("read", &bundle))?;
        let mut name = version_dir_name(&manifest, &manifest_bytes);
        let mut dest = self.versions_dir().join(&name);
        let mut reused = false;
        if dest.exists() {
            if verify_bundle_dir(&dest, &name).is_ok() {
                reused = true;
                touch(&dest);
            } else if self.link_name("current").as_deref() == Some(&name)
                || self.link_name("previous").as_deref() == Some(&name)
            {
                // Damaged on disk but still referenced: install beside it, never over it.
                log::warn!(
                    "store: versions/{name} is damaged and in use; installing as a new copy"
                );
                name = format!("{name}~{}", &random_name()[..6]);
                dest = self.versions_dir().join(&name);
            } else {
                log::warn!("store: versions/{name} is damaged; replacing it");
                let trash = self
                    .staging_dir()
                    .join(format!("damaged-{}", random_name()));
                fs::rename(&dest, &trash).map_err(io_err("move out of versions/", &dest))?;
                fsync_dir(&self.versions_dir())?;
            }
        }
        if !reused {
            fs::rename(&bundle, &dest).map_err(io_err("move into versions/", &dest))?;
            fsync_dir(&self.versions_dir())?;
            fsync_dir(stage)?;
        }
        pause_point("in versions/");
        let activation = self.activate_locked(&name)?;
        Ok(InstallReport {
            dir_name: name,
            model_name: manifest.model.name.clone(),
            model_version: manifest.model.version.clone(),
            activation,
            reused,
            signed_by,
            golden_max_error,
            cleaned_staging,
            timings: [t1 - t0, t2 - t1],
        })
    }
}

/// `<name>-<version>-<first 12 hex of sha256(manifest.toml)>`, with characters outside
/// `[A-Za-z0-9._+-]` replaced by `_`.
pub fn version_dir_name(m: &Manifest, manifest_bytes: &[u8]) -> String {
    let clean = |s: &str| -> String {
        let s: String = s
            .chars()
            .take(64)
            .map(|c| {
                if c.is_ascii_alphanumeric() || "._+-".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        s.trim_start_matches('.').to_string()
    };
    let hash = crate::model::hash::sha256_bytes(manifest_bytes);
    format!(
        "{}-{}-{}",
        clean(&m.model.name),
        clean(&m.model.version),
        &hash[..12]
    )
}
