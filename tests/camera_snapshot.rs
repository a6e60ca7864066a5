//! `armpilot camera snapshot` against a replay camera: a temp folder with a generated PNG
//! and a temp board config (board/sim.toml with its [camera] section replaced).

mod common;

use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// board/sim.toml with `camera` as its [camera] section.
fn board_config(dir: &Path, camera: &str) -> PathBuf {
    let sim = std::fs::read_to_string(root().join("board/sim.toml")).unwrap();
    let (head, rest) = sim.split_once("[camera]").unwrap();
    let tail = &rest[rest.find("\n[").unwrap()..];
    let path = dir.join("board.toml");
    std::fs::write(&path, format!("{head}[camera]\n{camera}\n{tail}")).unwrap();
    path
}

fn replay_camera(frames: &Path, extra: &str) -> String {
    format!(
        "backend = \"replay\"\nreplay_dir = \"{}\"\nwidth = 64\nheight = 48\nfps = 50\nformat = \"rgb24\"\nmax_age_ms = 200\n{extra}",
        frames.display()
    )
}

/// Left half red, right half blue, a white 8×8 square at (28, 20).
fn write_frame(dir: &Path) {
    let img = RgbImage::from_fn(64, 48, |x, y| {
        if (28..36).contains(&x) && (20..28).contains(&y) {
            Rgb([255, 255, 255])
        } else if x < 32 {
            Rgb([255, 0, 0])
        } else {
            Rgb([0, 0, 255])
        }
    });
    img.save(dir.join("000001.png")).unwrap();
}

/// `armpilot ARGV…`: `Err(stderr)` when it exits non-zero.
fn run(argv: &[&str]) -> Result<(), String> {
    let out = common::armpilot().args(argv).output().unwrap();
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

fn snapshot(config: &Path, out: &Path, extra: &[&str]) -> Result<(), String> {
    let bundle = root().join("tests/fixtures/seeded");
    let mut argv = vec![
        "camera",
        "snapshot",
        out.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
    ];
    argv.extend(["--bundle", bundle.to_str().unwrap(), "--frames", "3"]);
    argv.extend(extra);
    run(&argv)
}

fn near(p: &Rgb<u8>, want: [u8; 3]) -> bool {
    p.0.iter()
        .zip(want)
        .all(|(a, b)| (*a as i32 - b as i32).abs() <= 3)
}

#[test]
fn snapshot_shows_raw_frame_and_network_input_side_by_side() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    write_frame(&frames);
    let config = board_config(tmp.path(), &replay_camera(&frames, ""));
    let out = tmp.path().join("snap.png");
    snapshot(&config, &out, &[]).unwrap();

    let img = image::open(&out).unwrap().to_rgb8();
    // 64 raw + 8 gap + the 128×128 input scaled to the raw height (48×48).
    assert_eq!(img.dimensions(), (64 + 8 + 48, 48));
    assert!(
        near(img.get_pixel(5, 5), [255, 0, 0]) && near(img.get_pixel(60, 40), [0, 0, 255]),
        "raw half"
    );
    assert!(near(img.get_pixel(31, 23), [255, 255, 255]), "raw square");
    // The network half starts at x = 72; it squeezes the 64-wide frame into 48 columns
    // (raw x ↦ 0.75·x), rows map 1:1.
    let v = 72;
    assert!(
        near(img.get_pixel(v + 3, 5), [255, 0, 0]),
        "net red: {:?}",
        img.get_pixel(v + 3, 5)
    );
    assert!(
        near(img.get_pixel(v + 44, 40), [0, 0, 255]),
        "net blue: {:?}",
        img.get_pixel(v + 44, 40)
    );
    assert!(
        near(img.get_pixel(v + 24, 23), [255, 255, 255]),
        "net square: {:?}",
        img.get_pixel(v + 24, 23)
    );
    assert!(
        near(img.get_pixel(v + 30, 23), [0, 0, 255]),
        "right of the square: {:?}",
        img.get_pixel(v + 30, 23)
    );
    assert!(near(img.get_pixel(68, 20), [40, 40, 40]), "gap");
}

#[test]
fn board_crop_is_outlined_and_applied() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    write_frame(&frames);
    // Crop to the right half: the network sees only blue (and the square's right half).
    let config = board_config(
        tmp.path(),
        &replay_camera(&frames, "crop = [0.5, 0.0, 1.0, 1.0]"),
    );
    let out = tmp.path().join("snap.png");
    snapshot(&config, &out, &[]).unwrap();
    let img = image::open(&out).unwrap().to_rgb8();
    assert!(
        near(img.get_pixel(32, 10), [255, 220, 0]),
        "crop outline at x = 32: {:?}",
        img.get_pixel(32, 10)
    );
    assert!(
        near(img.get_pixel(10, 10), [255, 0, 0]),
        "outside the crop the raw frame is untouched"
    );
    let v = 72;
    assert!(
        near(img.get_pixel(v + 5, 5), [0, 0, 255]),
        "net left edge is now blue: {:?}",
        img.get_pixel(v + 5, 5)
    );
    assert!(
        near(img.get_pixel(v + 4, 23), [255, 255, 255]),
        "square at the net's left: {:?}",
        img.get_pixel(v + 4, 23)
    );
}

#[test]
fn snapshot_errors_name_the_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let config = board_config(tmp.path(), &replay_camera(&empty, ""));
    let out = tmp.path().join("snap.png");
    let e = snapshot(&config, &out, &[]).unwrap_err();
    assert!(e.contains("empty") && e.contains("no .png"), "{e}");
    assert!(!out.exists());

    let sim = root().join("board/sim.toml");
    let e = snapshot(&sim, &out, &[]).unwrap_err();
    assert!(e.contains("simulator"), "{e}");

    let frames = tmp.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    write_frame(&frames);
    let config = board_config(tmp.path(), &replay_camera(&frames, ""));
    let bad_bundle = tmp.path().join("nobundle");
    let bundle = bad_bundle.to_str().unwrap();
    let argv = [
        "camera",
        "snapshot",
        out.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--bundle",
        bundle,
    ];
    let e = run(&argv).unwrap_err();
    assert!(e.contains("nobundle") && e.contains("manifest.toml"), "{e}");
}
