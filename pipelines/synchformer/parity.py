#!/usr/bin/env python3
"""Parity of the exported Synchformer graph with av-benchmark's PyTorch model.

    python pipelines/synchformer/parity.py --av-bench-src DIR --model DIR [--json FILE]

DIR (--model) is what export.py wrote. Two seeded random 4.8 s windows (frames in [-1, 1],
noise audio) go through the graph (ONNX Runtime, CPU) and through av-benchmark's own
`Synchformer` methods with its segmenting and log-mel preprocessing (the mel by librosa with
torchaudio's parameters: torchaudio is not in the pinned venv). Passes when the logits agree
to 1e-3 of their largest magnitude and every window's offset class is the same.
"""
import argparse
import json
import os
import sys
import time


def parser():
    """The command line, built before the heavy imports below so that --help needs none of them."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--av-bench-src", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--json")
    return ap


if __name__ == "__main__":
    parser().parse_args()  # --help (or a wrong argument) ends here, without torch

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export as sf  # noqa: E402


def reference_logmel(audio):
    """av-benchmark's extract.py preprocessing of [N, 10240] segments, mel by librosa."""
    import librosa
    mel = librosa.feature.melspectrogram(
        y=audio.astype(np.float64), sr=sf.SR, n_fft=sf.N_FFT, win_length=sf.WIN,
        hop_length=sf.HOP, window="hann", center=True, pad_mode="reflect", power=2.0,
        n_mels=sf.MELS, fmin=0.0, fmax=sf.SR / 2, htk=True, norm=None)
    x = torch.from_numpy(np.log(mel + 1e-6).astype(np.float32))
    x = torch.nn.functional.pad(x, (0, sf.SPEC_T - x.shape[-1]))
    return (x - sf.MEL_MEAN) / (2 * sf.MEL_STD)


def reference(model, frames, audio):
    b = frames.shape[0]
    v = torch.stack([frames[:, i * sf.V_STEP:i * sf.V_STEP + sf.V_SEG]
                     for i in range(sf.SEGMENTS)], 1)
    v = model.extract_vfeats(v.reshape(b * sf.SEGMENTS, 1, sf.V_SEG, 3, sf.SIZE, sf.SIZE))
    v = v.reshape(b, sf.SEGMENTS, v.shape[-2], v.shape[-1])
    segs = np.stack([audio[:, i * sf.A_STEP:i * sf.A_STEP + sf.A_SEG]
                     for i in range(sf.SEGMENTS)], 1)
    spec = reference_logmel(segs.reshape(b * sf.SEGMENTS, sf.A_SEG))
    a = model.extract_afeats(spec.reshape(b, sf.SEGMENTS, 1, sf.MELS, sf.SPEC_T))
    return model.compare_v_a(v, a)


def main():
    a = parser().parse_args()
    import onnxruntime as ort
    m = json.load(open(os.path.join(a.model, "sync-model.json")))
    ckpt = os.path.join(a.model, "random_state_dict.pth")
    model = sf.build(a.av_bench_src, checkpoint=ckpt)
    rng = np.random.default_rng(7)
    frames = rng.uniform(-1, 1, (2, sf.FRAMES, 3, sf.SIZE, sf.SIZE)).astype(np.float32)
    audio = (0.1 * rng.standard_normal((2, sf.SAMPLES))).astype(np.float32)
    started = time.process_time()
    with torch.no_grad():
        want = reference(model, torch.from_numpy(frames), audio).numpy()
    torch_s = time.process_time() - started
    sess = ort.InferenceSession(os.path.join(a.model, m["graph"]["file"]),
                                providers=["CPUExecutionProvider"])
    started = time.process_time()
    got = sess.run(["logits"], {"frames": frames, "audio": audio})[0]
    ort_s = time.process_time() - started
    diff = float(np.abs(got - want).max())
    scale = float(np.abs(want).max())
    same_class = bool((got.argmax(-1) == want.argmax(-1)).all())
    ok = diff <= 1e-3 * scale and same_class
    result = {"max_abs_diff": diff, "max_abs_logit": scale, "relative": diff / scale,
              "bound": 1e-3, "same_class": same_class, "classes": want.argmax(-1).tolist(),
              "torch_cpu_s": torch_s, "onnxruntime_cpu_s": ort_s, "passed": ok}
    print(json.dumps(result, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=2)
            f.write("\n")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
