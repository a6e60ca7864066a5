//! The simulated camera's picture: poses move the right pixels, colours survive YUYV, the
//! real preprocessor accepts the frames, contact sheets have their size. Also a preview:
//! `ARMPILOT_SIM_PREVIEW=/tmp/dir cargo test --test sim_render preview` writes PNGs.

use armpilot::board::BoardConfig;
use armpilot::camera::{FrameBuf, FrameMeta, PixelFormat};
use armpilot::frame::convert::to_rgb_image;
use armpilot::model::image::Preprocessor;
use armpilot::model::manifest::{ChannelOrder, ImageSpec, Layout};
use armpilot::sim::ContactSheet;
use armpilot::sim::kinematics::{ArmModel, ArmPoints, Vec3, forward};
use armpilot::sim::render::Renderer;
use armpilot::sim::scene::{Scene, on_table};
use armpilot::sim::yuv::Look;
use std::time::Instant;

const CENTRE: [f32; 6] = [1500.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0];
/// Reaching down to the red cube, gripper wide open.
const REACH: [f32; 6] = [1300.0, 1900.0, 1150.0, 1100.0, 1350.0, 2400.0];

fn board() -> BoardConfig {
    BoardConfig::parse(include_str!("../board/sim.toml"), "board/sim.toml").unwrap()
}

/// Points for per-channel pulses (channel i = pulses[i], as in board/sim.toml).
fn points(pulses: &[f32; 6]) -> ArmPoints {
    let model = ArmModel::new(&board().arm);
    forward(&model.angles(|ch| pulses.get(usize::from(ch)).copied()))
}

fn meta(seq: u32) -> FrameMeta {
    FrameMeta {
        sequence: seq,
        age: Default::default(),
        width: 640,
        height: 480,
        format: PixelFormat::Yuyv,
    }
}

fn clean_renderer(scene: Scene) -> Renderer {
    let mut r = Renderer::new(640, 480, scene).unwrap();
    r.set_look(Look::CLEAN);
    r
}

/// Render `pose` and decode it the way the camera module does (BT.601 limited range).
fn shot(r: &mut Renderer, pose: &[f32; 6]) -> image::RgbImage {
    let mut buf = FrameBuf::with_capacity(640 * 480 * 2);
    r.render(&points(pose), &mut buf, meta(1)).unwrap();
    assert_eq!(buf.bytes().len(), 640 * 480 * 2);
    to_rgb_image(&buf).unwrap()
}

fn luma(img: &image::RgbImage, p: (f32, f32)) -> f32 {
    let px = img.get_pixel(p.0.round() as u32, p.1.round() as u32).0;
    0.299 * f32::from(px[0]) + 0.587 * f32::from(px[1]) + 0.114 * f32::from(px[2])
}

fn mid(a: Vec3, b: Vec3) -> Vec3 {
    [
        (a[0] + b[0]) / 2.0,
        (a[1] + b[1]) / 2.0,
        (a[2] + b[2]) / 2.0,
    ]
}

#[test]
fn the_gripper_is_drawn_where_the_kinematics_puts_it() {
    let mut r = clean_renderer(Scene::default());
    let (a, b) = (shot(&mut r, &CENTRE), shot(&mut r, &REACH));
    assert_ne!(a, b);
    let view = *r.view();
    for (pose, here, there) in [(&CENTRE, &a, &b), (&REACH, &b, &a)] {
        let p = points(pose);
        // The gripper body (wrist servo → palm) is black; where the other pose leaves the
        // table (or wall) bare it is bright.
        let body = view.project(mid(p.wrist, p.palm)).unwrap();
        assert!(
            luma(here, body) < 60.0,
            "{pose:?}: body at {body:?} is {}",
            luma(here, body)
        );
        assert!(
            luma(there, body) > 120.0,
            "{pose:?}: {body:?} without the arm is {}",
            luma(there, body)
        );
        // A finger is light grey metal (brighter than the black links).
        let finger = view
            .project(mid(p.finger_roots[0], p.finger_tips[0]))
            .unwrap();
        let f = here
            .get_pixel(finger.0.round() as u32, finger.1.round() as u32)
            .0;
        assert!(
            f[2] > 130 && f[0].abs_diff(f[2]) < 40,
            "{pose:?}: finger at {finger:?} is {f:?}"
        );
    }
}

