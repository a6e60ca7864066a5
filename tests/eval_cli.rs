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
