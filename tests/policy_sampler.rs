//! The mixture sampler and the paper's bias b.

use armpilot::model::MdnParams;
use armpilot::model::manifest::SigmaActivation;
use armpilot::policy::mdn::{Mixture, SampleError};
use armpilot::policy::rng::Rng;

fn params(mu: &[f32], sigma: &[f32], alpha: &[f32]) -> MdnParams {
    let mut p = MdnParams::new(mu.len());
    p.mu[..mu.len()].copy_from_slice(mu);
    for (i, s) in sigma.iter().enumerate() {
        p.sigma_raw[i] = s.ln(); // exp activation: sigma_raw = ln(sigma)
    }
    p.alpha_logits[..alpha.len()].copy_from_slice(alpha);
    p
}

#[test]
fn unbiased_samples_follow_the_mixture() {
    // Three components with weights 0.2 / 0.5 / 0.3 and separated means.
    let w = [0.2f32, 0.5, 0.3];
    let logits: Vec<f32> = w.iter().map(|x| x.ln()).collect();
    let p = params(&[-1.0, 0.5, 2.0], &[0.1, 0.2, 0.15], &logits);
    let mut m = Mixture::default();
    Mixture::from_params(&p, SigmaActivation::Exp, 0.0, &mut m).unwrap();
    for (got, want) in m.weight.iter().zip(w) {
        assert!((got - f64::from(want)).abs() < 1e-6);
    }
    let (mean, var) = m.moments();
    let mut rng = Rng::new(42);
    let n = 100_000;
    let (mut s, mut s2, mut counts) = (0.0f64, 0.0f64, [0usize; 3]);
    for _ in 0..n {
        let y = f64::from(m.sample(&mut rng));
        s += y;
        s2 += y * y;
        // Components are > 8 sigma apart: the nearest mean identifies the component.
        let c = if y < -0.25 {
            0
        } else if y < 1.25 {
            1
        } else {
            2
        };
        counts[c] += 1;
    }
    let em = s / n as f64;
    let ev = s2 / n as f64 - em * em;
    assert!((em - mean).abs() < 0.02, "mean {em} vs {mean}");
    assert!((ev - var).abs() / var < 0.03, "variance {ev} vs {var}");
    for i in 0..3 {
        let f = counts[i] as f64 / n as f64;
        assert!(
            (f - f64::from(w[i])).abs() < 0.01,
            "component {i}: frequency {f}, weight {}",
            w[i]
        );
    }
}

#[test]
fn bias_ten_gives_the_heaviest_mean() {
    let p = params(
        &[0.3, 0.71, 0.9, 0.5],
        &[0.05, 0.08, 0.02, 0.5],
        &[0.1, 1.0, 0.3, -0.2],
    );
    let mut m = Mixture::default();
    Mixture::from_params(&p, SigmaActivation::Exp, 10.0, &mut m).unwrap();
    assert_eq!(m.heaviest(), 1);
    let mut rng = Rng::new(1);
    for _ in 0..1000 {
        let y = m.sample(&mut rng);
        assert!((y - 0.71).abs() < 1e-3, "sample {y}");
    }
}

#[test]
fn bias_sharpens_and_never_widens() {
    // A wide component (sigma 3 > 1): the paper's sigma^(1+b) alone would widen it.
    let p = params(&[0.0, 1.0], &[3.0, 0.2], &[0.0, 0.0]);
    let mut m0 = Mixture::default();
    let mut m1 = Mixture::default();
    Mixture::from_params(&p, SigmaActivation::Exp, 0.0, &mut m0).unwrap();
    Mixture::from_params(&p, SigmaActivation::Exp, 1.0, &mut m1).unwrap();
    for i in 0..2 {
        assert!(
            m1.sigma[i] < m0.sigma[i],
            "component {i}: {} !< {}",
            m1.sigma[i],
            m0.sigma[i]
        );
    }
    assert!((m0.sigma[0] - 3.0).abs() < 1e-6, "b = 0 leaves sigma alone");
    // The paper's formula where it is the sharper one (sigma < 1/e): 0.2, b = 1 -> 0.04.
    assert!((m1.sigma[1] - 0.04).abs() < 1e-6, "{}", m1.sigma[1]);
    // Graves' bound for the wide one: 3 e^-1.
    assert!(
        (m1.sigma[0] - 3.0 * (-1f64).exp()).abs() < 1e-6,
        "{}",
        m1.sigma[0]
    );
}

#[test]
fn softplus_activation() {
    let mut p = MdnParams::new(1);
    p.sigma_raw[0] = 0.0;
    let mut m = Mixture::default();
    Mixture::from_params(&p, SigmaActivation::Softplus, 0.0, &mut m).unwrap();
    assert!((m.sigma[0] - 2f64.ln()).abs() < 1e-9);
    p.sigma_raw[0] = 80.0; // no overflow
    Mixture::from_params(&p, SigmaActivation::Softplus, 0.0, &mut m).unwrap();
    assert!((m.sigma[0] - 80.0).abs() < 1e-9);
}

#[test]
fn non_finite_parameters_are_errors_not_nan_joints() {
    let good = params(&[0.5, 0.6], &[0.1, 0.1], &[0.0, 0.0]);
    let mut m = Mixture::default();
    for (what, edit) in [
        (
            "mu",
            Box::new(|p: &mut MdnParams| p.mu[1] = f32::NAN) as Box<dyn Fn(&mut MdnParams)>,
        ),
        (
            "sigma_raw",
            Box::new(|p: &mut MdnParams| p.sigma_raw[0] = f32::INFINITY),
        ),
        (
            "alpha_logits",
            Box::new(|p: &mut MdnParams| p.alpha_logits[1] = f32::NEG_INFINITY),
        ),
    ] {
        let mut p = good.clone();
        edit(&mut p);
        match Mixture::from_params(&p, SigmaActivation::Exp, 1.0, &mut m) {
            Err(SampleError::NonFinite { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{what}: expected NonFinite, got {other:?}"),
        }
    }
    // A huge raw sigma overflows exp: also an error.
    let mut p = good.clone();
    p.sigma_raw[0] = 1000.0;
    assert!(Mixture::from_params(&p, SigmaActivation::Exp, 0.0, &mut m).is_err());
}
