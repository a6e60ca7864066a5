//! Every bad bundle is refused with an error naming the file or field, and the active
//! bundle (and everything else in the store) is left exactly as it was.

mod store_util;

use armpilot::board::BoardConfig;
use armpilot::store::{InstallOptions, Source, Store};
use std::fs;
use std::path::Path;
use store_util::*;

/// Install the default, then `attempt`; assert it fails with an error containing every
/// string in `expect`, and that current, previous, versions/ and staging/ are unchanged.
fn refused(
    attempt: impl FnOnce(&Path, &Store, &InstallOptions) -> Result<String, String>,
    expect: &[&str],
) {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let root = store.root().to_path_buf();
    let before = (
        link(&root, "current"),
        link(&root, "previous"),
        version_names(&root),
    );
    let err = match attempt(tmp.path(), &store, &o) {
        Ok(ok) => panic!("a bad bundle was accepted: {ok}"),
        Err(e) => e,
    };
    for s in expect {
        assert!(err.contains(s), "error should mention {s:?}: {err}");
    }
    assert_eq!(
        (
            link(&root, "current"),
            link(&root, "previous"),
            version_names(&root)
        ),
        before
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");
    assert_eq!(
        fs::read_dir(root.join("staging")).unwrap().count(),
        0,
        "staging left behind"
    );
}

fn dir(store: &Store, o: &InstallOptions, b: &Path) -> Result<String, String> {
    store
        .install(Source::Dir(b.to_path_buf()), o)
        .map(|r| r.dir_name)
        .map_err(|e| e.to_string())
}

fn tar(store: &Store, o: &InstallOptions, bytes: Vec<u8>) -> Result<String, String> {
    install_tar(store, bytes, o).map(|r| r.dir_name)
}

#[test]
fn corrupt_onnx_with_recomputed_hash() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            let p = b.join("controller.onnx");
            let mut bytes = fs::read(&p).unwrap();
            bytes.truncate(bytes.len() / 2);
            for x in &mut bytes[16..400] {
                *x = 0xa5;
            }
            fs::write(&p, bytes).unwrap();
            rehash(&b, "controller.onnx");
            dir(store, o, &b)
        },
        &["controller.onnx", "loading the models"],
    );
}

#[test]
fn hash_mismatch() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            let p = b.join("golden.bin");
            let mut bytes = fs::read(&p).unwrap();
            bytes[1000] ^= 1;
            fs::write(&p, bytes).unwrap();
            dir(store, o, &b)
        },
        &["golden.bin", "sha256", "manifest.toml [files]"],
    );
}

#[test]
fn golden_vectors_that_do_not_match() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            let p = b.join("golden.bin");
            let mut bytes = fs::read(&p).unwrap();
            let n = bytes.len();
            // The last tensor is an output (rollout.final state): change its values.
            for x in &mut bytes[n - 400..] {
                *x = 0x3f;
            }
            fs::write(&p, bytes).unwrap();
            rehash(&b, "golden.bin");
            dir(store, o, &b)
        },
        &["golden", "tolerance"],
    );
}

#[test]
fn wrong_shapes() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            edit_manifest(&b, |t| t.replace("latent_size = 256", "latent_size = 128"));
            dir(store, o, &b)
        },
        &["encoder.onnx", "loading the models"],
    );
}

#[test]
fn wrong_joint_set() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            edit_manifest(&b, |t| t.replace("name = \"gripper\"", "name = \"claw\""));
            dir(store, o, &b)
        },
        &[
            "does not fit this robot",
            "board/sim.toml",
            "claw",
            "gripper",
        ],
    );
}

#[test]
fn pulse_mapping_outside_the_board_limits() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            edit_manifest(&b, |t| {
                t.replacen("pulse_offset = 0.0", "pulse_offset = 9000.0", 1)
            });
            dir(store, o, &b)
        },
        &["joint base", "600..2400"],
    );
}

#[test]
fn task_count_differs_from_the_buttons() {
    refused(
        |tmp, store, o| {
            let text = fs::read_to_string(repo().join("board/al5d.toml")).unwrap();
            let mut board = BoardConfig::parse(&text, "al5d.toml").unwrap();
            board.buttons.task_pins.push(4); // a sixth button; the model has 5 tasks
            board.store.root = o.board.store.root.clone();
            let o = InstallOptions::new(board, "al5d.toml");
            dir(store, &o, &variant(tmp, "b", "0.2.0"))
        },
        &["5 tasks", "6 task buttons"],
    );
}

