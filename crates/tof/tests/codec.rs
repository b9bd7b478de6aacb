//! `nirf-taps/1`: lossless on simulated frames of every panel, smaller than plain zstd, and
//! every malformed, oversized, corrupt or wrongly shaped payload refused with a clear error.

use nirf_tof::codec::{self, CodecError, CodecLimits};
use nirf_tof::frame::TapFrame;
use nirf_tof::scene::PanelPreset;
use nirf_tof::simulate::{SimulationConfig, Simulator};

fn simulated(preset: PanelPreset, k: usize) -> TapFrame {
    let mut config = SimulationConfig {
        frames: 8,
        seed: 21,
        ..SimulationConfig::default()
    };
    config.scene.preset = preset;
    Simulator::new(config).noisy_frame(k)
}

fn raw_le(f: &TapFrame) -> Vec<u8> {
    f.taps
        .iter()
        .flatten()
        .flat_map(|t| t.to_le_bytes())
        .collect()
}

#[test]
fn every_panel_round_trips_exactly_and_beats_plain_zstd() {
    let limits = CodecLimits::default();
    for preset in PanelPreset::ALL {
        let frame = simulated(preset, 3);
        let bytes = codec::encode(&frame, 1).expect("encode");
        let back =
            codec::decode_for_sensor(&bytes, frame.width, frame.height, &limits).expect("decode");
        assert_eq!(back, frame, "{} is not lossless", preset.name());
        let zstd3 = zstd::bulk::compress(&raw_le(&frame), 3)
            .expect("zstd")
            .len();
        let ratio = zstd3 as f64 / bytes.len() as f64;
        assert!(
            ratio > 1.25,
            "{}: {} bytes against zstd-3's {zstd3} ({ratio:.2}x)",
            preset.name(),
            bytes.len()
        );
    }
}

fn sample() -> (TapFrame, Vec<u8>) {
    let frame = simulated(PanelPreset::Axon40, 1);
    let bytes = codec::encode(&frame, 1).expect("encode");
    (frame, bytes)
}

fn refused(payload: &[u8]) -> CodecError {
    codec::decode(payload, &CodecLimits::default()).expect_err("refused")
}

#[test]
fn malformed_and_truncated_payloads_are_named() {
    let (_, bytes) = sample();
    let err = refused(&bytes[..10]);
    assert!(
        err.to_string().contains("shorter than the 24-byte header"),
        "{err}"
    );
    let err = refused(&bytes[..bytes.len() - 100]);
    assert!(err.to_string().contains("truncated"), "{err}");
    let mut bad = bytes.clone();
    bad[0] = b'X';
    assert!(refused(&bad).to_string().contains("magic"));
    let mut bad = bytes.clone();
    bad[4] = 9;
    assert!(refused(&bad).to_string().contains("version 9"));
    let mut bad = bytes.clone();
    bad[17] = 5;
    assert!(refused(&bad).to_string().contains("5 bytes per sample"));
    let mut bad = bytes.clone();
    bad[8..12].copy_from_slice(&0u32.to_le_bytes());
    assert!(refused(&bad).to_string().contains("0 x 286"));
}

#[test]
fn oversized_headers_are_refused_before_anything_is_allocated() {
    let (_, bytes) = sample();
    let mut bad = bytes.clone();
    bad[8..12].copy_from_slice(&100_000u32.to_le_bytes());
    bad[12..16].copy_from_slice(&100_000u32.to_le_bytes());
    let err = refused(&bad);
    assert!(matches!(err, CodecError::TooLarge(_)), "{err}");
    assert!(err.to_string().contains("10000000000 pixels"), "{err}");
    let small = CodecLimits { max_pixels: 1000 };
    assert!(matches!(
        codec::decode(&bytes, &small),
        Err(CodecError::TooLarge(_))
    ));
}

#[test]
fn a_decompression_bomb_is_refused() {
    // A valid header for a small frame in front of a zstd frame that expands to 64 MiB.
    let (_, bytes) = sample();
    let bomb = zstd::bulk::compress(&vec![0u8; 64 << 20], 19).expect("bomb");
    assert!(
        bomb.len() < 10_000,
        "the bomb is small: {} bytes",
        bomb.len()
    );
    let mut payload = bytes[..24].to_vec();
    payload[20..24].copy_from_slice(&(bomb.len() as u32).to_le_bytes());
    payload.extend_from_slice(&bomb);
    let err = refused(&payload);
    assert!(matches!(err, CodecError::Corrupt(_)), "{err}");
}

#[test]
fn corrupt_data_and_wrong_shapes_are_refused() {
    let (frame, bytes) = sample();
    let mut bad = bytes.clone();
    let mid = 24 + (bytes.len() - 24) / 2;
    bad[mid] ^= 0x5A;
    let err = refused(&bad);
    assert!(matches!(err, CodecError::Corrupt(_)), "{err}");
    let err =
        codec::decode_for_sensor(&bytes, 320, 240, &CodecLimits::default()).expect_err("shape");
    assert!(
        err.to_string()
            .contains("352 x 286 frame, the sensor gives 320 x 240"),
        "{err}"
    );
    // A tap above the declared full scale is corrupt, not a frame.
    let mut over = frame.clone();
    over.full_scale = u16::MAX;
    over.taps[7] = [frame.full_scale + 10, 0, 0, 0];
    let mut enc = codec::encode(&over, 1).expect("encode");
    enc[6..8].copy_from_slice(&frame.full_scale.to_le_bytes());
    let err = refused(&enc);
    assert!(err.to_string().contains("pixel (7, 0)"), "{err}");
    let short = TapFrame {
        taps: frame.taps[..10].to_vec(),
        ..frame
    };
    assert!(matches!(
        codec::encode(&short, 1),
        Err(CodecError::WrongShape(_))
    ));
}
