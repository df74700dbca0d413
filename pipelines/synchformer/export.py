#!/usr/bin/env python3
"""Exports Synchformer (av-benchmark's copy, github hkchengrex/av-benchmark) as an openx-sound
sync model: the audio-visual offset classifier behind the field's DeSync metric.

    python pipelines/synchformer/export.py --av-bench-src DIR (--checkpoint FILE | --random-seed N) --out DIR

DIR holds av-benchmark's `av_bench/` package. The model is av-benchmark's own `Synchformer`
(its constructors, its `extract_vfeats`, `extract_afeats` and `compare_v_a`); this script
wraps one 4.8 s window of it into one graph:

    offset   frames [B,120,3,224,224] in [-1,1] (25 fps, short side 224, centre crop)
             audio  [B,76800] (16 kHz)                  -> logits [B,21]

The window is cut as av-benchmark cuts it: 14 video segments of 16 frames every 8, 14 audio
segments of 10240 samples every 5120, each a log-mel spectrogram (torchaudio's
MelSpectrogram(16000, n_fft=1024, win_length=400, hop_length=160, n_mels=128): here a
convolution with the windowed DFT and the HTK mel filterbank, so the graph has no complex
ops), padded to 66 frames and normalised with av-benchmark's mean and std. The logits are
the 21 offset classes of make_class_grid(-2, 2, 21): -2.0 to +2.0 s in 0.2 s steps.

Writes DIR/synchformer.onnx and DIR/sync-model.json (the graph's sha256 and IO, the frame
preparation as a pack's video input, the window, the class grid, the licences, the
checkpoint's sha256). `--random-seed` builds the weights at
random (seeded) and saves them as DIR/random_state_dict.pth, for the parity check.
"""
import argparse
import hashlib
import json
import os
import sys


def parser():
    """The command line, built before the heavy imports below so that --help needs none of them."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--av-bench-src", required=True)
    weights = ap.add_mutually_exclusive_group(required=True)
    weights.add_argument("--checkpoint", help="synchformer_state_dict.pth (av-benchmark's)")
    weights.add_argument("--random-seed", type=int)
    ap.add_argument("--out", required=True)
    return ap


if __name__ == "__main__":
    parser().parse_args()  # --help (or a wrong argument) ends here, without torch

import numpy as np
import torch
import torch.nn as nn

HERE = os.path.dirname(os.path.abspath(__file__))


def _mmaudio_exporter():
    """The MMAudio exporter's module (its graph writer and file hash), by path: both files are
    named export.py."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "mmaudio_export", os.path.join(HERE, "..", "mmaudio", "export.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_mm = _mmaudio_exporter()
export, sha256_file = _mm.export, _mm.sha256_file

SR, FPS, SIZE = 16000, 25, 224
FRAMES, SAMPLES = 120, 76800  # 4.8 s
SEGMENTS = 14
V_SEG, V_STEP = 16, 8
A_SEG, A_STEP = 10240, 5120
N_FFT, WIN, HOP, MELS, SPEC_T = 1024, 400, 160, 128, 66
# av-benchmark's extract.py: the log-mel normalisation.
MEL_MEAN, MEL_STD = -4.2677393, 4.5689974
GRID = [round(-2.0 + 0.2 * i, 1) for i in range(21)]


def mel_filterbank():
    """torchaudio's melscale_fbanks(513, 0, 8000, 128, 16000, norm=None, mel_scale='htk'):
    librosa's HTK filters with no normalisation are the same triangles."""
    import librosa
    return librosa.filters.mel(sr=SR, n_fft=N_FFT, n_mels=MELS, fmin=0.0, fmax=SR / 2,
                               htk=True, norm=None).astype(np.float32)


