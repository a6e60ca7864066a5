//! Fuzzing on the stable toolchain: every parser that reads outside input, fed mutated
//! copies of valid inputs (bit flips, byte inserts/deletes/repeats, splices, dictionary
//! tokens), each case under `catch_unwind`. A panic fails the test and saves the input to
//! `target/fuzz-crash-<target>.bin`; an `Err` is the expected answer to garbage.
//!
//! `cargo test --test fuzz_inputs` runs a short pass (CI); the long run the issue asks
//! for: `ARMPILOT_FUZZ_ITERS=1000000 cargo test --release --test fuzz_inputs -- --nocapture`
//! (each target prints its executions and rate).

use armpilot::board::BoardConfig;
use armpilot::clock::{Clock, SteppedClock};
use armpilot::model::Manifest;
use armpilot::servo::emulator::Emulator;
use armpilot::servo::protocol;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// `ARMPILOT_FUZZ_ITERS`, else `default` (a tenth of it under emulation: CI's aarch64
/// leg sets `ARMPILOT_RUNNER`).
fn iterations(default: u64) -> u64 {
    let emulated = std::env::var_os("ARMPILOT_RUNNER").is_some();
    std::env::var("ARMPILOT_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if emulated { default / 10 } else { default })
}

/// The project's seeded generator: a failure reproduces with the same iteration count.
struct Rng(armpilot::rng::Rng);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutated copy of a corpus entry.
fn mutate(rng: &mut Rng, corpus: &[Vec<u8>], dict: &[&[u8]]) -> Vec<u8> {
    let mut v = corpus[rng.below(corpus.len())].clone();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(v.len() + 1);
        match rng.below(7) {
            0 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] = rng.next() as u8;
            }
            2 => v.insert(at, rng.next() as u8),
            3 if !v.is_empty() => {
                let end = (at + 1 + rng.below(16)).min(v.len());
                v.drain(at.min(v.len() - 1)..end);
            }
            4 => {
                let d = dict[rng.below(dict.len())];
                v.splice(at..at, d.iter().copied());
            }
            5 => {
                let other = &corpus[rng.below(corpus.len())];
                let from = rng.below(other.len() + 1);
                let len = rng.below(64).min(other.len() - from);
                v.splice(at..at, other[from..from + len].iter().copied());
            }
            _ if !v.is_empty() => {
                // Repeat a run (long numbers, deep nesting, huge lists).
                let from = rng.below(v.len());
                let len = (1 + rng.below(8)).min(v.len() - from);
                let run: Vec<u8> = v[from..from + len].to_vec();
                for _ in 0..rng.below(32) {
                    v.splice(at..at, run.iter().copied());
                }
            }
            _ => {}
        }
    }
    v
}

/// Run `f` on `iters` mutated inputs; panic (with the input saved) if `f` panics.
fn fuzz(
    name: &str,
    seed: u64,
    corpus: Vec<Vec<u8>>,
    dict: &[&[u8]],
    default: u64,
    mut f: impl FnMut(&[u8]),
) {
    let iters = iterations(default);
    let mut rng = Rng(armpilot::rng::Rng::new(seed));
    let t0 = Instant::now();
    for i in 0..iters {
        let input = mutate(&mut rng, &corpus, dict);
        if catch_unwind(AssertUnwindSafe(|| f(&input))).is_err() {
            let path =
                Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz-crash-{name}.bin"));
            std::fs::write(&path, &input).ok();
            panic!(
                "fuzz {name}: iteration {i} panicked; input saved to {}",
                path.display()
            );
        }
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "fuzz {name}: {iters} executions, no crash, {s:.1} s ({:.0}/s)",
        iters as f64 / s
    );
}

fn repo_file(p: &str) -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(p)).unwrap()
}

const TOML_DICT: &[&[u8]] = &[
    b"=",
    b"\"",
    b"[",
    b"]",
    b"[[",
    b"]]",
    b"{",
    b"}",
    b",",
    b"\n",
    b"#",
    b"-1",
    b"1e308",
    b"nan",
    b"inf",
    b"18446744073709551616",
    b"0x",
    b"\"\"\"",
    b"'''",
    b"\\u0000",
    b".",
];

#[test]
fn fuzz_manifest_parser_and_validation() {
    let corpus = vec![repo_file("tests/fixtures/seeded/manifest.toml")];
    fuzz("manifest", 1, corpus, TOML_DICT, 20_000, |b| {
        if let Ok(m) = Manifest::parse(&String::from_utf8_lossy(b)) {
            let _ = m.validate();
            let _ = m.feature_len();
        }
    });
}

#[test]
fn fuzz_board_config_parser() {
    let corpus = vec![repo_file("board/al5d.toml"), repo_file("board/sim.toml")];
    fuzz("board", 2, corpus, TOML_DICT, 20_000, |b| {
        let _ = BoardConfig::parse(&String::from_utf8_lossy(b), "fuzz.toml");
    });
}

