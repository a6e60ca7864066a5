use super::*;
use std::sync::{Arc, Mutex};

/// A fake backend: the test pushes edges, the next poll takes them all.
#[derive(Clone, Default)]
struct Fake(Arc<Mutex<Vec<Edge>>>);

impl Fake {
    fn edge(&self, role: PinRole, pressed: bool, ms: u64) {
        self.0.lock().unwrap().push(Edge {
            role,
            pressed,
            at: Duration::from_millis(ms),
        });
    }
    /// Press at `ms`, release 80 ms later.
    fn click(&self, role: PinRole, ms: u64) {
        self.edge(role, true, ms);
        self.edge(role, false, ms + 80);
    }
}

impl EdgeSource for Fake {
    fn drain(&mut self, _now: Duration, out: &mut Batch) {
        let mut v = self.0.lock().unwrap();
        let n = v.len().min(out.capacity() - out.len());
        for e in v.drain(..n) {
            out.push(e).unwrap();
        }
    }
}

fn buttons() -> (Fake, SelectorButtons<Fake>) {
    let f = Fake::default();
    (
        f.clone(),
        SelectorButtons::new(f, Duration::from_millis(30)),
    )
}

/// Everything the next polls return until one returns None.
fn drain(b: &mut dyn TaskButtons) -> Vec<ButtonEvent> {
    std::iter::from_fn(|| b.poll(Duration::ZERO)).collect()
}

const T0: PinRole = PinRole::Task(0);
const T2: PinRole = PinRole::Task(2);

#[test]
fn a_press_is_an_accepted_falling_edge() {
    let (f, mut b) = buttons();
    assert_eq!(b.poll(Duration::ZERO), None);
    f.edge(T2, false, 0); // a release alone is nothing
    assert_eq!(drain(&mut b), []);
    f.edge(T2, true, 500);
    assert_eq!(b.poll(Duration::ZERO), Some(ButtonEvent::Task(2)));
    assert_eq!(b.poll(Duration::ZERO), None, "one event per press");
}

#[test]
fn bounces_within_debounce_are_ignored() {
    let (f, mut b) = buttons();
    // Press with contact bounce: down, up 5 ms later, down again at 12 ms, released at 200.
    f.edge(T0, true, 1000);
    f.edge(T0, false, 1005);
    f.edge(T0, true, 1012);
    f.edge(T0, false, 1200);
    // Bounce on release: a falling edge 10 ms after the accepted rising edge.
    f.edge(T0, true, 1210);
    assert_eq!(drain(&mut b), [ButtonEvent::Task(0)]);
    assert_eq!(b.stats().bounced, 3);
    // A real second press well later counts.
    f.click(T0, 2000);
    assert_eq!(drain(&mut b), [ButtonEvent::Task(0)]);
}

#[test]
fn debounce_is_per_button() {
    let (f, mut b) = buttons();
    f.edge(T0, true, 100);
    f.edge(T2, true, 105); // another button 5 ms later is not a bounce
    assert_eq!(drain(&mut b), [ButtonEvent::Task(0), ButtonEvent::Task(2)]);
}

#[test]
fn double_press_of_one_task_counts_once() {
    let (f, mut b) = buttons();
    // A quick double tap: press, release, press again 120 ms after the first press.
    f.edge(T2, true, 1000);
    f.edge(T2, false, 1050);
    f.edge(T2, true, 1120);
    assert_eq!(drain(&mut b), [ButtonEvent::Task(2)]);
    assert_eq!(b.stats().repeats, 1);
    // The same task pressed again (in a later window) while the first is still pending.
    let mut s = Selector::new(Duration::from_millis(30));
    s.feed(&[Edge {
        role: T0,
        pressed: true,
        at: Duration::from_secs(5),
    }]);
    s.feed(&[Edge {
        role: T0,
        pressed: true,
        at: Duration::from_secs(6),
    }]);
    assert_eq!(s.pending(), 1, "a task already pending is not queued twice");
    s.feed(&[Edge {
        role: T2,
        pressed: true,
        at: Duration::from_secs(7),
    }]);
    assert_eq!(
        (s.pop(), s.pop(), s.pop()),
        (Some(ButtonEvent::Task(0)), Some(ButtonEvent::Task(2)), None)
    );
}

