use super::*;
use crate::servo::{ArmConfig, JointConfig};
use std::time::Duration;

fn arm() -> ArmConfig {
    let j = |name: &str, channel| JointConfig {
        name: name.into(),
        channel,
        min_us: 600,
        centre_us: 1500,
        max_us: 2400,
        home_us: 1500,
    };
    ArmConfig {
        max_speed_us_per_s: 400,
        home_speed_us_per_s: 500,
        release_on_shutdown: false,
        joints: vec![j("base", 0), j("gripper", 5)],
    }
}

fn meta() -> Meta {
    Meta::new(
        &arm(),
        &["pick_place", "push_plate"],
        30.0,
        (16, 12),
        (640, 480),
        [0.0, 0.0, 1.0, 1.0],
        "ab".repeat(32),
    )
}

/// A gradient picture that changes with `k`.
fn picture(k: usize) -> Vec<u8> {
    (0..16 * 12 * 3)
        .map(|i| ((i * 7 + k * 31) % 251) as u8)
        .collect()
}

fn record(ds: &Dataset, index: u32, task: u8, steps: usize) -> EpisodeMeta {
    let mut w = ds.begin(index, task, "test", Some(9)).unwrap();
    for k in 0..steps {
        let rgb = picture(k);
        let pulses = [1000 + k as u16 * 10, 2000 - k as u16 * 10];
        w.push(&Step {
            t: Duration::from_millis(33 * k as u64),
            pulses: &pulses,
            rgb: &rgb,
            flags: 0,
        })
        .unwrap();
    }
    w.finish(Outcome::Success).unwrap()
}

#[test]
fn an_episode_reads_back_as_written() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    let m = record(&ds, 0, 2, 5);
    assert_eq!((m.index, m.task, m.steps), (0, 2, 5));
    assert_eq!(m.task_name, "push_plate");
    let ep = read_episode(ds.meta(), &ds.episode_dir(0)).unwrap();
    assert_eq!(ep.meta, m);
    assert_eq!(ep.steps.len(), 5);
    for (k, s) in ep.steps.iter().enumerate() {
        assert_eq!(s.step as usize, k);
        assert!((s.t_s - 0.033 * k as f64).abs() < 1e-9);
        assert_eq!(s.pulses, vec![1000 + k as u16 * 10, 2000 - k as u16 * 10]);
        // y = pulse / 2000, the gripper (2400 - pulse) / 1400.
        assert!((s.y[0] - s.pulses[0] as f32 / 2000.0).abs() < 1e-6);
        assert!((s.y[1] - (2400.0 - s.pulses[1] as f32) / 1400.0).abs() < 1e-6);
        assert_eq!(s.flags & flags::START != 0, k == 0);
        // The JPEG decodes to (nearly) the picture written.
        let mut rgb = vec![0u8; 16 * 12 * 3];
        crate::frame::convert::decode_jpeg_into(ep.jpeg(k).unwrap(), 16, 12, &mut rgb).unwrap();
        let err: f64 = rgb
            .iter()
            .zip(picture(k))
            .map(|(a, b)| (*a as f64 - b as f64).abs())
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(err < 40.0, "mean abs error {err}");
    }
    assert_eq!(check(tmp.path()).unwrap(), 1);
}

#[test]
fn counts_stay_right_through_discards_and_re_records() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    for n in 0..3 {
        assert_eq!(ds.next_index().unwrap(), n);
        record(&ds, n, 1, 2);
    }
    assert_eq!(ds.discard_last().unwrap(), Some(2));
    assert_eq!(ds.episodes().unwrap(), vec![0, 1]);
    // The re-recorded take gets the discarded number again.
    assert_eq!(ds.next_index().unwrap(), 2);
    record(&ds, 2, 1, 2);
    assert_eq!(ds.episodes().unwrap(), vec![0, 1, 2]);
    // An episode dropped before it finished (an error, ctrl-c) leaves nothing counted.
    let mut w = ds.begin(3, 1, "test", None).unwrap();
    let rgb = picture(0);
    w.push(&Step {
        t: Duration::ZERO,
        pulses: &[1500, 1500],
        rgb: &rgb,
        flags: 0,
    })
    .unwrap();
    drop(w);
    assert_eq!(ds.episodes().unwrap(), vec![0, 1, 2]);
    assert!(info(tmp.path()).unwrap().unfinished.is_empty());
    assert_eq!(check(tmp.path()).unwrap(), 3);
}

