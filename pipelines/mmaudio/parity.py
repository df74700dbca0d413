#!/usr/bin/env python3
"""Runs MMAudio's own generate() on the tensors openx-sound fed an exported pack, and compares.

    python pipelines/mmaudio/parity.py --mmaudio-src DIR --checkpoints DIR --inputs DIR [--json OUT]

`--inputs` is what `openx-sound synth --pack PACK --model-inputs DIR` wrote for its first
window: the CLIP frames in [0, 1], the Synchformer frames normalised to [-1, 1], the token
ids, the latent noise and the pipeline's audio (tensors.json lists them). The model is built
from the same checkpoints by the exporter's loader (MMAudio's constructors and loaders), and
the caption goes through open_clip's tokenizer, which must give the pipeline's token ids.
MMAudio's generate() then runs its own path: both encoders, preprocess_conditions, the empty
conditions, 25 Euler steps of ode_wrapper with CFG 4.5, unnormalize, the VAE decoder and the
vocoder. Its x0 is the pipeline's noise (torch.randn is replaced for that one call).

Passes when max |pipeline - MMAudio| <= 1e-4 of MMAudio's peak; prints the figures either way
and exits 1 on a failure.
"""
import argparse
import json
import os
import sys
import time
from unittest import mock


def parser():
    """The command line, built before the heavy imports below so that --help needs none of them."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mmaudio-src", help="MMAudio source folder (holding mmaudio/); or installed")
    ap.add_argument("--checkpoints", required=True)
    ap.add_argument("--inputs", required=True, help="the folder synth --model-inputs wrote")
    ap.add_argument("--json", help="write the figures here too")
    return ap


if __name__ == "__main__":
    parser().parse_args()  # --help (or a wrong argument) ends here, without torch

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export  # noqa: E402  (the exporter's loader: the model as the pack was made from it)

TOLERANCE = 1e-4


def tensor(inputs, index, name):
    e = index["tensors"][name]
    dtype = {"float32": "<f4", "int64": "<i8"}[e["dtype"]]
    return np.fromfile(os.path.join(inputs, e["file"]), dtype=dtype).reshape(e["shape"])


def main():
    args = parser().parse_args()
    torch.set_grad_enabled(False)
    torch.set_num_threads(int(os.environ.get("OXS_TORCH_THREADS", "1")))
    with open(os.path.join(args.inputs, "tensors.json")) as f:
        index = json.load(f)
    net, fu = export.load(args.mmaudio_src, args.checkpoints)
    from mmaudio.eval_utils import generate
    from mmaudio.model.flow_matching import FlowMatching

    clip = torch.from_numpy(tensor(args.inputs, index, "clip_frames").copy())
    sync = torch.from_numpy(tensor(args.inputs, index, "sync_frames").copy())
    tokens = tensor(args.inputs, index, "text_tokens")
    noise = torch.from_numpy(tensor(args.inputs, index, "latent").copy())
    ours = tensor(args.inputs, index, "audio").reshape(-1)
    caption = [t or "" for t in index["text"]][:1]
    want_tokens = fu.tokenizer(caption).numpy()
    if not np.array_equal(want_tokens, tokens[:1]):
        raise SystemExit(f"token ids differ from open_clip's for {caption!r}")

    real_randn = torch.randn

    def randn(*shape, **kw):
        dims = tuple(shape[0]) if len(shape) == 1 and not isinstance(shape[0], int) else shape
        if tuple(dims) == tuple(noise.shape[1:]) or tuple(dims) == (1,) + tuple(noise.shape[1:]):
            return noise[:1].clone()
        return real_randn(*shape, **kw)

    fm = FlowMatching(min_sigma=0, inference_mode="euler", num_steps=export.STEPS)
    started = time.process_time()
    wall = time.time()
    with mock.patch("torch.randn", randn):
        audio = generate(clip[:1], sync[:1], caption, feature_utils=fu, net=net, fm=fm,
                         rng=torch.Generator().manual_seed(0), cfg_strength=export.CFG)
    model_s = time.process_time() - started
    theirs = audio.float().reshape(-1).numpy()
    n = min(len(theirs), len(ours))
    peak = float(np.abs(theirs[:n]).max())
    diff = float(np.abs(theirs[:n] - ours[:n]).max())
    result = {
        "samples": n,
        "mmaudio_peak": peak,
        "max_abs_diff": diff,
        "relative": diff / peak if peak > 0 else float("inf"),
        "tolerance": TOLERANCE,
        "mmaudio_cpu_s": model_s,
        "mmaudio_wall_s": time.time() - wall,
        "caption": caption[0],
        "passed": peak > 0 and diff <= TOLERANCE * peak,
    }
    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
            f.write("\n")
    sys.exit(0 if result["passed"] else 1)


if __name__ == "__main__":
    main()
