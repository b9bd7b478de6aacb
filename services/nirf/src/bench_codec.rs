//! `nirf bench codec`: the `nirf-taps/1` frame codec against plain zstd and 16-bit PNG on
//! simulated frames of every panel preset, one core.

use std::collections::HashMap;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use nirf_tof::bundle::png16::{self, Channels};
use nirf_tof::codec::{self, CodecLimits};
use nirf_tof::frame::TapFrame;
use nirf_tof::scene::PanelPreset;
use nirf_tof::simulate::{SimulationConfig, Simulator};

/// Arguments of `nirf bench codec`.
#[derive(Debug, Args)]
pub struct BenchCodecArgs {
    /// Frames per preset.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Times each frame is encoded and decoded (the timings are totals over all).
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// zstd level of the codec.
    #[arg(long, default_value_t = 1)]
    level: i32,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// Sizes and speeds of one method on one preset.
#[derive(Debug, Default, Clone, serde::Serialize)]
struct Measured {
    bytes: usize,
    encode_s: f64,
    decode_s: f64,
}

#[derive(Debug, serde::Serialize)]
struct PresetRow {
    preset: &'static str,
    raw_bytes: usize,
    samples: usize,
    nirf_taps: Measured,
    zstd3: Measured,
    png16: Measured,
    noise_entropy_bits: f64,
}

fn timed<T>(repeat: usize, mut f: impl FnMut() -> anyhow::Result<T>) -> anyhow::Result<(T, f64)> {
    let start = Instant::now();
    let mut last = f()?;
    for _ in 1..repeat {
        last = f()?;
    }
    Ok((last, start.elapsed().as_secs_f64()))
}

fn raw_le(f: &TapFrame) -> Vec<u8> {
    f.taps
        .iter()
        .flatten()
        .flat_map(|t| t.to_le_bytes())
        .collect()
}

/// Runs the benchmark.
pub fn run(args: BenchCodecArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.frames > 0 && args.repeat > 0,
        "--frames and --repeat must be at least 1"
    );
    let limits = CodecLimits::default();
    let mut rows = Vec::new();
    for preset in PanelPreset::ALL {
        let mut config = SimulationConfig {
            frames: args.frames,
            seed: 5,
            ..SimulationConfig::default()
        };
        config.scene.preset = preset;
        let sim = Simulator::new(config);
        let mut row = PresetRow {
            preset: preset.name(),
            raw_bytes: 0,
            samples: 0,
            nirf_taps: Measured::default(),
            zstd3: Measured::default(),
            png16: Measured::default(),
            noise_entropy_bits: 0.0,
        };
        let mut noise: HashMap<i32, u64> = HashMap::new();
        for k in 0..args.frames {
            let frame = sim.noisy_frame(k);
            let f = &sim.trajectory()[k];
            let expected = sim
                .config()
                .sensor_model
                .expose_expected(&sim.render_signal(&f.pose, f.time_s), &sim.config().sensor);
            for (n, e) in frame.taps.iter().zip(&expected.taps) {
                if n.contains(&frame.full_scale) {
                    continue;
                }
                for t in 0..4 {
                    *noise
                        .entry(i32::from(n[t]) - e[t].round() as i32)
                        .or_default() += 1;
                }
            }
            let raw = raw_le(&frame);
            row.raw_bytes += raw.len();
            row.samples += frame.taps.len() * 4;

            let (enc, s) = timed(args.repeat, || Ok(codec::encode(&frame, args.level)?))?;
            row.nirf_taps.encode_s += s;
            row.nirf_taps.bytes += enc.len();
            let (dec, s) = timed(args.repeat, || Ok(codec::decode(&enc, &limits)?))?;
            row.nirf_taps.decode_s += s;
            anyhow::ensure!(
                dec == frame,
                "{} frame {k}: the codec is not lossless",
                preset.name()
            );

            let (z, s) = timed(args.repeat, || Ok(zstd::bulk::compress(&raw, 3)?))?;
            row.zstd3.encode_s += s;
            row.zstd3.bytes += z.len();
            let (_, s) = timed(args.repeat, || Ok(zstd::bulk::decompress(&z, raw.len())?))?;
            row.zstd3.decode_s += s;

            let flat: Vec<u16> = frame.taps.iter().flatten().copied().collect();
            let (p, s) = timed(args.repeat, || {
                Ok(png16::write(
                    &flat,
                    Channels::Rgba,
                    frame.width,
                    frame.height,
                ))
            })?;
            row.png16.encode_s += s;
            row.png16.bytes += p.len();
            let (_, s) = timed(args.repeat, || {
                png16::read(
                    &p,
                    Channels::Rgba,
                    frame.width,
                    frame.height,
                    "bench",
                    "frame",
                    "png16",
                )
                .context("reading the PNG back")
            })?;
            row.png16.decode_s += s;
        }
        let total: u64 = noise.values().sum();
        row.noise_entropy_bits = noise
            .values()
            .map(|&c| {
                let p = c as f64 / total.max(1) as f64;
                -p * p.log2()
            })
            .sum();
        rows.push(row);
    }
    let mb =
        |bytes: usize, s: f64, repeat: usize| bytes as f64 * repeat as f64 / s.max(1e-12) / 1e6;
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "level": args.level, "repeat": args.repeat, "presets": rows })
        );
        return Ok(());
    }
    println!(
        "frame codecs, {} frames per preset, one core; sizes against raw 16-bit taps, speeds in MB/s of raw taps",
        args.frames
    );
    println!(
        "{:<8} {:>9} {:>9} {:>9} {:>7} {:>7} {:>7} {:>7} {:>9} {:>8}",
        "preset",
        "nirf-taps",
        "zstd-3",
        "png16",
        "vs zstd",
        "bits",
        "noise",
        "enc",
        "dec",
        "zstd enc"
    );
    let (mut all_ours, mut all_z, mut all_raw) = (0usize, 0usize, 0usize);
    for r in &rows {
        let bits = 8.0 * r.nirf_taps.bytes as f64 / r.samples as f64;
        all_ours += r.nirf_taps.bytes;
        all_z += r.zstd3.bytes;
        all_raw += r.raw_bytes;
        println!(
            "{:<8} {:>8.2}x {:>8.2}x {:>8.2}x {:>6.2}x {:>7.2} {:>7.2} {:>7.0} {:>9.0} {:>8.0}",
            r.preset,
            r.raw_bytes as f64 / r.nirf_taps.bytes as f64,
            r.raw_bytes as f64 / r.zstd3.bytes as f64,
            r.raw_bytes as f64 / r.png16.bytes as f64,
            r.zstd3.bytes as f64 / r.nirf_taps.bytes as f64,
            bits,
            r.noise_entropy_bits,
            mb(r.raw_bytes, r.nirf_taps.encode_s, args.repeat),
            mb(r.raw_bytes, r.nirf_taps.decode_s, args.repeat),
            mb(r.raw_bytes, r.zstd3.encode_s, args.repeat),
        );
    }
    println!(
        "all: nirf-taps {:.2}x raw, {:.2}x smaller than zstd-3 ({} vs {} bytes of {}); png16 decode {:.0} MB/s",
        all_raw as f64 / all_ours as f64,
        all_z as f64 / all_ours as f64,
        all_ours,
        all_z,
        all_raw,
        rows.iter()
            .map(|r| mb(r.raw_bytes, r.png16.decode_s, args.repeat))
            .sum::<f64>()
            / rows.len() as f64,
    );
    Ok(())
}