const SSC_DICT: &[&[u8]] = &[
    b"#",
    b"P",
    b"T",
    b"S",
    b"Q",
    b"QP",
    b"VER",
    b"\r",
    b"\n",
    b"65535",
    b"-1",
    b"99999999999",
    b"#0P1500",
    b"#31",
    b"STOP",
    b" ",
];

#[test]
fn fuzz_ssc32_request_parser_and_emulator() {
    let corpus: Vec<Vec<u8>> = [
        &b"#0P1500#1P1600T250\r"[..],
        b"Q\r",
        b"QP0QP1QP2\r",
        b"VER\r",
        b"#3P0\r#4 STOP\r",
        b"#0P1500S500#5P2000\r",
    ]
    .iter()
    .map(|s| s.to_vec())
    .collect();
    let clock: Arc<dyn Clock> = Arc::new(SteppedClock::new());
    let mut emu = Emulator::new(clock);
    let mut out = [0u8; 256];
    fuzz("ssc32", 3, corpus, SSC_DICT, 200_000, |b| {
        let _ = protocol::parse_line(b);
        emu.feed(b);
        emu.feed(b"\r");
        while emu.read_output(&mut out) > 0 {}
        // The host side's decoders, on whatever the emulator (or a noisy line) answers.
        let _ = protocol::decode_version(b);
        for &x in b.iter().take(8) {
            let _ = protocol::decode_move_status(x);
            let _ = protocol::decode_pulse_byte(x);
        }
    });
}

#[test]
fn fuzz_golden_index() {
    // The golden table of the seeded manifest with mutated offsets/shapes, over a
    // mutated golden file.
    let manifest = String::from_utf8(repo_file("tests/fixtures/seeded/manifest.toml")).unwrap();
    let golden = repo_file("tests/fixtures/seeded/golden.bin");
    let dir = tempfile::tempdir().unwrap();
    let table = &manifest[manifest.find("[golden]").unwrap()..];
    let corpus = vec![table.as_bytes().to_vec()];
    let head = &manifest[..manifest.find("[golden]").unwrap()];
    let mut rng = Rng(armpilot::rng::Rng::new(99));
    fuzz("golden", 4, corpus, TOML_DICT, 10_000, |b| {
        let text = format!("{head}{}", String::from_utf8_lossy(b));
        let Ok(m) = Manifest::parse(&text) else {
            return;
        };
        let Some(spec) = &m.golden else { return };
        if m.validate().is_err() {
            return;
        }
        // Truncate or extend the data file now and then.
        let n = match rng.below(4) {
            0 => rng.below(golden.len()),
            _ => golden.len(),
        };
        std::fs::write(dir.path().join(&spec.file), &golden[..n]).ok();
        if let Ok(g) = armpilot::model::golden::Golden::read(dir.path(), spec) {
            for t in &spec.tensors {
                let _ = g.get(&t.name);
            }
        }
    });
}

#[test]
fn fuzz_tar_unpacker() {
    use armpilot::store::{InstallOptions, Source, Store};
    // A store on tmpfs when there is one (fsync is cheap there), else in target/.
    let base = if Path::new("/dev/shm").is_dir() {
        tempfile::tempdir_in("/dev/shm").unwrap()
    } else {
        tempfile::tempdir().unwrap()
    };
    let root = base.path().join("store");
    let store = Store::create(&root).unwrap();
    let board = BoardConfig::parse(
        &String::from_utf8(repo_file("board/sim.toml")).unwrap(),
        "sim.toml",
    )
    .unwrap();
    let mut opts = InstallOptions::new(board, "sim.toml");
    opts.max_bytes = 1 << 20;
    // A small tar of the manifest alone (unpacking is what is fuzzed, not the models).
    let mut b = tar::Builder::new(Vec::new());
    let m = repo_file("tests/fixtures/seeded/manifest.toml");
    let mut h = tar::Header::new_gnu();
    h.set_size(m.len() as u64);
    h.set_mode(0o644);
    h.set_cksum();
    b.append_data(&mut h, "manifest.toml", &m[..]).unwrap();
    let tar_bytes = b.into_inner().unwrap();
    let dict: &[&[u8]] = &[
        b"../",
        b"/",
        b"\0",
        b"ustar",
        b"0000777",
        b"99999999999",
        b"L",
        b"x",
    ];
    fuzz("tar", 5, vec![tar_bytes], dict, 5_000, |bytes| {
        let src = Source::Tar {
            label: "fuzz.tar".into(),
            reader: Box::new(std::io::Cursor::new(bytes.to_vec())),
        };
        // Every input is missing models: it must be refused, never installed.
        assert!(store.install(src, &opts).is_err());
        assert!(store.current().is_none());
    });
}
