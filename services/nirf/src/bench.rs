//! `nirf bench ...`: benchmarks that print their numbers.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use nirf_tof::Encoding;
use nirf_tof::bundle::encoding;
use nirf_tof::scene::PanelPreset;
use nirf_tof::simulate::{SimulationConfig, Simulator};

/// The benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Simulate and write a scan, timed; then each stage on a few frames, single-threaded.
    Simulate(BenchSimulateArgs),
    /// The frame codec against plain zstd and 16-bit PNG on every panel preset.
    Codec(crate::bench_codec::BenchCodecArgs),
    /// Jobs claimed and completed per second on PostgreSQL or SQLite.
    Queue(crate::bench_queue::BenchQueueArgs),
    /// Detection time per scan given a trained field, stage by stage.
    Detect(crate::bench_detect::BenchDetectArgs),
    /// Sustained ingest from concurrent agents, next to a bare tonic server.
    Ingest(crate::bench_ingest::BenchIngestArgs),
    /// Wall time to train a field to the quality target on a scan, and where it goes.
    Train(crate::bench_train::BenchTrainArgs),
}

/// Arguments of `nirf bench simulate`.
#[derive(Debug, Args)]
pub struct BenchSimulateArgs {
    /// Panel preset.
    #[arg(long, default_value = "axon40")]
    preset: String,
    /// Frames in the scan.
    #[arg(long, default_value_t = 120)]
    frames: usize,
    /// Frame encoding.
    #[arg(long, default_value = "taps4_u16_png")]
    encoding: String,
    /// Repetitions of the whole scan (the best and the mean are printed).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// Where to write (default: a temporary directory, removed afterwards).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs a benchmark.
pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Simulate(args) => bench_simulate(args),
        BenchCommand::Detect(args) => crate::bench_detect::run(args),
        BenchCommand::Codec(args) => crate::bench_codec::run(args),
        BenchCommand::Queue(args) => crate::bench_queue::run(args),
        BenchCommand::Ingest(args) => crate::bench_ingest::run(args),
        BenchCommand::Train(args) => crate::bench_train::run(args),
    }
}

fn bench_simulate(args: BenchSimulateArgs) -> anyhow::Result<()> {
    let preset = PanelPreset::from_name(&args.preset)
        .with_context(|| format!("--preset {}: unknown preset", args.preset))?;
    let encoding = Encoding::from_name(&args.encoding)
        .with_context(|| format!("--encoding {}: unknown encoding", args.encoding))?;
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let root = args.out.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let mut config = SimulationConfig {
        frames: args.frames,
        encoding,
        seed: 7,
        ..SimulationConfig::default()
    };
    config.scene.preset = preset;
    let sim = Simulator::new(config);
    println!(
        "bench simulate: {} frames of {}x{}, preset {}, encoding {}, {} threads",
        args.frames,
        sim.config().sensor.width,
        sim.config().sensor.height,
        preset,
        encoding,
        rayon_threads()
    );
    let mut times = Vec::new();
    for r in 0..args.repeat.max(1) {
        let out = root.join(format!("scan{r}"));
        let report = sim
            .write(&out, None, &|| {})
            .with_context(|| format!("writing {}", out.display()))?;
        println!(
            "  run {}: {:.3} s for the whole scan (render, noise, encode, write, noise-free truth), {:.1} MB of frames",
            r + 1,
            report.seconds,
            report.bundle_bytes as f64 / 1e6
        );
        times.push(report.seconds);
    }
    let best = times.iter().copied().fold(f64::MAX, f64::min);
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "  scan: best {best:.3} s, mean {mean:.3} s, {:.1} frames/s (best)",
        args.frames as f64 / best
    );

    // Stages, one thread, on a few frames.
    let n = args.frames.clamp(1, 10);
    let spec = sim.written_sensor();
    let (mut render, mut noise, mut clean, mut encode) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..n {
        let f = sim.trajectory()[k];
        let t0 = Instant::now();
        let signal = sim.render_signal(&f.pose, f.time_s);
        let t1 = Instant::now();
        let taps = sim.config().sensor_model.expose(
            &signal,
            &sim.config().sensor,
            &mut nirf_tof::seeded_rng::SeededRng::new(1, &[k as u64]),
        );
        let t2 = Instant::now();
        let _expected = sim
            .config()
            .sensor_model
            .expose_expected(&signal, &sim.config().sensor);
        let t3 = Instant::now();
        let bytes = encoding::encode(encoding, &nirf_tof::FrameData::Taps(taps), &spec)?;
        let t4 = Instant::now();
        std::hint::black_box(bytes);
        render += (t1 - t0).as_secs_f64();
        noise += (t2 - t1).as_secs_f64();
        clean += (t3 - t2).as_secs_f64();
        encode += (t4 - t3).as_secs_f64();
    }
    let ms = |s: f64| 1000.0 * s / n as f64;
    println!(
        "  per frame, one thread: render {:.2} ms, noisy taps {:.2} ms, noise-free taps {:.2} ms, encode {:.2} ms",
        ms(render),
        ms(noise),
        ms(clean),
        ms(encode)
    );
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
