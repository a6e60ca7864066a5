//! Timed input, the simulated twin of a gamepad or keyboard (tests, demos).

use super::{Action, Input, TeleopError, TeleopInput};
use std::time::Duration;

/// One timed change of the input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scripted {
    /// From now on move with these velocities (x, y, z, pitch, roll) and fingers.
    Move([f32; 5], f32),
    /// An action, once.
    Act(Action),
    /// The device goes silent (as if unplugged) until the next event.
    Silence,
}

/// Plays `(time, event)` pairs in time order.
pub struct ScriptedInput {
    events: Vec<(Duration, Scripted)>,
    next: usize,
    velocity: [f32; 5],
    grip: f32,
    silent: bool,
}

impl ScriptedInput {
    /// Events at `(seconds, event)`, sorted by time.
    pub fn at_seconds(events: Vec<(f32, Scripted)>) -> ScriptedInput {
        ScriptedInput::new(
            events
                .into_iter()
                .map(|(t, e)| (Duration::from_secs_f32(t), e))
                .collect(),
        )
    }

    /// The events, sorted by time.
    pub fn new(mut events: Vec<(Duration, Scripted)>) -> ScriptedInput {
        events.sort_by_key(|e| e.0);
        ScriptedInput {
            events,
            next: 0,
            velocity: [0.0; 5],
            grip: 0.0,
            silent: false,
        }
    }
}

impl TeleopInput for ScriptedInput {
    fn name(&self) -> &str {
        "scripted input"
    }

    fn poll(&mut self, now: Duration) -> Result<Input, TeleopError> {
        let mut actions = heapless::Vec::new();
        while let Some(&(t, e)) = self.events.get(self.next) {
            if t > now {
                break;
            }
            self.next += 1;
            match e {
                Scripted::Move(v, g) => {
                    self.velocity = v;
                    self.grip = g;
                    self.silent = false;
                }
                Scripted::Act(a) => {
                    let _ = actions.push(a);
                    self.silent = false;
                }
                Scripted::Silence => self.silent = true,
            }
        }
        Ok(Input {
            velocity: self.velocity,
            grip: self.grip,
            actions,
            last_event: (!self.silent).then_some(now),
        })
    }
}
