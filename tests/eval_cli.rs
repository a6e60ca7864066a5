//! `armpilot eval` from the command line: the table, the JSON, and its errors.

mod common;

#[test]
fn eval_prints_a_row_per_task_and_writes_json() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("out.json");
    let out = common::armpilot()
        .args([
            "eval",
            "--policy",
            "scripted",
            "--task",
            "2",
            "--episodes",
            "2",
        ])
        .args(["--seed", "3", "--json", json.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("T2 push_plate") && stdout.contains("2/2"),
        "{stdout}"
    );
    assert!(!stdout.contains("T1 "), "only the task asked for: {stdout}");
    let text = std::fs::read_to_string(&json).unwrap();
    for want in [
        "\"tasks\": [{\"task\": 2",
        "\"name\": \"push_plate\"",
        "\"episodes\": 2",
        "\"successes\": 2",
        "\"outcomes\": [{\"seed\": ",
        "\"reached\": \"pushed it into the circle\", \"reached_at_s\": ",
    ] {
        assert!(text.contains(want), "{want} in {text}");
    }
    // Progress went to stderr as plain lines (not a terminal here).
    assert!(String::from_utf8_lossy(&out.stderr).contains("2/2 episodes"));
}

#[test]
fn eval_refuses_bad_arguments_by_name() {
    let run = |args: &[&str]| {
        let out = common::armpilot().arg("eval").args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(run(&["--task", "6"]).contains("--task 6"));
    assert!(run(&["--task", "pick"]).contains("--task \"pick\""));
    assert!(run(&["--episodes", "0"]).contains("--episodes 0"));
    let e = run(&["--policy", "/nonexistent/bundle"]);
    assert!(
        e.contains("/nonexistent/bundle") && e.contains("manifest.toml"),
        "{e}"
    );
}

#[test]
fn eval_gif_writes_one_picture_per_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("gifs");
    let out = common::armpilot()
        .args([
            "eval",
            "--policy",
            "scripted",
            "--task",
            "4",
            "--episodes",
            "2",
        ])
        .args(["--seed", "11", "--gif", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 2, "{names:?}");
    for n in &names {
        assert!(
            n.starts_with("T4-close_pliers-seed") && n.ends_with("-success.gif"),
            "{n}"
        );
        let bytes = std::fs::read(dir.join(n)).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a", "{n}");
    }
}

#[test]
fn sim_runs_one_episode_of_the_task_asked_for() {
    let tmp = tempfile::tempdir().unwrap();
    let sheet = tmp.path().join("sheet.png");
    let out = common::armpilot()
        .args(["sim", "--task", "3", "--seconds", "3", "--seed", "4"])
        .args(["--sheet", sheet.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("task T3 push_box (seed 4)"), "{stdout}");
    assert!(stdout.contains("outcome: none yet"), "{stdout}");
    // 3 s at 4 Hz: the task pressed at 0 s, then a command every tick.
    assert!(stdout.contains("12 commands"), "{stdout}");
    assert!(image::open(&sheet).is_ok(), "contact sheet written");
}

#[test]
fn sim_refuses_bad_tasks_and_times_by_name() {
    let run = |args: &[&str]| {
        let out = common::armpilot().arg("sim").args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(run(&["--task", "0"]).contains("--task 0: tasks are numbered 1..=5"));
    assert!(run(&["--task", "6"]).contains("--task 6"));
    // Times too large for a Duration are refused, not a panic.
    let e = run(&["--press", "1@1e20"]);
    assert!(
        e.contains("--press \"1@1e20\"") && !e.contains("panicked"),
        "{e}"
    );
    let e = run(&["--press", "stop@1e30"]);
    assert!(
        e.contains("--press \"stop@1e30\"") && !e.contains("panicked"),
        "{e}"
    );
    assert!(run(&["--seconds", "1e20"]).contains("--seconds"));
    // A task the simulator does not have is refused, not silently ignored.
    assert!(run(&["--press", "99@1"]).contains("numbered 1..=5"));
    assert!(run(&["--press", "6@1"]).contains("numbered 1..=5"));
}

#[test]
fn bench_refuses_zero_iterations() {
    let out = common::armpilot()
        .args(["bench", "--iterations", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--iterations 0: expected 1.."));
}

#[test]
fn bench_sim_reports_the_speed_of_each_part() {
    let out = common::armpilot()
        .args(["bench", "--sim", "--seconds", "0.5", "--iterations", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [
        "whole loop, bundle at 4 Hz",
        "whole loop, bundle at 30 Hz",
        "scripted demonstrators at 30 Hz",
        "× real time",
        "physics",
        "camera frame 640×480 YUYV, T5 towel_rub",
    ] {
        assert!(stdout.contains(want), "{want} in {stdout}");
    }
    // Half a simulated second per task, five tasks, at each rate.
    assert!(
        stdout.contains("   2 s simulated") || stdout.contains("   3 s simulated"),
        "{stdout}"
    );
}

/// SIGINT during `sim` stops like `run`: summary printed, contact sheet written, exit 0
/// (it used to die at once with 130 and nothing).
#[test]
fn sim_stops_cleanly_on_sigint_with_its_summary_and_sheet() {
    let tmp = tempfile::tempdir().unwrap();
    let sheet = tmp.path().join("sheet.png");
    let child = common::armpilot()
        .args(["sim", "--task", "1", "--seconds", "600", "--realtime"])
        .args(["--sheet", sheet.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(5));
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("interrupted by a signal") && stdout.contains("per stage"),
        "{stdout}"
    );
    assert!(
        image::open(&sheet).is_ok(),
        "contact sheet written: {stdout}"
    );
}

/// `bench --soak`: the whole runtime with faults injected; memory and safety reported.
#[test]
fn bench_soak_reports_memory_growth_and_no_safety_violation() {
    let out = common::armpilot()
        .args(["--log", "warn", "bench", "--soak", "1000"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("resident memory:")
            && stdout.contains("growth")
            && stdout.contains("safety violations: 0")
            && stdout.contains("ticks 1000"),
        "{stdout}"
    );
    let bad = common::armpilot()
        .args(["bench", "--soak", "5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--soak 5"));
}

/// Plain `bench` reports the whole tick the robot runs, with its stage split.
#[test]
fn bench_reports_the_full_tick() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let out = common::armpilot()
        .args(["--log", "warn", "bench", "--iterations", "5", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find(|l| l.starts_with("full tick (640x480 YUYV"))
        .unwrap_or_else(|| panic!("no full tick line: {stdout}"));
    let median: f64 = line
        .split("median")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(median > 0.0, "{line}");
    assert!(stdout.contains("stages (p50/p99): frame") && stdout.contains("encoder"));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!((v["full_tick_ms"]["median"].as_f64().unwrap() - median).abs() < 1e-3 + median * 1e-3);
    assert!(v["encoder_ms"]["p99"].as_f64().unwrap() > 0.0, "{v}");
}

#[test]
fn eval_bias_samples_as_the_bundles_own_bias_would_and_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let eval = |policy: &str, extra: &[&str], json: &std::path::Path| {
        let out = common::armpilot()
            .args(["eval", "--policy", policy, "--task", "1", "--episodes", "2"])
            .args(["--seed", "1000000", "--threads", "1", "--json"])
            .arg(json)
            .args(extra)
            .output()
            .unwrap();
        let stdout = common::ok(out);
        let text = std::fs::read_to_string(json).unwrap();
        let outcomes = text[text.find("\"tasks\"").unwrap()..].to_string();
        (stdout, text, outcomes)
    };
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/models/default");
    let (stdout, text, flagged) = eval(default, &["--bias", "10"], &tmp.path().join("a.json"));
    assert!(stdout.contains(" · b = 10 · "), "{stdout}");
    assert!(text.contains("\"bias\": 10, "), "{text}");
    // the same as a copy of the bundle whose manifest says b = 10
    let (_guard, copy) = common::copy_bundle("models/default");
    common::edit_manifest(&copy, |m| {
        m.replace("default_bias = 3.0", "default_bias = 10.0")
    });
    let (stdout, _, own) = eval(copy.to_str().unwrap(), &[], &tmp.path().join("b.json"));
    assert!(stdout.contains(" · b = 10 · "), "{stdout}");
    assert_eq!(flagged, own);
    // and another bias samples other motions
    let (_, text, other) = eval(default, &["--bias", "0"], &tmp.path().join("c.json"));
    assert!(text.contains("\"bias\": 0, "), "{text}");
    assert_ne!(flagged, other);
    let refused = |args: &[&str]| {
        let out = common::armpilot().arg("eval").args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = refused(&["--policy", default, "--bias", "11"]);
    assert!(e.contains("--bias 11") && e.contains("0..=10"), "{e}");
    let e = refused(&["--bias", "2"]);
    assert!(e.contains("--bias 2") && e.contains("--policy DIR"), "{e}");
}