#[test]
fn opening_the_gripper_changes_only_pixels_around_the_fingers_and_their_shadow() {
    let mut r = clean_renderer(Scene::default());
    let mut open = REACH;
    let mut closed = REACH;
    open[5] = 2400.0;
    closed[5] = 600.0;
    let (a, b) = (shot(&mut r, &open), shot(&mut r, &closed));
    let view = *r.view();
    // Screen boxes around the fingers of both poses and around their shadows.
    let mut boxes = Vec::new();
    for pose in [&open, &closed] {
        let p = points(pose);
        for (root, tip) in p.finger_roots.into_iter().zip(p.finger_tips) {
            for (u, v) in [(root, tip), (on_table(root), on_table(tip))] {
                let (u, v) = (view.project(u).unwrap(), view.project(v).unwrap());
                boxes.push((
                    u.0.min(v.0) - 8.0,
                    u.1.min(v.1) - 8.0,
                    u.0.max(v.0) + 8.0,
                    u.1.max(v.1) + 8.0,
                ));
            }
        }
    }
    let mut changed = 0;
    for (x, y, pa) in a.enumerate_pixels() {
        if pa != b.get_pixel(x, y) {
            changed += 1;
            let (x, y) = (x as f32, y as f32);
            assert!(
                boxes
                    .iter()
                    .any(|&(x0, y0, x1, y1)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y)),
                "pixel ({x}, {y}) changed, far from the fingers"
            );
        }
    }
    assert!(
        changed > 30,
        "opening the gripper by 32 mm changed only {changed} pixels"
    );
}

#[test]
fn pure_colours_survive_render_yuyv_and_the_camera_decoder() {
    for colour in [
        [255, 255, 255],
        [0, 0, 0],
        [200, 40, 35],
        [40, 80, 190],
        [70, 150, 80],
        [128, 128, 128],
        [250, 250, 10],
    ] {
        // Nothing but a wall of `colour` (no table, no objects) around the arm.
        let scene = Scene {
            table: [0.0; 4],
            table_color: [0; 3],
            wall_color: colour,
            grid_mm: 0.0,
            objects: vec![],
            marks: vec![],
        };
        let img = shot(&mut clean_renderer(scene), &CENTRE);
        for (x, y) in [(2, 2), (637, 3), (320, 470), (5, 240), (634, 477)] {
            let got = img.get_pixel(x, y).0;
            for c in 0..3 {
                assert!(
                    got[c].abs_diff(colour[c]) <= 3,
                    "{colour:?} at ({x}, {y}) came back as {got:?}"
                );
            }
        }
    }
}

