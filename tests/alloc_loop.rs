//! The counting allocator over the whole control loop on the simulated board: zero
//! allocations of our own per tick; tract's and the devices' own are counted apart.

use armpilot::alloc_probe::{AllocCounts, CountingAlloc};
use armpilot::buttons::ButtonEvent;
use armpilot::clock::Clock;
use armpilot::runtime::simboard::{open_sim, sim_board_config};
use armpilot::runtime::{Runtime, TickOutcome};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

/// A logger that formats every record into a preallocated buffer, so the log lines the
/// loop emits (the periodic summary) are formatted here and their cost is counted.
struct Sink {
    buf: Mutex<String>,
    lines: AtomicUsize,
}

impl log::Log for Sink {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        use std::fmt::Write;
        let mut b = self.buf.lock().unwrap();
        b.clear();
        let _ = write!(b, "{}", r.args());
        self.lines.fetch_add(1, Ordering::Relaxed);
    }
    fn flush(&self) {}
}

static SINK: OnceLock<Sink> = OnceLock::new();

#[test]
fn running_ticks_allocate_nothing_of_ours() {
    let sink = SINK.get_or_init(|| Sink {
        buf: Mutex::new(String::with_capacity(64 * 1024)),
        lines: AtomicUsize::new(0),
    });
    log::set_logger(sink).unwrap();
    log::set_max_level(log::LevelFilter::Info);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The seeded bundle, one whose controller takes the arm's pose each tick, and the
    // shipped trained default (pose and last-motion inputs, a context graph).
    for (dir, pose) in [
        (root.join("tests/fixtures/seeded"), false),
        (root.join("tests/fixtures/pose-bundle"), true),
        (root.join("models/default"), true),
    ] {
        ticks_allocate_nothing(sink, &dir, pose);
    }
}

fn ticks_allocate_nothing(sink: &Sink, dir: &Path, pose: bool) {
    let mut board = sim_board_config().unwrap();
    // The flight recorder on: filling its ring each tick must not allocate either.
    let flight = tempfile::tempdir().unwrap();
    board.recorder.seconds = 5.0;
    board.recorder.dir = flight.path().to_path_buf();
    let b =
        armpilot::pipeline::prepare(&board, dir, armpilot::pipeline::Origin::CommandLine).unwrap();
    assert_eq!(
        b.policy().wants_pose(),
        pose,
        "{}: pose block",
        dir.display()
    );
    let (dev, _sim) = open_sim(
        &board,
        &[(Duration::from_millis(500), ButtonEvent::Task(0))],
        false,
    )
    .unwrap();
    let mut rt = Runtime::new(board, b, dev).unwrap();
    rt.start().unwrap();
    let clock = rt.devices().clock.clone();
    // Into the task, past the first (warm-up) ticks.
    while clock.now() < Duration::from_secs(2) {
        rt.tick().unwrap();
        clock.sleep_until(rt.next_deadline());
    }
    let mut commanded = 0;
    let mut worst = 0;
    let mut tract = 0;
    let lines = sink.lines.load(Ordering::Relaxed);
    // 12 s at 4 Hz: the window spans the 10 s latency summary.
    for _ in 0..48 {
        let before = AllocCounts::now();
        let o = rt.tick().unwrap();
        let d = AllocCounts::now().since(before);
        worst = worst.max(d.ours);
        tract += d.tract;
        commanded += usize::from(o == TickOutcome::Commanded);
        clock.sleep_until(rt.next_deadline());
    }
    assert!(commanded >= 46, "only {commanded} of 48 ticks commanded");
    assert!(
        sink.lines.load(Ordering::Relaxed) > lines,
        "the periodic summary was logged in the window"
    );
    assert_eq!(
        worst,
        0,
        "{}: a tick allocated {worst} times in our own code",
        dir.display()
    );
    assert!(
        tract > 0,
        "tract's allocations must be seen (is the probe installed?)"
    );
    rt.stop().unwrap();
}
