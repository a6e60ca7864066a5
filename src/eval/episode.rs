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
use crate::camera::{Camera, FrameBuf};
use crate::clock::{Clock, SteppedClock};
use crate::pipeline::{self, Origin};
use crate::runtime::{Devices, Runtime};
use crate::servo::ServoBus;
use crate::servo::arm::Arm;
use crate::servo::emulator::{Emulator, SimBus};
use crate::servo::kinematics::{
    ArmModel, ArmPoints, board_order, forward, home_pulses, names_order,
};
use crate::sim::demo::Demonstrator;
use crate::sim::scene::{Object, Scene};
use crate::sim::task::{Approach, Judge, Setup, Task};
use crate::sim::world::{PHYSICS_HZ, World};
use crate::sim::{SimCamera, scene};

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod access;
mod perturb;
mod takeover;

pub use perturb::Perturbation;
pub use takeover::{Takeover, TakeoverHow, TakeoverTiming};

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
    /// The furthest milestone the episode reached: an index into
    /// [`Task::milestones`] (a success: the last).
    pub reached: u8,
    /// When it first reached [`reached`](Self::reached), seconds from the start (`None`:
    /// it reached nothing).
    pub reached_at: Option<f32>,
    /// How near the gripper came to the task's object.
    pub approach: Approach,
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

/// One step of an episode: what happened in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stepped {
    /// The controller ran in this step (a scripted command or a runtime tick).
    pub ticked: bool,
    /// That tick commanded the arm.
    pub commanded: bool,
    /// The episode ended in this step (or before): how.
    pub done: Option<Outcome>,
}

/// Where the wall time of an episode went (for `armpilot bench --sim`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    /// Physics steps taken.
    pub steps: u64,
    /// Controller ticks taken.
    pub ticks: u64,
    /// Physics: the world's step and the judge.
    pub physics: Duration,
    /// The controller: the demonstrator and `Arm`, or the whole runtime tick (the camera's
    /// rendering included).
    pub control: Duration,
    /// Gathering the drawable objects for the camera.
    pub objects: Duration,
}

/// A running episode, stepped one physics step at a time ([`Episode::step`]); [`run`]
/// runs one to its end.
pub struct Episode {
    board: BoardConfig,
    task: Task,
    seed: u64,
    setup: Setup,
    clock: SteppedClock,
    emulator: Arc<Mutex<Emulator>>,
    model: ArmModel,
    /// What the simulated camera draws (bundle policies).
    shared_objects: Arc<Mutex<Vec<Object>>>,
    driver: Driver,
    world: World,
    judge: Judge,
    arm: ArmPoints,
    t0: Duration,
    next_tick: Duration,
    since: Option<Duration>,
    commands: u64,
    objects: Vec<Object>,
    objects_fresh: bool,
    done: Option<Outcome>,
    times: StepTimes,
    /// A camera on a scripted episode (recording demonstrations), and its last frame.
    camera: Option<(Box<SimCamera>, FrameBuf)>,
    /// Disturbances of a scripted episode's commands ([`Episode::perturb`]).
    perturbation: Option<Perturbation>,
    /// A bundle policy taking over a scripted episode now and then ([`Episode::take_over`]).
    takeover: Option<Box<Takeover>>,
    /// The last command was disturbed (pushed, or the policy's).
    perturbed: bool,
}

impl Episode {
    /// Set up the trial of `task` from `seed` on `board`, controlled by `policy`;
    /// `rate_hz` overrides a bundle's control rate, `presses` the buttons a bundle's
    /// runtime sees (default: the task's button at the start).
    pub fn new(
        board: &BoardConfig,
        task: Task,
        seed: u64,
        policy: Policy,
        rate_hz: Option<f32>,
        presses: Option<&[(Duration, ButtonEvent)]>,
    ) -> Result<Episode, EvalError> {
        let setup = Setup::new(task, seed);
        let clock = SteppedClock::new();
        let shared: Arc<dyn Clock> = Arc::new(clock.clone());
        let emulator = Emulator::shared(shared.clone());
        let model = ArmModel::new(&board.arm);
        let shared_objects: Arc<Mutex<Vec<Object>>> = Arc::new(Mutex::new(Vec::new()));
        let driver = match policy {
            Policy::Scripted => {
                let bus: Box<dyn ServoBus> = Box::new(SimBus::new(emulator.clone()));
                let mut arm = Arm::new(bus, board.arm.clone())?;
                arm.start(shared.as_ref())?;
                let home = home_pulses(&board.arm);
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
                .with_objects(shared_objects.clone());
                let start = [(Duration::ZERO, ButtonEvent::Task(task.index() as u8))];
                let dev = Devices {
                    camera: Box::new(camera),
                    arm,
                    buttons: Box::new(ScriptedButtons::new(presses.unwrap_or(&start))?),
                    leds: Box::new(RecordingLeds::default()),
                    clock: shared.clone(),
                };
                let mut rt = Runtime::new(board, pipe, dev)?;
                rt.start()?;
                Driver::Bundle(Box::new(rt))
            }
        };
        let arm = arm_now(&model, &emulator);
        let world = World::new(Scene::default().table, &setup.objects, &arm);
        let judge = Judge::new(&setup);
        let t0 = clock.now();
        Ok(Episode {
            board: board.clone(),
            task,
            seed,
            setup,
            clock,
            emulator,
            model,
            shared_objects,
            driver,
            world,
            judge,
            arm,
            t0,
            next_tick: t0,
            since: None,
            commands: 0,
            objects: Vec::new(),
            objects_fresh: false,
            done: None,
            times: StepTimes::default(),
            camera: None,
            perturbation: None,
            takeover: None,
            perturbed: false,
        })
    }