#[test]
fn frames_feed_the_real_preprocessor_and_render_time() {
    let mut r = Renderer::new(640, 480, Scene::default()).unwrap();
    let spec = ImageSpec {
        width: 128,
        height: 128,
        channel_order: ChannelOrder::Rgb,
        layout: Layout::Nchw,
        mean: [0.0; 3],
        std: [1.0; 3],
        crop: [0.1, 0.0, 0.9, 1.0],
    };
    let mut pre = Preprocessor::new(&spec, None, 640, 480).unwrap();
    let mut buf = FrameBuf::with_capacity(640 * 480 * 2);
    let (mut x, mut y) = (vec![0.0; pre.output_len()], vec![0.0; pre.output_len()]);
    r.render(&points(&CENTRE), &mut buf, meta(0)).unwrap();
    pre.run(&buf, &mut x).unwrap();
    r.render(&points(&REACH), &mut buf, meta(1)).unwrap();
    pre.run(&buf, &mut y).unwrap();
    assert!(x.iter().chain(&y).all(|v| (0.0..=1.0).contains(v)));
    let diff: f32 = x.iter().zip(&y).map(|(a, b)| (a - b).abs()).sum::<f32>() / x.len() as f32;
    assert!(
        diff > 0.002,
        "the network input hardly changes with the pose: {diff}"
    );

    // Render time (background cached; pose changes every frame).
    let n = 60;
    let t = Instant::now();
    for i in 0..n {
        let mut pose = CENTRE;
        pose[0] = 1100.0 + 10.0 * i as f32;
        r.render(&points(&pose), &mut buf, meta(i)).unwrap();
    }
    let per = t.elapsed() / n;
    println!("render_time: {per:?} per 640x480 YUYV frame (mean of {n})");
}

#[test]
fn contact_sheet_has_the_expected_size_and_bars() {
    let board = board();
    let mut r = Renderer::new(640, 480, Scene::default()).unwrap();
    let mut sheet = ContactSheet::new(3, 5, &board.arm);
    let mut buf = FrameBuf::with_capacity(640 * 480 * 2);
    for (i, pose) in [CENTRE, REACH, CENTRE, REACH, CENTRE, REACH]
        .iter()
        .enumerate()
    {
        r.render(&points(pose), &mut buf, meta(i as u32)).unwrap();
        let pulses = pose.map(|p| p as u16);
        assert_eq!(
            sheet.add_labelled(&buf, &pulses, 100 + i as u64).unwrap(),
            i < 5,
            "frame {i}"
        );
    }
    assert_eq!(sheet.len(), 5);
    let (cw, ch) = sheet.cell_size();
    assert_eq!(cw, 160);
    assert_eq!(
        ch,
        120 + 2 + 6 * 6 + 14,
        "thumbnail, one bar per joint, label"
    );
    let pad = armpilot::sim::contact::PAD;
    assert_eq!(sheet.size(), (pad + 3 * (cw + pad), pad + 2 * (ch + pad)));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sheet.png");
    sheet.write(&path).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), sheet.size());
    // Cell 0's thumbnail is the centre frame, shrunk: its top-left is the wall.
    let wall = img.get_pixel(pad + 2, pad + 2).0;
    assert!(wall.iter().all(|c| (150..=230).contains(c)), "{wall:?}");
    // Base bar (joint 0) of cell 0: filled up to (1500-600)/(2400-600) = half the width.
    let bar_y = pad + 120 + 2 + 1;
    let filled = img.get_pixel(pad + 40, bar_y).0;
    let empty = img.get_pixel(pad + 120, bar_y).0;
    assert_ne!(filled, empty, "the bar is filled left of the pulse only");
    if std::env::var_os("ARMPILOT_SIM_PREVIEW").is_some() {
        sheet
            .write(
                std::path::Path::new(&std::env::var_os("ARMPILOT_SIM_PREVIEW").unwrap())
                    .join("sheet.png"),
            )
            .unwrap();
    }
}

#[test]
fn preview() {
    let Some(dir) = std::env::var_os("ARMPILOT_SIM_PREVIEW") else {
        return;
    };
    let mut r = Renderer::new(640, 480, Scene::default()).unwrap();
    let poses: [(&str, [f32; 6]); 4] = [
        ("centre", CENTRE),
        ("reach", REACH),
        ("left", [2000.0, 1700.0, 1000.0, 1200.0, 1800.0, 600.0]),
        ("cube", [1000.0, 1800.0, 1000.0, 1050.0, 1350.0, 2000.0]),
    ];
    for (name, p) in poses {
        let img = shot(&mut r, &p);
        img.save(std::path::Path::new(&dir).join(format!("{name}.png")))
            .unwrap();
    }
}
