//! `armpilot check` and `armpilot bench`: is this bundle sound, and how fast is it here?

use anyhow::{Context, Result, bail};
use armpilot::alloc_probe::AllocCounts;
use armpilot::model::manifest::MAX_JOINTS;
use armpilot::model::{Bundle, MdnParams};
use armpilot::policy::Policy;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The bundle shipped with the binary (`models/default` in the source tree, installed
/// as /usr/share/armpilot/models/default by the Debian package).
pub fn default_bundle_dir() -> PathBuf {
    let installed = PathBuf::from("/usr/share/armpilot/models/default");
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/default");
    if source.join("manifest.toml").exists() {
        source
    } else {
        installed
    }
}

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// Bundle directory (default: the bundled model).
    pub bundle: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Bundle directory (default: the bundled model).
    pub bundle: Option<PathBuf>,
    /// Timed iterations per figure.
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    /// Board config for the `full tick` figure (camera size, limits); default: the
    /// simulated board's (640×480).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also write the figures (milliseconds, medians and p99) to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Threads for the models' matrix products (default: the board config's
    /// `control.model_threads`, 1 for the simulated board). Results do not change with it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Instead: time every node of the encoder and of a controller step (tract's plan
    /// run node by node) and print the costliest.
    #[arg(long)]
    pub profile: bool,
    /// Benchmark the simulator instead: the whole loop at 4 and 30 Hz, the scripted
    /// demonstrators, a camera frame (simulated seconds per wall second, one core).
    #[cfg(feature = "sim")]
    #[arg(long)]
    pub sim: bool,
    /// With `--sim`: simulated seconds per task at most.
    #[cfg(feature = "sim")]
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Soak: this many ticks of the whole runtime on the simulated board with camera
    /// stalls, link drops and reloads injected; resident memory and safety reported.
    #[cfg(feature = "sim")]
    #[arg(long, value_name = "TICKS")]
    pub soak: Option<u64>,
}

/// Validate a bundle and replay its golden vectors; an error (exit 1) on any mismatch.
pub fn check(args: CheckArgs) -> Result<()> {
    let dir = args.bundle.unwrap_or_else(default_bundle_dir);
    let t0 = Instant::now();
    let mut b = Bundle::open(&dir)?;
    let load = t0.elapsed();
    let m = b.manifest();
    println!(
        "bundle {}: {} {} (loaded and optimised in {:.0?})",
        dir.display(),
        m.model.name,
        m.model.version,
        load
    );
    println!(
        "  {} tasks, {} joints, latent {}, {} features, {}, {} mixture components, sigma {:?}, b = {}",
        m.tasks.len(),
        m.joints.len(),
        m.encoder.latent_size,
        m.feature_len(),
        if m.controller.autoregressive {
            "autoregressive"
        } else {
            "not autoregressive (one LSTM step a tick)"
        },
        m.mdn.components,
        m.mdn.sigma_activation,
        m.mdn.default_bias
    );
    println!("  sha256 of {} files verified", m.files.len());
    match &m.controller.context {
        Some(x) => println!(
            "  format {}: context graph {} ({} values, once a tick), then one step per joint",
            m.format_version, x.file, x.size
        ),
        None => println!("  format {}: one step graph per joint", m.format_version),
    }
    if let armpilot::model::manifest::FeaturesInput::PerBlock(_) = &m.controller.features_input {
        let inputs: Vec<String> = m
            .feature_inputs()
            .iter()
            .map(|(n, r)| format!("{n} [1, {}]", r.len()))
            .collect();
        println!("  features: one input per block: {}", inputs.join(", "));
    }
    let report = armpilot::model::golden::replay(&mut b)?;
    // Format 2: the raw frame through our preprocessing and feature assembly.
    let bias = b.manifest().mdn.default_bias;
    let mut policy = armpilot::policy::Policy::new(b, bias, 0);
    let raw = armpilot::pipeline::with_raw_case(&mut policy, report.clone(), &dir);
    let (report, raw_err) = match raw {
        Ok(r) => (r, None),
        Err(e) => (report, Some(e)),
    };
    println!("  golden vectors (tolerance {:e}):", report.tolerance);
    for (what, n, err) in &report.rows {
        let mark = if *err <= report.tolerance {
            "ok"
        } else {
            "MISMATCH"
        };
        println!("    {what:<22} {n:>3} cases  max abs error {err:.3e}  {mark}");
    }
    if policy.bundle().manifest().format_version < 2 {
        println!(
            "  format 1: no raw-image case (re-export with tools/armpilot_export to check preprocessing)"
        );
    }
    if let Some(e) = raw_err {
        return Err(e).with_context(|| format!("bundle {}", dir.display()));
    }
    if !report.passed() {
        bail!(
            "bundle {}: golden vectors differ by more than {:e}",
            dir.display(),
            report.tolerance
        );
    }
    println!("ok");
    Ok(())
}

