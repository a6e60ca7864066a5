//! What a press means — shared by every backend (GPIO, stdin, FIFO).
//!
//! Backends deliver raw [`Edge`]s (which button, pressed or released, when); each
//! `poll` feeds the edges that arrived since the last one (one *poll window*) to the
//! [`Selector`], which turns them into [`ButtonEvent`]s:
//! - Debounce: an edge within `debounce_ms` of the last accepted edge on the same button
//!   is ignored (contact bounce).
//! - A press is an accepted falling edge (`pressed = true`; the buttons are active low).
//! - Repeats: a second press of the same task within [`REPEAT_WINDOW`] (or within
//!   `debounce_ms`, if longer) of the first counts once, and so does a press of a task
//!   that is already the newest pending event.
//! - Stop wins: if stop is pressed in a poll window, only `Stop` comes out of it — task
//!   presses of the same window, and task events still pending, are discarded.
//! - The pending queue holds [`QUEUE_LEN`] events; when full the oldest is dropped (and
//!   counted in [`SelectorStats::overflowed`]).
//!
//! Nothing here allocates: queues are `heapless`, sized at compile time.

use super::{ButtonEvent, LedState, MAX_TASK_BUTTONS, TaskButtons};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Pending events the selector holds.
pub const QUEUE_LEN: usize = 16;
/// Edges one poll takes from a backend (the rest wait for the next poll).
pub const BATCH_LEN: usize = 32;
/// Edges a backend buffers between polls.
pub const EDGE_QUEUE_LEN: usize = 64;
/// Two presses of one task closer than this are one press.
pub const REPEAT_WINDOW: Duration = Duration::from_millis(250);

/// Which button an edge is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PinRole {
    /// Task k (0-based).
    Task(u8),
    /// The stop button.
    Stop,
}

impl std::fmt::Display for PinRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PinRole::Task(k) => write!(f, "task {k} button"),
            PinRole::Stop => write!(f, "stop button"),
        }
    }
}

/// One raw edge. `at` is on the backend's own timeline (only differences matter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Edge {
    /// The button.
    pub role: PinRole,
    /// `true`: falling edge (pressed); `false`: rising edge (released).
    pub pressed: bool,
    /// When the edge happened.
    pub at: Duration,
}

/// A poll window's worth of edges.
pub type Batch = heapless::Vec<Edge, BATCH_LEN>;

/// Counters of what the [`Selector`] did with its edges.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SelectorStats {
    /// Edges fed in.
    pub edges: u64,
    /// Edges ignored by the debounce.
    pub bounced: u64,
    /// Presses that repeated a task press.
    pub repeats: u64,
    /// Task presses or pending task events discarded because stop was pressed.
    pub overruled: u64,
    /// Events or edges dropped because a queue was full.
    pub overflowed: u64,
}

/// Edges → events (see the module docs).
#[derive(Debug, Clone)]
pub struct Selector {
    debounce: Duration,
    repeat: Duration,
    /// Last accepted edge per button: tasks 0.., then stop.
    last_edge: [Option<Duration>; MAX_TASK_BUTTONS + 1],
    last_press: Option<(u8, Duration)>,
    queue: heapless::Deque<ButtonEvent, QUEUE_LEN>,
    stats: SelectorStats,
}

impl Selector {
    /// A selector with `debounce` (the repeat window is at least as long).
    pub fn new(debounce: Duration) -> Selector {
        Selector {
            debounce,
            repeat: REPEAT_WINDOW.max(debounce),
            last_edge: [None; MAX_TASK_BUTTONS + 1],
            last_press: None,
            queue: heapless::Deque::new(),
            stats: SelectorStats::default(),
        }
    }

    /// One poll window of edges, in arrival order.
    pub fn feed(&mut self, edges: &[Edge]) {
        let mut stop = false;
        let mut presses: heapless::Vec<u8, BATCH_LEN> = heapless::Vec::new();
        for e in edges {
            self.stats.edges += 1;
            let slot = match e.role {
                PinRole::Task(k) if (k as usize) < MAX_TASK_BUTTONS => k as usize,
                PinRole::Task(_) => continue,
                PinRole::Stop => MAX_TASK_BUTTONS,
            };
            if let Some(t) = self.last_edge[slot]
                && e.at.saturating_sub(t) < self.debounce
            {
                self.stats.bounced += 1;
                continue;
            }
            self.last_edge[slot] = Some(e.at);
            match (e.pressed, e.role) {
                (false, _) => {}
                (true, PinRole::Stop) => stop = true,
                (true, PinRole::Task(k)) => {
                    let repeat = matches!(self.last_press, Some((lk, lt)) if lk == k && e.at.saturating_sub(lt) < self.repeat);
                    self.last_press = Some((k, e.at));
                    if repeat {
                        self.stats.repeats += 1;
                    } else if presses.push(k).is_err() {
                        self.stats.overflowed += 1;
                    }
                }
            }
        }
        if stop {
            self.stats.overruled += presses.len() as u64;
            for _ in 0..self.queue.len() {
                match self.queue.pop_front() {
                    Some(ButtonEvent::Task(_)) => self.stats.overruled += 1,
                    Some(ev) => self.push(ev),
                    None => {}
                }
            }
            self.last_press = None;
            if self.queue.back() != Some(&ButtonEvent::Stop) {
                self.push(ButtonEvent::Stop);
            }
            return;
        }
        for k in presses {
            if self.queue.back() == Some(&ButtonEvent::Task(k)) {
                self.stats.repeats += 1;
            } else {
                self.push(ButtonEvent::Task(k));
            }
        }
    }

