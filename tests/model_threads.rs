//! `control.model_threads`: the models give bit for bit the outputs of one thread on 2
//! and 3 threads, the pool really does the encoder's work, and a count out of range is
//! refused naming the field.

use armpilot::board::BoardConfig;
use armpilot::model::manifest::MAX_JOINTS;
use armpilot::model::{Bundle, MAX_MODEL_THREADS};
use armpilot::policy::Policy;
use std::path::Path;

fn bundle(threads: usize) -> Bundle {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let mut b = Bundle::open(&dir).expect("seeded bundle opens");
    b.set_threads(threads).expect("threads start");
    assert_eq!(b.threads(), threads);
    b
}

/// A picture that is not flat (every product sees varied values).
fn image(len: usize, k: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 7919 + k * 104_729) % 255) as f32 / 127.5 - 1.0)
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn golden_vectors_replay_on_two_and_three_threads() {
    for t in [2, 3] {
        let mut b = bundle(t);
        let r = b.check_golden().expect("golden vectors match");
        assert!(
            r.rows.iter().all(|row| row.2 <= r.tolerance),
            "{t} threads: {:?}",
            r.rows
        );
    }
}

fn latents_and_sampled_joints_are_bit_for_bit_those_of_one_thread() {
    let mut one = bundle(1);
    let n = one.encoder.image_len();
    let mut want = vec![0.0; one.encoder.latent_len()];
    one.encoder.encode(&image(n, 0), &mut want).unwrap();
    for t in [2, 3] {
        let mut b = bundle(t);
        let mut got = vec![0.0; b.encoder.latent_len()];
        b.encoder.encode(&image(n, 0), &mut got).unwrap();
        assert_eq!(bits(&got), bits(&want), "latent on {t} threads");
    }
    // A whole sampled sequence: the sampler sees the same mixtures, so draws the same.
    let mut p1 = Policy::new(one, 1.0, 7);
    let mut p2 = Policy::new(bundle(2), 1.0, 7);
    p1.reset(1).unwrap();
    p2.reset(1).unwrap();
    let (mut y1, mut y2) = ([0.0f32; MAX_JOINTS], [0.0f32; MAX_JOINTS]);
    for k in 0..6 {
        let img = image(n, k + 1);
        p1.tick(&img, &mut y1).unwrap();
        p2.tick(&img, &mut y2).unwrap();
        assert_eq!(bits(&y1), bits(&y2), "tick {k}");
    }
    assert!(y1[..p1.joints()].iter().any(|y| *y != 0.0));
}

/// CPU time (clock ticks) of this process's threads whose name starts with `prefix`.
fn cpu_ticks_of(prefix: &str) -> (usize, u64) {
    let mut threads = 0;
    let mut ticks = 0;
    for e in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        if !comm.starts_with(prefix) {
            continue;
        }
        threads += 1;
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        // Fields after the ")" closing the name: state is 3rd; utime, stime are 14th, 15th.
        let rest = stat.rsplit_once(')').map(|r| r.1).unwrap_or("");
        let f: Vec<&str> = rest.split_whitespace().collect();
        let t = |i: usize| {
            f.get(i - 3)
                .and_then(|s| s.parse::<u64>().ok())
                .unwrap_or(0)
        };
        ticks += t(14) + t(15);
    }
    (threads, ticks)
}

fn the_pool_runs_part_of_the_encoder() {
    let mut b = bundle(2);
    let n = b.encoder.image_len();
    let img = image(n, 3);
    let mut latent = vec![0.0; b.encoder.latent_len()];
    b.encoder.encode(&img, &mut latent).unwrap();
    // A worker names itself once it first runs, which on a loaded machine may be after
    // the encode above returned: give the pool up to 20 s to show both names.
    let mut seen = cpu_ticks_of("armpilot-model");
    for _ in 0..2000 {
        if seen.0 == 2 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
        seen = cpu_ticks_of("armpilot-model");
    }
    let (threads, before) = seen;
    assert_eq!(
        threads, 2,
        "the pool's two workers are named armpilot-model-N"
    );
    // Encode until the workers have used CPU time (tract hands them tiles of the large
    // convolutions); a pool that is never used stays asleep and this never ends well.
    for _ in 0..2000 {
        for _ in 0..20 {
            b.encoder.encode(&img, &mut latent).unwrap();
        }
        if cpu_ticks_of("armpilot-model").1 > before {
            return;
        }
    }
    panic!("2 model threads: the workers did no work in 40,000 encodes");
}

/// One test, in this order: the pool's workers are counted by name, so no other pool of
/// this binary may be alive meanwhile (tests of one binary run in parallel).
#[test]
fn several_model_threads_do_the_work_and_change_no_output() {
    the_pool_runs_part_of_the_encoder();
    golden_vectors_replay_on_two_and_three_threads();
    latents_and_sampled_joints_are_bit_for_bit_those_of_one_thread();
}

#[test]
fn a_thread_count_out_of_range_is_refused_naming_the_field() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let mut b = Bundle::open(&dir).unwrap();
    for bad in [0, MAX_MODEL_THREADS + 1] {
        let e = b.set_threads(bad).unwrap_err().to_string();
        assert!(e.contains("control.model_threads"), "{e}");
        assert!(e.contains(&format!("{bad} threads")), "{e}");
    }
    assert_eq!(b.threads(), 1, "a refused count changes nothing");
    let text = include_str!("../board/sim.toml");
    for bad in ["0", "65"] {
        let t = text.replace("model_threads = 1", &format!("model_threads = {bad}"));
        assert_ne!(t, text);
        let e = BoardConfig::parse(&t, "sim.toml").unwrap_err().to_string();
        assert!(e.contains("control.model_threads"), "{e}");
    }
    let two = text.replace("model_threads = 1", "model_threads = 2");
    assert_eq!(
        BoardConfig::parse(&two, "sim.toml")
            .unwrap()
            .control
            .model_threads,
        2
    );
}
