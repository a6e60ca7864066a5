//! The episode's accessors: time, trial, arm, objects, camera frame, runtime.

use super::{Driver, Episode, Outcome, Perturbation, StepTimes, Takeover, TakeoverHow, scene_for};
use crate::board::BoardConfig;
use crate::camera::{Camera, FrameBuf};
use crate::clock::Clock;
use crate::eval::EvalError;
use crate::runtime::Runtime;
use crate::servo::kinematics::ArmPoints;
use crate::sim::SimCamera;
use crate::sim::scene::{Object, Scene};
use crate::sim::task::{Setup, Task};
use crate::sim::world::World;
use std::sync::Arc;
use std::time::Duration;

impl Episode {
    /// Give a scripted episode the simulated board's camera: from now on each controller
    /// tick first takes the newest frame (the world as it is when the command is sent,
    /// as a recorder sees it), readable with [`frame`](Self::frame). A bundle's episode
    /// has its camera in the runtime already (this does nothing there).
    pub fn attach_camera(&mut self) -> Result<(), EvalError> {
        if matches!(self.driver, Driver::Bundle(_)) || self.camera.is_some() {
            return Ok(());
        }
        let clock: Arc<dyn Clock> = Arc::new(self.clock.clone());
        let mut cam = SimCamera::new(
            &self.board.camera,
            &self.board.arm,
            scene_for(&self.setup),
            clock,
            Box::new(self.emulator.clone()),
        )?
        .with_objects(self.shared_objects.clone());
        cam.start()?;
        let buf = FrameBuf::with_capacity(cam.max_frame_bytes());
        self.camera = Some((Box::new(cam), buf));
        self.share_objects();
        Ok(())
    }

    /// The camera's newest frame, taken at the last controller tick (scripted episodes
    /// with [`attach_camera`](Self::attach_camera)), or the runtime's.
    pub fn frame(&self) -> Option<&FrameBuf> {
        match (&self.driver, &self.camera) {
            (Driver::Bundle(rt), _) => rt.last_frame(),
            (_, Some((_, buf))) => buf.meta.is_some().then_some(buf),
            _ => None,
        }
    }

    /// Disturb a scripted episode's commands from now on ([`Perturbation`]: DART bursts of
    /// `sigma_us` µs per arm joint, drawn from the trial's seed); the safety stage still
    /// limits every command. A bundle's episode is not disturbed (this does nothing there).
    pub fn perturb(&mut self, sigma_us: f32) {
        if matches!(self.driver, Driver::Scripted(..)) {
            self.perturbation = Some(Perturbation::new(sigma_us, self.seed));
        }
    }

    /// Miss a scripted episode's first grasp on purpose by `mm` and grasp again
    /// ([`crate::sim::demo::Demonstrator::miss_first_grasp`]); the miss's commands count as
    /// disturbed ([`last_perturbed`](Self::last_perturbed)). A bundle's episode is not
    /// changed (this does nothing there).
    pub fn miss_first_grasp(&mut self, mm: f32) {
        if let Driver::Scripted(demo, _) = &mut self.driver {
            demo.miss_first_grasp(mm);
        }
    }

    /// Come in to a scripted episode's grasps low, at `mm` above the table
    /// ([`crate::sim::demo::Demonstrator::approach_low`]; 0: from the travel height). A
    /// bundle's episode is not changed (this does nothing there).
    pub fn approach_low(&mut self, mm: f32) {
        if let Driver::Scripted(demo, _) = &mut self.driver {
            demo.approach_low(mm);
        }
    }

    /// Let the bundle at `dir` take the arm of a scripted episode in bursts from now on
    /// ([`Takeover`]: the policy's own mistakes as the disturbance, the demonstrator's way
    /// back as the targets) as `how` says (the gripper too, the gaps and bursts). Needs the
    /// camera ([`attach_camera`](Self::attach_camera)). A bundle's episode is not
    /// taken over (this does nothing there).
    pub fn take_over(&mut self, dir: &std::path::Path, how: TakeoverHow) -> Result<(), EvalError> {
        if matches!(self.driver, Driver::Scripted(..)) {
            let tk = Takeover::new(&self.board, dir, self.task, self.seed, how)?;
            self.takeover = Some(Box::new(tk));
        }
        Ok(())
    }

    /// The last scripted command was disturbed ([`perturb`](Self::perturb)), the
    /// policy's ([`take_over`](Self::take_over)) or part of a grasp missed on purpose
    /// ([`miss_first_grasp`](Self::miss_first_grasp)).
    pub fn last_perturbed(&self) -> bool {
        self.perturbed
    }

    /// The pulses last commanded (after the safety stage), in the board's joint order.
    pub fn commanded(&self) -> &[u16] {
        match &self.driver {
            Driver::Bundle(rt) => rt.devices().arm.last_commanded(),
            Driver::Scripted(_, arm) => arm.last_commanded(),
        }
    }

    /// The board the episode runs on.
    pub fn board(&self) -> &BoardConfig {
        &self.board
    }

    /// Simulated time since the episode started.
    pub fn elapsed(&self) -> Duration {
        self.clock.now() - self.t0
    }
    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }
    /// The trial: initial poses, marks, goal.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }
    /// The scene the camera sees before the objects are drawn: the table and the marks.
    pub fn scene(&self) -> Scene {
        scene_for(&self.setup)
    }
    /// Where the arm is now.
    pub fn arm(&self) -> &ArmPoints {
        &self.arm
    }
    /// The objects as the camera draws them, where the physics has them now.
    pub fn objects(&mut self) -> &[Object] {
        self.refresh_objects();
        &self.objects
    }
    /// The physics.
    pub fn world(&self) -> &World {
        &self.world
    }
    /// The runtime of a bundle policy (`None` for the scripted demonstrator).
    pub fn runtime(&self) -> Option<&Runtime> {
        match &self.driver {
            Driver::Bundle(rt) => Some(rt),
            Driver::Scripted(..) => None,
        }
    }
    /// The runtime of a bundle policy, mutably (to stop it, or for its summary).
    pub fn runtime_mut(&mut self) -> Option<&mut Runtime> {
        match &mut self.driver {
            Driver::Bundle(rt) => Some(rt),
            Driver::Scripted(..) => None,
        }
    }
    /// Where the wall time went so far.
    pub fn times(&self) -> &StepTimes {
        &self.times
    }
    /// The outcome, once the episode has ended.
    pub fn outcome(&self) -> Option<Outcome> {
        self.done
    }
}
