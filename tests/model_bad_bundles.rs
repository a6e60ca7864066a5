//! Bad bundles: each gives a clear error naming the file and field, never a panic.

mod common;

use armpilot::model::hash::sha256_file;
use armpilot::model::{Bundle, BundleError};
use std::path::{Path, PathBuf};

fn copy_default() -> (tempfile::TempDir, PathBuf) {
    common::copy_bundle("tests/fixtures/seeded")
}

use common::edit_manifest;

/// Re-hash `file` into the manifest, so a test gets past the hash check on purpose.
fn rehash(dir: &Path, file: &str) {
    let h = sha256_file(&dir.join(file)).unwrap();
    edit_manifest(dir, |s| {
        s.lines()
            .map(|l| {
                if l.starts_with(&format!("\"{file}\" = ")) {
                    format!("\"{file}\" = \"{h}\"")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    });
}

fn open_err(dir: &Path) -> (BundleError, String) {
    let e = Bundle::open(dir).expect_err("a bad bundle must be refused");
    let msg = e.to_string();
    (e, msg)
}

#[test]
fn the_default_bundle_opens() {
    let (_t, dir) = copy_default();
    Bundle::open(&dir).unwrap();
}

#[test]
fn missing_file() {
    let (_t, dir) = copy_default();
    std::fs::remove_file(dir.join("controller.onnx")).unwrap();
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Missing { .. }), "{msg}");
    assert!(msg.contains("controller.onnx"), "{msg}");
}

#[test]
fn missing_manifest() {
    let (_t, dir) = copy_default();
    std::fs::remove_file(dir.join("manifest.toml")).unwrap();
    let (_, msg) = open_err(&dir);
    assert!(msg.contains("manifest.toml"), "{msg}");
}

#[test]
fn hash_mismatch() {
    let (_t, dir) = copy_default();
    let p = dir.join("encoder.onnx");
    let mut bytes = std::fs::read(&p).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0x55;
    std::fs::write(&p, bytes).unwrap();
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Hash { .. }), "{msg}");
    assert!(
        msg.contains("encoder.onnx") && msg.contains("sha256"),
        "{msg}"
    );
}

#[test]
fn truncated_onnx() {
    let (_t, dir) = copy_default();
    let p = dir.join("controller.onnx");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
    rehash(&dir, "controller.onnx");
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Onnx { .. }), "{msg}");
    assert!(msg.contains("controller.onnx"), "{msg}");
}

#[test]
fn garbage_onnx() {
    let (_t, dir) = copy_default();
    std::fs::write(
        dir.join("encoder.onnx"),
        b"this is not protobuf \xff\xfe\x00\x01",
    )
    .unwrap();
    rehash(&dir, "encoder.onnx");
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Onnx { .. }), "{msg}");
    assert!(msg.contains("encoder.onnx"), "{msg}");
}

#[test]
fn latent_size_disagrees_with_the_onnx() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace("latent_size = 256", "latent_size = 128")
    });
    let (e, msg) = open_err(&dir);
    assert!(
        matches!(e, BundleError::Contract { .. } | BundleError::Onnx { .. }),
        "{msg}"
    );
    assert!(msg.contains("encoder.onnx"), "{msg}");
}

#[test]
fn components_disagree_with_the_onnx() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| s.replace("components = 50", "components = 40"));
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Contract { .. }), "{msg}");
    assert!(
        msg.contains("controller.onnx") && msg.contains("mu"),
        "{msg}"
    );
}

#[test]
fn input_name_disagrees_with_the_onnx() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace("input = \"image\"", "input = \"pixels\"")
    });
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Contract { .. }), "{msg}");
    assert!(msg.contains("pixels") && msg.contains("image"), "{msg}");
}

#[test]
fn unknown_manifest_key() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| s.replace("[mdn]\n", "[mdn]\ntemperature = 0.5\n"));
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Parse { .. }), "{msg}");
    assert!(
        msg.contains("manifest.toml") && msg.contains("temperature"),
        "{msg}"
    );
}

#[test]
fn wrong_format_version() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace("format_version = 3", "format_version = 5")
    });
    let (e, msg) = open_err(&dir);
    assert!(
        matches!(e, BundleError::Field { ref source, .. } if source.field == "format_version"),
        "{msg}"
    );
    assert!(msg.contains("manifest.toml"), "{msg}");
}

