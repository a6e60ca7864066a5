use super::*;
use crate::sim::world::World;
use crate::sim::world::tests::arm_at;

const TABLE: [f32; 4] = [-160.0, -380.0, 560.0, 380.0];

/// `setup` with its objects replaced by `objects` (hand-placed), in a world with the arm
/// parked high.
fn placed(task: Task, edit: impl FnOnce(&mut Vec<Spec>)) -> (Setup, World) {
    let mut s = Setup::new(task, 1);
    edit(&mut s.objects);
    let w = World::new(TABLE, &s.objects, &arm_at([150.0, 0.0, 200.0], 0.0));
    (s, w)
}

fn judged(task: Task, edit: impl FnOnce(&mut Vec<Spec>)) -> bool {
    let (s, w) = placed(task, edit);
    Judge::new(&s).success(&w)
}

#[test]
fn setups_are_seeded_and_within_reach() {
    for task in Task::ALL {
        assert_eq!(Setup::new(task, 5), Setup::new(task, 5));
        assert_ne!(Setup::new(task, 5), Setup::new(task, 6));
        for seed in 0..200 {
            for o in Setup::new(task, seed).objects {
                let r = o.at[0].hypot(o.at[1]);
                let bearing = o.at[1].atan2(o.at[0]).to_degrees();
                assert!((150.0..=300.0).contains(&r), "{task:?} {seed}: {o:?}");
                assert!(bearing.abs() < 70.0, "{task:?} {seed}: {o:?}");
            }
        }
    }
    assert_eq!(Task::from_number(1), Some(Task::PickPlace));
    assert_eq!(Task::from_number(5).map(Task::name), Some("towel_rub"));
    assert_eq!(Task::from_number(0), None);
    assert_eq!(Task::from_number(6), None);
    assert_eq!(Task::TowelRub.time_limit(), Duration::from_secs(75));
}

#[test]
fn pick_place_wrap_in_plate() {
    let put = |d: f32| {
        move |o: &mut Vec<Spec>| {
            let p = o[1].at;
            o[0].at = [p[0] + d, p[1]];
        }
    };
    assert!(judged(Task::PickPlace, put(0.0)));
    assert!(judged(Task::PickPlace, put(30.0)));
    assert!(!judged(Task::PickPlace, put(40.0)), "over the rim");
    assert!(!judged(Task::PickPlace, |_| {}), "where it started");
}

#[test]
fn push_plate_inside_the_circle() {
    let Goal::Near { at, .. } = Setup::new(Task::PushPlate, 1).goal else {
        panic!()
    };
    assert!(judged(Task::PushPlate, |o| o[0].at = [at[0] + 15.0, at[1]]));
    assert!(!judged(Task::PushPlate, |o| o[0].at = [at[0], at[1] - 25.0]));
    assert!(!judged(Task::PushPlate, |_| {}));
}

#[test]
fn push_box_position_and_orientation() {
    let at = |dx: f32, dy: f32, yaw_deg: f32| {
        move |o: &mut Vec<Spec>| {
            o[0].at = [200.0 + dx, dy];
            o[0].yaw = yaw_deg.to_radians();
        }
    };
    assert!(judged(Task::PushBox, at(0.0, 0.0, 0.0)));
    assert!(judged(Task::PushBox, at(15.0, -15.0, 15.0)));
    assert!(
        judged(Task::PushBox, at(0.0, 0.0, 180.0)),
        "half a turn fits"
    );
    assert!(!judged(Task::PushBox, at(0.0, 0.0, 25.0)));
    assert!(!judged(Task::PushBox, at(25.0, 0.0, 0.0)));
    assert!(!judged(Task::PushBox, at(0.0, 25.0, 0.0)));
}

#[test]
fn close_pliers_closed_and_parallel() {
    let pl = |open: f32, yaw_deg: f32| {
        move |o: &mut Vec<Spec>| {
            o[0].open = open;
            o[0].yaw = yaw_deg.to_radians();
        }
    };
    assert!(judged(Task::ClosePliers, pl(0.0, 0.0)));
    assert!(judged(Task::ClosePliers, pl(0.0, 95.0)));
    assert!(judged(Task::ClosePliers, pl(0.05, -178.0)));
    assert!(!judged(Task::ClosePliers, pl(0.0, 20.0)), "skewed");
    assert!(!judged(Task::ClosePliers, pl(0.3, 0.0)), "open");
}

/// Drive the tip through `path` (each leg 120 steps), with the opening of each point.
fn drive(w: &mut World, j: &mut Judge, path: &[([f32; 3], f32)]) {
    for leg in path.windows(2) {
        let ((a, _), (b, open)) = (leg[0], leg[1]);
        for k in 1..=120 {
            let f = k as f32 / 120.0;
            let p = [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * f);
            w.step(&arm_at(p, open));
            j.observe(w);
        }
    }
}

#[test]
fn towel_rub_in_order() {
    // Towel at (220, -100), box across the bearing at (220, 100), yaw 0 (long along x).
    let edit = |o: &mut Vec<Spec>| {
        o[0].at = [220.0, -100.0];
        o[0].yaw = 0.0;
        o[1].at = [220.0, 100.0];
        o[1].yaw = 0.0;
    };
    let run = |rub_all: bool, drop_on_box: bool| {
        let (s, mut w) = placed(Task::TowelRub, edit);
        let mut j = Judge::new(&s);
        let (pick, high) = ([220.0, -100.0, 4.0], 80.0);
        let end = if rub_all { 300.0 } else { 150.0 };
        let drop = if drop_on_box {
            [220.0, 100.0, 40.0]
        } else {
            [230.0, -20.0, 20.0]
        };
        drive(
            &mut w,
            &mut j,
            &[
                ([150.0, 0.0, 200.0], 0.0),
                ([220.0, -100.0, 60.0], 30.0),
                (pick, 30.0),
                (pick, 0.0),
                ([220.0, -100.0, high], 0.0),
                ([150.0, 100.0, high], 0.0),
                ([150.0, 100.0, 38.0], 0.0),
                ([end, 100.0, 38.0], 0.0),
                ([end, 100.0, high], 0.0),
                (drop, 0.0),
                (drop, 30.0),
                ([200.0, 0.0, 150.0], 30.0),
            ],
        );
        (j.rub(), j.success(&w))
    };
    let (rub, ok) = run(true, false);
    assert!(rub.picked && rub.rubbed && ok, "{rub:?}");
    let (rub, ok) = run(false, false);
    assert!(
        rub.picked && !rub.rubbed && !ok,
        "only part of the top: {rub:?}"
    );
    let (rub, ok) = run(true, true);
    assert!(rub.rubbed && !ok, "left on the box");
}
