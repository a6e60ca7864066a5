//! Install, activate, rollback and gc in temporary stores; the runtime's Watcher and
//! ServiceStatus; and the CLI (`install -` from stdin, `status --check/--wait`).

mod common;
mod store_util;

use armpilot::store::{ServiceStatus, Source, Store, Watcher};
use std::fs;
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use store_util::*;

fn armpilot() -> Command {
    common::armpilot()
}

fn cli_store_args(root: &Path) -> Vec<String> {
    let config = repo().join("board/sim.toml");
    vec![
        "--config".into(),
        config.display().to_string(),
        "--store".into(),
        root.display().to_string(),
    ]
}

#[test]
fn install_activates_and_second_install_keeps_previous() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let store = Store::open(&root).unwrap();
    assert!(store.current().is_none(), "a fresh store has no current");
    let o = opts(&root);

    let r1 = store.install(Source::Dir(default_bundle()), &o).unwrap();
    assert!(
        r1.dir_name.starts_with("armpilot-default-0.1.0-"),
        "{}",
        r1.dir_name
    );
    assert!(r1.activation.changed && r1.activation.previous.is_none());
    assert_eq!(
        link(&root, "current").unwrap(),
        Path::new("versions").join(&r1.dir_name)
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");
    assert!(r1.golden_max_error < 1e-4);
    // Exactly the manifest and its listed files: nothing else is copied into a version.
    let mut files: Vec<_> = fs::read_dir(store.current().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    files.sort();
    assert_eq!(
        files,
        [
            "context.onnx",
            "controller.onnx",
            "encoder.onnx",
            "golden.bin",
            "golden_raw.png",
            "manifest.toml"
        ]
    );

    let b = variant(tmp.path(), "b", "0.2.0");
    fs::write(b.join("NOTES.txt"), "not part of the bundle").unwrap();
    let r2 = store.install(Source::Dir(b), &o).unwrap();
    assert!(r2.dir_name.starts_with("armpilot-default-0.2.0-"));
    assert_eq!(
        r2.activation.previous.as_deref(),
        Some(r1.dir_name.as_str())
    );
    assert_eq!(store.link_name("current").unwrap(), r2.dir_name);
    assert_eq!(store.link_name("previous").unwrap(), r1.dir_name);
    assert_eq!(assert_complete(&store.current().unwrap()), "0.2.0");
    assert!(!store.current().unwrap().join("NOTES.txt").exists());
    assert_eq!(
        fs::read_dir(root.join("staging")).unwrap().count(),
        0,
        "staging is emptied"
    );

    // The same bytes again: re-verified and reused, nothing changes.
    let r3 = store
        .install(Source::Dir(tmp.path().join("b")), &o)
        .unwrap();
    assert!(r3.reused && !r3.activation.changed);
    assert_eq!(store.link_name("previous").unwrap(), r1.dir_name);
    assert_eq!(version_names(&root).len(), 2);
}

#[test]
fn tar_with_top_level_directory_installs() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let store = Store::open(&root).unwrap();
    let mut b = tar::Builder::new(Vec::new());
    b.append_dir_all("mybundle", default_bundle()).unwrap();
    let r = install_tar(&store, b.into_inner().unwrap(), &opts(&root)).unwrap();
    assert_eq!(store.link_name("current").unwrap(), r.dir_name);
    assert_complete(&store.current().unwrap());
}

#[test]
fn rollback_swaps_current_and_previous_and_can_name_a_version() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let a = store.link_name("current").unwrap();
    let b = store
        .install(Source::Dir(variant(tmp.path(), "b", "0.2.0")), &o)
        .unwrap()
        .dir_name;
    let c = store
        .install(Source::Dir(variant(tmp.path(), "c", "0.3.0")), &o)
        .unwrap()
        .dir_name;
    assert_eq!(
        (
            store.link_name("current").unwrap(),
            store.link_name("previous").unwrap()
        ),
        (c.clone(), b.clone())
    );

    let act = store.rollback(None, &o).unwrap();
    assert_eq!(
        (act.current.clone(), act.previous.clone().unwrap()),
        (b.clone(), c.clone())
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.2.0");
    store.rollback(None, &o).unwrap();
    assert_eq!(store.link_name("current").unwrap(), c);

    let act = store.rollback(Some(&a), &o).unwrap();
    assert_eq!(
        (act.current.as_str(), act.previous.as_deref()),
        (a.as_str(), Some(c.as_str()))
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");

    let e = store
        .rollback(Some("nope-1.0-000000000000"), &o)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no installed version") && e.contains(&b), "{e}");
    assert_eq!(
        store.link_name("current").unwrap(),
        a,
        "a failed rollback changes nothing"
    );
}

#[test]
fn rollback_refuses_a_damaged_target_and_a_store_without_previous() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let e = store.rollback(None, &o).unwrap_err().to_string();
    assert!(e.contains("no `previous`"), "{e}");
    let a = store.link_name("current").unwrap();
    store
        .install(Source::Dir(variant(tmp.path(), "b", "0.2.0")), &o)
        .unwrap();
    let b = store.link_name("current").unwrap();
    // Damage the old version on disk: rollback must notice before switching to it.
    let golden = store.versions_dir().join(&a).join("golden.bin");
    let mut bytes = fs::read(&golden).unwrap();
    bytes[100] ^= 0xff;
    fs::write(&golden, bytes).unwrap();
    let e = store.rollback(None, &o).unwrap_err().to_string();
    assert!(e.contains("golden.bin") && e.contains("sha256"), "{e}");
    assert_eq!(store.link_name("current").unwrap(), b);
}

