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
    let plan = Plan {
        tasks: &Task::ALL,
        episodes: 3,
        seed: 42,
        policy: Policy::Scripted,
        rate_hz: None,
        threads: 2,
        gif: None,
    };
    let out = run_all(&board, &plan, &|_, _| {}).unwrap();
    assert_eq!(out.len(), 15);
    for o in &out {
        assert!(o.success, "{o:?}");
        assert_eq!(
            usize::from(o.reached),
            o.task.milestones().len() - 1,
            "a success reached the last milestone: {o:?}"
        );
        let t = o.time_to_success.unwrap();
        assert!(t > 1.0 && t < o.task.time_limit().as_secs_f32(), "{o:?}");
        // The success test first held when the last milestone was first reached, at or
        // before the moment it began to hold for good.
        let at = o.reached_at.unwrap();
        assert!(at > 1.0 && at <= t + 1e-3, "{o:?}");
    }
    // The same seeds on one thread give the same outcomes.
    let one = Plan { threads: 1, ..plan };
    let again = run_all(&board, &one, &|_, _| {}).unwrap();
    assert_eq!(out, again);
    let rows = summarize(&Task::ALL, &out);
    assert!(rows.iter().all(|r| r.episodes == 3 && r.successes == 3));
    assert!(
        rows.iter()
            .all(|r| r.failures_by_milestone.iter().all(|n| *n == 0))
    );
}

#[test]
fn failures_are_counted_by_the_furthest_milestone() {
    let o = |task, success, reached| Outcome {
        task,
        seed: 0,
        success,
        time_to_success: success.then_some(5.0),
        seconds: 10.0,
        commands: 40,
        reached,
        reached_at: (reached > 0).then_some(f32::from(reached) * 2.0),
        approach: crate::sim::task::Approach {
            low_mm: Some(f32::from(reached) * 10.0),
            closed_mm: (reached > 0).then_some(30.0),
            closed_offset_mm: (reached > 0).then_some([f32::from(reached) * 10.0 - 15.0, -4.0]),
            closed_object_mm: (reached > 0).then_some([220.0, -100.0]),
            closed_speed_mm_s: (reached > 0).then_some(if success { 5.0 } else { 80.0 }),
            grasps: u32::from(reached > 0),
        },
    };
    let out = [
        o(Task::PickPlace, false, 0),
        o(Task::PickPlace, false, 1),
        o(Task::PickPlace, false, 1),
        o(Task::PickPlace, true, 3),
        o(Task::PickPlace, false, 3),
        o(Task::TowelRub, false, 2),
    ];
    let rows = summarize(&[Task::PickPlace, Task::TowelRub], &out);
    assert_eq!(rows[0].failures_by_milestone, [1, 2, 0, 1]);
    // the four failures' closest approaches 0, 10, 10, 30 mm; three tried a grasp
    assert_eq!(rows[0].failures_low, (Some(10.0), 4));
    assert_eq!(rows[0].failures_closed, (Some(30.0), 3));
    // along the reach -5, -5, +15 (one beyond), across 4 each, short of it
    assert_eq!(
        rows[0].failures_closed_offset,
        ([Some(5.0), Some(4.0)], [1, 0])
    );
    assert_eq!(rows[0].closed_speed_mm_s, [Some(80.0), Some(5.0)]);
    assert_eq!(rows[0].successes, 1);
    // the failures reached their furthest at -, 2, 2, 6 s of 10: stuck 8, 8, 4 s
    assert_eq!(rows[0].failures_stuck_s, (Some(8.0), 3));
    assert_eq!(rows[1].failures_stuck_s, (Some(6.0), 1));
    assert_eq!(rows[1].failures_by_milestone, [0, 0, 1, 0, 0]);
}

#[test]
fn a_policy_that_does_nothing_fails_every_task() {
    // The packaged (untrained) bundle through the whole runtime: an episode runs to the
    // time limit and is judged a failure, not an error.
    let board = crate::runtime::simboard::sim_board_config().unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let o = episode::run(&board, Task::PushPlate, 7, Policy::Bundle(&dir), None, None).unwrap();
    assert!(!o.success, "{o:?}");
    assert!(
        o.seconds >= Task::PushPlate.time_limit().as_secs_f32() - 0.1,
        "{o:?}"
    );
    assert!(o.commands > 100, "the runtime commanded the arm: {o:?}");
    assert!(
        o.reached < 2,
        "the plate was not pushed half way to the circle: {o:?}"
    );
}

#[test]
fn a_gif_of_an_episode_is_written_and_decodes() {
    use image::AnimationDecoder;
    let board = crate::runtime::simboard::sim_board_config().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let o = run_one(
        &board,
        Task::ClosePliers,
        5,
        Policy::Scripted,
        None,
        Some(tmp.path()),
    )
    .unwrap();
    assert!(o.success, "{o:?}");
    let names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["T4-close_pliers-seed5-success.gif"],
        "no temporary file left"
    );
    let file = std::fs::File::open(tmp.path().join(&names[0])).unwrap();
    let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).unwrap();
    let frames = dec.into_frames().collect_frames().unwrap();
    // One frame per 0.1 s of the episode, and the held outcome.
    let want = (o.seconds * gif::FPS as f32).round() as usize + 1;
    assert!(
        frames.len().abs_diff(want) <= 2,
        "{} frames, {o:?}",
        frames.len()
    );
    let (w, h) = frames[0].buffer().dimensions();
    assert_eq!((w, h), (gif::WIDTH, gif::HEIGHT));
    // The arm moves: the first and the last views differ.
    assert_ne!(frames[1].buffer(), frames[frames.len() - 2].buffer());
    // The held outcome frame has green text in its bottom strip (SUCCESS).
    let last = frames.last().unwrap().buffer();
    let green = last
        .enumerate_pixels()
        .filter(|(_, y, p)| *y >= gif::HEIGHT - 24 && p.0[1] > 200 && p.0[0] < 140)
        .count();
    assert!(green > 50, "{green} green caption pixels");
}

#[test]
fn a_gif_directory_that_cannot_be_written_is_an_error_naming_the_file() {
    let board = crate::runtime::simboard::sim_board_config().unwrap();
    let missing = std::path::Path::new("/nonexistent/gifs");
    let e = run_one(
        &board,
        Task::PickPlace,
        1,
        Policy::Scripted,
        None,
        Some(missing),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/gifs/T1-pick_place-seed1-"), "{e}");
}