/// Median and p99 of a set of durations.
pub fn percentiles(samples: &mut [Duration]) -> (Duration, Duration) {
    if samples.is_empty() {
        return (Duration::ZERO, Duration::ZERO);
    }
    samples.sort_unstable();
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

fn time(n: usize, mut f: impl FnMut() -> Result<()>) -> Result<(Duration, Duration)> {
    let mut v = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        f()?;
        v.push(t.elapsed());
    }
    Ok(percentiles(&mut v))
}

/// Latency of the encoder, one controller step and a whole policy tick; allocations per tick.
pub fn bench(args: BenchArgs) -> Result<()> {
    let dir = args.bundle.unwrap_or_else(default_bundle_dir);
    if args.iterations == 0 || args.iterations > 10_000_000 {
        bail!("--iterations {}: expected 1..=10000000", args.iterations);
    }
    let n = args.iterations;
    #[cfg(feature = "sim")]
    if args.threads.is_some() && (args.soak.is_some() || args.sim) {
        bail!("--threads is for the model figures; --soak and --sim run the simulated board's");
    }
    #[cfg(feature = "sim")]
    if let Some(t) = args.soak {
        return super::soak::soak(t);
    }
    #[cfg(feature = "sim")]
    if args.sim {
        if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 1e4) {
            bail!(
                "--seconds {}: expected (0, 10000] simulated seconds",
                args.seconds
            );
        }
        return super::simbench::bench_sim(&dir, args.seconds, n);
    }
    let mut board = match &args.config {
        Some(p) => armpilot::board::BoardConfig::load(p)?,
        None => armpilot::board::BoardConfig::parse(
            include_str!("../../board/sim.toml"),
            "board/sim.toml (embedded)",
        )?,
    };
    if let Some(t) = args.threads {
        board.control.model_threads = t;
    }
    let threads = board.control.model_threads;
    let t0 = Instant::now();
    let mut b = Bundle::open(&dir)?;
    b.set_threads(threads)
        .with_context(|| format!("--threads {threads}"))?;
    println!(
        "bundle {} loaded and optimised in {:.1?}; {n} iterations, {threads} model thread(s)",
        dir.display(),
        t0.elapsed()
    );
    let image: Vec<f32> = (0..b.encoder.image_len())
        .map(|i| ((i % 255) as f32 / 127.5) - 1.0)
        .collect();
    let mut latent = vec![0.0; b.encoder.latent_len()];
    let features = vec![0.1; b.controller.feature_len()];
    let mut params = MdnParams::new(b.controller.components());
    for _ in 0..5 {
        b.encoder.encode(&image, &mut latent)?;
        b.controller.begin_tick(&features)?;
        b.controller.step(&features, &mut params)?;
    }
    if args.profile {
        return profile(&mut b, n);
    }
    let (e50, e99) = time(n, || Ok(b.encoder.encode(&image, &mut latent)?))?;
    let context = if b.controller.has_context() {
        Some(time(n, || Ok(b.controller.begin_tick(&features)?))?)
    } else {
        None
    };
    let (s50, s99) = time(n, || Ok(b.controller.step(&features, &mut params)?))?;
    // tract's allocations per run of each graph: where the tick's come from.
    let mut runs = Vec::new();
    let before = AllocCounts::now();
    for _ in 0..n {
        b.encoder.encode(&image, &mut latent)?;
    }
    runs.push(("encoder", AllocCounts::now().since(before)));
    if b.controller.has_context() {
        let before = AllocCounts::now();
        for _ in 0..n {
            b.controller.begin_tick(&features)?;
        }
        runs.push(("context", AllocCounts::now().since(before)));
    }
    let before = AllocCounts::now();
    for _ in 0..n {
        b.controller.step(&features, &mut params)?;
    }
    runs.push(("step", AllocCounts::now().since(before)));
    let bias = b.manifest().mdn.default_bias;
    let mut policy = Policy::new(b, bias, 0);
    policy.reset(0).context("task 0")?;
    let mut out = [0.0f32; MAX_JOINTS];
    policy.tick(&image, &mut out)?;
    let (t50, t99) = time(n, || Ok(policy.tick(&image, &mut out)?))?;
    // The six steps and samples alone, the encoder not run in between (its weights and
    // activations then do not push the controller's out of the cache): against the
    // policy tick minus the encoder, what that eviction costs.
    let (d50, d99) = time(n, || Ok(policy.decide(&mut out)?))?;
    let before = AllocCounts::now();
    for _ in 0..n {
        policy.tick(&image, &mut out)?;
    }
    let allocs = AllocCounts::now().since(before);
    println!(
        "encoder            median {:>8.3} ms   p99 {:>8.3} ms",
        ms(e50),
        ms(e99)
    );
    if let Some((c50, c99)) = context {
        println!(
            "controller context median {:>8.3} ms   p99 {:>8.3} ms   (format 3: once a tick)",
            ms(c50),
            ms(c99)
        );
    }
    println!(
        "controller step    median {:>8.3} ms   p99 {:>8.3} ms",
        ms(s50),
        ms(s99)
    );
    println!(
        "policy tick ({} steps) median {:>5.3} ms   p99 {:>8.3} ms",
        policy.joints(),
        ms(t50),
        ms(t99)
    );
    println!(
        "  its {} steps + samples alone median {:>5.3} ms   p99 {:>8.3} ms",
        policy.joints(),
        ms(d50),
        ms(d99)
    );
    // The whole tick the robot runs (frame hand-over to SSC-32U bytes).
    let (f50, f99, stages) = super::benchtick::full_tick(&board, &dir, n)?;
    println!(
        "full tick ({}x{} YUYV → SSC-32U bytes) median {:>5.3} ms   p99 {:>8.3} ms",
        board.camera.width,
        board.camera.height,
        ms(f50),
        ms(f99)
    );
    println!("  stages (p50/p99): {stages}");
    if let Some(path) = &args.json {
        let fig = |a: Duration, b: Duration| serde_json::json!({"median": ms(a), "p99": ms(b)});
        let v = serde_json::json!({
            "bundle": dir.display().to_string(),
            "iterations": n,
            "threads": threads,
            "encoder_ms": fig(e50, e99),
            "controller_step_ms": fig(s50, s99),
            "controller_context_ms": context.map(|(a, b)| fig(a, b)),
            "policy_tick_ms": fig(t50, t99),
            "policy_decide_ms": fig(d50, d99),
            "full_tick_ms": fig(f50, f99),
            "full_tick_frame": format!("{}x{} yuyv", board.camera.width, board.camera.height),
            "stages": stages,
            "allocations_per_tick": {
                "counted": cfg!(feature = "alloc-count"),
                "ours": allocs.ours as f64 / n as f64,
                "tract": allocs.tract as f64 / n as f64,
                "tract_kib": allocs.tract_bytes as f64 / n as f64 / 1024.0,
                "tract_per_run": runs.iter().map(|(g, a)| (g.to_string(), serde_json::json!({
                    "allocations": a.tract as f64 / n as f64,
                    "kib": a.tract_bytes as f64 / n as f64 / 1024.0,
                }))).collect::<serde_json::Map<_, _>>(),
            },
        });
        let text = serde_json::to_string_pretty(&v)?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
        println!("figures written to {}", path.display());
    }
    if cfg!(feature = "alloc-count") {
        println!(
            "allocations per tick: ours {:.1}, tract {:.1} ({:.0} KiB)",
            allocs.ours as f64 / n as f64,
            allocs.tract as f64 / n as f64,
            allocs.tract_bytes as f64 / n as f64 / 1024.0
        );
        let each: Vec<String> = runs
            .iter()
            .map(|(g, a)| {
                let (k, kib) = (a.tract as f64 / n as f64, a.tract_bytes as f64 / 1024.0);
                format!("{g} {k:.0} ({:.0} KiB)", kib / n as f64)
            })
            .collect();
        println!("  tract's per graph run: {}", each.join(", "));
    } else {
        println!("allocations per tick: not counted (built without the cargo feature alloc-count)");
    }
    Ok(())
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// `bench --profile`: where a run's time goes, node by node.
fn profile(b: &mut Bundle, n: usize) -> Result<()> {
    type Rows = Vec<(String, String, Duration)>;
    let show = |what: &str, rows: Rows| {
        let total: Duration = rows.iter().map(|r| r.2).sum();
        println!(
            "{what}: {} nodes, {:.3} ms a run in all (timed node by node; a little above the plain run)",
            rows.len(),
            ms(total) / n as f64
        );
        for (name, op, t) in rows.iter().take(12) {
            println!(
                "  {:>8.1} µs {:>5.1} %  {op:<24} {name}",
                t.as_secs_f64() * 1e6 / n as f64,
                100.0 * t.as_secs_f64() / total.as_secs_f64().max(1e-12)
            );
        }
    };
    show("encoder", b.encoder.profile(n)?);
    if let Some(rows) = b.controller.profile_context(n) {
        show("controller context (once a tick)", rows?);
    }
    show("controller step", b.controller.profile(n)?);
    Ok(())
}
