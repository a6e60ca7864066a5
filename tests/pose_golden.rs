//! The raw-image golden case of a bundle whose controller takes the arm's pose: the case
//! carries its own non-zero pose (`raw.0.pose`), so a manifest that swaps the `pose` and
//! `prev_joint` blocks (the latter zero in a first step) fails `check`, and a pose bundle
//! without that tensor is refused by name.

mod common;

use armpilot::model::Bundle;
use armpilot::pipeline::with_raw_case;
use armpilot::policy::Policy;
use std::path::{Path, PathBuf};

fn copy_fixture() -> (tempfile::TempDir, PathBuf) {
    common::copy_bundle("tests/fixtures/pose-bundle")
}

fn edit_manifest(dir: &Path, from: &str, to: &str) {
    let p = dir.join("manifest.toml");
    let s = std::fs::read_to_string(&p).unwrap();
    assert!(s.contains(from), "the fixture's manifest holds {from}");
    std::fs::write(p, s.replace(from, to)).unwrap();
}

fn raw_case(dir: &Path) -> Result<bool, String> {
    let mut b = Bundle::open(dir).map_err(|e| e.to_string())?;
    let report = b.check_golden().map_err(|e| e.to_string())?;
    let mut policy = Policy::new(b, 1.0, 0);
    with_raw_case(&mut policy, report, dir)
        .map(|r| r.passed())
        .map_err(|e| e.to_string())
}

#[test]
fn the_pose_fixture_passes_its_raw_case() {
    let (_t, dir) = copy_fixture();
    assert_eq!(raw_case(&dir), Ok(true));
}

#[test]
fn a_pose_prev_joint_swap_fails_the_raw_case() {
    let (_t, dir) = copy_fixture();
    edit_manifest(
        &dir,
        r#"features = ["latent", "task", "pose", "prev_joint", "joint_index"]"#,
        r#"features = ["latent", "task", "prev_joint", "pose", "joint_index"]"#,
    );
    let e = raw_case(&dir).expect_err("a swapped pose block must fail the raw-image case");
    assert!(e.contains("raw image"), "{e}");
}

#[test]
fn a_pose_bundle_without_raw_0_pose_is_refused_by_name() {
    let (_t, dir) = copy_fixture();
    let p = dir.join("manifest.toml");
    let s = std::fs::read_to_string(&p).unwrap();
    let kept: Vec<&str> = s
        .lines()
        .filter(|l| !l.contains("name = \"raw.0.pose\""))
        .collect();
    assert!(
        kept.len() < s.lines().count(),
        "the fixture lists raw.0.pose"
    );
    std::fs::write(&p, kept.join("\n")).unwrap();
    let e = raw_case(&dir).expect_err("a pose bundle without raw.0.pose must be refused");
    assert!(e.contains("raw.0.pose"), "{e}");
}