#[test]
fn manifest_errors_name_the_field() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            edit_manifest(&b, |t| {
                t.replace("format_version = 3", "format_version = 5")
            });
            dir(store, o, &b)
        },
        &["manifest.toml field format_version"],
    );
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            edit_manifest(&b, |t| t.replace("[image]", "[image]\nbrightness = 2"));
            dir(store, o, &b)
        },
        &["manifest.toml", "brightness"],
    );
}

#[test]
fn missing_file() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "bad", "0.2.0");
            fs::remove_file(b.join("golden.bin")).unwrap();
            dir(store, o, &b)
        },
        &["golden.bin", "missing"],
    );
}

#[test]
fn truncated_tar_mid_file() {
    refused(
        |tmp, store, o| {
            let mut bytes = tar_of(&variant(tmp, "b", "0.2.0"));
            bytes.truncate(bytes.len() * 6 / 10);
            tar(store, o, bytes)
        },
        &["test.tar", "truncated"],
    );
}

#[test]
fn truncated_tar_at_an_entry_boundary() {
    refused(
        |tmp, store, o| {
            let b = variant(tmp, "b", "0.2.0");
            // manifest.toml and encoder.onnx complete, then the stream ends.
            let mut t = tar::Builder::new(Vec::new());
            t.append_path_with_name(b.join("manifest.toml"), "manifest.toml")
                .unwrap();
            t.append_path_with_name(b.join("encoder.onnx"), "encoder.onnx")
                .unwrap();
            let mut bytes = t.into_inner().unwrap();
            bytes.truncate(bytes.len() - 1024); // drop the end-of-archive blocks too
            tar(store, o, bytes)
        },
        // The first listed file (in [files] order) that did not arrive is named.
        &["context.onnx", "missing", "truncated"],
    );
}

#[test]
fn archive_escapes_and_links() {
    let cases: [(&[u8], tar::EntryType, &[u8], &str); 5] = [
        (b"../evil", tar::EntryType::Regular, b"", "`..`"),
        (b"a/../../evil", tar::EntryType::Regular, b"", "`..`"),
        (b"/etc/evil", tar::EntryType::Regular, b"", "absolute"),
        (
            b"manifest.toml",
            tar::EntryType::Symlink,
            b"/etc/passwd",
            "link",
        ),
        (
            b"encoder.onnx",
            tar::EntryType::Link,
            b"manifest.toml",
            "link",
        ),
    ];
    for (name, kind, target, expect) in cases {
        refused(
            |_, store, o| tar(store, o, raw_tar(name, kind, target, b"x")),
            &["test.tar", expect],
        );
    }
    refused(
        |_, store, o| tar(store, o, raw_tar(b"dev", tar::EntryType::Char, b"", b"")),
        &["special file"],
    );
    assert!(!Path::new("/tmp/evil").exists() && !Path::new("/etc/evil").exists());
}

#[test]
fn oversized_archive_and_directory() {
    refused(
        |tmp, store, o| {
            let mut o = o.clone();
            o.max_bytes = 4 << 20; // the seeded bundle is ~11 MiB
            tar(store, &o, tar_of(&variant(tmp, "b", "0.2.0")))
        },
        &["larger than the limit of 4 MiB"],
    );
    refused(
        |tmp, store, o| {
            let mut o = o.clone();
            o.max_bytes = 4 << 20;
            dir(store, &o, &variant(tmp, "b", "0.2.0"))
        },
        &["larger than the limit"],
    );
}

#[test]
fn not_a_bundle() {
    refused(
        |_, store, o| tar(store, o, b"hello, not a tar".repeat(64)),
        &["test.tar"],
    );
    refused(
        |tmp, store, o| {
            fs::create_dir_all(tmp.join("empty")).unwrap();
            dir(store, o, &tmp.join("empty"))
        },
        &["manifest.toml", "missing"],
    );
}

#[test]
fn a_compressed_tar_is_named_as_such() {
    for (magic, kind) in [
        (&[0x1f, 0x8b, 8, 0, 0, 0][..], "gzip"),
        (&[0x28, 0xb5, 0x2f, 0xfd, 0, 0][..], "zstd"),
        (b"BZh91A", "bzip2"),
    ] {
        let mut bytes = magic.to_vec();
        bytes.extend(std::iter::repeat_n(0x9c, 2000)); // binary junk after it
        refused(
            |_, s, o| tar(s, o, bytes),
            &[kind, "compressed", "not a plain tar"],
        );
    }
}

#[test]
fn random_bytes_give_a_message_without_control_characters() {
    let bytes: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    refused(
        |_, s, o| {
            let r = tar(s, o, bytes);
            if let Err(e) = &r {
                assert!(!e.chars().any(|c| c.is_control()), "{e:?}");
            }
            r
        },
        &["test.tar"],
    );
}
