//! The task state machine, driven by the buttons and by faults.
//!
//! ```text
//!            Task(k)                  Stop / time limit
//!   Idle ───────────────▶ Running(k) ──────────────────▶ Idle   (arm homes)
//!    ▲  ◀── Task(j): restart as Running(j), LSTM state reset ──┘
//!    │                        │ model fault / link lost
//!    └── Task(k) or link back ┴──────────────▶ Fault(kind)      (arm homes or holds)
//! ```
//! Pure logic: [`TaskState::on_event`] says what to do; the loop does it.

use crate::buttons::{ButtonEvent, LedState};
use std::time::Duration;

/// What kind of fault stopped the loop acting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// The servo link is down; the loop reconnects and re-homes, then goes Idle.
    Link,
    /// The model produced something unusable (non-finite mixture); a task press clears it.
    Model,
}

/// Where the task state machine is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskState {
    /// No task running.
    Idle,
    /// A task is running.
    Running {
        /// The task, 0-based.
        task: u8,
        /// When it started, on the loop's clock.
        since: Duration,
    },
    /// A fault; see [`FaultKind`].
    Fault(FaultKind),
}

/// What the loop must do after a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Nothing to do.
    None,
    /// Reset the policy to this task (LSTM state zeroed) and start acting.
    Start(u8),
    /// Stop acting and move home at the homing speed.
    Home,
}

/// Why a task ended (for the log and the counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The stop button.
    Button,
    /// The task ran past its time limit.
    TimeLimit,
    /// A model or servo fault.
    Fault,
    /// The runtime is shutting down.
    Shutdown,
}

impl TaskState {
    /// The LED pattern that shows this state.
    pub fn leds(&self) -> LedState {
        match self {
            TaskState::Idle => LedState::Idle,
            TaskState::Running { task, .. } => LedState::Running(*task),
            TaskState::Fault(_) => LedState::Fault,
        }
    }

    /// The running task (0-based), if any.
    pub fn running_task(&self) -> Option<u8> {
        match self {
            TaskState::Running { task, .. } => Some(*task),
            _ => None,
        }
    }

    /// A button press at `now`. `tasks` is the model's task count.
    pub fn on_event(&mut self, e: ButtonEvent, now: Duration, tasks: usize) -> Action {
        match (e, *self) {
            // The link must come back (and the arm re-home) before anything else.
            (_, TaskState::Fault(FaultKind::Link)) => Action::None,
            (ButtonEvent::Task(k), _) if usize::from(k) >= tasks => Action::None,
            (ButtonEvent::Task(k), _) => {
                *self = TaskState::Running {
                    task: k,
                    since: now,
                };
                Action::Start(k)
            }
            (ButtonEvent::Stop, TaskState::Running { .. }) => {
                *self = TaskState::Idle;
                Action::Home
            }
            (ButtonEvent::Stop, TaskState::Fault(FaultKind::Model)) => {
                *self = TaskState::Idle;
                Action::None
            }
            (ButtonEvent::Stop, _) => Action::None,
        }
    }

    /// Time passes: a running task past `limit` ends.
    pub fn on_time(&mut self, now: Duration, limit: Duration) -> Action {
        if let TaskState::Running { since, .. } = *self
            && now.saturating_sub(since) >= limit
        {
            *self = TaskState::Idle;
            return Action::Home;
        }
        Action::None
    }

    /// A fault: link faults wait for recovery; model faults stop the task and home.
    pub fn on_fault(&mut self, kind: FaultKind) -> Action {
        let was_running = self.running_task().is_some();
        *self = TaskState::Fault(kind);
        if kind == FaultKind::Model && was_running {
            Action::Home
        } else {
            Action::None
        }
    }

    /// The servo link is back and the arm re-homed.
    pub fn on_link_recovered(&mut self) {
        if *self == TaskState::Fault(FaultKind::Link) {
            *self = TaskState::Idle;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const S: Duration = Duration::from_secs(1);

    #[test]
    fn press_runs_stop_homes() {
        let mut s = TaskState::Idle;
        assert_eq!(s.on_event(ButtonEvent::Task(2), S, 5), Action::Start(2));
        assert_eq!(s, TaskState::Running { task: 2, since: S });
        assert_eq!(s.leds(), LedState::Running(2));
        assert_eq!(s.on_event(ButtonEvent::Stop, 2 * S, 5), Action::Home);
        assert_eq!(s, TaskState::Idle);
        assert_eq!(s.on_event(ButtonEvent::Stop, 3 * S, 5), Action::None);
    }

    #[test]
    fn task_change_restarts_and_unknown_task_is_ignored() {
        let mut s = TaskState::Idle;
        s.on_event(ButtonEvent::Task(0), S, 5);
        assert_eq!(s.on_event(ButtonEvent::Task(3), 2 * S, 5), Action::Start(3));
        assert_eq!(
            s,
            TaskState::Running {
                task: 3,
                since: 2 * S
            }
        );
        assert_eq!(s.on_event(ButtonEvent::Task(7), 3 * S, 5), Action::None);
        assert_eq!(s.running_task(), Some(3));
    }

    #[test]
    fn time_limit_ends_the_task() {
        let mut s = TaskState::Idle;
        s.on_event(ButtonEvent::Task(1), S, 5);
        assert_eq!(s.on_time(10 * S, 60 * S), Action::None);
        assert_eq!(s.on_time(61 * S, 60 * S), Action::Home);
        assert_eq!(s, TaskState::Idle);
    }

    #[test]
    fn link_fault_ignores_buttons_until_recovered() {
        let mut s = TaskState::Idle;
        s.on_event(ButtonEvent::Task(1), S, 5);
        assert_eq!(s.on_fault(FaultKind::Link), Action::None);
        assert_eq!(s.on_event(ButtonEvent::Task(2), 2 * S, 5), Action::None);
        assert_eq!(s.leds(), LedState::Fault);
        s.on_link_recovered();
        assert_eq!(s, TaskState::Idle);
    }

    #[test]
    fn model_fault_homes_and_a_press_clears_it() {
        let mut s = TaskState::Idle;
        s.on_event(ButtonEvent::Task(1), S, 5);
        assert_eq!(s.on_fault(FaultKind::Model), Action::Home);
        assert_eq!(s.on_event(ButtonEvent::Task(4), 2 * S, 5), Action::Start(4));
    }
}
