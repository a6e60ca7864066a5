//! One ONNX file loaded by tract with its shapes fixed at load, checked against the
//! manifest, optimised once, with one reusable state and preallocated input tensors.
//!
//! tract addresses inputs and outputs by position; the manifest fixes that order and
//! [`Net::load`] checks every name, shape and dtype against it. Inputs are `Arc<Tensor>`s
//! written in place each run (tract drops its references when a run ends, so
//! `Arc::get_mut` succeeds); feeding an output back as the next input is a refcount bump.

use super::BundleError;
use crate::alloc_probe::in_tract;
use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

type Plan = TypedSimplePlan;
type State = TypedSimpleState;

use tract_onnx::tract_core::tract_linalg::multithread::{Executor, multithread_tract_scope};

/// The executor a [`Net`] runs under: the calling thread alone, or a rayon pool tract
/// splits its large matrix products over (the calling thread waits for it). Tract keeps
/// small products — every controller step's — on the calling thread, where a dispatch
/// would cost more than it saves. Cloning shares the pool.
#[derive(Clone, Default)]
pub(crate) struct Threads {
    n: usize,
    executor: Option<Executor>,
}

impl Threads {
    /// `n` threads (1..=[`super::MAX_MODEL_THREADS`]); 1 needs no pool.
    pub fn new(n: usize) -> Result<Threads, BundleError> {
        let err = |what: String| BundleError::Threads { threads: n, what };
        if !(1..=super::MAX_MODEL_THREADS).contains(&n) {
            return Err(err(format!("expected 1..={}", super::MAX_MODEL_THREADS)));
        }
        if n == 1 {
            return Ok(Threads::default());
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("armpilot-model-{i}"))
            .build()
            .map_err(|e| err(format!("the thread pool did not start: {e}")))?;
        Ok(Threads {
            n,
            executor: Some(Executor::MultiThread(Arc::new(pool))),
        })
    }

    /// The thread count (1 without a pool).
    pub fn count(&self) -> usize {
        self.n.max(1)
    }

    /// Run `f` under this executor.
    fn scope<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.executor {
            // An `Arc` clone: no allocation.
            Some(e) => multithread_tract_scope(e.clone(), f),
            None => f(),
        }
    }
}

/// Expected name and shape of one input or output.
#[derive(Debug, Clone)]
pub(crate) struct Port {
    pub(crate) name: String,
    pub(crate) shape: Vec<usize>,
    /// Where the manifest's shape comes from, for errors (e.g. the feature blocks).
    pub(crate) hint: Option<String>,
}

impl Port {
    pub fn new(name: &str, shape: &[usize]) -> Port {
        Port {
            name: name.to_string(),
            shape: shape.to_vec(),
            hint: None,
        }
    }

    /// The same port, explaining its shape in errors.
    pub fn explained(mut self, hint: String) -> Port {
        self.hint = Some(hint);
        self
    }
}

/// The static shape an ONNX graph input declares, when every dimension is a number.
fn declared_shape(proto: &tract_onnx::pb::ModelProto, name: &str) -> Option<Vec<usize>> {
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    let g = proto.graph.as_ref()?;
    let v = g.input.iter().find(|v| v.name == name)?;
    let tract_onnx::pb::type_proto::Value::TensorType(tt) = v.r#type.as_ref()?.value.as_ref()?;
    tt.shape
        .as_ref()?
        .dim
        .iter()
        .map(|d| match d.value {
            Some(Value::DimValue(n)) => usize::try_from(n).ok(),
            _ => None,
        })
        .collect()
}

pub(crate) struct Net {
    file: String,
    state: State,
    inputs: Vec<Arc<Tensor>>,
    threads: Threads,
}

impl std::fmt::Debug for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Net").field("file", &self.file).finish()
    }
}

fn onnx_err(file: &str, what: impl std::fmt::Display) -> BundleError {
    BundleError::Onnx {
        file: file.to_string(),
        what: what.to_string(),
    }
}

fn contract(file: &str, field: String, expected: String, got: String) -> BundleError {
    BundleError::Contract {
        file: file.to_string(),
        field,
        expected,
        got,
    }
}

