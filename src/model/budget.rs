//! A memory budget for the tensors of an ONNX file, checked on the protobuf before
//! tract builds anything from it.
//!
//! tract folds constant subgraphs while it analyses a model: a `ConstantOfShape` with a
//! constant shape of `[131072, 131072]` is materialised (64 GB: the allocator aborts the
//! process), one of 1 GB takes seconds and the RAM of a small board. So the protobuf is
//! read first and refused when
//!
//! - an initializer or a `Constant` node's value is larger than the budget,
//! - a graph input or output declares a static shape larger than the budget,
//! - a `ConstantOfShape` or `Expand` gets a constant shape whose tensor would be.
//!
//! After tract has typed and optimised a model, every node output with a concrete shape
//! is held to the same budget (`check_facts`). The budget is the board config's
//! `store.max_tensor_mib` (default [`DEFAULT_MAX_TENSOR_BYTES`]); `armpilot check` on a
//! development machine uses the default.

use super::BundleError;
use std::collections::HashMap;
use tract_onnx::pb::{self, TensorProto};
use tract_onnx::prelude::*;

/// The default budget for one tensor: 256 MiB (the paper-size encoder's largest weight
/// is 128 MiB; the sim-cpu one's is 2 MiB).
pub const DEFAULT_MAX_TENSOR_BYTES: u64 = 256 << 20;

fn too_big(file: &str, what: String, bytes: u64, max: u64) -> BundleError {
    BundleError::Onnx {
        file: file.to_string(),
        what: format!(
            "{what} would take {} MiB, over the budget of {} MiB per tensor \
             (store.max_tensor_mib in the board config); refused before loading",
            bytes >> 20,
            max >> 20
        ),
    }
}

/// Bytes per element of an ONNX data type (4 when unknown).
fn elem_size(data_type: i32) -> u64 {
    match data_type {
        2 | 3 | 9 => 1,        // uint8, int8, bool
        4 | 5 | 10 | 16 => 2,  // uint16, int16, float16, bfloat16
        7 | 11 | 13 | 14 => 8, // int64, double, uint64, complex64
        15 => 16,              // complex128
        _ => 4,
    }
}

/// Elements of a shape (saturating; a negative or unknown dimension counts as 1).
fn volume(dims: impl IntoIterator<Item = i64>) -> u64 {
    dims.into_iter().fold(1u64, |v, d| {
        v.saturating_mul(u64::try_from(d).unwrap_or(1).max(1))
    })
}

fn tensor_bytes(t: &TensorProto) -> u64 {
    volume(t.dims.iter().copied()).saturating_mul(elem_size(t.data_type))
}

/// The int64 values of a small constant tensor (a shape), if it holds them.
fn int64_values(t: &TensorProto) -> Option<Vec<i64>> {
    if t.data_type != 7 {
        return None;
    }
    if !t.int64_data.is_empty() {
        return Some(t.int64_data.clone());
    }
    if !t.raw_data.len().is_multiple_of(8) || t.raw_data.len() > 8 * 64 {
        return None;
    }
    Some(
        t.raw_data
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect(),
    )
}

/// Check the protobuf of `file` against `max` bytes per tensor.
pub(crate) fn check_proto(file: &str, model: &pb::ModelProto, max: u64) -> Result<(), BundleError> {
    let Some(g) = &model.graph else {
        return Ok(());
    };
    let mut shapes: HashMap<&str, Vec<i64>> = HashMap::new();
    for t in &g.initializer {
        let b = tensor_bytes(t);
        if b > max {
            return Err(too_big(file, format!("initializer {:?}", t.name), b, max));
        }
        if let Some(v) = int64_values(t) {
            shapes.insert(t.name.as_str(), v);
        }
    }
    for v in g.input.iter().chain(&g.output) {
        let dims = v
            .r#type
            .as_ref()
            .and_then(|t| t.value.as_ref())
            .map(|tv| match tv {
                pb::type_proto::Value::TensorType(tt) => tt,
            })
            .map(|tt| {
                let dims: Vec<i64> = tt
                    .shape
                    .as_ref()
                    .map(|s| {
                        s.dim
                            .iter()
                            .map(|d| match d.value {
                                Some(pb::tensor_shape_proto::dimension::Value::DimValue(n)) => n,
                                _ => 1,
                            })
                            .collect()
                    })
                    .unwrap_or_default();
                (dims, tt.elem_type)
            });
        if let Some((dims, ty)) = dims {
            let b = volume(dims).saturating_mul(elem_size(ty));
            if b > max {
                return Err(too_big(
                    file,
                    format!("graph input/output {:?}", v.name),
                    b,
                    max,
                ));
            }
        }
    }
    for n in &g.node {
        if n.op_type == "Constant" {
            for a in &n.attribute {
                if let Some(t) = &a.t {
                    let b = tensor_bytes(t);
                    if b > max {
                        return Err(too_big(file, format!("Constant node {:?}", n.name), b, max));
                    }
                    if let (Some(out), Some(v)) = (n.output.first(), int64_values(t)) {
                        shapes.insert(out.as_str(), v);
                    }
                }
            }
        }
        let (shape_input, elem) = match n.op_type.as_str() {
            "ConstantOfShape" => {
                let ty = n
                    .attribute
                    .iter()
                    .find(|a| a.name == "value")
                    .and_then(|a| a.t.as_ref())
                    .map_or(1, |t| t.data_type);
                (n.input.first(), elem_size(ty))
            }
            "Expand" => (n.input.get(1), 4),
            _ => continue,
        };
        if let Some(dims) = shape_input.and_then(|s| shapes.get(s.as_str())) {
            let b = volume(dims.iter().copied()).saturating_mul(elem);
            if b > max {
                return Err(too_big(
                    file,
                    format!("{} node {:?} (shape {dims:?})", n.op_type, n.name),
                    b,
                    max,
                ));
            }
        }
    }
    Ok(())
}

