//! Receiving a bundle into `staging/`: from a directory, or from a tar stream.
//!
//! Either way the result is `staging/<random>/bundle/` holding exactly `manifest.toml`,
//! `manifest.sig` (if present) and the files listed in the manifest's `[files]`, each
//! written with `create_new` and fsync'd. Other files are ignored (logged).
//!
//! A tar may hold the bundle at its top (`tar -C bundle -cf - .`) or in one top-level
//! directory (`tar -cf b.tar mybundle/`). Refused: absolute paths, `..`, symlinks, hard
//! links, devices and FIFOs, more than [`MAX_ENTRIES`] entries, nesting deeper than
//! [`MAX_DEPTH`], and archives over the size limit (the limit is checked against each
//! entry's declared size before any of it is written, and against the bytes read).

use super::StoreError;
use super::fsio::{fsync_dir, io_err};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Component, Path, PathBuf};

/// Most entries a bundle archive may have.
pub const MAX_ENTRIES: usize = 1000;
/// Deepest path inside a bundle archive.
pub const MAX_DEPTH: usize = 4;
/// Bytes allowed for tar headers and padding beyond the file-size limit.
const HEADER_ALLOWANCE: u64 = 4 << 20;

/// Files of a bundle besides the ones listed in `[files]`.
const MANIFEST: &str = "manifest.toml";
const SIGNATURE: &str = "manifest.sig";

/// Copy the bundle directory `src` into `dst` (created). `max_bytes` bounds the total.
pub(crate) fn copy_dir(
    src: &Path,
    dst: &Path,
    label: &str,
    max_bytes: u64,
) -> Result<(), StoreError> {
    let names = wanted_files(src, label)?;
    fs::create_dir(dst).map_err(io_err("create directory", dst))?;
    let mut budget = max_bytes;
    for name in names {
        let from = src.join(&name);
        let mut input = match File::open(&from) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound && name == SIGNATURE => continue,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(StoreError::MissingFile {
                    bundle: label.into(),
                    file: name,
                    hint: "",
                });
            }
            Err(e) => {
                return Err(StoreError::Io {
                    op: "open",
                    path: from,
                    source: e,
                });
            }
        };
        if !input.metadata().map_err(io_err("stat", &from))?.is_file() {
            return Err(StoreError::NotAFile {
                bundle: label.into(),
                file: name,
                what: "not a regular file",
            });
        }
        let n = write_file(&mut input, &dst.join(&name), budget, label)?;
        budget -= n;
    }
    fsync_dir(dst)
}

/// `manifest.toml`, `manifest.sig` and the `[files]` names of the bundle in `dir`
/// (the manifest is only parsed here; it is validated on the staged copy).
fn wanted_files(dir: &Path, label: &str) -> Result<Vec<String>, StoreError> {
    let path = dir.join(MANIFEST);
    let text = fs::read_to_string(&path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => StoreError::Manifest {
            bundle: label.into(),
            what: "missing (is this a bundle directory?)".into(),
        },
        _ => StoreError::Io {
            op: "read",
            path: path.clone(),
            source: e,
        },
    })?;
    let m = crate::model::Manifest::parse(&text).map_err(|e| StoreError::Manifest {
        bundle: label.into(),
        what: e.to_string(),
    })?;
    let mut names = vec![MANIFEST.to_string(), SIGNATURE.to_string()];
    for f in m.files.keys() {
        if f.contains('/') || f == "." || f == ".." || f.is_empty() {
            return Err(StoreError::ManifestField {
                bundle: label.into(),
                field: format!("files.\"{f}\""),
                expected: "a plain file name inside the bundle directory".into(),
            });
        }
        if !names.contains(f) {
            names.push(f.clone());
        }
    }
    Ok(names)
}

/// `text` with control characters (raw bytes of a binary file quoted by the tar
/// parser) escaped, so a message never rewrites the operator's terminal.
fn printable(text: &str) -> String {
    text.chars()
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect()
}

/// Read until `buf` is full or the input ends; the bytes read.
fn read_up_to(r: &mut dyn Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The compression format whose magic number starts `head`, if any.
fn compression(head: &[u8]) -> Option<&'static str> {
    const MAGIC: [(&[u8], &str); 4] = [
        (&[0x1f, 0x8b], "gzip"),
        (&[0xfd, b'7', b'z', b'X', b'Z', 0], "xz"),
        (&[0x28, 0xb5, 0x2f, 0xfd], "zstd"),
        (b"BZh", "bzip2"),
    ];
    MAGIC
        .iter()
        .find(|(m, _)| head.starts_with(m))
        .map(|(_, k)| *k)
}

