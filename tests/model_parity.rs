//! tract vs the onnxruntime golden vectors committed with the seeded test bundle
//! (`tests/fixtures/seeded`) and with the shipped, trained default (`models/default`).

use armpilot::model::Bundle;
use std::path::Path;

fn default_bundle() -> Bundle {
    Bundle::open(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/seeded")
            .as_path(),
    )
    .expect("seeded bundle opens")
}

#[test]
fn the_shipped_default_replays_its_golden_vectors_and_says_what_it_learned() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let mut b = Bundle::open(&dir).expect("models/default opens");
    let report = b
        .check_golden()
        .expect("models/default: golden vectors match");
    assert!(report.rows.iter().any(|r| r.0 == "rollout mu" && r.1 >= 20));
    for (what, n, err) in &report.rows {
        assert!(*err <= 1e-4, "{what}: {n} cases, max abs error {err}");
    }
    let m = &b.manifest().model;
    assert!(
        m.description.contains("trained") && !m.description.contains("untrained"),
        "models/default must be the trained network and say so: {}",
        m.description
    );
}

#[test]
fn golden_vectors_match_within_1e4() {
    let mut b = default_bundle();
    let report = b.check_golden().expect("golden vectors match");
    let names: Vec<&str> = report.rows.iter().map(|r| r.0.as_str()).collect();
    for want in [
        "encoder mean",
        "step mu",
        "step state",
        "rollout mu",
        "rollout sigma",
        "rollout alpha",
        "rollout final state",
    ] {
        assert!(names.contains(&want), "report lacks {want}: {names:?}");
    }
    let rollout = report.rows.iter().find(|r| r.0 == "rollout mu").unwrap();
    assert!(rollout.1 >= 20, "rollout has only {} steps", rollout.1);
    for (what, n, err) in &report.rows {
        assert!(*err <= 1e-4, "{what}: {n} cases, max abs error {err}");
    }
}

#[test]
fn encoder_output_depends_on_the_image() {
    let mut b = default_bundle();
    let n = b.encoder.image_len();
    let mut a = vec![0.0; b.encoder.latent_len()];
    let mut c = a.clone();
    b.encoder.encode(&vec![0.1; n], &mut a).unwrap();
    b.encoder.encode(&vec![-0.4; n], &mut c).unwrap();
    assert!(a.iter().zip(&c).any(|(x, y)| (x - y).abs() > 1e-3));
    assert!(
        b.encoder.encode(&vec![0.0; n - 1], &mut a).is_err(),
        "wrong image size is an error"
    );
}
