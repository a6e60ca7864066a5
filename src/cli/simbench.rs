//! `armpilot bench --sim`: how fast the simulator runs on one core, and where the time goes.
//!
//! Four figures, every one on this thread only (so "× real time" is per core; `eval`
//! runs one episode per core):
//! - the whole loop at 4 Hz and at 30 Hz: an episode of each task with the bundle through
//!   the runtime (the camera rendering the moving objects, preprocessing, both networks,
//!   the sampler, safety, the SSC-32U protocol into the emulator) and the physics at 200 Hz;
//!   simulated seconds per wall second, split into physics, the control tick (rendering
//!   included; its own stages from the runtime's summary) and the rest;
//! - the scripted demonstrators at 30 Hz (physics and inverse kinematics, no camera);
//! - one 640×480 YUYV camera frame with each task's objects on the table;
//! - one stored dataset frame (128×128 RGB) encoded as JPEG and as PNG.

use anyhow::{Context, Result};
use armpilot::board::BoardConfig;
use armpilot::camera::FrameBuf;
use armpilot::eval::{Episode, Policy, StepTimes};
use armpilot::frame::{FrameMeta, PixelFormat};
use armpilot::runtime::simboard::sim_board_config;
use armpilot::servo::kinematics::{ArmModel, forward};
use armpilot::sim::render::Renderer;
use armpilot::sim::task::Task;
use std::path::Path;
use std::time::{Duration, Instant};

/// Run each task's episode for `seconds` (or to its end); what the whole run took.
fn episodes(
    board: &BoardConfig,
    policy: Policy,
    rate: Option<f32>,
    seconds: f64,
) -> Result<(f64, Duration, StepTimes, String)> {
    let (mut simulated, mut wall) = (0.0, Duration::ZERO);
    let mut sum = StepTimes::default();
    let mut summary = String::new();
    for task in Task::ALL {
        let t0 = Instant::now();
        let mut ep = Episode::new(board, task, 1, policy, rate, None)?;
        let until = Duration::from_secs_f64(seconds);
        while ep.elapsed() < until && ep.step()?.done.is_none() {}
        wall += t0.elapsed();
        simulated += ep.elapsed().as_secs_f64();
        let t = *ep.times();
        sum.steps += t.steps;
        sum.ticks += t.ticks;
        sum.physics += t.physics;
        sum.control += t.control;
        sum.objects += t.objects;
        if let Some(rt) = ep.runtime_mut() {
            summary = rt.summary();
        }
    }
    Ok((simulated, wall, sum, summary))
}

fn report(what: &str, (simulated, wall, t, summary): (f64, Duration, StepTimes, String)) {
    let w = wall.as_secs_f64();
    let pct = |d: Duration| 100.0 * d.as_secs_f64() / w;
    let other = wall.saturating_sub(t.physics + t.control + t.objects);
    println!(
        "{what:<34} {simulated:>6.0} s simulated in {w:>6.2} s  {:>6.1}× real time",
        simulated / w
    );
    println!(
        "    physics {:>4.1} % ({:.1} µs a step, {} steps)  control {:>4.1} % ({:.2} ms a tick, {} ticks)  objects {:>4.1} %  rest {:>4.1} %",
        pct(t.physics),
        t.physics.as_secs_f64() * 1e6 / t.steps.max(1) as f64,
        t.steps,
        pct(t.control),
        t.control.as_secs_f64() * 1e3 / t.ticks.max(1) as f64,
        t.ticks,
        pct(t.objects),
        pct(other)
    );
    if !summary.is_empty() {
        let stages = summary.split(" | ").next().unwrap_or("");
        println!("    the last episode's tick, ms p50/p99: {stages}");
    }
}