#[test]
fn golden_mismatch_is_reported_by_check() {
    let (_t, dir) = copy_default();
    let p = dir.join("golden.bin");
    let mut bytes = std::fs::read(&p).unwrap();
    // First float of encoder.0.mean sits after the 1x3x128x128 input.
    let at = 3 * 128 * 128 * 4;
    let v = f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) + 0.5;
    bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
    std::fs::write(&p, bytes).unwrap();
    rehash(&dir, "golden.bin");
    let mut b = Bundle::open(&dir).unwrap();
    let e = b
        .check_golden()
        .expect_err("a golden mismatch must fail the check");
    assert!(matches!(e, BundleError::Mismatch { .. }), "{e}");
    assert!(e.to_string().contains("encoder mean"), "{e}");
}

#[test]
fn a_manifest_that_is_a_fifo_or_endless_is_refused_without_hanging() {
    // A FIFO would block open(2) forever; /dev/zero would never end.
    let (_t, dir) = copy_default();
    let m = dir.join("manifest.toml");
    std::fs::remove_file(&m).unwrap();
    let c = std::ffi::CString::new(m.display().to_string()).unwrap();
    // SAFETY: mkfifo with a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let (_, msg) = open_err(&dir);
    assert!(
        msg.contains("manifest.toml") && msg.contains("not a regular file"),
        "{msg}"
    );
    std::fs::remove_file(&m).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &m).unwrap();
    let (_, msg) = open_err(&dir);
    assert!(
        msg.contains("manifest.toml") && msg.contains("not a regular file"),
        "{msg}"
    );
    std::fs::remove_file(&m).unwrap();
    std::fs::write(&m, vec![b'#'; 2 << 20]).unwrap();
    let (_, msg) = open_err(&dir);
    assert!(msg.contains("at most 1048576 bytes"), "{msg}");
}

/// An encoder whose graph is `ConstantOfShape([131072, 131072])`: 64 GB if tract folded
/// it. `check` and `install` must refuse it by name, not abort in the allocator.
#[test]
fn a_model_folding_a_huge_tensor_is_refused_before_it_is_allocated() {
    use prost::Message;
    use tract_onnx::pb;
    let (_tmp, dir) = copy_default();
    let shape = pb::TensorProto {
        name: "shape".into(),
        dims: vec![2],
        data_type: 7,
        int64_data: vec![131_072, 131_072],
        ..Default::default()
    };
    let model = pb::ModelProto {
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: 17,
        }],
        graph: Some(pb::GraphProto {
            name: "bomb".into(),
            node: vec![pb::NodeProto {
                name: "bomb".into(),
                op_type: "ConstantOfShape".into(),
                input: vec!["shape".into()],
                output: vec!["mean".into()],
                ..Default::default()
            }],
            initializer: vec![shape],
            output: vec![pb::ValueInfoProto {
                name: "mean".into(),
                ..Default::default()
            }],
            ..Default::default()
        }),
        ..Default::default()
    };
    std::fs::write(dir.join("encoder.onnx"), model.encode_to_vec()).unwrap();
    rehash(&dir, "encoder.onnx");
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Onnx { .. }), "{e:?}");
    assert!(
        msg.contains("encoder.onnx") && msg.contains("ConstantOfShape") && msg.contains("budget"),
        "{msg}"
    );
    // The same through the CLI: exit 1 with the message, no abort.
    let out = common::armpilot().arg("check").arg(&dir).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("ConstantOfShape"), "{err}");
}

/// A task added to the manifest only: the controller's feature count no longer fits its
/// ONNX. The error names the field and explains the count, not tract's matmul.
#[test]
fn a_task_count_that_does_not_fit_the_controller_is_named_by_field() {
    let (_tmp, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace("\"towel_rub\"]", "\"towel_rub\", \"wave\"]")
    });
    let (e, msg) = open_err(&dir);
    assert!(matches!(e, BundleError::Contract { .. }), "{e:?}");
    assert!(
        msg.contains("controller input \"features\"")
            && msg.contains("[1, 269]")
            && msg.contains("[1, 268]")
            && msg.contains("6 tasks"),
        "{msg}"
    );
    assert!(!msg.contains("matmul"), "{msg}");
}

