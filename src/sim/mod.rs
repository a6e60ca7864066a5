//! The simulated board: the objects on the table as rigid bodies the arm pushes and
//! grasps ([`world`]), the paper's five tasks and their tests ([`task`]), scripted
//! demonstrators ([`demo`]), and a rendered webcam, so `armpilot sim` and `armpilot eval`
//! run the real preprocessing path (YUYV → RGB → crop/resize → network) on frames that
//! look like a webcam's.
//!
//! # Maintainer's manual
//! ```text
//!  SSC-32U emulator ──pulse_at(ch)──▶ PulseSource ──▶ ArmModel::angles ──▶ forward()
//!  (servo::emulator)                  (camera.rs)     (kinematics.rs)     ArmPoints
//!                                                                            │
//!  Scene (scene.rs) ──▶ Renderer (render.rs): background cache + arm ◀───────┘
//!                        │ tiny-skia RGBA pixmap (draw.rs)
//!                        ▼
//!                       yuv.rs: RGBA → YUYV, BT.601 limited, sensor noise + vignette
//!                        ▼
//!  SimCamera (camera.rs): Camera trait, frame slots on the shared clock, faults
//!                        ▼
//!  FrameBuf ──▶ model::image (the real path)             contact.rs: PNG contact sheets
//! ```
//! - [`kinematics`] (`servo::kinematics`, re-exported): AL5D link lengths, pulse → angle per joint from the board config,
//!   forward kinematics to 3-D points (mm, base at the origin, z up).
//! - [`render`]: the fixed webcam [`render::View`] and the [`render::Renderer`], which
//!   owns every buffer a frame needs (no allocation per frame beyond tiny-skia's
//!   per-fill scratch, ~3 small buffers for each of the 22 fills; `tests/sim_alloc.rs`).
//! - [`scene`]: the table and objects (red cube, blue disc, green towel, pliers).
//! - [`camera`]: [`SimCamera`], [`PulseSource`] (implemented for the emulator's shared
//!   `Arc<Mutex<Emulator>>` and for a plain `Arc<Mutex<[Option<f32>; 32]>>`), and
//!   [`SimCameraHandle`] for stalls and unplugs.
//! - [`contact`]: [`ContactSheet`], thumbnails plus joint-pulse bars in a grid PNG.
//! - [`world`]: rapier2d bodies of the task objects, the arm's kinematic colliders, the
//!   grasp rule; stepped at 200 Hz by `eval::episode`, which also copies the objects into
//!   the camera ([`SimCamera::with_objects`]) so every frame shows them where they are.
//!
//! # Using it
//! ```no_run
//! # use std::sync::Arc;
//! # use armpilot::{camera::Camera, clock::{Clock, SteppedClock}, servo::emulator::Emulator};
//! # use armpilot::sim::{SimCamera, scene::Scene};
//! # let board = armpilot::board::BoardConfig::load("board/sim.toml".as_ref()).unwrap();
//! let clock: Arc<dyn Clock> = Arc::new(SteppedClock::new());
//! let emulator = Emulator::shared(clock.clone()); // the same one the SimBus drives
//! let mut cam = SimCamera::new(&board.camera, &board.arm, Scene::default(), clock, Box::new(emulator))?;
//! cam.start()?;
//! # Ok::<(), armpilot::camera::CameraError>(())
//! ```
//!
//! # Limits
//! - Painter's algorithm: the arm is always drawn over the objects, and its parts are
//!   sorted by the depth of their middles; a gripper *behind* an object still shows.
//! - Objects never move (no contact physics); the pose is the servos' *commanded*
//!   (interpolated) pulse, not a loaded servo's real position.
//! - Only returned frames are rendered (dropped slots cost nothing): 2.6–4.9 ms a
//!   640×480 YUYV frame in the dev/test profile on a shared x86 core, about half drawing
//!   and half packing (see the `render_time` printout of
//!   `cargo test --test sim_render -- --nocapture`). Well inside a 33 ms frame period.
//! - The kinematics' joint directions and zero pose are the simulator's convention
//!   (documented in [`kinematics`]); they are not calibrated against a real AL5D.
//! - No lens distortion, motion blur, auto-exposure or MJPEG; the sensor look is luma
//!   noise and a vignette ([`yuv::Look`]).

pub mod camera;
pub mod contact;
/// Scripted demonstrators of the paper's tasks (ground truth + inverse kinematics).
pub mod demo;
pub mod draw;
pub use crate::servo::kinematics;
pub mod render;
pub mod scene;
pub mod task;
pub mod world;
pub mod yuv;

pub use camera::{PulseSource, SimCamera, SimCameraHandle};
pub use contact::ContactSheet;
