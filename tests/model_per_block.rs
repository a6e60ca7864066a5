//! Per-block feature inputs (`controller.features_input = [..]`, format 3): a controller
//! that takes the latent, the task one-hot, the previous joint and the joint one-hot as
//! separate tensors — as controllers from other trainers often do — runs from a manifest
//! alone, with the same answers as the one-tensor form.
//!
//! The bundle here is the seeded bundle's graphs with their `features` input replaced by a
//! `Concat` of four inputs (the context graph's by a `Concat` of the two tick-constant
//! blocks and zeros): the same network, another interface.

mod common;

use armpilot::model::hash::sha256_file;
use armpilot::model::{Bundle, BundleError, MdnParams};
use prost::Message;
use std::path::Path;
use tract_onnx::pb;

use common::edit_manifest;

const NAMES: [&str; 4] = ["z", "task_onehot", "prev", "joint_onehot"];
const SIZES: [i64; 4] = [256, 5, 1, 6];

/// `features` of `[1, len]`, renamed.
fn input_like(model: &pb::ModelProto, name: &str, len: i64) -> pb::ValueInfoProto {
    let g = model.graph.as_ref().unwrap();
    let mut v = g
        .input
        .iter()
        .find(|i| i.name == "features")
        .unwrap()
        .clone();
    v.name = name.into();
    if let Some(pb::type_proto::Value::TensorType(t)) =
        v.r#type.as_mut().and_then(|t| t.value.as_mut())
    {
        let d = &mut t.shape.as_mut().unwrap().dim[1];
        d.value = Some(pb::tensor_shape_proto::dimension::Value::DimValue(len));
    }
    v
}

