//! `encoder.latched` (format 4): the listed latent dimensions are taken from the task's
//! first tick and held for the rest of it; a task change takes them again; a snapshot
//! carries them (replay restores a mid-task state without taking them anew); the
//! manifest refuses what a runtime could not hold.

mod common;

use armpilot::model::manifest::MAX_JOINTS;
use armpilot::model::{Bundle, BundleError};
use armpilot::policy::Policy;
use common::{copy_bundle, edit_manifest};

const HELD: [usize; 3] = [3, 40, 200];

fn latched(list: &str, format: u32) -> (tempfile::TempDir, std::path::PathBuf) {
    let (tmp, dir) = copy_bundle("tests/fixtures/seeded");
    edit_manifest(&dir, |s| {
        s.replace("format_version = 3", &format!("format_version = {format}"))
            .replace(
                "latent_size = 256",
                &format!("latent_size = 256\nlatched = {list}"),
            )
    });
    (tmp, dir)
}

fn policy(dir: &std::path::Path) -> Policy {
    Policy::new(Bundle::open(dir).unwrap(), 1.0, 7)
}

/// Two different pictures: a grey one and a ramp.
fn images(n: usize) -> (Vec<f32>, Vec<f32>) {
    let ramp = (0..n).map(|i| (i % 251) as f32 / 125.0 - 1.0).collect();
    (vec![0.25f32; n], ramp)
}

#[test]
fn the_latched_dimensions_hold_the_first_ticks_values_until_the_task_changes() {
    let (_t, dir) = latched("[3, 40, 200]", 4);
    let mut p = policy(&dir);
    let mut plain = policy(&copy_bundle("tests/fixtures/seeded").1);
    let (a, b) = images(p.image_len());
    plain.reset(0).unwrap();
    plain.encode(&a).unwrap();
    let za = plain.latent().to_vec();
    plain.encode(&b).unwrap();
    let zb = plain.latent().to_vec();
    assert!(
        HELD.iter().any(|&d| za[d] != zb[d]),
        "the two pictures must differ there"
    );

    p.reset(0).unwrap();
    let mut y = [0.0f32; MAX_JOINTS];
    p.tick(&a, &mut y).unwrap();
    assert_eq!(
        p.latent(),
        &za[..],
        "the first tick: the picture's own latent"
    );
    p.tick(&b, &mut y).unwrap();
    for (d, (&got, (&first, &now))) in p.latent().iter().zip(za.iter().zip(&zb)).enumerate() {
        let want = if HELD.contains(&d) { first } else { now };
        assert_eq!(got.to_bits(), want.to_bits(), "dimension {d}");
    }
    p.reset(1).unwrap(); // a new task looks at the table again
    p.tick(&b, &mut y).unwrap();
    assert_eq!(p.latent(), &zb[..]);
}

#[test]
fn a_snapshot_carries_the_held_values_and_a_restored_policy_keeps_them() {
    let (_t, dir) = latched("[3, 40, 200]", 4);
    let mut p = policy(&dir);
    let (a, b) = images(p.image_len());
    let mut y = [0.0f32; MAX_JOINTS];
    let mut snap = p.new_snapshot();
    p.reset(2).unwrap();
    p.snapshot_into(&mut snap).unwrap();
    assert!(
        snap.lstm.iter().all(|v| *v == 0.0),
        "a task's start is all zeros"
    );
    p.tick(&a, &mut y).unwrap();
    p.snapshot_into(&mut snap).unwrap();
    let n = snap.lstm.len();
    assert_eq!(snap.lstm[n - 1], 1.0, "taken");
    assert_eq!(&snap.lstm[n - 4..n - 1], &HELD.map(|d| p.latent()[d])[..]);

    let mut q = policy(&dir);
    q.restore(&snap).unwrap();
    let (mut y1, mut y2) = ([0.0f32; MAX_JOINTS], [0.0f32; MAX_JOINTS]);
    p.tick(&b, &mut y1).unwrap();
    q.tick(&b, &mut y2).unwrap();
    assert_eq!(
        y1, y2,
        "restored mid-task: the same decision on the next picture"
    );
    assert_eq!(
        p.latent(),
        q.latent(),
        "the held values, not the new picture's"
    );
}

#[test]
fn the_manifest_refuses_latched_dimensions_it_cannot_hold() {
    for (list, format, want) in [
        ("[3, 40]", 3, "format_version 4 or later"),
        ("[40, 3]", 4, "ascending latent dimensions"),
        ("[3, 256]", 4, "each below encoder.latent_size 256"),
        ("[3, 3]", 4, "ascending"),
    ] {
        let (_t, dir) = latched(list, format);
        let e = Bundle::open(&dir).unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            matches!(e, BundleError::Field { ref source, .. } if source.field == "encoder.latched"),
            "{list}: {msg}"
        );
        assert!(
            msg.contains(want) && msg.contains("manifest.toml"),
            "{list}: {msg}"
        );
    }
    let many: Vec<String> = (0..65).map(|d| d.to_string()).collect();
    let (_t, dir) = latched(&format!("[{}]", many.join(", ")), 4);
    let msg = format!("{:#}", Bundle::open(&dir).unwrap_err());
    assert!(msg.contains("at most 64 of them"), "{msg}");
}
