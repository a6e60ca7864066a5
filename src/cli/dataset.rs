//! `armpilot dataset info|check|dump`: what a dataset holds, and whether every step is sound.

use anyhow::{Context, Result, bail};
use armpilot::dataset::{self, Dataset};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    #[command(subcommand)]
    pub what: DatasetCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum DatasetCommand {
    /// Episodes and minutes per task, frames, size, and anything odd.
    Info {
        /// The dataset directory.
        dir: PathBuf,
    },
    /// Every frame decodes, times increase, pulses within the limits, metadata consistent
    /// (exit 1 naming the episode and step of the first problem).
    Check {
        /// The dataset directory.
        dir: PathBuf,
    },
    /// One step as JSON (time, task, flags, pulses, model values, the decoded picture's
    /// mean and first pixels), for scripts and for checking other readers.
    Dump {
        /// The dataset directory.
        dir: PathBuf,
        /// The episode's number.
        #[arg(long, default_value_t = 0)]
        episode: u32,
        /// The step.
        #[arg(long, default_value_t = 0)]
        step: usize,
    },
}

pub fn dataset(a: DatasetArgs) -> Result<()> {
    match a.what {
        DatasetCommand::Check { dir } => {
            let n = dataset::check(&dir)?;
            println!("dataset {}: {n} episodes, every step ok", dir.display());
            Ok(())
        }
        DatasetCommand::Dump { dir, episode, step } => {
            let ds = Dataset::open(&dir)?;
            let ep = dataset::read_episode(ds.meta(), &ds.episode_dir(episode))?;
            let Some(s) = ep.steps.get(step) else {
                bail!(
                    "dataset {}: episode {episode} has {} steps, no step {step}",
                    dir.display(),
                    ep.steps.len()
                );
            };
            let (w, h) = (ds.meta().image.width, ds.meta().image.height);
            let mut rgb = vec![0u8; (3 * w * h) as usize];
            let jpeg = ep
                .jpeg(step)
                .context("the step's frame is past the end of frames.mjpg")?;
            armpilot::frame::convert::decode_jpeg_into(jpeg, w, h, &mut rgb)?;
            let mean = rgb.iter().map(|v| f64::from(*v)).sum::<f64>() / rgb.len() as f64;
            let v = serde_json::json!({
                "episode": episode,
                "step": s.step,
                "t_s": s.t_s,
                "task": s.task,
                "flags": s.flags,
                "pulses": s.pulses,
                "y": s.y,
                "rgb_mean": mean,
                "rgb_first": &rgb[..12],
            });
            println!("{v}");
            Ok(())
        }
        DatasetCommand::Info { dir } => {
            let i = dataset::info(&dir)?;
            let m = &i.meta;
            println!(
                "dataset {} (format {}, armpilot {}): {} Hz, {}x{} JPEG q{} from {}x{} crop {:?}",
                dir.display(),
                m.format_version,
                m.armpilot_version,
                m.fps,
                m.image.width,
                m.image.height,
                m.image.quality,
                m.image.source_width,
                m.image.source_height,
                m.image.crop
            );
            let joints: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
            println!("joints: {}", joints.join(", "));
            println!(
                "{:<18} {:>8} {:>9} {:>8} {:>8}",
                "task", "episodes", "successes", "minutes", "frames"
            );
            for (k, (name, t)) in m.tasks.iter().zip(&i.tasks).enumerate() {
                println!(
                    "T{} {:<15} {:>8} {:>9} {:>8.1} {:>8}",
                    k + 1,
                    name,
                    t.episodes,
                    t.successes,
                    t.seconds / 60.0,
                    t.steps
                );
            }
            let (eps, frames): (usize, usize) = i
                .tasks
                .iter()
                .fold((0, 0), |(e, f), t| (e + t.episodes, f + t.steps));
            println!(
                "total {eps} episodes, {frames} frames, {:.1} MB ({:.0} bytes per frame)",
                i.bytes as f64 / 1e6,
                i.bytes as f64 / frames.max(1) as f64
            );
            if !i.gaps.is_empty() {
                println!("numbers missing (discarded or lost): {:?}", i.gaps);
            }
            for u in &i.unfinished {
                println!(
                    "unfinished recording (removed on the next append): {}",
                    u.display()
                );
            }
            for u in &i.unreadable {
                println!("unreadable episode {u}");
            }
            if !i.unreadable.is_empty() {
                bail!(
                    "{} unreadable episodes (run `armpilot dataset check`)",
                    i.unreadable.len()
                );
            }
            Ok(())
        }
    }
}