impl Net {
    /// Load `path` (refused when a tensor would exceed `max_tensor_bytes`), fix input
    /// shapes, check names/shapes/dtypes, optimise, spawn a state.
    /// `field` is the manifest table naming this file (for errors), e.g. "encoder".
    pub fn load(
        path: &Path,
        field: &str,
        inputs: &[Port],
        outputs: &[Port],
        max_tensor_bytes: u64,
    ) -> Result<Net, BundleError> {
        let file = path.display().to_string();
        let onnx = tract_onnx::onnx();
        let proto = onnx
            .proto_model_for_path(path)
            .map_err(|e| onnx_err(&file, format!("{e:#}")))?;
        // Before tract analyses (and const-folds) anything: see `budget`.
        super::budget::check_proto(&file, &proto, max_tensor_bytes)?;
        // A shape the ONNX declares that disagrees with the manifest is named by field
        // here, not left to surface as a matmul mismatch inside tract.
        for p in inputs {
            if let Some(decl) = declared_shape(&proto, &p.name)
                && decl != p.shape
            {
                let why = p
                    .hint
                    .as_deref()
                    .map(|h| format!(" ({h})"))
                    .unwrap_or_default();
                return Err(contract(
                    &file,
                    format!("{field} input {:?}", p.name),
                    format!("shape {:?}{why}", p.shape),
                    format!("shape {decl:?}"),
                ));
            }
        }
        let mut model = onnx
            .model_for_proto_model(&proto)
            .map_err(|e| onnx_err(&file, format!("{e:#}")))?;
        drop(proto);
        let got_in = model.inputs.len();
        if got_in != inputs.len() {
            let names: Vec<&str> = inputs.iter().map(|p| p.name.as_str()).collect();
            return Err(contract(
                &file,
                format!("{field} inputs"),
                format!(
                    "{} inputs ({}, in this order)",
                    inputs.len(),
                    names.join(", ")
                ),
                got_in.to_string(),
            ));
        }
        let got_out = model.outputs.len();
        if got_out != outputs.len() {
            return Err(contract(
                &file,
                format!("{field} outputs"),
                format!("{} outputs", outputs.len()),
                got_out.to_string(),
            ));
        }
        for (i, p) in inputs.iter().enumerate() {
            let name = model.node(model.inputs[i].node).name.clone();
            if name != p.name {
                return Err(contract(
                    &file,
                    format!("{field} input {i}"),
                    match &p.hint {
                        Some(h) => format!("name {:?} ({h})", p.name),
                        None => format!("name {:?}", p.name),
                    },
                    format!("{name:?}"),
                ));
            }
            model = model
                .with_input_fact(i, f32::fact(&p.shape).into())
                .map_err(|e| onnx_err(&file, format!("input {:?}: {e:#}", p.name)))?;
        }
        for (i, p) in outputs.iter().enumerate() {
            let outlet = model.outputs[i];
            let label = model.outlet_label(outlet).map(str::to_string);
            let name = label.unwrap_or_else(|| model.node(outlet.node).name.clone());
            if name != p.name {
                return Err(contract(
                    &file,
                    format!("{field} output {i}"),
                    format!("name {:?}", p.name),
                    format!("{name:?}"),
                ));
            }
        }
        let typed = model.into_optimized().map_err(|e| {
            onnx_err(
                &file,
                format!("cannot type/optimise with the manifest's shapes: {e:#}"),
            )
        })?;
        super::budget::check_facts(&file, &typed, max_tensor_bytes)?;
        for (i, p) in outputs.iter().enumerate() {
            let fact = typed.output_fact(i).map_err(|e| onnx_err(&file, e))?;
            let shape: Option<Vec<usize>> = fact.shape.as_concrete().map(|s| s.to_vec());
            if fact.datum_type != f32::datum_type() || shape.as_deref() != Some(&p.shape[..]) {
                return Err(contract(
                    &file,
                    format!("{field} output {:?}", p.name),
                    format!("f32 {:?}", p.shape),
                    format!("{:?} {:?}", fact.datum_type, fact.shape),
                ));
            }
        }
        let plan: Arc<Plan> = typed.into_runnable().map_err(|e| onnx_err(&file, e))?;
        let state = plan.spawn().map_err(|e| onnx_err(&file, e))?;
        let inputs = inputs
            .iter()
            .map(|p| Tensor::zero::<f32>(&p.shape).map(Arc::new))
            .collect::<TractResult<Vec<_>>>()
            .map_err(|e| onnx_err(&file, e))?;
        Ok(Net {
            file,
            state,
            inputs,
            threads: Threads::default(),
        })
    }