#[test]
fn gc_keeps_current_previous_and_the_newest() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let mut names = vec![store.link_name("current").unwrap()];
    for v in ["0.2.0", "0.3.0", "0.4.0", "0.5.0"] {
        std::thread::sleep(std::time::Duration::from_millis(20)); // distinct install times
        names.push(
            store
                .install(Source::Dir(variant(tmp.path(), v, v)), &o)
                .unwrap()
                .dir_name,
        );
    }
    // Current = 0.5.0, previous = 0.4.0; roll back so previous is the newest and current older.
    store.rollback(None, &o).unwrap();
    assert_eq!(store.link_name("current").unwrap(), names[3]);
    fs::create_dir_all(store.root().join("staging/leftover")).unwrap();

    let removed = store.gc(1).unwrap();
    // Kept: current (0.4.0), previous (0.5.0), and the newest other one (0.3.0).
    let mut expect = vec![names[0].clone(), names[1].clone()];
    expect.sort();
    let mut removed_sorted = removed.clone();
    removed_sorted.sort();
    assert_eq!(removed_sorted, expect);
    let mut left = vec![names[2].clone(), names[3].clone(), names[4].clone()];
    left.sort();
    assert_eq!(version_names(store.root()), left);
    assert_eq!(
        fs::read_dir(store.root().join("staging")).unwrap().count(),
        0
    );

    assert_eq!(store.gc(0).unwrap(), vec![names[2].clone()]);
    assert_eq!(
        store.gc(0).unwrap(),
        Vec::<String>::new(),
        "never current or previous"
    );
    assert_complete(&store.current().unwrap());
    assert_complete(&store.previous().unwrap());
}

#[test]
fn watcher_reports_each_change_of_current_once() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let store = Store::open(&root).unwrap();
    let mut fresh = Watcher::new(&store);
    assert_eq!(fresh.poll(), None, "nothing installed yet");
    let o = opts(&root);
    store.install(Source::Dir(default_bundle()), &o).unwrap();
    let first = fresh.poll().expect("the first install is a change");
    assert_eq!(first, store.current().unwrap());
    assert_eq!(fresh.poll(), None);

    let mut w = Watcher::new(&store);
    assert_eq!(w.poll(), None, "new() counts the current bundle as seen");
    let mut unseen = Watcher::unseen(&store);
    assert_eq!(unseen.poll(), store.current());

    store
        .install(Source::Dir(variant(tmp.path(), "b", "0.2.0")), &o)
        .unwrap();
    let changed = w.poll().expect("install is seen");
    assert_eq!(assert_complete(&changed), "0.2.0");
    assert_eq!(w.poll(), None);
    store.rollback(None, &o).unwrap();
    assert_eq!(
        assert_complete(&w.poll().expect("rollback is seen")),
        "0.1.0"
    );
    assert_eq!(w.poll(), None);
}

