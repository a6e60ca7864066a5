//! What stands on the simulated table, and how the static part of a frame is drawn.
//!
//! The static part — wall, table with its grid, the objects and their shadows — depends
//! only on the [`Scene`] and the [`View`], so the renderer draws it once into a background
//! pixmap and copies that at the start of every frame. Objects do not move (nothing is
//! picked up yet): a grasping simulation would call `Renderer::set_scene` with the moved
//! object, which redraws the background once.
//!
//! Painter's algorithm: flat things first (table, grid, towel), then all shadows, then
//! the solid objects far to near. The arm is drawn over everything (it is above the
//! objects in any sensible pose), so it can never be hidden by an object.
//! This module allocates (hull points); it runs only when the background is redrawn.

use super::draw::Canvas;
use super::render::View;
pub use super::task::Mark;

mod paint;
mod things;
pub use paint::{LIGHT, draw_background, draw_objects, lit, on_table};
use paint::{circle_pts, col, local, polygon3};
pub use things::objects_of;

/// One object on the table (positions in mm on the table plane, yaw in radians).
#[derive(Debug, Clone, PartialEq)]
pub enum Object {
    /// A cube of side `size` standing on the table.
    Cube {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Side length, mm.
        size: f32,
        /// Rotation about the vertical, radians.
        yaw: f32,
        /// Colour, RGB.
        color: [u8; 3],
    },
    /// An upright cylinder (a disc when it is low).
    Cylinder {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Radius, mm.
        radius: f32,
        /// Height, mm.
        height: f32,
        /// Colour, RGB.
        color: [u8; 3],
    },
    /// A flat cloth, `size` = length × width, with woven stripes.
    Towel {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Length × width, mm.
        size: [f32; 2],
        /// Rotation about the vertical, radians.
        yaw: f32,
        /// Colour, RGB.
        color: [u8; 3],
    },
    /// Pliers lying flat: `at` is the pivot, `yaw` points the jaws; `grip` colours the handles.
    Pliers {
        /// The pivot on the table, mm.
        at: [f32; 2],
        /// Direction the jaws point, radians.
        yaw: f32,
        /// Colour of the handles, RGB.
        grip: [u8; 3],
        /// Angle between the two halves, radians (0: closed).
        open: f32,
    },
    /// A flat square of bubble wrap.
    Wrap {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Half the side, mm.
        half: f32,
        /// Rotation about the vertical, radians.
        yaw: f32,
        /// Height of its underside above the table (lifted by the gripper), mm.
        lift: f32,
    },
    /// A round plate with a rim.
    Plate {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Radius, mm.
        radius: f32,
        /// Height, mm.
        height: f32,
    },
    /// A rectangular box.
    Block {
        /// Centre on the table, mm.
        at: [f32; 2],
        /// Half length and half width, mm.
        half: [f32; 2],
        /// Height, mm.
        height: f32,
        /// Rotation about the vertical, radians.
        yaw: f32,
        /// Colour, RGB.
        color: [u8; 3],
    },
    /// A towel held up by the gripper (a towel on the table is [`Object::Towel`]).
    HeldTowel {
        /// Centre, mm.
        at: [f32; 2],
        /// Length × width, mm.
        size: [f32; 2],
        /// Rotation about the vertical, radians.
        yaw: f32,
        /// Height of its underside above the table, mm.
        lift: f32,
        /// Colour, RGB.
        color: [u8; 3],
    },
}

/// The table and what is on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Table top `[x0, y0, x1, y1]`, mm (the arm's base stands at the origin).
    pub table: [f32; 4],
    /// Colour of the table top, RGB.
    pub table_color: [u8; 3],
    /// Colour of the wall behind the table, RGB.
    pub wall_color: [u8; 3],
    /// Grid line spacing on the table, mm (0: no grid).
    pub grid_mm: f32,
    /// What stands on the table.
    pub objects: Vec<Object>,
    /// Tape marks on the table (targets of the tasks).
    pub marks: Vec<Mark>,
}

impl Default for Scene {
    /// The standard scene: a red cube, a blue disc, a green towel and pliers, all within
    /// the AL5D's reach in front of it.
    fn default() -> Scene {
        Scene {
            table: [-160.0, -380.0, 560.0, 380.0],
            table_color: [196, 164, 122],
            wall_color: [206, 208, 204],
            grid_mm: 50.0,
            objects: vec![
                Object::Towel {
                    at: [300.0, 30.0],
                    size: [150.0, 110.0],
                    yaw: 0.2,
                    color: [70, 150, 80],
                },
                Object::Cube {
                    at: [220.0, -110.0],
                    size: 40.0,
                    yaw: 0.35,
                    color: [200, 40, 35],
                },
                Object::Cylinder {
                    at: [250.0, 150.0],
                    radius: 28.0,
                    height: 20.0,
                    color: [40, 80, 190],
                },
                Object::Pliers {
                    at: [140.0, -230.0],
                    yaw: 2.2,
                    grip: [230, 120, 30],
                    open: 0.35,
                },
            ],
            marks: vec![],
        }
    }
}