/// Copy `input` to a new file `to` (fsync'd), refusing more than `budget` bytes. A read
/// error is the source's fault (truncated or corrupt); a write error is the store's (a
/// full disk says so, with the way out).
fn copy_limited(
    input: &mut dyn Read,
    out: &mut File,
    to: &Path,
    budget: u64,
    label: &str,
) -> Result<u64, StoreError> {
    let mut buf = vec![0u8; 64 << 10];
    let mut n: u64 = 0;
    loop {
        let k = match input.read(&mut buf) {
            Ok(0) => return Ok(n),
            Ok(k) => k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == io::ErrorKind::FileTooLarge => {
                return Err(too_large(label, budget));
            }
            Err(e) => {
                return Err(StoreError::Archive {
                    archive: label.into(),
                    what: format!(
                        "reading {}: {e} (truncated or corrupt?)",
                        to.file_name().unwrap_or_default().to_string_lossy()
                    ),
                });
            }
        };
        n += k as u64;
        if n > budget {
            return Err(too_large(label, budget));
        }
        out.write_all(&buf[..k]).map_err(|e| write_err(to, e))?;
    }
}

/// A failed write into the store; a full disk names the way out.
pub(crate) fn write_err(to: &Path, e: io::Error) -> StoreError {
    if e.raw_os_error() == Some(libc::ENOSPC) || e.kind() == io::ErrorKind::StorageFull {
        StoreError::NoSpace {
            path: to.to_path_buf(),
        }
    } else {
        StoreError::Io {
            op: "write",
            path: to.to_path_buf(),
            source: e,
        }
    }
}

/// Copy `input` to a new file `to` (fsync'd), refusing more than `budget` bytes.
fn write_file(
    input: &mut dyn Read,
    to: &Path,
    budget: u64,
    label: &str,
) -> Result<u64, StoreError> {
    let mut out = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o644)
        .open(to)
        .map_err(|e| {
            if e.kind() == io::ErrorKind::AlreadyExists {
                StoreError::Archive {
                    archive: label.into(),
                    what: format!("{} appears twice", to.display()),
                }
            } else {
                StoreError::Io {
                    op: "create",
                    path: to.to_path_buf(),
                    source: e,
                }
            }
        })?;
    let n = copy_limited(input, &mut out, to, budget, label)?;
    out.flush().map_err(|e| write_err(to, e))?;
    out.sync_all().map_err(|e| write_err(to, e))?;
    Ok(n)
}

fn too_large(label: &str, limit: u64) -> StoreError {
    StoreError::Archive {
        archive: label.into(),
        what: format!(
            "larger than the limit of {} MiB (raise it with --max-size-mib)",
            limit.div_ceil(1 << 20)
        ),
    }
}

/// A reader that fails (rather than ending quietly) once more than `left` bytes are read.
struct Capped<R> {
    inner: R,
    left: u64,
}

impl<R: Read> Read for Capped<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        if n as u64 > self.left {
            return Err(io::Error::new(
                io::ErrorKind::FileTooLarge,
                "archive exceeds the size limit",
            ));
        }
        self.left -= n as u64;
        Ok(n)
    }
}