#[test]
fn service_status_round_trips_and_drives_status_check() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let root = store.root().to_path_buf();
    let args = cli_store_args(&root);
    let status = |extra: &[&str]| {
        armpilot()
            .arg("status")
            .args(&args)
            .args(extra)
            .output()
            .unwrap()
    };

    // No service has written a status file: plain status and --check pass, --wait fails.
    assert!(status(&["--check"]).status.success());
    let out = status(&["--wait", "0.3"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("has not loaded current"),
        "{out:?}"
    );

    // This test process plays the service (its pid is alive).
    let cur = store.current().unwrap();
    let manifest = armpilot::store::read_manifest(&cur, "current").unwrap();
    let mut s = ServiceStatus::new();
    s.record_loaded(
        &root.join("current"),
        &manifest,
        "startup",
        "loaded at start-up",
    );
    s.write(&root).unwrap();
    let back = ServiceStatus::read(&root).unwrap().unwrap();
    assert_eq!(back.loaded, s.loaded);
    assert!(back.updated_unix > 0 && back.loaded.as_ref().unwrap().path.contains("/versions/"));
    let out = status(&["--wait", "5"]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("running (pid") && text.contains("last reload: ok (startup"),
        "{text}"
    );

    // A new install that the service then fails to load: --check fails and says why.
    store
        .install(Source::Dir(variant(tmp.path(), "b", "0.2.0")), &o)
        .unwrap();
    let out = status(&["--wait", "0.3"]);
    assert!(!out.status.success());
    s.record_failure(
        &root.join("current"),
        "sighup",
        "controller.onnx: out of memory",
    );
    s.write(&root).unwrap();
    let out = status(&["--check"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("failed to load current")
            && err.contains("out of memory"),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("last reload: FAILED (sighup"));
    assert!(status(&[]).status.success(), "plain status only reports");

    // A corrupt status file: plain status still shows the store; --check fails and says why.
    fs::write(root.join("service-status.toml"), b"pid = \"\x01garbage").unwrap();
    let out = status(&[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("current:") && text.contains("unreadable"),
        "{text}"
    );
    let out = status(&["--check"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("service-status.toml"));
}

#[test]
fn cli_install_from_stdin_then_rollback_and_gc() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let args = cli_store_args(&root);
    let install = |bytes: Vec<u8>| {
        let mut child = armpilot()
            .args(["install", "-"])
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(&bytes).unwrap();
        child.wait_with_output().unwrap()
    };
    let out = install(tar_of(&default_bundle()));
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("installed armpilot-default 0.1.0") && text.contains("now current"),
        "{text}"
    );
    let out = install(tar_of(&variant(tmp.path(), "b", "0.2.0")));
    assert!(out.status.success(), "{out:?}");

    let out = armpilot().arg("rollback").args(&args).output().unwrap();
    assert!(out.status.success(), "{out:?}");
    let store = Store::open(&root).unwrap();
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");

    let out = armpilot().arg("status").args(&args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("installed:   2 version(s)") && text.contains("[previous]"),
        "{text}"
    );
    let out = armpilot()
        .args(["gc", "--keep", "0"])
        .args(&args)
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("0 version(s) removed"),
        "{out:?}"
    );

    // A refused install exits non-zero and says the active bundle is unchanged.
    let out = install(b"not a tar at all".repeat(100));
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("active bundle is unchanged"),
        "{out:?}"
    );
}

#[test]
fn a_group_writable_store_stays_group_writable() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    fs::create_dir(&root).unwrap();
    fs::set_permissions(&root, fs::Permissions::from_mode(0o2775)).unwrap();
    let store = Store::open(&root).unwrap();
    store
        .install(Source::Dir(default_bundle()), &opts(&root))
        .unwrap();
    let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o7777;
    assert_eq!(mode(&root.join("versions")), 0o2775);
    assert_eq!(mode(&root.join("staging")), 0o2775);
    assert_eq!(mode(&store.current().unwrap()), 0o2775);
    assert_eq!(mode(&root.join("lock")), 0o664);
}

#[test]
fn a_huge_max_size_is_no_limit_not_an_overflow() {
    // 17592186044416 MiB = 2^64 bytes: saturates to "no limit" (was `attempt to add with
    // overflow` in the unpacker, or a wrapped limit of 0 in release builds).
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");
    let mut args = cli_store_args(&root);
    args.extend(["--max-size-mib".into(), "17592186044416".into()]);
    let out = armpilot()
        .arg("install")
        .arg(default_bundle())
        .args(&args)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let mut child = armpilot()
        .args(["install", "-"])
        .args(&args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(&tar_of(&variant(tmp.path(), "b", "0.2.0")))
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && !err.contains("overflow"), "{err}");
}

/// Reinstalling an installed version copies nothing (it used to fail on a full disk).
/// `armpilot install` runs with a 64 KiB file-size limit (RLIMIT_FSIZE; writing more
/// fails as a full disk would): the reinstall succeeds, a new bundle cannot be copied.
#[test]
fn reinstalling_an_installed_version_writes_no_bundle_files() {
    use std::os::unix::process::CommandExt;
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = store_with_default(tmp.path());
    let b = variant(tmp.path(), "b", "0.2.0");
    store.install(Source::Dir(b.clone()), &o).unwrap();
    let limited = |src: &Path| {
        let mut c = armpilot();
        c.arg("install").args(cli_store_args(store.root())).arg(src);
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            c.pre_exec(|| {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let lim = libc::rlimit {
                    rlim_cur: 64 << 10,
                    rlim_max: 64 << 10,
                };
                libc::setrlimit(libc::RLIMIT_FSIZE, &lim);
                Ok(())
            });
        }
        c.output().unwrap()
    };
    let out = limited(&default_bundle());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("same bytes were already installed"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");
    let c = variant(tmp.path(), "c", "0.3.0");
    let out = limited(&c);
    assert!(
        !out.status.success(),
        "a new bundle needs space to be copied"
    );
    assert_eq!(assert_complete(&store.current().unwrap()), "0.1.0");
}
