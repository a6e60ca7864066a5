//! A counting global allocator: the policy tick allocates nothing of its own (tract's
//! per-op outputs are counted apart; `armpilot bench` reports them).

use armpilot::alloc_probe::{AllocCounts, CountingAlloc};
use armpilot::model::Bundle;
use armpilot::model::manifest::MAX_JOINTS;
use armpilot::policy::Policy;
use std::path::Path;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

#[test]
fn policy_tick_allocates_only_inside_tract() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let b = Bundle::open(&dir).unwrap();
    let mut p = Policy::new(b, 1.0, 3);
    p.reset(2).unwrap();
    let image = vec![0.25f32; p.image_len()];
    let mut out = [0.0f32; MAX_JOINTS];
    p.tick(&image, &mut out).unwrap(); // warm-up
    let before = AllocCounts::now();
    for _ in 0..10 {
        p.tick(&image, &mut out).unwrap();
    }
    let d = AllocCounts::now().since(before);
    assert_eq!(d.ours, 0, "our code allocated {} times in 10 ticks", d.ours);
    assert!(
        d.tract > 0,
        "the probe must see tract's allocations (is it installed?)"
    );
    assert!(out[..6].iter().all(|y| y.is_finite()));
}

#[test]
fn a_latched_bundles_tick_and_task_change_allocate_only_inside_tract() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let tmp = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), tmp.path().join(e.file_name())).unwrap();
    }
    let m = tmp.path().join("manifest.toml");
    let text = std::fs::read_to_string(&m).unwrap();
    let edited = text
        .replace("format_version = 3", "format_version = 4")
        .replace(
            "latent_size = 256",
            "latent_size = 256\nlatched = [1, 2, 3]",
        );
    assert_ne!(text, edited);
    std::fs::write(&m, edited).unwrap();
    let mut p = Policy::new(Bundle::open(tmp.path()).unwrap(), 1.0, 3);
    p.reset(0).unwrap();
    let image = vec![0.25f32; p.image_len()];
    let mut out = [0.0f32; MAX_JOINTS];
    p.tick(&image, &mut out).unwrap(); // warm-up
    let before = AllocCounts::now();
    for k in 0..10 {
        if k % 4 == 0 {
            p.reset(k % 5).unwrap(); // the latch taken again on the next tick
        }
        p.tick(&image, &mut out).unwrap();
    }
    let d = AllocCounts::now().since(before);
    assert_eq!(d.ours, 0, "our code allocated {} times in 10 ticks", d.ours);
    assert!(out[..6].iter().all(|y| y.is_finite()));
}
