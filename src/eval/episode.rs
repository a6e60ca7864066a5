//! One closed-loop episode on the simulated board: a task's trial, a policy, the physics.
//!
//! Time is stepped: the loop advances the clock one physics step ([`PHYSICS_HZ`]) at a time,
//! moves the world to where the emulator's interpolated pulses put the arm, lets the judge
//! look, and runs the controller whenever its tick is due — the scripted demonstrator at
//! its rate through the real `Arm` (safety stage, SSC-32U protocol, emulator), or the
//! whole runtime (camera rendering the world, preprocessing, tract, the sampler with bias
//! b, safety, serial) at the bundle's rate. The episode ends when the task's test has held
//! for [`SETTLE`], at the task's time limit, or when a scripted demonstrator gives up.

use super::EvalError;
use crate::board::BoardConfig;
use crate::buttons::{ButtonEvent, RecordingLeds, ScriptedButtons};
use crate::clock::{Clock, SteppedClock};
use crate::pipeline::{self, Origin};
use crate::runtime::{Devices, Runtime};
use crate::servo::ServoBus;
use crate::servo::arm::Arm;
use crate::servo::emulator::{Emulator, SimBus};
use crate::servo::kinematics::{ArmModel, ArmPoints, JOINT_NAMES, forward};
use crate::sim::demo::Demonstrator;
use crate::sim::scene::{Object, Scene};
use crate::sim::task::{Judge, Setup, Task};
use crate::sim::world::{PHYSICS_HZ, World};
use crate::sim::{SimCamera, scene};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The task's test must hold this long for a success (an object at rest, not passing by).
pub const SETTLE: Duration = Duration::from_millis(500);
/// The scripted demonstrator's rate, as the paper recorded (Hz).
pub const DEMO_HZ: f32 = 30.0;

/// Who controls the arm.
#[derive(Debug, Clone, Copy)]
pub enum Policy<'a> {
    /// The task's scripted demonstrator (ground truth, inverse kinematics).
    Scripted,
    /// A bundle, through the whole runtime.
    Bundle(&'a Path),
}

/// How one episode ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The task.
    pub task: Task,
    /// The trial's seed.
    pub seed: u64,
    /// The task's test held for [`SETTLE`] within the time limit.
    pub success: bool,
    /// Simulated seconds until the test started to hold (successes only).
    pub time_to_success: Option<f32>,
    /// Simulated seconds the episode ran.
    pub seconds: f32,
    /// Control ticks in which the arm was commanded.
    pub commands: u64,
}

/// A frame of the episode for pictures: simulated time and where the arm and objects were.
pub type FrameHook<'a> = &'a mut dyn FnMut(Duration, &ArmPoints, &[Object]);

/// The simulated board's table, with the trial's tape marks.
fn scene_for(setup: &Setup) -> Scene {
    let mut s = Scene::default();
    s.objects.clear();
    s.marks = setup.marks.clone();
    s
}

/// Where the emulator's pulses put the arm now.
fn arm_now(model: &ArmModel, emu: &Arc<Mutex<Emulator>>) -> ArmPoints {
    let e = emu.lock().unwrap_or_else(|e| e.into_inner());
    forward(&model.angles(|ch| e.pulse_at(ch)))
}

