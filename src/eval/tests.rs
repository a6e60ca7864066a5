use super::*;

#[test]
fn wilson_interval_matches_known_values() {
    // 20 of 25: 0.609..0.911 (the textbook Wilson interval).
    let (lo, hi) = wilson(20, 25);
    assert!(
        (lo - 0.609).abs() < 0.002 && (hi - 0.911).abs() < 0.002,
        "{lo} {hi}"
    );
    assert_eq!(wilson(0, 0), (0.0, 1.0));
    let (lo, hi) = wilson(0, 10);
    assert!(lo == 0.0 && (hi - 0.278).abs() < 0.002);
    let (lo, hi) = wilson(10, 10);
    assert!((lo - 0.722).abs() < 0.002 && (hi - 1.0).abs() < 1e-9);
}

#[test]
fn seeds_differ_per_task_and_episode() {
    let a = episode_seed(1, Task::PickPlace, 0);
    assert_ne!(a, episode_seed(1, Task::PickPlace, 1));
    assert_ne!(a, episode_seed(1, Task::PushPlate, 0));
    assert_ne!(a, episode_seed(2, Task::PickPlace, 0));
}

#[test]
fn the_scripted_demonstrators_succeed_on_a_small_seeded_set() {
    let board = crate::runtime::simboard::sim_board_config().unwrap();
    let out = run_all(
        &board,
        &Task::ALL,
        3,
        42,
        Policy::Scripted,
        None,
        2,
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(out.len(), 15);
    for o in &out {
        assert!(o.success, "{o:?}");
        let t = o.time_to_success.unwrap();
        assert!(t > 1.0 && t < o.task.time_limit().as_secs_f32(), "{o:?}");
    }
    // The same seeds on one thread give the same outcomes.
    let again = run_all(
        &board,
        &Task::ALL,
        3,
        42,
        Policy::Scripted,
        None,
        1,
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(out, again);
    let rows = summarize(&Task::ALL, &out);
    assert!(rows.iter().all(|r| r.episodes == 3 && r.successes == 3));
}

#[test]
fn a_policy_that_does_nothing_fails_every_task() {
    // The packaged (untrained) bundle through the whole runtime: an episode runs to the
    // time limit and is judged a failure, not an error.
    let board = crate::runtime::simboard::sim_board_config().unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let o = episode::run(&board, Task::PushPlate, 7, Policy::Bundle(&dir), None, None).unwrap();
    assert!(!o.success, "{o:?}");
    assert!(
        o.seconds >= Task::PushPlate.time_limit().as_secs_f32() - 0.1,
        "{o:?}"
    );
    assert!(o.commands > 100, "the runtime commanded the arm: {o:?}");
}