/// Unpack the tar `reader` under `stage` and move the bundle's files into `bundle`.
pub(crate) fn unpack_tar(
    reader: &mut dyn Read,
    stage: &Path,
    bundle: &Path,
    label: &str,
    max_bytes: u64,
) -> Result<(), StoreError> {
    let raw = stage.join("raw");
    fs::create_dir(&raw).map_err(io_err("create directory", &raw))?;
    let bad = |what: String| StoreError::Archive {
        archive: label.into(),
        what: printable(&what),
    };
    // A compressed "tar" would otherwise fail deep in the header parser with raw bytes
    // in the message: say what it is and how to send it.
    let mut magic = [0u8; 6];
    let got = read_up_to(reader, &mut magic).map_err(|e| bad(format!("reading: {e}")))?;
    if let Some(kind) = compression(&magic[..got]) {
        return Err(bad(format!(
            "this is a {kind}-compressed file, not a plain tar: send it uncompressed \
             (`tar -C DIR -cf - . | armpilot install -`, or decompress it first)"
        )));
    }
    let head: &[u8] = &magic[..got];
    let mut chained = head.chain(reader);
    let mut archive = tar::Archive::new(Capped {
        inner: &mut chained,
        left: max_bytes.saturating_add(HEADER_ALLOWANCE),
    });
    let entries = archive
        .entries()
        .map_err(|e| bad(format!("not a tar archive: {e}")))?;
    let mut budget = max_bytes;
    let mut count = 0usize;
    for entry in entries {
        let mut entry = entry.map_err(|e| match e.kind() {
            io::ErrorKind::FileTooLarge => too_large(label, max_bytes),
            _ => bad(format!("corrupt or truncated tar: {e}")),
        })?;
        count += 1;
        if count > MAX_ENTRIES {
            return Err(bad(format!("more than {MAX_ENTRIES} entries")));
        }
        let shown = String::from_utf8_lossy(&entry.path_bytes()).into_owned();
        let kind = entry.header().entry_type();
        use tar::EntryType as T;
        match kind {
            T::XGlobalHeader | T::XHeader => continue,
            T::Regular | T::Continuous | T::Directory => {}
            T::Symlink | T::Link => {
                return Err(bad(format!(
                    "entry {shown:?} is a link; a bundle may only hold regular files"
                )));
            }
            _ => {
                return Err(bad(format!(
                    "entry {shown:?} is a special file ({kind:?}); only regular files are allowed"
                )));
            }
        }
        let rel = safe_path(
            &entry
                .path()
                .map_err(|e| bad(format!("entry {shown:?}: bad path: {e}")))?,
        )
        .map_err(|why| bad(format!("entry {shown:?}: {why}")))?;
        if rel.as_os_str().is_empty() {
            continue; // "./": the archive's root itself
        }
        let dest = raw.join(&rel);
        if kind == T::Directory {
            fs::create_dir_all(&dest).map_err(io_err("create directory", &dest))?;
            continue;
        }
        if entry.size() > budget {
            return Err(too_large(label, max_bytes));
        }
        if let Some(p) = dest.parent() {
            fs::create_dir_all(p).map_err(io_err("create directory", p))?;
        }
        let n = write_file(&mut entry, &dest, budget, label).map_err(|e| match e {
            StoreError::Archive { what, .. } if what.contains("size limit") => {
                too_large(label, max_bytes)
            }
            e => e,
        })?;
        budget -= n;
    }
    let root = find_root(&raw).ok_or_else(|| {
        bad(
            "no manifest.toml at the top of the archive or in its single top-level directory"
                .into(),
        )
    })?;
    let names = wanted_files(&root, label)?;
    fs::create_dir(bundle).map_err(io_err("create directory", bundle))?;
    for name in names {
        let from = root.join(&name);
        match fs::symlink_metadata(&from) {
            Ok(m) if m.is_file() => {}
            Ok(_) => {
                return Err(StoreError::NotAFile {
                    bundle: label.into(),
                    file: name,
                    what: "a directory",
                });
            }
            Err(_) if name == SIGNATURE => continue,
            Err(_) => {
                return Err(StoreError::MissingFile {
                    bundle: label.into(),
                    file: name,
                    hint: " (is the archive truncated?)",
                });
            }
        }
        fs::rename(&from, bundle.join(&name))
            .map_err(io_err("move into the staged bundle", &from))?;
    }
    log_ignored(&root, label);
    fsync_dir(bundle)
}

/// The archive path as a relative path with only normal components ("." dropped).
fn safe_path(p: &Path) -> Result<PathBuf, &'static str> {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::Normal(n) => out.push(n),
            Component::CurDir => {}
            Component::ParentDir => return Err("contains `..`"),
            Component::RootDir | Component::Prefix(_) => return Err("is an absolute path"),
        }
    }
    if out.components().count() > MAX_DEPTH {
        return Err("is nested too deep");
    }
    Ok(out)
}

/// `raw` itself if it holds manifest.toml, else its only entry if that is such a directory.
fn find_root(raw: &Path) -> Option<PathBuf> {
    if raw.join(MANIFEST).is_file() {
        return Some(raw.to_path_buf());
    }
    let mut entries = fs::read_dir(raw).ok()?.flatten();
    let only = entries.next()?;
    if entries.next().is_some() {
        return None;
    }
    let p = only.path();
    (p.is_dir() && p.join(MANIFEST).is_file()).then_some(p)
}

fn log_ignored(root: &Path, label: &str) {
    if let Ok(entries) = fs::read_dir(root) {
        for e in entries.flatten() {
            log::warn!(
                "bundle {label}: ignoring {} (not listed in manifest.toml [files])",
                e.file_name().to_string_lossy()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_named_with_the_way_out() {
        let e = write_err(
            Path::new("/s/staging/x/encoder.onnx"),
            io::Error::from_raw_os_error(libc::ENOSPC),
        );
        let m = e.to_string();
        assert!(
            m.contains("encoder.onnx") && m.contains("no space left") && m.contains("armpilot gc"),
            "{m}"
        );
        let e = write_err(Path::new("/s/x"), io::Error::from_raw_os_error(libc::EIO));
        assert!(matches!(e, StoreError::Io { op: "write", .. }), "{e:?}");
    }

    #[test]
    fn magic_numbers() {
        assert_eq!(compression(&[0x1f, 0x8b, 8]), Some("gzip"));
        assert_eq!(compression(b"ustar"), None);
        assert_eq!(compression(&[]), None);
    }
}
