//! Live reload in the simulated loop: a good bundle swaps in at a tick boundary with no
//! missed tick; a bad one is refused while the old one keeps running.

use armpilot::board::BoardConfig;
use armpilot::buttons::ButtonEvent;
use armpilot::clock::Clock;
use armpilot::pipeline::{self, Origin};
use armpilot::runtime::reload::{LastReload, Reloader};
use armpilot::runtime::simboard::{open_sim, sim_board_config};
use armpilot::runtime::{Runtime, TickOutcome};
use armpilot::store::{InstallOptions, ServiceStatus, Source, Store};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Real time after which a wait is a hang, not a slow machine.
const HANG: Duration = Duration::from_secs(180);

fn copy_default(to: &Path, version: &str) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
    let m = to.join("manifest.toml");
    let s = std::fs::read_to_string(&m)
        .unwrap()
        .replace("version = \"0.1.0\"", &format!("version = \"{version}\""));
    std::fs::write(&m, s).unwrap();
    to.to_path_buf()
}

/// Tick (stepped clock) until `done`; every tick must command. The real-time bound only
/// stops a hang: under qemu (the aarch64 CI) with the machine busy, preparing the new
/// bundle on the reload thread took more than 20 s.
fn tick_until(rt: &mut Runtime, mut done: impl FnMut(&Runtime) -> bool) -> usize {
    let clock = rt.devices().clock.clone();
    let t = Instant::now();
    let mut n = 0;
    while !done(rt) {
        assert!(
            t.elapsed() < HANG,
            "no reload after {n} ticks and {HANG:?}: hung?"
        );
        let o = rt.tick().unwrap();
        assert_eq!(
            o,
            TickOutcome::Commanded,
            "tick {n} of a running task did not command"
        );
        n += 1;
        clock.sleep_until(rt.next_deadline());
        std::thread::sleep(Duration::from_millis(5)); // let the reload thread work
    }
    n
}

/// The status file is written by the reload thread once the loop has handed the old
/// bundle back: wait (real time) until it says what `ok` wants.
fn wait_status(root: &Path, mut ok: impl FnMut(&ServiceStatus) -> bool) -> ServiceStatus {
    let t = Instant::now();
    loop {
        if let Ok(Some(s)) = ServiceStatus::read(root)
            && ok(&s)
        {
            return s;
        }
        assert!(
            t.elapsed() < HANG,
            "status never got there: {:?}",
            ServiceStatus::read(root)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn version(rt: &Runtime) -> String {
    rt.policy().bundle().manifest().model.version.clone()
}

#[test]
fn good_bundle_swaps_in_and_bad_one_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let mut board: BoardConfig = sim_board_config().unwrap();
    board.store.root = root.clone();
    let store = Store::create(&root).unwrap();
    let opts = InstallOptions::new(board.clone(), "sim");
    store
        .install(
            Source::Dir(copy_default(&tmp.path().join("v1"), "0.1.0")),
            &opts,
        )
        .unwrap();

    let pipe = pipeline::prepare(&board, &store.current().unwrap(), Origin::Store).unwrap();
    let settings = pipe.settings().clone();
    let (dev, _sim) = open_sim(&board, &[(Duration::ZERO, ButtonEvent::Task(0))], false).unwrap();
    let mut rt = Runtime::new(board.clone(), pipe, dev).unwrap();
    rt.start().unwrap();
    let hup = Arc::new(AtomicBool::new(false));
    let r = Reloader::spawn(
        board.clone(),
        settings,
        root.clone(),
        rt.pipeline(),
        hup.clone(),
        Duration::from_millis(10),
        Default::default(),
    );
    rt.set_reloader(r);
    rt.tick().unwrap(); // the press
    rt.devices().clock.sleep_until(rt.next_deadline());
    tick_until(&mut rt, |rt| rt.stats().counters.ticks > 5);

    // A new version: installed while the task runs, swapped in at a tick boundary.
    store
        .install(
            Source::Dir(copy_default(&tmp.path().join("v2"), "0.2.0")),
            &opts,
        )
        .unwrap();
    tick_until(&mut rt, |rt| rt.stats().counters.reloads == 1);
    assert_eq!(version(&rt), "0.2.0");
    assert!(
        rt.state().running_task() == Some(0),
        "the task keeps running with the new model"
    );
    assert_eq!(rt.stats().counters.overruns, 0, "the swap cost no tick");
    wait_status(&root, |s| {
        s.loaded.as_ref().is_some_and(|l| l.version == "0.2.0")
    });

    // A corrupt bundle made current behind the installer's back (disk error, tampering).
    let bad = copy_default(&root.join("versions/bad"), "0.3.0");
    std::fs::write(bad.join("controller.onnx"), b"truncated").unwrap();
    std::os::unix::fs::symlink("versions/bad", root.join("current.tmp")).unwrap();
    std::fs::rename(root.join("current.tmp"), root.join("current")).unwrap();
    tick_until(&mut rt, |rt| {
        matches!(rt.reloader().unwrap().last(), LastReload::Failed(..))
    });
    tick_until(&mut rt, |rt| rt.stats().counters.ticks > 60);
    assert_eq!(version(&rt), "0.2.0", "the old bundle keeps running");
    assert_eq!(rt.stats().counters.reloads, 1);
    let st = wait_status(&root, |s| s.last_reload.as_ref().is_some_and(|r| !r.ok));
    let last = st.last_reload.unwrap();
    assert!(
        !last.ok && last.message.contains("controller.onnx"),
        "{last:?}"
    );
    assert_eq!(st.loaded.unwrap().version, "0.2.0");

    // A rollback to a good bundle (0.1.0) is noticed and swapped in.
    store
        .rollback(
            Some(
                &store
                    .versions()
                    .unwrap()
                    .iter()
                    .find(|v| v.model_version == "0.1.0")
                    .unwrap()
                    .dir_name,
            ),
            &opts,
        )
        .unwrap();
    tick_until(&mut rt, |rt| rt.stats().counters.reloads == 2);
    assert_eq!(version(&rt), "0.1.0");
    // SIGHUP reloads `current` even though it did not change.
    hup.store(true, Ordering::SeqCst);
    tick_until(&mut rt, |rt| rt.stats().counters.reloads == 3);
    assert_eq!(version(&rt), "0.1.0");
    wait_status(&root, |s| {
        s.last_reload
            .as_ref()
            .is_some_and(|r| r.ok && r.trigger == "sighup")
    });
    rt.stop().unwrap();
}