    fn push(&mut self, ev: ButtonEvent) {
        if self.queue.is_full() {
            self.queue.pop_front();
            self.stats.overflowed += 1;
        }
        let _ = self.queue.push_back(ev);
    }

    /// The oldest pending event.
    pub fn pop(&mut self) -> Option<ButtonEvent> {
        self.queue.pop_front()
    }

    /// Number of pending events.
    pub fn pending(&self) -> usize {
        self.queue.len()
    }

    /// The counters so far.
    pub fn stats(&self) -> SelectorStats {
        self.stats
    }
}

/// Where a backend's edges come from.
pub trait EdgeSource: Send {
    /// Move the edges that arrived since the last call into `out` (never blocks; stops
    /// when `out` is full). `now` is the loop's clock, for sources that stamp edges as
    /// they read them.
    fn drain(&mut self, now: Duration, out: &mut Batch);
    /// Edges the source itself dropped (its buffer was full).
    fn dropped(&self) -> u64 {
        0
    }
}

/// Edges pushed by another thread (GPIO callbacks, the stdin reader), drained by `poll`.
#[derive(Debug, Default)]
pub struct EdgeQueue {
    q: Mutex<heapless::Deque<Edge, EDGE_QUEUE_LEN>>,
    dropped: AtomicU64,
}

impl EdgeQueue {
    /// An empty queue.
    pub fn new() -> EdgeQueue {
        EdgeQueue::default()
    }
    /// Add an edge; when full, the oldest is dropped (and counted).
    pub fn push(&self, e: Edge) {
        let mut q = self.q.lock().unwrap_or_else(|p| p.into_inner());
        if q.is_full() {
            q.pop_front();
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        let _ = q.push_back(e);
    }
}

impl EdgeSource for std::sync::Arc<EdgeQueue> {
    fn drain(&mut self, _now: Duration, out: &mut Batch) {
        let mut q = self.q.lock().unwrap_or_else(|p| p.into_inner());
        while !out.is_full() {
            match q.pop_front() {
                Some(e) => {
                    let _ = out.push(e);
                }
                None => break,
            }
        }
    }
    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// A [`TaskButtons`] made of an edge source and a [`Selector`].
pub struct SelectorButtons<S: EdgeSource> {
    source: S,
    selector: Selector,
    batch: Batch,
}

impl<S: EdgeSource> SelectorButtons<S> {
    /// Buttons reading `source`, debounced by `debounce`.
    pub fn new(source: S, debounce: Duration) -> SelectorButtons<S> {
        SelectorButtons {
            source,
            selector: Selector::new(debounce),
            batch: Batch::new(),
        }
    }
    /// The selector's counters, with the source's dropped edges added to `overflowed`.
    pub fn stats(&self) -> SelectorStats {
        let mut s = self.selector.stats();
        s.overflowed += self.source.dropped();
        s
    }
    /// The edge source.
    pub fn source(&self) -> &S {
        &self.source
    }
}

impl<S: EdgeSource> TaskButtons for SelectorButtons<S> {
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent> {
        self.batch.clear();
        self.source.drain(now, &mut self.batch);
        if !self.batch.is_empty() {
            self.selector.feed(&self.batch);
        }
        self.selector.pop()
    }
}

/// Status LED: slow blink (1 Hz) idle, steady on running, fast blink (5 Hz) fault.
pub fn status_led_on(state: LedState, now: Duration) -> bool {
    let ms = now.as_millis();
    match state {
        LedState::Idle => ms % 1000 < 500,
        LedState::Running(_) => true,
        LedState::Fault => ms % 200 < 100,
    }
}

/// Per-task LED `task`: lit while its task runs, all blink (5 Hz) on fault, off idle.
pub fn task_led_on(task: usize, state: LedState, now: Duration) -> bool {
    match state {
        LedState::Idle => false,
        LedState::Running(k) => k as usize == task,
        LedState::Fault => now.as_millis() % 200 < 100,
    }
}

#[cfg(test)]
mod tests;
