//! A head that holds several controllers' mixtures side by side (`mdn.members`): each
//! member's logits normalised on its own, the bias applied over all of them.

mod common;

use armpilot::model::manifest::SigmaActivation;
use armpilot::model::{Bundle, BundleError, MdnParams};
use armpilot::policy::mdn::{Mixture, SampleError};
use armpilot::policy::rng::Rng;

fn params(mu: &[f32], alpha: &[f32]) -> MdnParams {
    let mut p = MdnParams::new(mu.len());
    p.mu[..mu.len()].copy_from_slice(mu);
    p.sigma_raw[..mu.len()].fill(0.05f32.ln());
    p.alpha_logits[..alpha.len()].copy_from_slice(alpha);
    p
}

fn ln(w: &[f64]) -> Vec<f32> {
    w.iter().map(|x| x.ln() as f32).collect()
}

fn close(got: &[f64], want: &[f64]) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() < 1e-6,
            "weight {i}: {g}, expected {w} ({got:?})"
        );
    }
}

#[test]
fn each_member_is_normalised_on_its_own() {
    // Member A: 0.8 / 0.2. Member B: 0.5 / 0.5, its logits shifted by 7 (a softmax does
    // not see a shift; an ensemble that concatenated raw logits would give B all).
    let mut alpha = ln(&[0.8, 0.2]);
    alpha.extend(ln(&[0.5, 0.5]).iter().map(|x| x + 7.0));
    let p = params(&[0.1, 0.2, 0.3, 0.4], &alpha);
    let mut m = Mixture::default();
    Mixture::from_members(&p, SigmaActivation::Exp, 0.0, 2, &mut m).unwrap();
    close(&m.weight[..4], &[0.4, 0.1, 0.25, 0.25]);
    // b = 1: each member's pi squared, then normalised over all four.
    Mixture::from_members(&p, SigmaActivation::Exp, 1.0, 2, &mut m).unwrap();
    let t = 0.64 + 0.04 + 0.25 + 0.25;
    close(&m.weight[..4], &[0.64 / t, 0.04 / t, 0.25 / t, 0.25 / t]);
    // One member: the raw logits' softmax, the shift showing.
    Mixture::from_members(&p, SigmaActivation::Exp, 0.0, 1, &mut m).unwrap();
    assert!(m.weight[2] + m.weight[3] > 0.99, "{:?}", &m.weight[..4]);
}

#[test]
fn one_member_is_from_params_exactly() {
    let mut rng = Rng::new(5);
    let mu: Vec<f32> = (0..50).map(|_| rng.normal() as f32).collect();
    let alpha: Vec<f32> = (0..50).map(|_| 3.0 * rng.normal() as f32).collect();
    let p = params(&mu, &alpha);
    for b in [0.0, 1.0, 3.0, 10.0] {
        let (mut a, mut c) = (Mixture::default(), Mixture::default());
        Mixture::from_params(&p, SigmaActivation::Exp, b, &mut a).unwrap();
        Mixture::from_members(&p, SigmaActivation::Exp, b, 1, &mut c).unwrap();
        assert_eq!(a.weight[..50], c.weight[..50], "b = {b}");
        assert_eq!(a.sigma[..50], c.sigma[..50], "b = {b}");
        assert_eq!(a.mu[..50], c.mu[..50], "b = {b}");
    }
}

#[test]
fn a_member_twice_is_the_member() {
    // [A, A] with any bias: every component at half its weight in A, so the same mixture.
    let mut rng = Rng::new(9);
    let mu: Vec<f32> = (0..20).map(|_| rng.normal() as f32).collect();
    let alpha: Vec<f32> = (0..20).map(|_| 2.0 * rng.normal() as f32).collect();
    let twice = params(
        &[mu.clone(), mu.clone()].concat(),
        &[alpha.clone(), alpha.clone()].concat(),
    );
    let once = params(&mu, &alpha);
    for b in [0.0, 3.0] {
        let (mut a, mut aa) = (Mixture::default(), Mixture::default());
        Mixture::from_params(&once, SigmaActivation::Exp, b, &mut a).unwrap();
        Mixture::from_members(&twice, SigmaActivation::Exp, b, 2, &mut aa).unwrap();
        let halves: Vec<f64> = a.weight[..20].iter().map(|w| w / 2.0).collect();
        close(&aa.weight[..20], &halves);
        close(&aa.weight[20..40], &halves);
        let (m1, v1) = a.moments();
        let (m2, v2) = aa.moments();
        assert!(
            (m1 - m2).abs() < 1e-9 && (v1 - v2).abs() < 1e-9,
            "{m1} {v1} / {m2} {v2}"
        );
    }
}

#[test]
fn members_that_do_not_divide_the_components_are_an_error() {
    let p = params(&[0.0; 5], &[0.0; 5]);
    let mut m = Mixture::default();
    for members in [0, 2, 3] {
        let e = Mixture::from_members(&p, SigmaActivation::Exp, 1.0, members, &mut m)
            .expect_err("5 components cannot be shared by {members}");
        assert_eq!(
            e,
            SampleError::Members {
                members,
                components: 5
            }
        );
        assert!(e.to_string().contains("mdn.members"), "{e}");
    }
}

#[test]
fn the_manifest_checks_members() {
    for (bad, why) in [
        ("members = 3", "50 components, 3 members"),
        ("members = 0", "none"),
        ("members = 10", "over 8"),
    ] {
        let (_t, dir) = common::copy_bundle("tests/fixtures/seeded");
        common::edit_manifest(&dir, |s| {
            s.replace("default_bias = 1.0", &format!("default_bias = 1.0\n{bad}"))
        });
        let e = Bundle::open(&dir).expect_err(why);
        let msg = e.to_string();
        assert!(
            matches!(e, BundleError::Field { ref source, .. } if source.field == "mdn.members"),
            "{why}: {msg}"
        );
        assert!(
            msg.contains("manifest.toml") && msg.contains("evenly"),
            "{why}: {msg}"
        );
    }
    // A divisor of 50 opens (the graph is one network's: the runtime only splits the head).
    let (_t, dir) = common::copy_bundle("tests/fixtures/seeded");
    common::edit_manifest(&dir, |s| {
        s.replace("default_bias = 1.0", "default_bias = 1.0\nmembers = 2")
    });
    assert_eq!(Bundle::open(&dir).unwrap().manifest().mdn.members, 2);
}
