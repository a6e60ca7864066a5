//! Bundle format 3: the context graph (`[controller.context]`), run once a tick.
//!
//! The seeded bundle (`tests/fixtures/seeded`) is format 3; `tests/fixtures/pose-bundle` is format 2 and still
//! replays (`tests/pose_golden.rs`). Here: a context in a bundle that does not declare
//! it, or the step graph without it, is refused by field; the context depends on the
//! tick-constant blocks only; a step before the tick's context is an error, not a stale
//! answer.

mod common;

use armpilot::model::{Bundle, BundleError, MdnParams};
use std::path::Path;

use common::edit_manifest;

fn copy_default() -> (tempfile::TempDir, std::path::PathBuf) {
    common::copy_bundle("tests/fixtures/seeded")
}

const CONTEXT_TABLE: &str = "[controller.context]";

fn field_of(e: &BundleError) -> Option<&str> {
    match e {
        BundleError::Field { source, .. } => Some(&source.field),
        _ => None,
    }
}

#[test]
fn the_default_bundle_is_format_3_and_replays_its_golden_vectors() {
    let mut b = Bundle::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded"))
        .expect("the seeded bundle opens");
    assert_eq!(b.manifest().format_version, 3);
    assert!(b.controller.has_context());
    let r = b.check_golden().expect("golden vectors replay");
    assert!(r.rows.iter().any(|(w, n, _)| w == "rollout mu" && *n > 0));
}

#[test]
fn a_context_in_a_format_2_manifest_is_refused_by_field() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        s.replace("format_version = 3", "format_version = 2")
    });
    let e = Bundle::open(&dir).expect_err("format 2 with a context");
    assert_eq!(field_of(&e), Some("controller.context"), "{e}");
    assert!(e.to_string().contains("format_version 3"), "{e}");
}

#[test]
fn a_format_3_step_graph_without_its_context_table_is_refused_naming_the_input() {
    let (_t, dir) = copy_default();
    edit_manifest(&dir, |s| {
        let at = s.find(CONTEXT_TABLE).unwrap();
        let end = at + s[at..].find("\n\n").unwrap();
        format!("{}{}", &s[..at], &s[end + 2..])
    });
    let e = Bundle::open(&dir).expect_err("the step graph takes a context input");
    let msg = e.to_string();
    assert!(
        matches!(e, BundleError::Contract { .. }) && msg.contains("controller.onnx"),
        "{msg}"
    );
}

#[test]
fn context_fields_are_checked() {
    for (from, to, field) in [
        (
            "size = 1200",
            "size = 1201",
            None, // the graph's shape disagrees: a contract error naming the size
        ),
        ("size = 1200", "size = 0", Some("controller.context.size")),
        (
            "output = \"context\"",
            "output = \"h0\"",
            Some("controller.context.output"),
        ),
        (
            "file = \"context.onnx\"",
            "file = \"controller.onnx\"",
            Some("controller.context.file"),
        ),
        (
            "file = \"context.onnx\"",
            "file = \"other.onnx\"",
            Some("files"),
        ),
    ] {
        let (_t, dir) = copy_default();
        edit_manifest(&dir, |s| {
            let at = s.find(CONTEXT_TABLE).unwrap();
            let (head, tail) = s.split_at(at);
            format!("{head}{}", tail.replacen(from, to, 1))
        });
        let e = Bundle::open(&dir).expect_err(to);
        let msg = e.to_string();
        match field {
            Some(f) => assert_eq!(field_of(&e), Some(f), "{to}: {msg}"),
            None => assert!(
                matches!(e, BundleError::Contract { .. }) && msg.contains("context.size = 1201"),
                "{to}: {msg}"
            ),
        }
    }
}

/// One step from a zero state, its context taken from `context_from`.
fn step_after(b: &mut Bundle, context_from: &[f32], step_with: &[f32]) -> MdnParams {
    let mut out = MdnParams::new(b.controller.components());
    b.controller.reset();
    b.controller.begin_tick(context_from).unwrap();
    b.controller.step(step_with, &mut out).unwrap();
    out
}

#[test]
fn the_context_reads_only_the_blocks_that_hold_within_a_tick() {
    let mut b = Bundle::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded"))
        .expect("opens");
    let n = b.controller.feature_len();
    // latent 256, task 5, prev_joint 1, joint one-hot 6
    let mut f: Vec<f32> = (0..n)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let a = step_after(&mut b, &f, &f);
    // Another prev_joint and joint index when the context is taken: the same step.
    let mut g = f.clone();
    g[261] = 0.9;
    g[262..268].fill(0.0);
    g[265] = 1.0;
    let same = step_after(&mut b, &g, &f);
    assert_eq!(a.mu(), same.mu());
    assert_eq!(a.alpha_logits(), same.alpha_logits());
    // Another latent: another context, another step.
    f[3] += 0.5;
    let other = step_after(&mut b, &f, &f);
    assert_ne!(a.mu(), other.mu());
}

#[test]
fn a_step_before_the_ticks_context_is_an_error() {
    let mut b = Bundle::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded"))
        .expect("opens");
    let f = vec![0.1; b.controller.feature_len()];
    let mut out = MdnParams::new(b.controller.components());
    let e = b.controller.step(&f, &mut out).expect_err("no context yet");
    assert!(e.to_string().contains("begin_tick"), "{e}");
    b.controller.begin_tick(&f).unwrap();
    b.controller.step(&f, &mut out).unwrap();
    // A reset (new task) needs a new context too.
    b.controller.reset();
    assert!(b.controller.step(&f, &mut out).is_err());
    let short = vec![0.1; 3];
    let e = b.controller.begin_tick(&short).expect_err("wrong length");
    assert!(e.to_string().contains("features expected"), "{e}");
}
