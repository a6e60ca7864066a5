//! Helpers shared by the store tests: bundle copies and edits, temp stores, and an
//! independent check (not the store's own code) that a bundle directory is complete.
#![allow(dead_code)]

use armpilot::board::BoardConfig;
use armpilot::store::{InstallOptions, Source, Store};
use sha2::{Digest, Sha256};
use std::fs;
use std::path::{Path, PathBuf};

pub const FILES: [&str; 6] = [
    "golden_raw.png",
    "manifest.toml",
    "encoder.onnx",
    "controller.onnx",
    "context.onnx",
    "golden.bin",
];

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn default_bundle() -> PathBuf {
    repo().join("tests/fixtures/seeded")
}

/// A copy of the default bundle at `<dir>/<name>`.
pub fn copy_bundle(dir: &Path, name: &str) -> PathBuf {
    let to = dir.join(name);
    fs::create_dir_all(&to).unwrap();
    for f in FILES {
        fs::copy(default_bundle().join(f), to.join(f)).unwrap();
    }
    to
}

/// Edit `manifest.toml` as text.
pub fn edit_manifest(bundle: &Path, f: impl FnOnce(String) -> String) {
    let p = bundle.join("manifest.toml");
    let text = fs::read_to_string(&p).unwrap();
    let new = f(text.clone());
    assert_ne!(text, new, "edit_manifest: the edit changed nothing");
    fs::write(p, new).unwrap();
}

/// A valid bundle that differs from the default (another version string).
pub fn variant(dir: &Path, name: &str, version: &str) -> PathBuf {
    let b = copy_bundle(dir, name);
    edit_manifest(&b, |t| {
        t.replacen(
            "version = \"0.1.0\"",
            &format!("version = \"{version}\""),
            1,
        )
    });
    b
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Re-compute the `[files]` sha256 of `file` after editing it.
pub fn rehash(bundle: &Path, file: &str) {
    let h = sha256_hex(&fs::read(bundle.join(file)).unwrap());
    edit_manifest(bundle, |t| {
        let mut out = String::new();
        for line in t.lines() {
            if line.starts_with(&format!("\"{file}\" = ")) {
                out.push_str(&format!("\"{file}\" = \"{h}\""));
            } else {
                out.push_str(line);
            }
            out.push('\n');
        }
        out
    });
}

/// The simulator's board config with the store at `root`.
pub fn sim_board(root: &Path) -> BoardConfig {
    let text = fs::read_to_string(repo().join("board/sim.toml")).unwrap();
    let mut b = BoardConfig::parse(&text, "board/sim.toml").unwrap();
    b.store.root = root.to_path_buf();
    b
}

pub fn opts(root: &Path) -> InstallOptions {
    InstallOptions::new(sim_board(root), "board/sim.toml")
}

/// A fresh store in `tmp/store` with the default bundle installed and current.
pub fn store_with_default(tmp: &Path) -> (Store, InstallOptions) {
    let root = tmp.join("store");
    let store = Store::open(&root).unwrap();
    let o = opts(&root);
    store.install(Source::Dir(default_bundle()), &o).unwrap();
    (store, o)
}

/// Independent check: `dir` has a manifest whose `[files]` all exist with those sha256.
/// Returns the manifest's `model.version`.
pub fn assert_complete(dir: &Path) -> String {
    let text = fs::read_to_string(dir.join("manifest.toml"))
        .unwrap_or_else(|e| panic!("{}: no readable manifest.toml: {e}", dir.display()));
    let v: toml::Table = text
        .parse()
        .unwrap_or_else(|e| panic!("{}: manifest.toml does not parse: {e}", dir.display()));
    let files = v["files"].as_table().expect("[files]");
    assert!(
        files.len() >= 3,
        "{}: [files] lists {} files",
        dir.display(),
        files.len()
    );
    for (name, h) in files {
        let bytes =
            fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}/{name}: {e}", dir.display()));
        assert_eq!(
            sha256_hex(&bytes),
            h.as_str().unwrap(),
            "{}/{name}: hash",
            dir.display()
        );
    }
    v["model"]["version"].as_str().unwrap().to_string()
}

/// Where `<root>/current` points (its target as written), or None.
pub fn link(root: &Path, name: &str) -> Option<PathBuf> {
    fs::read_link(root.join(name)).ok()
}

/// Names in `<root>/versions`, sorted.
pub fn version_names(root: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(root.join("versions"))
        .map(|r| {
            r.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// A tar of the bundle's files (at the archive's top level), in `FILES` order.
pub fn tar_of(bundle: &Path) -> Vec<u8> {
    let mut b = tar::Builder::new(Vec::new());
    for f in FILES {
        b.append_path_with_name(bundle.join(f), f).unwrap();
    }
    b.into_inner().unwrap()
}

/// A one-entry tar whose header is written as given (bypassing the tar crate's path
/// checks), for archives that try to escape or carry links.
pub fn raw_tar(name: &[u8], kind: tar::EntryType, link: &[u8], data: &[u8]) -> Vec<u8> {
    let mut h = tar::Header::new_old();
    h.as_old_mut().name[..name.len()].copy_from_slice(name);
    h.as_old_mut().linkname[..link.len()].copy_from_slice(link);
    h.set_entry_type(kind);
    h.set_size(data.len() as u64);
    h.set_mode(0o644);
    h.set_cksum();
    let mut b = tar::Builder::new(Vec::new());
    b.append(&h, data).unwrap();
    b.into_inner().unwrap()
}

/// Install a tar given as bytes.
pub fn install_tar(
    store: &Store,
    bytes: Vec<u8>,
    o: &InstallOptions,
) -> Result<armpilot::store::InstallReport, String> {
    let src = Source::Tar {
        label: "test.tar".into(),
        reader: Box::new(std::io::Cursor::new(bytes)),
    };
    store.install(src, o).map_err(|e| e.to_string())
}