#[test]
fn not_autoregressive_with_a_prev_joint_block_is_named_by_field() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace(
            "features_input = \"features\"",
            "features_input = \"features\"\nautoregressive = false",
        )
    });
    let (_, msg) = open_err(&dir);
    assert!(
        msg.contains("controller.autoregressive") && msg.contains("prev_joint"),
        "{msg}"
    );
}

#[test]
fn duplicate_or_empty_task_names_are_refused() {
    for (edit, expect) in [
        ("\"push_plate\", \"pick_place\"", "listed twice"),
        ("\"push_plate\", \" \"", "non-empty task name"),
    ] {
        let (_tmp, dir) = copy_default();
        edit_manifest(&dir, |s| s.replace("\"push_plate\", \"push_box\"", edit));
        let (_, msg) = open_err(&dir);
        assert!(msg.contains("tasks[2]") && msg.contains(expect), "{msg}");
    }
}

/// `check` with every `encoder.*` golden entry deleted used to say ok (it checked only
/// the controller). Both models' cases are required.
#[test]
fn a_bundle_without_encoder_golden_cases_is_refused() {
    let (_tmp, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.lines()
            .filter(|l| !l.contains("name = \"encoder."))
            .collect::<Vec<_>>()
            .join("\n")
    });
    let mut b = Bundle::open(&dir).unwrap();
    let msg = b.check_golden().unwrap_err().to_string();
    assert!(
        msg.contains("golden tensor encoder.0.input") && msg.contains("missing"),
        "{msg}"
    );
}

/// A golden tensor whose listed shape does not match the model's output is named, not
/// reported as an infinite error.
#[test]
fn a_golden_shape_mismatch_names_the_tensor() {
    let (_tmp, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace(
            "{ name = \"encoder.0.mean\", offset = 49152, shape = [1, 256] }",
            "{ name = \"encoder.0.mean\", offset = 49152, shape = [1, 255] }",
        )
    });
    let mut b = Bundle::open(&dir).unwrap();
    let msg = b.check_golden().unwrap_err().to_string();
    assert!(
        msg.contains("encoder.0.mean") && msg.contains("holds 255 values") && !msg.contains("inf"),
        "{msg}"
    );
}

/// Mistakes the ready-made golden tensors cannot see, caught by the raw-image case
/// (format 2): each manifest edit leaves every tensor case passing but changes what our
/// preprocessing or feature assembly feeds the network.
#[test]
fn the_raw_image_case_catches_preprocessing_and_feature_order_mistakes() {
    use armpilot::pipeline::with_raw_case;
    use armpilot::policy::Policy;
    for (from, to) in [
        ("channel_order = \"rgb\"", "channel_order = \"bgr\""),
        ("mean = [0.5, 0.5, 0.5]", "mean = [0.45, 0.5, 0.5]"),
        ("crop = [0.0, 0.0, 1.0, 1.0]", "crop = [0.0, 0.0, 1.0, 0.9]"),
        (
            "features = [\"latent\", \"task\", \"prev_joint\", \"joint_index\"]",
            "features = [\"task\", \"latent\", \"prev_joint\", \"joint_index\"]",
        ),
    ] {
        let (_t, dir) = copy_default();
        edit_manifest(&dir, |s| s.replace(from, to));
        let mut b = Bundle::open(&dir).unwrap();
        let report = b.check_golden().unwrap_or_default();
        let mut policy = Policy::new(b, 1.0, 0);
        let e = with_raw_case(&mut policy, report, &dir)
            .expect_err(&format!("{to} must fail the raw-image case"))
            .to_string();
        assert!(
            e.contains("raw image") && e.contains("channel_order"),
            "{to}: {e}"
        );
    }
    // Unchanged, it passes, and so does every row.
    let (_t, dir) = copy_default();
    let mut b = Bundle::open(&dir).unwrap();
    let report = b.check_golden().unwrap();
    let mut policy = Policy::new(b, 1.0, 0);
    let r = with_raw_case(&mut policy, report, &dir).unwrap();
    assert!(r.passed() && r.rows.iter().any(|row| row.0 == "raw image: latent"));
}

#[test]
fn a_format_2_bundle_without_its_raw_image_is_refused() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.lines()
            .filter(|l| !l.starts_with("raw_image = "))
            .collect::<Vec<_>>()
            .join("\n")
    });
    let (_, msg) = open_err(&dir);
    assert!(msg.contains("golden.raw_image"), "{msg}");
}
