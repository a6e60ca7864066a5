//! `armpilot record --sim --crop`: the stored pictures are a crop of the camera frame, the
//! trial is the same (a twin of an uncropped recording, step for step), the dataset says
//! its crop, and a crop that is not one is refused naming the flag.

mod common;

use std::path::Path;
use std::process::Output;

const CROP: &str = "0.0625,0.275,0.7625,0.8417";

fn record(out: &Path, extra: &[&str]) -> Output {
    common::armpilot()
        .args([
            "record",
            "--sim",
            "--task",
            "1",
            "--episodes",
            "1",
            "--seed",
            "5",
        ])
        .args(["--perturb-us", "40", "--threads", "1", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn failed(o: Output) -> String {
    assert!(
        !o.status.success(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn image_crop(dir: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join("dataset.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["image"]["crop"]
        .as_array()
        .expect("dataset.json image.crop")
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn record_sim_crop_stores_another_picture_of_the_same_trial_and_says_its_crop() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, cropped) = (tmp.path().join("whole"), tmp.path().join("cropped"));
    common::ok(record(&whole, &[]));
    common::ok(record(&cropped, &["--crop", CROP]));
    assert_eq!(image_crop(&whole), [0.0, 0.0, 1.0, 1.0]);
    let c = image_crop(&cropped);
    let want = [0.0625, 0.275, 0.7625, 0.8417];
    assert!(
        c.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
        "{c:?}"
    );
    let ep = |d: &Path, f: &str| std::fs::read(d.join("episodes/000000").join(f)).unwrap();
    // The same trial step for step (the demonstrator does not look at the picture): every
    // column of steps.csv but where each frame's JPEG lies in frames.mjpg and its length ...
    let trial = |d: &Path| -> Vec<String> {
        let text = String::from_utf8(ep(d, "steps.csv")).unwrap();
        let mut lines = text.lines();
        let head: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(head[4..6], ["frame_offset", "frame_len"]);
        lines
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                [&f[..4], &f[6..]].concat().join(",")
            })
            .collect()
    };
    let (a, b) = (trial(&whole), trial(&cropped));
    assert!(a.len() > 100, "{} steps", a.len());
    assert_eq!(a, b);
    // ... seen through another crop: the pictures differ, every one still 128x128 JPEG.
    assert_ne!(ep(&whole, "frames.mjpg"), ep(&cropped, "frames.mjpg"));
    let s = common::ok(common::dataset("check", &cropped));
    assert!(s.contains("every step ok"), "{s}");
    let s = common::ok(common::dataset("info", &cropped));
    assert!(s.contains("crop [0.0625, 0.275, 0.7625, 0.8417]"), "{s}");
    // Another crop is another dataset: appending to this one is refused, nothing written.
    let e = failed(record(&cropped, &[]));
    assert!(e.contains("image"), "{e}");
    assert!(!cropped.join("episodes/000001").exists());
}

#[test]
fn record_refuses_a_crop_that_is_not_one_and_a_crop_off_the_simulator() {
    let tmp = tempfile::tempdir().unwrap();
    for bad in [
        "0,0.5,0.4",
        "0.5,0,0.4,1",
        "0,0,1,1.5",
        "a,b,c,d",
        "0,0,1,1,1",
    ] {
        let e = failed(record(&tmp.path().join("x"), &["--crop", bad]));
        assert!(
            e.contains("--crop") && e.contains("expected X0,Y0,X1,Y1"),
            "{bad}: {e}"
        );
    }
    assert!(!tmp.path().join("x").exists());
    let o = common::armpilot()
        .args(["record", "--keyboard", "--out"])
        .arg(tmp.path().join("y"))
        .args(["--crop", CROP, "--config", "board/al5d.toml"])
        .output()
        .unwrap();
    let e = failed(o);
    assert!(e.contains("--crop") && e.contains("camera.crop"), "{e}");
}
