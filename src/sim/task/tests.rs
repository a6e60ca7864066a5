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

/// The milestone a judge of the seed-1 trial sees in a world with its objects edited.
fn reached(task: Task, edit: impl FnOnce(&mut Vec<Spec>)) -> &'static str {
    let (_, w) = placed(task, edit);
    let mut j = Judge::new(&Setup::new(task, 1));
    j.observe(&w, &arm_at([150.0, 0.0, 200.0], 0.0));
    task.milestones()[usize::from(j.reached())]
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
            let arm = arm_at(p, open);
            w.step(&arm);
            j.observe(w, &arm);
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
        (j.rub(), j.success(&w), j)
    };
    let name = |j: &Judge| Task::TowelRub.milestones()[usize::from(j.reached())];
    let (rub, ok, j) = run(true, false);
    assert!(rub.picked && rub.rubbed && ok, "{rub:?}");
    assert_eq!(name(&j), "put the towel back");
    let (rub, ok, j) = run(false, false);
    assert!(
        rub.picked && !rub.rubbed && !ok,
        "only part of the top: {rub:?}"
    );
    assert_eq!(name(&j), "rubbed part of the box");
    let (rub, ok, j) = run(true, true);
    assert!(rub.rubbed && !ok, "left on the box");
    assert_eq!(name(&j), "rubbed all of it");
}

#[test]
fn push_milestones_follow_the_object() {
    let s = Setup::new(Task::PushPlate, 1);
    let (Goal::Near { at, .. }, start) = (s.goal, s.objects[0].at) else {
        panic!()
    };
    let towards = |f: f32| {
        move |o: &mut Vec<Spec>| {
            o[0].at = [0, 1].map(|i| start[i] + (at[i] - start[i]) * f);
        }
    };
    assert_eq!(reached(Task::PushPlate, |_| {}), "nothing");
    assert_eq!(reached(Task::PushPlate, towards(0.2)), "moved the plate");
    assert_eq!(reached(Task::PushPlate, towards(0.6)), "pushed it half way");
    assert_eq!(
        reached(Task::PushPlate, towards(1.0)),
        "pushed it into the circle"
    );
    let boxed = |dx: f32, yaw_deg: f32| {
        move |o: &mut Vec<Spec>| {
            o[0].at = [200.0 + dx, 0.0];
            o[0].yaw = yaw_deg.to_radians();
        }
    };
    assert_eq!(reached(Task::PushBox, |_| {}), "nothing");
    assert_eq!(
        reached(Task::PushBox, boxed(0.0, 30.0)),
        "pushed it into the outline"
    );
    assert_eq!(
        reached(Task::PushBox, boxed(0.0, 0.0)),
        "turned it to the outline"
    );
    let s = Setup::new(Task::PushBox, 1);
    let start = s.objects[0].at;
    let nudged = move |o: &mut Vec<Spec>| o[0].at = [start[0] + 15.0, start[1]];
    assert_eq!(reached(Task::PushBox, nudged), "moved the box");
}

#[test]
fn pliers_milestones() {
    let open = Setup::new(Task::ClosePliers, 1).objects[0].open;
    let pl = |o_rad: f32, yaw_deg: f32| {
        move |o: &mut Vec<Spec>| {
            o[0].open = o_rad;
            o[0].yaw = yaw_deg.to_radians();
        }
    };
    assert_eq!(reached(Task::ClosePliers, |_| {}), "nothing");
    let part = move |o: &mut Vec<Spec>| o[0].open = open - 0.15;
    assert_eq!(reached(Task::ClosePliers, part), "moved the pliers");
    assert_eq!(reached(Task::ClosePliers, pl(0.0, 20.0)), "closed them");
    assert_eq!(
        reached(Task::ClosePliers, pl(0.0, 0.0)),
        "closed and squared them"
    );
}

