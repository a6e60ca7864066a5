//! The robot's recorder on the simulated board, driven by scripted input.

use super::*;
use crate::dataset::{check, read_episode};
use crate::runtime::simboard::{open_sim, sim_board_config};
use crate::teleop::scripted::{Scripted, ScriptedInput};

fn recorder(
    dir: &std::path::Path,
    input: Vec<(f32, Scripted)>,
    presses: &[(Duration, ButtonEvent)],
    min_free: u64,
) -> Recorder {
    let board = sim_board_config().unwrap();
    let (dev, _sim) = open_sim(&board, presses, false).unwrap();
    let names = [
        "pick_place",
        "push_plate",
        "push_box",
        "close_pliers",
        "towel_rub",
    ];
    let meta = super::super::dataset_meta(&board, &names, 30.0, "00".repeat(32));
    let ds = Dataset::create_or_append(dir, meta).unwrap();
    let input = ScriptedInput::at_seconds(input);
    Recorder::new(board, dev, Box::new(input), ds, min_free).unwrap()
}

fn run(r: &mut Recorder, seconds: f32) -> Vec<Event> {
    let clock = r.devices().clock.clone();
    let until = clock.now() + Duration::from_secs_f32(seconds);
    let mut events = vec![];
    while clock.now() < until {
        let e = r.tick().unwrap();
        if e != Event::None {
            events.push(e);
        }
        clock.sleep_until(clock.now() + Duration::from_micros(33_333));
    }
    events
}

#[test]
fn a_teleoperated_session_records_marks_discards_and_counts_right() {
    let tmp = tempfile::tempdir().unwrap();
    let fwd = Scripted::Move([1.0, 0.5, -0.5, 0.0, 0.0], -1.0);
    let mut r = recorder(
        tmp.path(),
        vec![
            (0.2, Scripted::Act(Action::StartStop)),
            (0.3, fwd),
            (2.5, Scripted::Act(Action::MarkSuccess)),
            (3.0, Scripted::Act(Action::StartStop)),
            (3.5, Scripted::Act(Action::Discard)),
            (4.0, Scripted::Act(Action::Task(2))),
        ],
        // Then the task-3 button starts an episode; stop ends it.
        &[
            (Duration::from_secs(5), ButtonEvent::Task(2)),
            (Duration::from_secs(6), ButtonEvent::Stop),
        ],
        0,
    );
    let events = run(&mut r, 7.0);
    assert_eq!(
        events,
        vec![
            Event::Started(0),
            Event::Kept(0, events_steps(&events, 0)),
            Event::Started(1),
            Event::Discarded(1),
            Event::Started(1),
            Event::Kept(1, events_steps(&events, 1)),
        ]
    );
    assert_eq!(r.task(), 3);
    let ds = r.dataset();
    assert_eq!(ds.episodes().unwrap(), vec![0, 1]);
    assert_eq!(check(ds.dir()).unwrap(), 2);
    let e0 = read_episode(ds.meta(), &ds.episode_dir(0)).unwrap();
    assert_eq!(e0.meta.outcome, Outcome::Success);
    assert_eq!(e0.meta.task, 1);
    // nothing on the robot measures where the objects are: no `objects` in the file
    assert!(e0.meta.objects.is_empty());
    let text = std::fs::read_to_string(ds.episode_dir(0).join("episode.json")).unwrap();
    assert!(!text.contains("objects"), "{text}");
    // ~2.3 s at 30 Hz, the success mark on the last step, the arm moving.
    assert!(
        (60..=75).contains(&e0.steps.len()),
        "{} steps",
        e0.steps.len()
    );
    assert_ne!(e0.steps.last().unwrap().flags & flags::SUCCESS, 0);
    let (a, b) = (&e0.steps[0].pulses, &e0.steps.last().unwrap().pulses);
    assert!(
        a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > 50),
        "{a:?} -> {b:?}"
    );
    let e1 = read_episode(ds.meta(), &ds.episode_dir(1)).unwrap();
    assert_eq!((e1.meta.task, e1.meta.outcome), (3, Outcome::Unmarked));
    // Marking when idle marks the last episode.
    let mut r2 = r;
    r2.act(Action::MarkFailure).unwrap();
    let e1 = read_episode(r2.dataset().meta(), &r2.dataset().episode_dir(1)).unwrap();
    assert_eq!(e1.meta.outcome, Outcome::Failure);
    r2.stop().unwrap();
}

fn events_steps(events: &[Event], n: u32) -> u32 {
    events
        .iter()
        .find_map(|e| match e {
            Event::Kept(k, s) if *k == n => Some(*s),
            _ => None,
        })
        .unwrap_or(0)
}

#[test]
fn no_episode_starts_on_a_nearly_full_disk() {
    let tmp = tempfile::tempdir().unwrap();
    let mut r = recorder(
        tmp.path(),
        vec![(0.1, Scripted::Act(Action::StartStop))],
        &[],
        u64::MAX,
    );
    assert_eq!(run(&mut r, 0.5), vec![Event::DiskFull]);
    assert!(r.recording().is_none());
    assert!(r.dataset().episodes().unwrap().is_empty());
}