#[test]
fn stop_wins_over_a_task_in_the_same_window() {
    let (f, mut b) = buttons();
    f.edge(T2, true, 1000);
    f.edge(PinRole::Stop, true, 1010);
    f.edge(T0, true, 1020);
    assert_eq!(drain(&mut b), [ButtonEvent::Stop]);
    assert_eq!(b.stats().overruled, 2);
    // Stop also discards task events still pending from earlier windows.
    let mut s = Selector::new(Duration::from_millis(30));
    s.feed(&[Edge {
        role: T2,
        pressed: true,
        at: Duration::from_secs(2),
    }]);
    s.feed(&[Edge {
        role: PinRole::Stop,
        pressed: true,
        at: Duration::from_secs(3),
    }]);
    assert_eq!((s.pop(), s.pop()), (Some(ButtonEvent::Stop), None));
    assert_eq!(s.stats().overruled, 1);
    // In separate windows a task after a stop is a new choice.
    f.click(PinRole::Stop, 3000);
    assert_eq!(b.poll(Duration::ZERO), Some(ButtonEvent::Stop));
    f.click(T2, 3100);
    assert_eq!(drain(&mut b), [ButtonEvent::Task(2)]);
}

#[test]
fn overflow_drops_the_oldest_and_counts() {
    let mut s = Selector::new(Duration::from_millis(30));
    let tasks = [0u8, 1, 2, 3];
    for i in 0..(QUEUE_LEN as u64 + 3) {
        let k = tasks[(i % 4) as usize];
        s.feed(&[Edge {
            role: PinRole::Task(k),
            pressed: true,
            at: Duration::from_secs(i),
        }]);
    }
    assert_eq!(s.pending(), QUEUE_LEN);
    assert_eq!(s.stats().overflowed, 3);
    // The three oldest (tasks 0, 1, 2) are gone: the first left is task 3.
    assert_eq!(s.pop(), Some(ButtonEvent::Task(3)));
}

#[test]
fn edge_queue_keeps_the_newest_when_full() {
    let q = Arc::new(EdgeQueue::new());
    for i in 0..(EDGE_QUEUE_LEN as u64 + 5) {
        q.push(Edge {
            role: T0,
            pressed: i % 2 == 0,
            at: Duration::from_millis(i * 100),
        });
    }
    let mut src = q.clone();
    assert_eq!(src.dropped(), 5);
    let mut batch = Batch::new();
    src.drain(Duration::ZERO, &mut batch);
    assert_eq!(batch.len(), BATCH_LEN);
    assert_eq!(
        batch[0].at,
        Duration::from_millis(500),
        "the 5 oldest were dropped"
    );
    let mut b = SelectorButtons::new(q, Duration::from_millis(30));
    assert!(b.poll(Duration::ZERO).is_some());
    assert_eq!(b.stats().overflowed, 5);
}

#[test]
fn blink_codes() {
    let ms = Duration::from_millis;
    assert!(status_led_on(LedState::Idle, ms(1200)) && !status_led_on(LedState::Idle, ms(1700)));
    assert!(status_led_on(LedState::Running(3), ms(1700)));
    assert!(status_led_on(LedState::Fault, ms(1050)) && !status_led_on(LedState::Fault, ms(1150)));
    assert!(
        task_led_on(3, LedState::Running(3), ms(0)) && !task_led_on(2, LedState::Running(3), ms(0))
    );
    assert!(!task_led_on(0, LedState::Idle, ms(100)));
    assert!((0..5).all(|k| task_led_on(k, LedState::Fault, ms(40))));
    assert!((0..5).all(|k| !task_led_on(k, LedState::Fault, ms(140))));
}