/// Replace `file`'s `features` input by a Concat of `blocks` (indices into NAMES), padded
/// with `zeros` trailing zeros.
fn split_features(dir: &Path, file: &str, blocks: &[usize], zeros: i64) {
    let path = dir.join(file);
    let mut model = pb::ModelProto::decode(&*std::fs::read(&path).unwrap()).unwrap();
    let new_inputs: Vec<_> = blocks
        .iter()
        .map(|&b| input_like(&model, NAMES[b], SIZES[b]))
        .collect();
    let g = model.graph.as_mut().unwrap();
    g.input.retain(|i| i.name != "features");
    for (k, v) in new_inputs.into_iter().enumerate() {
        g.input.insert(k, v);
    }
    let mut concat: Vec<String> = blocks.iter().map(|&b| NAMES[b].to_string()).collect();
    if zeros > 0 {
        g.initializer.push(pb::TensorProto {
            name: "per_step_zeros".into(),
            dims: vec![1, zeros],
            data_type: 1,
            float_data: vec![0.0; zeros as usize],
            ..Default::default()
        });
        concat.push("per_step_zeros".into());
    }
    let node = pb::NodeProto {
        name: "features_concat".into(),
        op_type: "Concat".into(),
        input: concat,
        output: vec!["features".into()],
        attribute: vec![pb::AttributeProto {
            name: "axis".into(),
            r#type: pb::attribute_proto::AttributeType::Int as i32,
            i: 1,
            ..Default::default()
        }],
        ..Default::default()
    };
    g.node.insert(0, node);
    std::fs::write(&path, model.encode_to_vec()).unwrap();
    let h = sha256_file(&path).unwrap();
    edit_manifest(dir, |s| {
        s.lines()
            .map(|l| match l.starts_with(&format!("\"{file}\" = ")) {
                true => format!("\"{file}\" = \"{h}\""),
                false => l.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\n")
    });
}

/// The seeded bundle with per-block inputs named `names` in its manifest.
fn per_block(names: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let (t, dir) = common::copy_bundle("tests/fixtures/seeded");
    split_features(&dir, "controller.onnx", &[0, 1, 2, 3], 0);
    split_features(&dir, "context.onnx", &[0, 1], 7);
    edit_manifest(&dir, |s| {
        s.replace(
            "features_input = \"features\"",
            &format!("features_input = {names}"),
        )
    });
    (t, dir)
}

const IN_ORDER: &str = r#"["z", "task_onehot", "prev", "joint_onehot"]"#;

fn steps(b: &mut Bundle) -> Vec<MdnParams> {
    let n = b.controller.feature_len();
    let mut f: Vec<f32> = (0..n)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    b.controller.reset();
    b.controller.begin_tick(&f).unwrap();
    let mut out = Vec::new();
    for j in 0..6 {
        f[261] = 0.1 * j as f32;
        f[262..268].fill(0.0);
        f[262 + j] = 1.0;
        let mut p = MdnParams::new(b.controller.components());
        b.controller.step(&f, &mut p).unwrap();
        out.push(p);
    }
    out
}

#[test]
fn a_per_block_controller_replays_and_steps_as_the_one_tensor_form() {
    let (_t, dir) = per_block(IN_ORDER);
    let mut split = Bundle::open(&dir).expect("the per-block bundle opens");
    split.check_golden().expect("its golden vectors replay");
    let mut one =
        Bundle::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded"))
            .expect("the seeded bundle opens");
    for (a, b) in steps(&mut split).iter().zip(&steps(&mut one)) {
        for (x, y) in a.mu().iter().zip(b.mu()) {
            assert!((x - y).abs() < 1e-6, "mu {x} vs {y}");
        }
        for (x, y) in a.alpha_logits().iter().zip(b.alpha_logits()) {
            assert!((x - y).abs() < 1e-6, "alpha {x} vs {y}");
        }
        for (x, y) in a.sigma_raw().iter().zip(b.sigma_raw()) {
            assert!((x - y).abs() < 1e-6, "sigma {x} vs {y}");
        }
    }
    // And through the CLI, as a user adding such a bundle would check it.
    let out = common::armpilot().arg("check").arg(&dir).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("one input per block: z [1, 256], task_onehot [1, 5], prev [1, 1]"),
        "{said}"
    );
}

#[test]
fn names_in_the_wrong_order_are_refused_naming_the_input_and_its_shape() {
    let (_t, dir) = per_block(r#"["z", "prev", "task_onehot", "joint_onehot"]"#);
    let e = Bundle::open(&dir).expect_err("task and prev swapped");
    let msg = e.to_string();
    assert!(
        matches!(e, BundleError::Contract { .. } | BundleError::Onnx { .. })
            && msg.contains("controller.onnx")
            && msg.contains("\"prev\"")
            && msg.contains("features_input[1] takes the task block, 5 values"),
        "{msg}"
    );
}

#[test]
fn a_context_graph_that_takes_the_per_step_blocks_is_refused_naming_what_it_should_take() {
    let (_t, dir) = common::copy_bundle("tests/fixtures/seeded");
    split_features(&dir, "controller.onnx", &[0, 1, 2, 3], 0);
    split_features(&dir, "context.onnx", &[0, 1, 2, 3], 0);
    edit_manifest(&dir, |s| {
        s.replace(
            "features_input = \"features\"",
            &format!("features_input = {IN_ORDER}"),
        )
    });
    let msg = Bundle::open(&dir)
        .expect_err("the context takes 4")
        .to_string();
    assert!(
        msg.contains("context.onnx") && msg.contains("2 inputs (z, task_onehot, in this order)"),
        "{msg}"
    );
}

#[test]
fn the_name_list_is_checked_by_field() {
    let field = |e: &BundleError| match e {
        BundleError::Field { source, .. } => Some(source.field.clone()),
        _ => None,
    };
    let whole = "controller.features_input";
    for (names, version, at, why) in [
        (
            r#"["z", "task_onehot", "prev"]"#,
            3,
            whole,
            "3 names for 4 blocks",
        ),
        (
            r#"["z", "z", "prev", "joint_onehot"]"#,
            3,
            "controller.features_input[1]",
            "used once",
        ),
        (
            r#"["z", "task_onehot", "prev", "h0"]"#,
            3,
            "controller.features_input[3]",
            "no state",
        ),
        (
            r#"["z", "task_onehot", "", "joint_onehot"]"#,
            3,
            "controller.features_input[2]",
            "non-empty",
        ),
        (IN_ORDER, 2, whole, "format_version 3"),
    ] {
        let (_t, dir) = per_block(names);
        if version != 3 {
            edit_manifest(&dir, |s| {
                s.replace("format_version = 3", &format!("format_version = {version}"))
            });
        }
        let e = Bundle::open(&dir).expect_err(names);
        assert_eq!(field(&e).as_deref(), Some(at), "{names}: {e}");
        assert!(e.to_string().contains(why), "{names}: {e}");
    }
}
