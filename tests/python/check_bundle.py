#!/usr/bin/env python3
"""Reads nirf-capture/1 bundles with numpy (and Pillow for what it can) and checks that the
phase outputs P1, P2 of a taps4_u16_png bundle match those of the same scan written as
phasor_f32_npy and depth_amplitude_u16_png.

Pillow keeps only 8 bits per channel of a 16-bit RGBA or grey+alpha PNG, so 16-bit PNGs
are decoded here with zlib and numpy (read_png16); Pillow still checks size and mode.

Usage: check_bundle.py --taps DIR --phasor DIR [--depth DIR] [--truth FILE]
Prints one JSON object; exits 1 when anything disagrees.
"""
import argparse
import json
import os
import struct
import sys
import zlib

import numpy as np
from PIL import Image


def read_png16(path):
    """A 16-bit PNG (grey+alpha or RGBA, not interlaced) as a (H, W, C) uint16 array."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    pos, idat, ihdr = 8, [], None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    width, height, depth, color, _, _, interlace = ihdr
    channels = {4: 2, 6: 4}[color]
    assert depth == 16 and interlace == 0, f"{path}: expected 16-bit, not interlaced"
    bpp, stride = 2 * channels, 2 * channels * width
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(height, stride + 1)
    out = np.zeros((height, stride), np.uint8)
    prior = np.zeros(stride, np.int32)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if kind == 0:
            rec = line
        elif kind == 1:  # Sub: a running sum per byte of the pixel, modulo 256
            rec = np.cumsum(line.reshape(width, bpp), axis=0).reshape(stride) % 256
        elif kind == 2:
            rec = (line + prior) % 256
        else:  # Average and Paeth depend on the reconstructed left neighbour: byte by byte
            rec = np.zeros(stride, np.int32)
            for x in range(stride):
                a = rec[x - bpp] if x >= bpp else 0
                b, c = prior[x], (prior[x - bpp] if x >= bpp else 0)
                if kind == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                rec[x] = (line[x] + pred) % 256
        out[y] = rec
        prior = rec
    return out.view(">u2").reshape(height, width, channels).astype(np.uint16)


def load(bundle):
    manifest = json.load(open(os.path.join(bundle, "capture.json")))
    assert manifest["format"] == "nirf-capture/1", manifest["format"]
    return manifest


def phase_outputs(bundle, manifest, frame):
    """P1, P2 of one frame, whatever the encoding."""
    path = os.path.join(bundle, frame["file"])
    s = manifest["sensor"]
    enc = manifest["encoding"]
    if enc == "phasor_f32_npy":
        a = np.load(path)
        assert a.shape[:2] == (s["height"], s["width"]), a.shape
        return a[..., 0].astype(np.float64), a[..., 1].astype(np.float64)
    with Image.open(path) as im:  # Pillow: header only
        assert im.size == (s["width"], s["height"]), (path, im.size)
    px = read_png16(path).astype(np.float64)
    if enc == "taps4_u16_png":
        return px[..., 0] - px[..., 2], px[..., 1] - px[..., 3]
    assert enc == "depth_amplitude_u16_png", enc
    phi = 2 * np.pi * px[..., 0] / 65535.0
    amp = np.where(px[..., 0] > 0, px[..., 1], 0.0)
    return amp * np.cos(phi), amp * np.sin(phi)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--taps", required=True)
    ap.add_argument("--phasor", required=True)
    ap.add_argument("--depth")
    ap.add_argument("--truth")
    args = ap.parse_args()
    mt, mp = load(args.taps), load(args.phasor)
    report = {"frames": 0, "max_abs_diff_phasor": 0.0, "max_abs_diff_depth": None, "ok": True}
    assert len(mt["frames"]) == len(mp["frames"]), "frame counts differ"
    md = load(args.depth) if args.depth else None
    depth_diffs = []
    for k, (ft, fp) in enumerate(zip(mt["frames"], mp["frames"])):
        p1t, p2t = phase_outputs(args.taps, mt, ft)
        p1p, p2p = phase_outputs(args.phasor, mp, fp)
        diff = max(np.abs(p1t - p1p).max(), np.abs(p2t - p2p).max())
        report["max_abs_diff_phasor"] = max(report["max_abs_diff_phasor"], float(diff))
        if md is not None:
            p1d, p2d = phase_outputs(args.depth, md, md["frames"][k])
            amp = np.hypot(p1t, p2t)
            # Depth is quantised to 1/65535 of a turn and amplitude to whole counts.
            tol = amp * (np.pi / 65535.0) + 0.75
            depth_diffs.append(float((np.hypot(p1d - p1t, p2d - p2t) - tol).max()))
        report["frames"] += 1
    if md is not None:
        report["max_abs_diff_depth"] = max(depth_diffs)
        report["ok"] &= report["max_abs_diff_depth"] <= 0.0
    report["ok"] &= report["max_abs_diff_phasor"] == 0.0
    if args.truth:
        truth = json.load(open(args.truth))
        nf = os.path.join(os.path.dirname(args.truth), truth["noise_free"])
        clean = np.load(os.path.join(nf, "000000.npy"))
        p1t, _ = phase_outputs(args.taps, mt, mt["frames"][0])
        report["noise_free_shape"] = list(clean.shape)
        report["noise_free_mean_offset"] = float(np.mean(p1t - clean[..., 0]))
        report["cameras"] = len(truth["cameras"])
        report["ok"] &= clean.shape == (mt["sensor"]["height"], mt["sensor"]["width"], 3)
        report["ok"] &= abs(report["noise_free_mean_offset"]) < 1.0
    print(json.dumps(report))
    sys.exit(0 if report["ok"] else 1)


if __name__ == "__main__":
    main()
