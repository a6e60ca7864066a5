//! Dependencies point one way (see `src/lib.rs`): a forbidden import fails this test, with
//! the file, the line and the rule it breaks.
//!
//! Bottom to top: shared types (`clock`, `field`, `frame`, `alloc_probe`, `rng`) → the model layer
//! (`model`, `policy`) and the devices (`camera`, `servo`, `buttons`), which know nothing of
//! each other → `sim` (the simulated devices) → `board` (config, fit), `dataset` → `pipeline` →
//! `store` → `runtime` → `eval` → `record` → the binary (`main.rs`, `cli`, `logger`).

use std::path::{Path, PathBuf};

const ALL: &[&str] = &[
    "alloc_probe",
    "board",
    "buttons",
    "camera",
    "cli",
    "clock",
    "config",
    "dataset",
    "eval",
    "field",
    "frame",
    "logger",
    "model",
    "pipeline",
    "policy",
    "record",
    "rng",
    "runtime",
    "servo",
    "sim",
    "store",
    "teleop",
];

/// (files under this path, the crate modules they may name).
fn rules() -> Vec<(&'static str, Vec<&'static str>)> {
    let shared = vec!["clock", "field", "frame", "alloc_probe", "rng"];
    let with = |extra: &[&'static str]| {
        let mut v = shared.clone();
        v.extend_from_slice(extra);
        v
    };
    vec![
        ("clock.rs", with(&[])),
        ("field.rs", with(&[])),
        ("frame", with(&[])),
        ("frame.rs", with(&[])),
        ("alloc_probe.rs", with(&[])),
        ("rng.rs", with(&[])),
        ("model", with(&["model"])),
        ("policy", with(&["model", "policy"])),
        ("camera", with(&["camera"])),
        ("servo", with(&["servo"])),
        ("buttons", with(&["buttons"])),
        ("teleop", with(&["teleop", "servo"])),
        ("sim", with(&["sim", "camera", "servo", "buttons"])),
        (
            "board",
            with(&["board", "model", "camera", "servo", "buttons", "teleop"]),
        ),
        ("dataset", with(&["dataset", "servo"])),
        (
            "pipeline.rs",
            with(&["pipeline", "board", "model", "policy", "camera", "servo"]),
        ),
        (
            "store",
            with(&["store", "pipeline", "board", "model", "policy"]),
        ),
        (
            "runtime",
            with(&[
                "runtime", "store", "pipeline", "board", "dataset", "model", "policy", "camera",
                "servo", "buttons", "sim",
            ]),
        ),
        (
            "eval",
            with(&[
                "eval", "runtime", "store", "pipeline", "board", "dataset", "model", "policy",
                "camera", "servo", "buttons", "sim",
            ]),
        ),
        (
            "record",
            with(&[
                "record", "eval", "runtime", "store", "pipeline", "board", "dataset", "model",
                "policy", "camera", "servo", "buttons", "sim", "teleop",
            ]),
        ),
    ]
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// A line without its `//` comment and without the contents of string literals.
fn code_of(line: &str) -> String {
    let mut out = String::new();
    let (mut in_str, mut prev) = (false, ' ');
    let chars: Vec<char> = line.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        if !in_str && c == '/' && chars.get(i + 1) == Some(&'/') {
            break;
        }
        if c == '"' && prev != '\\' {
            in_str = !in_str;
            out.push(c);
        } else if !in_str {
            out.push(c);
        }
        prev = c;
    }
    out
}

/// Every `crate::NAME` on a code line (comments and strings skipped).
fn crate_refs(text: &str) -> Vec<(usize, String)> {
    let mut refs = vec![];
    for (i, line) in text.lines().enumerate() {
        let code = code_of(line);
        let mut rest = code.as_str();
        while let Some(k) = rest.find("crate::") {
            let tail = &rest[k + 7..];
            let name: String = tail
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            refs.push((i + 1, name));
            rest = tail;
        }
    }
    refs
}

#[test]
fn imports_point_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = vec![];
    rust_files(&src, &mut files);
    let rules = rules();
    let mut broken = vec![];
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap().to_string_lossy().to_string();
        let top = rel.split('/').next().unwrap().to_string();
        let text = std::fs::read_to_string(f).unwrap();
        if top == "main.rs" || top == "cli" || top == "logger.rs" {
            continue; // the binary: may use everything
        }
        // The library never reaches into the binary, nor uses anyhow.
        for (n, line) in text.lines().enumerate() {
            let code = code_of(line);
            if code.contains("anyhow") || code.contains("armpilot::") {
                broken.push(format!(
                    "src/{rel}:{}: library code names anyhow or armpilot::",
                    n + 1
                ));
            }
        }
        let Some((_, allowed)) = rules.iter().find(|(p, _)| *p == top) else {
            assert!(top == "lib.rs", "src/{rel}: no layering rule for {top}");
            continue;
        };
        checked += 1;
        for (line, name) in crate_refs(&text) {
            assert!(
                ALL.contains(&name.as_str()),
                "src/{rel}:{line}: crate::{name} is not a module this test knows"
            );
            if !allowed.contains(&name.as_str()) {
                broken.push(format!(
                    "src/{rel}:{line}: crate::{name} (src/{top} may name only {allowed:?})"
                ));
            }
        }
    }
    assert!(
        checked > 50,
        "only {checked} files checked: the walk is broken"
    );
    assert!(
        broken.is_empty(),
        "imports against the layering:\n{}",
        broken.join("\n")
    );
}

#[test]
fn the_checker_sees_a_forbidden_import() {
    // The checker itself: a model file naming the camera is caught, a comment is not.
    let refs = crate_refs(
        "use crate::camera::FrameBuf;\n// see crate::servo\nlet s = \"crate::sim\"; crate::clock::x();",
    );
    assert_eq!(
        refs,
        vec![(1, "camera".to_string()), (3, "clock".to_string())]
    );
    let (_, allowed) = rules().into_iter().find(|(p, _)| *p == "model").unwrap();
    assert!(!allowed.contains(&"camera") && !allowed.contains(&"board"));
}