#[test]
fn appending_needs_the_same_settings_and_removes_crash_leftovers() {
    let tmp = tempfile::tempdir().unwrap();
    {
        let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
        record(&ds, 0, 1, 2);
        // Another recorder cannot append while this one holds the dataset.
        let e = Dataset::create_or_append(tmp.path(), meta()).unwrap_err();
        assert!(matches!(e, DatasetError::Busy { .. }), "{e}");
    }
    // A crash's leftover: a hidden half episode.
    let left = tmp.path().join("episodes/.recording-000001");
    std::fs::create_dir(&left).unwrap();
    std::fs::write(left.join("steps.csv"), "step,t_s\n0,0").unwrap();
    assert_eq!(info(tmp.path()).unwrap().unfinished, vec![left.clone()]);
    assert_eq!(check(tmp.path()).unwrap(), 1, "leftovers are not episodes");
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    assert!(!left.exists());
    assert_eq!(ds.next_index().unwrap(), 1);
    drop(ds);
    let mut other = meta();
    other.fps = 4.0;
    let e = Dataset::create_or_append(tmp.path(), other)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("dataset.json") && e.contains("fps is 30 there but 4 here"),
        "{e}"
    );
    let mut other = meta();
    other.tasks.push("push_box".into());
    let e = Dataset::create_or_append(tmp.path(), other)
        .unwrap_err()
        .to_string();
    assert!(e.contains("tasks is pick_place,push_plate there"), "{e}");
}

#[test]
fn steps_that_do_not_fit_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    let e = ds.begin(0, 3, "test", None).err().unwrap().to_string();
    assert!(e.contains("task 3: expected 1..=2"), "{e}");
    let mut w = ds.begin(0, 1, "test", None).unwrap();
    let rgb = picture(0);
    let step = |t, pulses: &'static [u16], rgb: &'static [u8]| Step {
        t: Duration::from_millis(t),
        pulses,
        rgb,
        flags: 0,
    };
    let e = w
        .push(&step(0, &[1500], Box::leak(rgb.clone().into_boxed_slice())))
        .unwrap_err();
    assert!(
        e.to_string().contains("1 pulses: the dataset has 2 joints"),
        "{e}"
    );
    let e = w.push(&step(0, &[1500, 1500], &[0; 10])).unwrap_err();
    assert!(e.to_string().contains("expected 16x12 RGB"), "{e}");
    let good: &'static [u8] = Box::leak(rgb.into_boxed_slice());
    w.push(&step(10, &[1500, 1500], good)).unwrap();
    let e = w.push(&step(10, &[1500, 1500], good)).unwrap_err();
    assert!(e.to_string().contains("does not follow"), "{e}");
    let empty = ds.begin(1, 1, "test", None).unwrap();
    assert!(
        empty
            .finish(Outcome::Unmarked)
            .unwrap_err()
            .to_string()
            .contains("without steps")
    );
}

/// Record one episode, spoil one file with `spoil`, expect `check` to name `want`.
fn spoiled(spoil: impl FnOnce(&std::path::Path), want: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    record(&ds, 0, 1, 4);
    spoil(&ds.episode_dir(0));
    let e = check(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("episodes/000000") && e.contains(want),
        "{want}: {e}"
    );
}