/// After typing: every node output with a concrete shape within `max` bytes.
pub(crate) fn check_facts(file: &str, model: &TypedModel, max: u64) -> Result<(), BundleError> {
    for node in model.nodes() {
        for (slot, o) in node.outputs.iter().enumerate() {
            if let Some(shape) = o.fact.shape.as_concrete() {
                let elems = shape.iter().fold(1u64, |v, &d| v.saturating_mul(d as u64));
                let b = elems.saturating_mul(o.fact.datum_type.size_of() as u64);
                if b > max {
                    return Err(too_big(
                        file,
                        format!("output {slot} of node {:?} {shape:?}", node.name),
                        b,
                        max,
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn i64_tensor(name: &str, v: &[i64]) -> TensorProto {
        TensorProto {
            name: name.into(),
            dims: vec![v.len() as i64],
            data_type: 7,
            int64_data: v.to_vec(),
            ..Default::default()
        }
    }

    fn model(nodes: Vec<pb::NodeProto>, init: Vec<TensorProto>) -> pb::ModelProto {
        pb::ModelProto {
            graph: Some(pb::GraphProto {
                node: nodes,
                initializer: init,
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    fn node(op: &str, inputs: &[&str]) -> pb::NodeProto {
        pb::NodeProto {
            op_type: op.into(),
            name: format!("{op}_0"),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec!["y".into()],
            ..Default::default()
        }
    }

    #[test]
    fn a_huge_constant_of_shape_is_refused_by_name() {
        let m = model(
            vec![node("ConstantOfShape", &["shape"])],
            vec![i64_tensor("shape", &[131_072, 131_072])],
        );
        let e = check_proto("big.onnx", &m, DEFAULT_MAX_TENSOR_BYTES)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("big.onnx") && e.contains("ConstantOfShape_0") && e.contains("65536 MiB"),
            "{e}"
        );
        // Within the budget it passes.
        let m = model(
            vec![node("ConstantOfShape", &["shape"])],
            vec![i64_tensor("shape", &[64, 64])],
        );
        check_proto("small.onnx", &m, DEFAULT_MAX_TENSOR_BYTES).unwrap();
    }

    #[test]
    fn expand_from_a_constant_node_and_a_big_initializer_are_refused() {
        let mut shape = node("Constant", &[]);
        shape.output = vec!["s".into()];
        shape.attribute = vec![pb::AttributeProto {
            name: "value".into(),
            t: Some(i64_tensor("", &[1 << 20, 1 << 10])),
            ..Default::default()
        }];
        let m = model(vec![shape, node("Expand", &["x", "s"])], vec![]);
        let e = check_proto("e.onnx", &m, 1 << 30).unwrap_err().to_string();
        assert!(e.contains("Expand_0") && e.contains("4096 MiB"), "{e}");

        let w = TensorProto {
            name: "w".into(),
            dims: vec![1 << 15, 1 << 15],
            data_type: 1,
            ..Default::default()
        };
        let e = check_proto("w.onnx", &model(vec![], vec![w]), 1 << 30)
            .unwrap_err()
            .to_string();
        assert!(e.contains("initializer \"w\""), "{e}");
    }

    #[test]
    fn the_default_bundle_fits_the_default_budget() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
        for f in ["encoder.onnx", "controller.onnx", "context.onnx"] {
            let p = dir.join(f);
            let m = tract_onnx::onnx().proto_model_for_path(&p).unwrap();
            check_proto(f, &m, DEFAULT_MAX_TENSOR_BYTES).unwrap();
            // A budget below its largest weight refuses it.
            assert!(check_proto(f, &m, 1 << 10).is_err(), "{f}");
        }
    }
}