/// Run one episode of `task` from `seed` on `board` with `policy`; `rate_hz` overrides
/// the bundle's control rate. `frames` (if any) sees the world every `frame_every`.
pub fn run(
    board: &BoardConfig,
    task: Task,
    seed: u64,
    policy: Policy,
    rate_hz: Option<f32>,
    mut frames: Option<(Duration, FrameHook)>,
) -> Result<Outcome, EvalError> {
    let setup = Setup::new(task, seed);
    let clock = SteppedClock::new();
    let shared: Arc<dyn Clock> = Arc::new(clock.clone());
    let emulator = Emulator::shared(shared.clone());
    let model = ArmModel::new(&board.arm);
    let objects: Arc<Mutex<Vec<Object>>> = Arc::new(Mutex::new(Vec::new()));
    let mut driver = match policy {
        Policy::Scripted => {
            let bus: Box<dyn ServoBus> = Box::new(SimBus::new(emulator.clone()));
            let mut arm = Arm::new(bus, board.arm.clone())?;
            arm.start(shared.as_ref())?;
            let home = home_pulses(board);
            Driver::Scripted(
                Box::new(Demonstrator::new(task, seed, model.clone(), home)),
                Box::new(arm),
            )
        }
        Policy::Bundle(dir) => {
            let mut board = board.clone();
            board.control.seed = seed;
            if let Some(r) = rate_hz {
                board.control.rate_hz = Some(r);
            }
            board.control.task_time_limit_s = task.time_limit().as_secs_f32() + 5.0;
            let pipe = pipeline::prepare(&board, dir, Origin::CommandLine)?;
            let bus: Box<dyn ServoBus> = Box::new(SimBus::new(emulator.clone()));
            let arm = Arm::new(bus, board.arm.clone())?;
            let camera = SimCamera::new(
                &board.camera,
                &board.arm,
                scene_for(&setup),
                shared.clone(),
                Box::new(emulator.clone()),
            )?
            .with_objects(objects.clone());
            let press = [(Duration::ZERO, ButtonEvent::Task(task.index() as u8))];
            let dev = Devices {
                camera: Box::new(camera),
                arm,
                buttons: Box::new(ScriptedButtons::new(&press)?),
                leds: Box::new(RecordingLeds::default()),
                clock: shared.clone(),
            };
            let mut rt = Runtime::new(board, pipe, dev)?;
            rt.start()?;
            Driver::Bundle(Box::new(rt))
        }
    };
    let mut world = World::new(
        scene::Scene::default().table,
        &setup.objects,
        &arm_now(&model, &emulator),
    );
    let mut judge = Judge::new(&setup);
    let step = Duration::from_secs(1) / PHYSICS_HZ;
    let demo_period = Duration::from_secs_f32(1.0 / DEMO_HZ);
    let t0 = clock.now();
    let limit = task.time_limit();
    let (mut next_tick, mut next_frame) = (t0, t0);
    let mut since: Option<Duration> = None;
    let mut commands = 0;
    let mut render_objects = Vec::new();
    loop {
        let now = clock.now();
        let t = now - t0;
        if now >= next_tick {
            let acted = match &mut driver {
                Driver::Scripted(demo, arm) => {
                    let p = demo.tick(demo_period.as_secs_f32(), &world, &judge, &setup);
                    next_tick += demo_period;
                    if demo.finished() {
                        break;
                    }
                    let desired = board_order(board, &p);
                    arm.command(
                        &desired[..board.arm.joints.len()],
                        demo_period.as_millis() as u16,
                    )?;
                    true
                }
                Driver::Bundle(rt) => {
                    let o = rt.tick()?;
                    next_tick = rt.next_deadline();
                    o == crate::runtime::TickOutcome::Commanded
                }
            };
            commands += u64::from(acted);
        }
        clock.advance(step);
        let arm = arm_now(&model, &emulator);
        world.step(&arm);
        judge.observe(&world);
        // The drawable objects, only where something draws them (the camera of a bundle
        // policy, a picture hook): a scripted episode without pictures skips this.
        let frame_due = frames.is_some() && now >= next_frame;
        let camera = matches!(driver, Driver::Bundle(_));
        if camera || frame_due {
            render_objects.clear();
            scene::objects_of(&world, &mut render_objects);
        }
        if camera {
            let mut o = objects.lock().unwrap_or_else(|e| e.into_inner());
            o.clear();
            o.extend_from_slice(&render_objects);
        }
        if frame_due && let Some((every, hook)) = frames.as_mut() {
            hook(t, &arm, &render_objects);
            next_frame += *every;
        }
        if judge.success(&world) {
            let start = *since.get_or_insert(t);
            if t - start >= SETTLE {
                return Ok(outcome(task, seed, Some(start), t, commands));
            }
        } else {
            since = None;
        }
        if t >= limit {
            break;
        }
    }
    let t = clock.now() - t0;
    Ok(outcome(task, seed, None, t, commands))
}

enum Driver {
    Scripted(Box<Demonstrator>, Box<Arm<Box<dyn ServoBus>>>),
    Bundle(Box<Runtime>),
}

fn outcome(task: Task, seed: u64, at: Option<Duration>, t: Duration, commands: u64) -> Outcome {
    Outcome {
        task,
        seed,
        success: at.is_some(),
        time_to_success: at.map(|d| d.as_secs_f32()),
        seconds: t.as_secs_f32(),
        commands,
    }
}

/// The board's home pulses in `JOINT_NAMES` order.
fn home_pulses(board: &BoardConfig) -> [f32; 6] {
    let mut out = [1500.0; 6];
    for (i, name) in JOINT_NAMES.iter().enumerate() {
        if let Some(j) = board.arm.joints.iter().find(|j| j.name == *name) {
            out[i] = f32::from(j.home_us);
        }
    }
    out
}

/// Pulses in `JOINT_NAMES` order → the board's joint order.
fn board_order(board: &BoardConfig, p: &[f32; 6]) -> [f32; 8] {
    let mut out = [0.0; 8];
    for (k, j) in board.arm.joints.iter().enumerate().take(8) {
        out[k] = JOINT_NAMES
            .iter()
            .position(|n| *n == j.name)
            .map_or(f32::from(j.home_us), |i| p[i]);
    }
    out
}
