//! The controller's memory kept to a training window's length:
//! `Policy::set_state_horizon` (restart every N ticks, as a training window starting
//! mid-episode does) and `Policy::set_state_window` (every tick from a zeroed memory after
//! replaying the last N - 1 ticks). Each is checked bit for bit against a policy put in
//! the state it should reach (a snapshot: the same RNG, a zeroed or carried memory).

use armpilot::model::Bundle;
use armpilot::model::manifest::MAX_JOINTS;
use armpilot::policy::{Policy, Snapshot};

type Joints = [f32; MAX_JOINTS];

fn policy() -> Policy {
    let b = Bundle::open(std::path::Path::new("tests/fixtures/pose-bundle")).unwrap();
    let mut p = Policy::new(b, 1.0, 7);
    p.reset(0).unwrap();
    p
}

/// Tick `k`'s picture and pose (they change from tick to tick).
fn inputs(p: &Policy, k: usize) -> (Vec<f32>, Joints) {
    let image = (0..p.image_len())
        .map(|i| ((i + 13 * k) % 97) as f32 / 97.0 - 0.5)
        .collect();
    (image, [0.6 + 0.02 * k as f32; MAX_JOINTS])
}

fn tick(p: &mut Policy, k: usize) -> Joints {
    let (image, pose) = inputs(p, k);
    p.set_pose(&pose);
    let mut y = [0.0; MAX_JOINTS];
    p.tick(&image, &mut y).unwrap();
    y
}

/// Ticks `from..to`, each with a snapshot taken before it.
fn run(p: &mut Policy, from: usize, to: usize) -> Vec<(Snapshot, Joints)> {
    (from..to)
        .map(|k| {
            let mut s = p.new_snapshot();
            p.snapshot_into(&mut s).unwrap();
            (s, tick(p, k))
        })
        .collect()
}

/// A fresh policy in state `s` with its memory zeroed: what a restart starts from.
fn restarted(s: &Snapshot) -> Policy {
    let mut p = policy();
    let mut z = s.clone();
    z.lstm.fill(0.0);
    z.prev = 0.0;
    p.restore(&z).unwrap();
    p
}

#[test]
fn a_horizon_restarts_the_memory_every_n_ticks_and_only_then() {
    let carried = run(&mut policy(), 0, 7);
    let mut h = policy();
    h.set_state_horizon(3);
    let r = run(&mut h, 0, 7);
    for k in 0..3 {
        assert_eq!(carried[k].1, r[k].1, "tick {k}, before the first restart");
    }
    for k in [3, 6] {
        let mut fresh = restarted(&r[k].0);
        assert_eq!(tick(&mut fresh, k), r[k].1, "tick {k}: a restart");
        assert_ne!(
            carried[k].1, r[k].1,
            "tick {k}: the restart changed nothing"
        );
    }
    // Between restarts the memory carries: tick 4 from tick 3's restart.
    let mut fresh = restarted(&r[3].0);
    tick(&mut fresh, 3);
    assert_eq!(tick(&mut fresh, 4), r[4].1);
}

#[test]
fn a_task_reset_restarts_the_horizon_count() {
    let mut h = policy();
    h.set_state_horizon(2);
    run(&mut h, 0, 1);
    h.reset(0).unwrap();
    // Tick 1 after the reset is not a restart: it carries the reset's tick 0.
    let r = run(&mut h, 0, 2);
    let mut fresh = restarted(&r[0].0);
    tick(&mut fresh, 0);
    assert_eq!(tick(&mut fresh, 1), r[1].1);
}

#[test]
fn a_window_replays_its_ticks_exactly_then_drops_the_oldest_and_a_reset_empties_it() {
    let carried = run(&mut policy(), 0, 5);
    let mut w = policy();
    w.set_state_window(3);
    let r = run(&mut w, 0, 5);
    // Ticks 0-2: the replayed memory is the carried one, bit for bit.
    for k in 0..3 {
        assert_eq!(carried[k].1, r[k].1, "tick {k}, inside the window");
    }
    // Ticks 3-4: tick 0 (then 1) is out of the window, so the memory is not the carried one.
    for k in 3..5 {
        assert_ne!(
            carried[k].1, r[k].1,
            "tick {k}: the window kept its oldest tick"
        );
    }
    // A task change empties the window: the next tick is decided from a zeroed memory.
    w.reset(0).unwrap();
    let again = run(&mut w, 5, 6);
    let mut fresh = restarted(&again[0].0);
    assert_eq!(tick(&mut fresh, 5), again[0].1);
}