    fn share_objects(&mut self) {
        let start = Instant::now();
        self.refresh_objects();
        let mut o = self
            .shared_objects
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        o.clear();
        o.extend_from_slice(&self.objects);
        self.times.objects += start.elapsed();
    }

    /// One physics step ([`PHYSICS_HZ`]), and the controller's tick when it is due.
    /// After the episode has ended it changes nothing and returns its outcome again.
    pub fn step(&mut self) -> Result<Stepped, EvalError> {
        let mut s = Stepped {
            ticked: false,
            commanded: false,
            done: self.done,
        };
        if self.done.is_some() {
            return Ok(s);
        }
        let now = self.clock.now();
        let t = now - self.t0;
        if now >= self.next_tick {
            let start = Instant::now();
            let demo_period = Duration::from_secs_f32(1.0 / DEMO_HZ);
            s.ticked = true;
            match &mut self.driver {
                Driver::Scripted(demo, arm) => {
                    if let Some((cam, buf)) = &mut self.camera {
                        cam.latest(buf)?;
                    }
                    let mut p = demo.tick(
                        demo_period.as_secs_f32(),
                        &self.world,
                        &self.judge,
                        &self.setup,
                    );
                    let push = self
                        .perturbation
                        .as_mut()
                        .and_then(|d| d.at(t.as_secs_f32()));
                    self.perturbed = push.is_some() || demo.missed_last();
                    for (v, o) in p.iter_mut().zip(push.unwrap_or_default()) {
                        *v += o;
                    }
                    self.next_tick += demo_period;
                    if demo.finished() {
                        self.done = Some(self.ended(None, t));
                        s.done = self.done;
                        return Ok(s);
                    }
                    let mut desired = board_order(&self.board.arm, &p);
                    if let Some(tk) = self.takeover.as_mut() {
                        let frame = self
                            .camera
                            .as_ref()
                            .map(|(_, b)| b)
                            .filter(|b| b.meta.is_some());
                        tk.progress(t.as_secs_f32(), self.judge.reached());
                        let took =
                            tk.apply(t.as_secs_f32(), frame, arm.last_commanded(), &mut desired)?;
                        self.perturbed |= took;
                        if tk.handed_over() {
                            // the demonstrator takes the arm where the policy left it
                            let held = arm.last_commanded();
                            demo.resume_from(names_order(&self.board.arm, held));
                            for (d, p) in desired.iter_mut().zip(held) {
                                *d = f32::from(*p);
                            }
                        }
                    }
                    arm.command(&desired[..self.board.arm.joints.len()], demo_period)?;
                    s.commanded = true;
                }
                Driver::Bundle(rt) => {
                    s.commanded = rt.tick()? == crate::runtime::TickOutcome::Commanded;
                    self.next_tick = rt.next_deadline();
                }
            }
            self.commands += u64::from(s.commanded);
            self.times.ticks += 1;
            self.times.control += start.elapsed();
        }
        let start = Instant::now();
        self.clock.advance(Duration::from_secs(1) / PHYSICS_HZ);
        self.arm = arm_now(&self.model, &self.emulator);
        self.world.step(&self.arm);
        self.judge.observe(&self.world, &self.arm);
        let success = self.judge.success(&self.world);
        self.times.steps += 1;
        self.times.physics += start.elapsed();
        self.objects_fresh = false;
        if matches!(self.driver, Driver::Bundle(_)) || self.camera.is_some() {
            // The camera draws the objects where the physics has them.
            self.share_objects();
        }
        if success {
            let start = *self.since.get_or_insert(t);
            if t - start >= SETTLE {
                self.done = Some(self.ended(Some(start), t));
            }
        } else {
            self.since = None;
        }
        if self.done.is_none() && t >= self.task.time_limit() {
            let t = self.clock.now() - self.t0;
            self.done = Some(self.ended(None, t));
        }
        s.done = self.done;
        Ok(s)
    }

    /// How the episode ended at `t`: a success from `at`, or (`None`) a failure.
    fn ended(&self, at: Option<Duration>, t: Duration) -> Outcome {
        Outcome {
            task: self.task,
            seed: self.seed,
            success: at.is_some(),
            time_to_success: at.map(|d| d.as_secs_f32()),
            seconds: t.as_secs_f32(),
            commands: self.commands,
            reached: self.judge.reached(),
            reached_at: self.judge.reached_at_s(),
            approach: self.judge.approach(),
        }
    }

    fn refresh_objects(&mut self) {
        if !self.objects_fresh {
            self.objects.clear();
            scene::objects_of(&self.world, &mut self.objects);
            self.objects_fresh = true;
        }
    }
}

/// Run one episode of `task` from `seed` on `board` with `policy` to its end; `rate_hz`
/// overrides the bundle's control rate. `frames` (if any) sees the world every
/// `frame_every`.
pub fn run(
    board: &BoardConfig,
    task: Task,
    seed: u64,
    policy: Policy,
    rate_hz: Option<f32>,
    mut frames: Option<(Duration, FrameHook)>,
) -> Result<Outcome, EvalError> {
    let mut ep = Episode::new(board, task, seed, policy, rate_hz, None)?;
    let mut next_frame = Duration::ZERO;
    loop {
        let t = ep.elapsed();
        let s = ep.step()?;
        if let Some((every, hook)) = frames.as_mut()
            && t >= next_frame
        {
            let arm = *ep.arm();
            hook(t, &arm, ep.objects());
            next_frame += *every;
        }
        if let Some(o) = s.done {
            return Ok(o);
        }
    }
}

enum Driver {
    Scripted(Box<Demonstrator>, Box<Arm<Box<dyn ServoBus>>>),
    Bundle(Box<Runtime>),
}