    pub fn file(&self) -> &str {
        &self.file
    }

    /// Run under `threads` from now on (see [`Threads`]).
    pub fn set_threads(&mut self, threads: Threads) {
        self.threads = threads;
    }

    /// The thread count runs use.
    pub fn threads(&self) -> usize {
        self.threads.count()
    }

    /// Write input `i` in place. `f` gets the tensor's f32 buffer.
    pub fn write_input(&mut self, i: usize, f: impl FnOnce(&mut [f32])) -> Result<(), BundleError> {
        let slot = &mut self.inputs[i];
        if Arc::get_mut(slot).is_none() {
            // Someone (a previous run's output) still holds it: make our own once.
            let fresh = in_tract(|| slot.as_ref().clone());
            *slot = Arc::new(fresh);
        }
        let t =
            Arc::get_mut(slot).ok_or_else(|| onnx_err(&self.file, "input tensor still shared"))?;
        let mut view = t
            .try_as_plain_ram_mut()
            .map_err(|e| onnx_err(&self.file, e))?;
        let s = view
            .as_slice_mut::<f32>()
            .map_err(|e| onnx_err(&self.file, e))?;
        f(s);
        Ok(())
    }

    /// Run with the first `first` written inputs followed by `fed` (the state fed back
    /// from the previous run, in input order). Returns tract's outputs.
    pub fn run(&mut self, first: usize, fed: &[TValue]) -> Result<TVec<TValue>, BundleError> {
        let file = &self.file;
        let inputs = &self.inputs;
        let state = &mut self.state;
        let threads = &self.threads;
        in_tract(|| {
            let mut v: TVec<TValue> = TVec::with_capacity(first + fed.len());
            for t in &inputs[..first] {
                v.push(TValue::from_const(t.clone()));
            }
            v.extend(fed.iter().cloned());
            threads.scope(|| state.run(v))
        })
        .map_err(|e| BundleError::Run {
            file: file.clone(),
            what: format!("{e:#}"),
        })
    }

    /// Wall time per node over `runs` runs with the written inputs and `fed` (for `armpilot
    /// bench --profile`; allocates): `(node name, op name, total)`, largest first.
    pub fn profile(
        &mut self,
        first: usize,
        fed: &[TValue],
        runs: usize,
    ) -> Result<Vec<(String, String, std::time::Duration)>, BundleError> {
        let mut times: Vec<Option<(String, String, std::time::Duration)>> = Vec::new();
        for _ in 0..runs {
            let mut v: TVec<TValue> = TVec::with_capacity(first + fed.len());
            for t in &self.inputs[..first] {
                v.push(TValue::from_const(t.clone()));
            }
            v.extend(fed.iter().cloned());
            let threads = self.threads.clone();
            let state = &mut self.state;
            threads
                .scope(|| {
                    state.run_plan_with_eval(v, |ctx, op_state, node, input| {
                        let t = std::time::Instant::now();
                        let r = tract_onnx::tract_core::plan::eval(ctx, op_state, node, input);
                        if times.len() <= node.id {
                            times.resize(node.id + 1, None);
                        }
                        let e = times[node.id].get_or_insert_with(|| {
                            (
                                node.name.clone(),
                                node.op.name().to_string(),
                                Default::default(),
                            )
                        });
                        e.2 += t.elapsed();
                        r
                    })
                })
                .map_err(|e| BundleError::Run {
                    file: self.file.clone(),
                    what: format!("{e:#}"),
                })?;
        }
        let mut out: Vec<_> = times.into_iter().flatten().collect();
        out.sort_by_key(|r| std::cmp::Reverse(r.2));
        Ok(out)
    }

    /// A zero tensor of `shape`, as a value to feed.
    pub fn zeros(&self, shape: &[usize]) -> Result<TValue, BundleError> {
        Tensor::zero::<f32>(shape)
            .map(|t| t.into_tvalue())
            .map_err(|e| onnx_err(&self.file, e))
    }
}

/// The f32 contents of an output.
pub(crate) fn as_f32<'a>(file: &str, v: &'a TValue) -> Result<&'a [f32], BundleError> {
    let t: &'a Tensor = v;
    t.try_as_plain_ram()
        .and_then(|view| view.as_slice::<f32>())
        .map_err(|e| onnx_err(file, e))
}