#[test]
fn pick_place_milestones_are_the_furthest_reached() {
    let edit = |o: &mut Vec<Spec>| {
        o[0].at = [220.0, -100.0];
        o[1].at = [220.0, 100.0];
    };
    let run = |path: &[([f32; 3], f32)]| {
        let (s, mut w) = placed(Task::PickPlace, edit);
        let mut j = Judge::new(&s);
        drive(&mut w, &mut j, path);
        let a = j.approach();
        assert!(
            a.low_mm.is_some(),
            "every path comes down to the table: {a:?}"
        );
        (
            Task::PickPlace.milestones()[usize::from(j.reached())],
            j.success(&w),
            a.closed_mm.map(|d| d.round()),
            a.grasps,
        )
    };
    let take = [
        ([150.0, 0.0, 200.0], 30.0),
        ([220.0, -100.0, 60.0], 30.0),
        ([220.0, -100.0, 6.0], 30.0),
        ([220.0, -100.0, 6.0], 0.0),
        ([220.0, -100.0, 80.0], 0.0),
    ];
    assert_eq!(run(&take[..3]), ("nothing", false, None, 0), "never closed");
    let beside = [
        ([150.0, 0.0, 200.0], 30.0),
        ([220.0, -50.0, 6.0], 30.0),
        ([220.0, -50.0, 6.0], 0.0),
        ([220.0, -50.0, 80.0], 0.0),
    ];
    assert_eq!(
        run(&beside),
        ("nothing", false, Some(50.0), 1),
        "closed 5 cm beside it"
    );
    // the wrap at (220, -100): the tip 50 mm towards +y is short of it along the reach
    // (which points away from the base, through -y) and across (the base turned short)
    let (s, mut w) = placed(Task::PickPlace, edit);
    let mut j = Judge::new(&s);
    drive(&mut w, &mut j, &beside);
    let [along, across] = j.approach().closed_offset_mm.unwrap();
    let r = 220f32.hypot(100.0);
    assert!((along - (-50.0 * 100.0 / r)).abs() < 1.0, "{along}");
    assert!((across - (-50.0 * 220.0 / r)).abs() < 1.0, "{across}");
    // the wrap had not moved: it was where it was placed
    let [x, y] = j.approach().closed_object_mm.unwrap();
    assert!(
        (x - 220.0).abs() < 1.0 && (y + 100.0).abs() < 1.0,
        "({x}, {y})"
    );
    // it closed standing still (the drive closes without moving the tip)
    let speed = j.approach().closed_speed_mm_s.unwrap();
    assert!(speed < 1.0, "{speed} mm/s");
    let mut dropped = take.to_vec();
    dropped.extend([([220.0, -100.0, 20.0], 30.0)]);
    assert_eq!(run(&dropped), ("took the wrap", false, Some(0.0), 1));
    let mut over = take.to_vec();
    over.extend([([220.0, 100.0, 80.0], 0.0), ([220.0, -20.0, 80.0], 0.0)]);
    over.extend([([220.0, -20.0, 20.0], 30.0)]);
    assert_eq!(
        run(&over),
        ("carried it over the plate", false, Some(0.0), 1),
        "dropped beside it"
    );
    let mut put = take.to_vec();
    put.extend([([220.0, 100.0, 80.0], 0.0), ([220.0, 100.0, 30.0], 0.0)]);
    put.extend([([220.0, 100.0, 30.0], 30.0), ([150.0, 0.0, 150.0], 30.0)]);
    assert_eq!(run(&put), ("left it in the plate", true, Some(0.0), 1));
    // a miss beside it, the fingers opened again, then the grasp: two tried; a close high
    // above it or far from it is none
    let mut again = beside.to_vec();
    again.extend([([220.0, -100.0, 80.0], 30.0)]);
    again.extend(take[1..].iter().copied());
    assert_eq!(run(&again), ("took the wrap", false, Some(0.0), 2));
    let elsewhere = [
        ([150.0, 0.0, 200.0], 30.0),
        ([220.0, -100.0, 80.0], 0.0),
        ([220.0, 100.0, 6.0], 30.0),
        ([220.0, 100.0, 6.0], 0.0),
        ([220.0, -100.0, 6.0], 0.0),
    ];
    assert_eq!(
        run(&elsewhere).3,
        0,
        "closed at the plate, then low over the wrap shut"
    );
}