class LogMel(nn.Module):
    """Power mel spectrogram as torchaudio computes it (centred, reflect-padded STFT of a
    periodic Hann window of 400 zero-padded to 1024), as a convolution."""

    def __init__(self):
        super().__init__()
        n = np.arange(N_FFT)
        w = np.zeros(N_FFT)
        left = (N_FFT - WIN) // 2
        w[left:left + WIN] = np.hanning(WIN + 1)[:WIN]  # periodic Hann
        k = np.arange(N_FFT // 2 + 1)[:, None]
        ang = 2 * np.pi * k * n[None, :] / N_FFT
        basis = np.concatenate([w * np.cos(ang), -w * np.sin(ang)]).astype(np.float32)
        self.register_buffer("basis", torch.from_numpy(basis).unsqueeze(1))
        self.register_buffer("fbank", torch.from_numpy(mel_filterbank()))

    def forward(self, x):  # [N, T] -> [N, MELS, frames]
        x = nn.functional.pad(x.unsqueeze(1), (N_FFT // 2, N_FFT // 2), mode="reflect")
        spec = nn.functional.conv1d(x, self.basis, stride=HOP)
        half = N_FFT // 2 + 1
        power = spec[:, :half] ** 2 + spec[:, half:] ** 2
        return torch.matmul(self.fbank, power)


class Offset(nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model
        self.mel = LogMel()

    def forward(self, frames, audio):
        b = frames.shape[0]
        # av-benchmark's extract_video.py: segments of 16 frames every 8, one model call each.
        v = torch.stack([frames[:, i * V_STEP:i * V_STEP + V_SEG] for i in range(SEGMENTS)], 1)
        v = v.reshape(b * SEGMENTS, 1, V_SEG, 3, SIZE, SIZE)
        v = self.model.extract_vfeats(v)
        v = v.reshape(b, SEGMENTS, v.shape[-2], v.shape[-1])
        # av-benchmark's extract.py: 10240-sample segments every 5120, log-mel, 66 frames.
        a = torch.stack([audio[:, i * A_STEP:i * A_STEP + A_SEG] for i in range(SEGMENTS)], 1)
        spec = self.mel(a.reshape(b * SEGMENTS, A_SEG))
        spec = torch.log(spec + 1e-6)
        spec = nn.functional.pad(spec, (0, SPEC_T - spec.shape[-1]))
        spec = (spec - MEL_MEAN) / (2 * MEL_STD)
        spec = spec.reshape(b, SEGMENTS, 1, MELS, SPEC_T)
        a = self.model.extract_afeats(spec)
        return self.model.compare_v_a(v, a)


def build(src, checkpoint=None, seed=None):
    sys.path.insert(0, src)
    from av_bench.synchformer.synchformer import Synchformer, make_class_grid
    assert [round(float(g), 1) for g in make_class_grid(-2, 2, 21)] == GRID
    if seed is not None:
        torch.manual_seed(seed)
    model = Synchformer().eval()
    if checkpoint is not None:
        model.load_state_dict(torch.load(checkpoint, weights_only=True, map_location="cpu"))
    return model


def main():
    a = parser().parse_args()
    os.makedirs(a.out, exist_ok=True)
    model = build(a.av_bench_src, a.checkpoint, a.random_seed)
    checkpoint = a.checkpoint
    if checkpoint is None:
        checkpoint = os.path.join(a.out, "random_state_dict.pth")
        torch.save(model.state_dict(), checkpoint)
    graph = os.path.join(a.out, "synchformer.onnx")
    # nn.TransformerEncoderLayer's fused inference kernel has no ONNX form; the layer's
    # plain path computes the same.
    torch.backends.mha.set_fastpath_enabled(False)
    args = (torch.zeros(1, FRAMES, 3, SIZE, SIZE), torch.zeros(1, SAMPLES))
    export(Offset(model).eval(), args, ["frames", "audio"], ["logits"], graph)
    manifest = {
        "format": "openx-sound-sync-model",
        "format_version": 1,
        "id": "synchformer-av-benchmark",
        "model": "Synchformer (av-benchmark)",
        "code": "https://github.com/hkchengrex/av-benchmark (av_bench/synchformer)",
        "license": {"code": "MIT (av-benchmark; Synchformer's code: MIT)",
                    "weights": "see av-benchmark's README for synchformer_state_dict.pth"},
        "checkpoint_sha256": sha256_file(checkpoint),
        "random_init": a.random_seed is not None,
        "graph": dict(zip(("inputs", "outputs"), _mm.graph_io(graph, ["frames", "audio"], ["logits"])),
                      file="synchformer.onnx", sha256=sha256_file(graph)),
        # The pipeline's frame preparation, as a model pack's video input says it.
        "video": {"input": "frames", "fps": FPS, "window_frames": FRAMES, "size": [SIZE, SIZE],
                  "resize": "short_side_center_crop", "filter": "bicubic", "range": [0.0, 1.0],
                  "mean": [0.5] * 3, "std": [0.5] * 3, "layout": "NTCHW"},
        "audio": {"input": "audio", "sample_rate": SR, "samples": SAMPLES},
        "output": "logits",
        "offsets_s": GRID,
    }
    with open(os.path.join(a.out, "sync-model.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    print(f"wrote {graph} ({os.path.getsize(graph) / 1e6:.0f} MB)")


if __name__ == "__main__":
    main()