#[test]
fn check_names_the_episode_and_step_of_the_first_problem() {
    fn edit_csv(f: fn(&str) -> String) -> impl FnOnce(&std::path::Path) {
        move |d| {
            let p = d.join("steps.csv");
            let t = std::fs::read_to_string(&p).unwrap();
            std::fs::write(&p, f(&t)).unwrap();
        }
    }
    // A pulse outside the board's limits at step 2.
    spoiled(
        edit_csv(|t| t.replacen(",1020,1980,", ",2500,1980,", 1)),
        "step 2: base pulse 2500 µs outside the board's limits 600..=2400",
    );
    // Time going backwards at step 3.
    spoiled(
        edit_csv(|t| t.replacen("3,0.099000,", "3,0.010000,", 1)),
        "step 3: time 0.01 s does not increase",
    );
    // A model value that does not match its pulse.
    spoiled(
        edit_csv(|t| t.replacen("0.510000", "0.9", 1)),
        "step 2: base y 0.9 does not map to pulse 1020",
    );
    // A frame cut short.
    spoiled(
        |d| {
            let p = d.join("frames.mjpg");
            let b = std::fs::read(&p).unwrap();
            std::fs::write(&p, &b[..b.len() - 100]).unwrap();
        },
        "step 3: frame",
    );
    // A corrupt JPEG in the middle.
    spoiled(
        |d| {
            let p = d.join("frames.mjpg");
            let mut b = std::fs::read(&p).unwrap();
            // The second frame's start-of-image marker.
            let n = 1 + b[1..]
                .windows(3)
                .position(|w| w == [0xFF, 0xD8, 0xFF])
                .unwrap();
            for x in &mut b[n..n + 3] {
                *x = 0;
            }
            std::fs::write(&p, &b).unwrap();
        },
        "step 1: frame does not decode",
    );
    spoiled(
        |d| std::fs::write(d.join("episode.json"), "{").unwrap(),
        "episode.json does not parse",
    );
}

#[test]
fn objects_read_back_and_a_kind_or_place_that_is_not_one_is_refused_by_name() {
    let place = |kind: &str, at_mm, yaw_deg| ObjectPlace {
        kind: kind.into(),
        at_mm,
        yaw_deg,
    };
    let tmp = tempfile::tempdir().unwrap();
    let ds = Dataset::create_or_append(tmp.path(), meta()).unwrap();
    let mut w = ds.begin(0, 1, "test", Some(9)).unwrap();
    let places = vec![
        place("wrap", [210.5, -80.25], 33.0),
        place("tape-circle", [150.0, 200.0], 0.0),
    ];
    w.set_objects(places.clone());
    let rgb = picture(0);
    w.push(&Step {
        t: Duration::ZERO,
        pulses: &[1000, 2000],
        rgb: &rgb,
        flags: 0,
    })
    .unwrap();
    let m = w.finish(Outcome::Success).unwrap();
    assert_eq!(m.objects, places);
    let ep = read_episode(ds.meta(), &ds.episode_dir(0)).unwrap();
    assert_eq!(ep.meta.objects, places);
    check(tmp.path()).unwrap();
    let json = ds.episode_dir(0).join("episode.json");
    let text = std::fs::read_to_string(&json).unwrap();
    for (from, to, want) in [
        (
            "\"tape-circle\"",
            "\"robot\"",
            "objects[1].kind \"robot\": expected one of wrap, plate",
        ),
        ("210.5", "1e9", "objects[0] at_mm [1000000000.0, -80.25]"),
    ] {
        std::fs::write(&json, text.replacen(from, to, 1)).unwrap();
        let e = check(tmp.path()).unwrap_err().to_string();
        assert!(
            e.contains("episodes/000000") && e.contains(want),
            "{want}: {e}"
        );
    }
}

#[test]
fn a_bad_dataset_json_names_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let mut m = meta();
    m.joints[0].pulse_scale = 0.0;
    let e = Dataset::create_or_append(tmp.path(), m)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("joints[0] (base)") && e.contains("scale non-zero"),
        "{e}"
    );
    std::fs::write(tmp.path().join(META_FILE), "{\"format\": \"x\"}").unwrap();
    let e = check(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("dataset.json") && e.contains("format version 1"),
        "{e}"
    );
}