/// Median and p99 of rendering one 640×480 YUYV frame with each task's objects.
fn frames(board: &BoardConfig, n: usize) -> Result<()> {
    let model = ArmModel::new(&board.arm);
    let arm = forward(&model.angles(|_| Some(1500.0)));
    for task in Task::ALL {
        let mut ep = Episode::new(board, task, 1, Policy::Scripted, None, None)?;
        let mut r = Renderer::new(640, 480, ep.scene())?;
        r.set_objects(ep.objects());
        let meta = FrameMeta {
            sequence: 0,
            age: Duration::ZERO,
            width: 640,
            height: 480,
            format: PixelFormat::Yuyv,
        };
        let mut buf = FrameBuf::with_capacity(640 * 480 * 2);
        let mut v = Vec::with_capacity(n);
        for k in 0..n {
            let t = Instant::now();
            r.render(
                &arm,
                &mut buf,
                FrameMeta {
                    sequence: k as u32,
                    ..meta
                },
            )?;
            v.push(t.elapsed());
        }
        let (p50, p99) = super::model::percentiles(&mut v);
        println!(
            "camera frame 640×480 YUYV, T{} {:<13} median {:>6.2} ms   p99 {:>6.2} ms ({} objects)",
            task.number(),
            task.name(),
            p50.as_secs_f64() * 1e3,
            p99.as_secs_f64() * 1e3,
            ep.objects().len()
        );
        if task == Task::PickPlace {
            stored_frame(board, &buf, n)?;
        }
    }
    Ok(())
}

/// Bytes and time of one stored dataset frame (128×128 RGB) as JPEG and as PNG.
fn stored_frame(board: &BoardConfig, frame: &FrameBuf, n: usize) -> Result<()> {
    use image::ExtendedColorType::Rgb8;
    use image::ImageEncoder;
    let spec = armpilot::record::image_spec(board);
    let mut pre = armpilot::model::image::Preprocessor::new(&spec, None, 640, 480)?;
    let mut rgb = vec![0u8; pre.output_len()];
    pre.run_rgb(frame, &mut rgb)?;
    let (w, h) = (spec.width as u32, spec.height as u32);
    let mut out = Vec::new();
    let mut time = |png: bool| -> Result<(Duration, usize)> {
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            out.clear();
            let t = Instant::now();
            if png {
                image::codecs::png::PngEncoder::new(&mut out).write_image(&rgb, w, h, Rgb8)?;
            } else {
                image::codecs::jpeg::JpegEncoder::new_with_quality(
                    &mut out,
                    armpilot::dataset::JPEG_QUALITY,
                )
                .encode(&rgb, w, h, Rgb8)?;
            }
            v.push(t.elapsed());
        }
        Ok((super::model::percentiles(&mut v).0, out.len()))
    };
    let (jt, jb) = time(false)?;
    let (pt, pb) = time(true)?;
    println!(
        "dataset frame {w}×{h} RGB: JPEG q{} {jb} bytes in {:.3} ms; PNG {pb} bytes in {:.3} ms (median)",
        armpilot::dataset::JPEG_QUALITY,
        jt.as_secs_f64() * 1e3,
        pt.as_secs_f64() * 1e3
    );
    Ok(())
}

/// The simulator's speed on this core with the bundle in `dir`, `seconds` per task.
pub fn bench_sim(dir: &Path, seconds: f64, iterations: usize) -> Result<()> {
    let board = sim_board_config()?;
    // The runtime's start/stop lines of every episode would bury the figures.
    log::set_max_level(log::LevelFilter::Warn.min(log::max_level()));
    println!(
        "simulator on one thread, bundle {}, up to {seconds} simulated s per task, all five tasks",
        dir.display()
    );
    for rate in [4.0, 30.0] {
        let r = episodes(&board, Policy::Bundle(dir), Some(rate), seconds)
            .with_context(|| format!("bundle {}", dir.display()))?;
        report(&format!("whole loop, bundle at {rate} Hz"), r);
    }
    let r = episodes(&board, Policy::Scripted, None, seconds)?;
    report("scripted demonstrators at 30 Hz", r);
    frames(&board, iterations)
}
