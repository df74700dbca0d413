#!/usr/bin/env python3
"""Exports MMAudio small_16k (github hkchengrex/MMAudio) as an openx-sound model pack.

    python pipelines/mmaudio/export.py --mmaudio-src DIR --checkpoints DIR --out PACK_DIR

`--checkpoints` holds the five files MMAudio's docs list (names as MMAudio downloads them):
mmaudio_small_16k.pth, v1-16.pth, best_netG.pt, synchformer_state_dict.pth and the DFN5B
CLIP's open_clip_pytorch_model.bin (`random_checkpoints.py` writes the same five at random
init). The model is built by MMAudio's own constructors and loaders; this script only
wraps its methods into graphs:

    clip_image   clip_frames [N,1,3,384,384] in [0,1]     -> clip_f [N,1,1024]   (encode_video_with_clip)
    sync_video   sync_frames [N,16,3,224,224] in [-1,1]   -> sync_f [N,8,768]    (encode_video_with_sync)
    clip_text    text_tokens [B,77] int64                 -> text_f [B,77,1024]  (patched encode_text)
    conditions   clip_f, sync_f, text_f -> the five preprocessed conditions     (preprocess_conditions)
    velocity     latent [B,250,20], t [B], conditions     -> v [B,250,20]        (predict_flow)
    decoder      latent [B,250,20]                        -> audio [B,128000]    (unnormalize, decode, vocode)

The two video encoders take units, not windows: one frame for CLIP, one 16-frame segment
for Synchformer (MMAudio cuts a window into segments 8 frames apart and encodes each on its
own), so the pipeline encodes each distinct frame and segment of an episode once, a chunk
at a time (pack.json's `iterative.units`), and gathers their features into each window's
[1,64,1024] and [1,192,768], as MMAudio's own calls would give them.

plus the learned empty features for the unconditional pass (empty_clip, empty_sync,
empty_text as little-endian float32), the CLIP tokenizer as tokenizer.json (checked token
for token against open_clip's), and pack.json (format_version 2) with every input's rate,
size and normalisation, the licences and each checkpoint's sha256. Graphs over 2 GB keep
their weights in one external data file beside them. Runs on the CPU in fp32; `--fp16`
writes the GPU variant (float16 inside each graph, float32 at its inputs and outputs).
"""
import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile


def parser():
    """The command line, built before the heavy imports below so that --help needs none of them."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mmaudio-src", help="MMAudio source folder (holding mmaudio/); or installed")
    ap.add_argument("--checkpoints", required=True, help="folder with the five checkpoints")
    ap.add_argument("--out", required=True, help="pack folder to write")
    ap.add_argument("--id", help="pack id (default mmaudio-small-16k, -fp16 with --fp16)")
    ap.add_argument("--only", nargs="*", help="export only these graphs (for a quick check)")
    ap.add_argument("--force", action="store_true", help="export graphs already in --out again")
    ap.add_argument("--fp16", action="store_true",
                    help="float16 weights and arithmetic, float32 IO: the GPU variant")
    return ap


if __name__ == "__main__":
    parser().parse_args()  # --help (or a wrong argument) ends here, without torch

import numpy as np
import torch
import torch.nn as nn

OPSET = 17
CHECKPOINTS = {
    "flow": "mmaudio_small_16k.pth",
    "vae": "v1-16.pth",
    "vocoder": "best_netG.pt",
    "synchformer": "synchformer_state_dict.pth",
    "clip": "open_clip_pytorch_model.bin",
}
# MMAudio's FAQ and eval_utils: CLIP 8 fps at 384x384 (stretched), Synchformer 25 fps at
# 224x224 (short side 224, centre crop), both bicubic; 8 s clips; 25 Euler steps, CFG 4.5.
CLIP_FPS, SYNC_FPS, DURATION = 8, 25, 8
STEPS, CFG = 25, 4.5
# Unit encoders (see the docstring): a Synchformer segment and its stride, in frames, and
# the units per run of each encoder.
SYNC_SEGMENT, SYNC_STRIDE = 16, 8
CLIP_CHUNK, SYNC_CHUNK = 1, 1
CONDITIONS = ["clip_c", "sync_c", "text_c", "clip_c_global", "text_c_global"]
# A chunk size no batch reaches: MMAudio's encoders then make one call, whatever B is.
ONE_CALL = 1 << 30


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load(src, ckpt):
    """MMAudio's network and feature extractors, from the checkpoints, through its own code."""
    if src:
        sys.path.insert(0, os.path.abspath(src))
    import open_clip
    from torchvision.transforms import Normalize
    from mmaudio.ext.synchformer import Synchformer
    from mmaudio.model.networks import get_my_mmaudio
    from mmaudio.model.utils.features_utils import FeaturesUtils, patch_clip

    net = get_my_mmaudio("small_16k").eval()
    net.load_weights(torch.load(os.path.join(ckpt, CHECKPOINTS["flow"]), map_location="cpu",
                                weights_only=True))
    # FeaturesUtils fetches CLIP from the hub when it builds the conditions; here the VAE and
    # vocoder come from it and CLIP, Synchformer and the tokenizer from the local files, set
    # as the attributes its methods use.
    fu = FeaturesUtils(tod_vae_ckpt=os.path.join(ckpt, CHECKPOINTS["vae"]),
                       bigvgan_vocoder_ckpt=os.path.join(ckpt, CHECKPOINTS["vocoder"]),
                       enable_conditions=False, mode="16k", need_vae_encoder=False)
    fu.clip_model = patch_clip(open_clip.create_model(
        "ViT-H-14-378-quickgelu", pretrained=os.path.join(ckpt, CHECKPOINTS["clip"])))
    fu.clip_preprocess = Normalize(mean=[0.48145466, 0.4578275, 0.40821073],
                                   std=[0.26862954, 0.26130258, 0.27577711])
    fu.synchformer = Synchformer()
    fu.synchformer.load_state_dict(torch.load(os.path.join(ckpt, CHECKPOINTS["synchformer"]),
                                              map_location="cpu", weights_only=True))
    fu.tokenizer = open_clip.get_tokenizer("ViT-H-14-378-quickgelu")
    fu = fu.eval()
    return net, fu


class ClipImage(nn.Module):
    def __init__(self, fu):
        super().__init__()
        self.fu = fu

    def forward(self, clip_frames):
        # One CLIP call over every frame of the batch (N units of one frame): the chunk loop
        # MMAudio uses to bound memory would be unrolled into the graph; the pipeline
        # chunks instead.
        return self.fu.encode_video_with_clip(clip_frames, batch_size=ONE_CALL)


class SyncVideo(nn.Module):
    def __init__(self, fu):
        super().__init__()
        self.fu = fu

    def forward(self, sync_frames):
        # N units of one 16-frame segment each, in one Synchformer call.
        return self.fu.encode_video_with_sync(sync_frames, batch_size=ONE_CALL)


class ClipText(nn.Module):
    def __init__(self, fu):
        super().__init__()
        self.fu = fu

    def forward(self, text_tokens):
        return self.fu.clip_model.encode_text(text_tokens, normalize=True)


class Conditions(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, clip_f, sync_f, text_f):
        c = self.net.preprocess_conditions(clip_f, sync_f, text_f)
        return c.clip_f, c.sync_f, c.text_f, c.clip_f_c, c.text_f_c


class Velocity(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, latent, t, clip_c, sync_c, text_c, clip_c_global, text_c_global):
        from mmaudio.model.networks import PreprocessedConditions
        c = PreprocessedConditions(clip_f=clip_c, sync_f=sync_c, text_f=text_c,
                                   clip_f_c=clip_c_global, text_f_c=text_c_global)
        return self.net.predict_flow(latent, t, c)


class Decoder(nn.Module):
    def __init__(self, net, fu):
        super().__init__()
        self.net, self.fu = net, fu

    def forward(self, latent):
        # unnormalize works in place; the graph input must stay what the caller fed.
        x = self.net.unnormalize(latent.clone())
        return self.fu.vocode(self.fu.decode(x)).reshape(latent.shape[0], -1)


def nearest_exact_1d(n_in):
    """ONNX for aten::_upsample_nearest_exact1d, which the opset-17 exporter lacks. Two uses
    in MMAudio: preprocess_conditions upsamples the `n_in` sync tokens to the latent length
    (a Gather along time with the indices torch's own nearest-exact picks, computed by torch
    itself), and the VAE decoder doubles its time axis (`scale_factor=2`: at an integer
    factor nearest-exact repeats each step, Resize's floor nearest)."""
    def symbolic(g, x, output_size, scales):
        from torch.onnx import symbolic_helper as sh
        size = sh._maybe_get_const(output_size, "is")
        if isinstance(size, (list, tuple)):
            src = torch.arange(n_in, dtype=torch.float32)[None, None]
            idx = torch.nn.functional.interpolate(src, size=size[0], mode="nearest-exact")
            return g.op("Gather", x, g.op("Constant", value_t=idx[0, 0].long()), axis_i=2)
        factor = sh._maybe_get_const(scales, "f")
        if sh._is_value(factor) or factor is None or float(factor) != int(factor):
            raise RuntimeError("nearest-exact upsampling by a computed or fractional factor")
        roi = g.op("Constant", value_t=torch.tensor([], dtype=torch.float32))
        sc = g.op("Constant", value_t=torch.tensor([1.0, 1.0, float(factor)]))
        return g.op("Resize", x, roi, sc, mode_s="nearest",
                    coordinate_transformation_mode_s="asymmetric", nearest_mode_s="floor")
    return symbolic


def rms_norm(g, x, normalized_shape, weight, eps):
    """ONNX for aten::rms_norm (nn.RMSNorm, the q/k norms of MMAudio's attention; the opset-17
    exporter lacks it): x / sqrt(mean(x^2 over the normalised dims) + eps) * weight, with
    torch's default eps (the float32 machine epsilon) when none is given."""
    from torch.onnx import symbolic_helper as sh
    dims = sh._maybe_get_const(normalized_shape, "is")
    e = sh._maybe_get_const(eps, "f")
    e = torch.finfo(torch.float32).eps if e is None or sh._is_value(e) else float(e)
    ms = g.op("ReduceMean", g.op("Mul", x, x), axes_i=list(range(-len(dims), 0)), keepdims_i=1)
    y = g.op("Div", x, g.op("Sqrt", g.op("Add", ms, g.op("Constant", value_t=torch.tensor(e)))))
    return y if sh._is_none(weight) else g.op("Mul", y, weight)


def export(module, args, names, out_names, path, fp16=False, batch_dim=True):
    """One graph, batch dim dynamic; weights over 2 GB go to `<file>.data` beside it. With
    `fp16` the weights and arithmetic are float16 and the graph's inputs and outputs stay
    float32 (ONNX Runtime's own converter), so pack.json and the pipeline are unchanged."""
    import onnx
    tmp = tempfile.mkdtemp(dir=os.path.dirname(path))
    try:
        tmp_path = os.path.join(tmp, "g.onnx")
        dyn = {n: {0: "B"} for n in names + out_names}
        with torch.no_grad():
            if batch_dim:
                torch.onnx.export(module, args, tmp_path, input_names=names,
                                  output_names=out_names, dynamic_axes=dyn, opset_version=OPSET,
                                  dynamo=False, do_constant_folding=True)
            else:
                # The TorchScript exporter loses BigVGAN's shapes (its anti-aliasing filters
                # are expanded to a channel count read from the input), so the Conv kernels
                # have no known shape; torch.export keeps them. One window per run.
                torch.onnx.export(module, args, tmp_path, input_names=names,
                                  output_names=out_names, opset_version=18, dynamo=True,
                                  external_data=False)
        model = onnx.load(tmp_path)
        if fp16:
            from onnxruntime.transformers.float16 import convert_float_to_float16
            model = convert_float_to_float16(model, keep_io_types=True)
        size = sum(t.ByteSize() for t in model.graph.initializer)
        name = os.path.basename(path)
        # Written aside and renamed into place (data first), so a killed export never
        # leaves a graph that a rerun would keep.
        staged = os.path.join(tmp, name)
        if size > 1_900_000_000:
            onnx.save_model(model, staged, save_as_external_data=True,
                            all_tensors_to_one_file=True, location=name + ".data",
                            size_threshold=1024)
            os.replace(staged + ".data", path + ".data")
        else:
            onnx.save_model(model, staged)
        os.replace(staged, path)
    finally:
        shutil.rmtree(tmp)


def graph_io(path, names_in, names_out):
    """The declared IO of one exported graph, read back from the file."""
    import onnx
    m = onnx.load(path, load_external_data=False)
    kinds = {1: "float32", 7: "int64", 10: "float16"}

    def spec(v):
        dims = [d.dim_param if d.dim_param else d.dim_value for d in v.type.tensor_type.shape.dim]
        return {"dtype": kinds[v.type.tensor_type.elem_type], "shape": dims}

    ins = {v.name: spec(v) for v in m.graph.input if v.name in names_in}
    outs = {v.name: spec(v) for v in m.graph.output if v.name in names_out}
    return ins, outs


def resolve_dims(graphs, units):
    """Output dims the TorchScript exporter left symbolic (named after the op that made
    them, such as `Reshapeclip_f_dim_1`), fixed from the graph that reads the tensor (the
    conditioner's inputs give the encoders' outputs; a unit encoder's output is that
    window's rows over its `units` per window) or, for the velocity, from its latent:
    pack.json must say what ONNX Runtime infers."""
    known = {}
    for g in graphs.values():
        for name, spec in g["inputs"].items():
            if all(isinstance(d, int) or d == "B" for d in spec["shape"]):
                known[name] = spec["shape"]
    for name, per_window in units.items():
        if name in known:
            b, rows, d = known[name]
            known[name] = [b, rows // per_window, d]
    if "velocity" in graphs:
        known["v"] = graphs["velocity"]["inputs"]["latent"]["shape"]
    for g in graphs.values():
        for name, spec in g["outputs"].items():
            if any(isinstance(d, str) and d != "B" for d in spec["shape"]):
                if name not in known:
                    raise SystemExit(f"output {name} has symbolic dims {spec['shape']} and no reader")
                spec["shape"] = known[name]


def write_tokenizer(fu, path):
    """open_clip's CLIP BPE as a tokenizers JSON, checked token for token against open_clip."""
    from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers
    from tokenizers.processors import TemplateProcessing
    st = fu.tokenizer.tokenizer if hasattr(fu.tokenizer, "tokenizer") else fu.tokenizer
    vocab = dict(st.encoder)
    merges = [pair for pair, _ in sorted(st.bpe_ranks.items(), key=lambda kv: kv[1])]
    tok = Tokenizer(models.BPE(vocab=vocab, merges=merges, end_of_word_suffix="</w>",
                               continuing_subword_prefix="", fuse_unk=False, unk_token=None))
    tok.normalizer = normalizers.Sequence([
        normalizers.NFC(), normalizers.Replace(Regex(r"\s+"), " "), normalizers.Strip(),
        normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(r"'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"),
                             behavior="removed", invert=True),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)])
    tok.decoder = decoders.ByteLevel()
    sot, eot = st.encoder["<start_of_text>"], st.encoder["<end_of_text>"]
    tok.post_processor = TemplateProcessing(single="<start_of_text> $A <end_of_text>",
                                            special_tokens=[("<start_of_text>", sot),
                                                            ("<end_of_text>", eot)])
    tok.enable_truncation(77)
    tok.enable_padding(length=77, pad_id=0, pad_token="!")
    tok.save(path)
    check = Tokenizer.from_file(path)
    samples = ["", "put the pot on the stove", "Pick up the RED block, then drop it!",
               "open the drawer", "move  the spoon\tto the  towel.", "it's 3 o'clock",
               " ".join(["stack the cups"] * 40)]
    for s in samples:
        want = fu.tokenizer([s])[0].tolist()
        got = check.encode(s).ids
        if got != want:
            raise SystemExit(f"tokenizer.json disagrees with open_clip on {s!r}: {got} vs {want}")


def main():
    args = parser().parse_args()
    torch.set_grad_enabled(False)
    # nn.MultiheadAttention's fused inference path (CLIP's attention) has no ONNX export;
    # the plain path computes the same attention.
    torch.backends.mha.set_fastpath_enabled(False)
    net, fu = load(args.mmaudio_src, args.checkpoints)
    torch.onnx.register_custom_op_symbolic("aten::_upsample_nearest_exact1d",
                                           nearest_exact_1d(net.sync_seq_len), OPSET)
    torch.onnx.register_custom_op_symbolic("aten::rms_norm", rms_norm, OPSET)
    os.makedirs(args.out, exist_ok=True)

    seq = (net.latent_seq_len, net.clip_seq_len, net.sync_seq_len)
    samples = DURATION * 16000
    latent_dim = net.latent_dim
    b = 1
    clip_frames = torch.rand(b, 1, 3, 384, 384)  # one unit: a frame
    sync_frames = torch.rand(b, SYNC_SEGMENT, 3, 224, 224) * 2 - 1  # one unit: a segment
    tokens = fu.tokenizer(["put the pot on the stove"])
    clip_f = torch.randn(b, seq[1], 1024)
    sync_f = torch.randn(b, seq[2], 768)
    text_f = torch.randn(b, 77, 1024)
    conds = Conditions(net)(clip_f, sync_f, text_f)
    latent = torch.randn(b, seq[0], latent_dim)
    t = torch.full((b,), 0.5)
    plan = {
        "clip_image": (ClipImage(fu), (clip_frames,), ["clip_frames"], ["clip_f"]),
        "sync_video": (SyncVideo(fu), (sync_frames,), ["sync_frames"], ["sync_f"]),
        "clip_text": (ClipText(fu), (tokens,), ["text_tokens"], ["text_f"]),
        "conditions": (Conditions(net), (clip_f, sync_f, text_f), ["clip_f", "sync_f", "text_f"],
                       CONDITIONS),
        "velocity": (Velocity(net), (latent, t) + tuple(conds), ["latent", "t"] + CONDITIONS,
                     ["v"]),
        "decoder": (Decoder(net, fu), (latent,), ["latent"], ["audio"]),
    }
    graphs = {}
    for name, (module, inputs, names, outs) in plan.items():
        if args.only and name not in args.only:
            continue
        path = os.path.join(args.out, name + ".onnx")
        if os.path.exists(path) and not args.force:
            print(f"keeping {name} (written by an earlier run; --force exports it again)", flush=True)
        else:
            print(f"exporting {name} ...", flush=True)
            # BigVGAN's anti-aliasing filters are expanded to the channel count read from the
            # input's shape, which a dynamic batch dim leaves unknown to the exporter's Conv:
            # the decoder takes one window per run (so does the pack: batch.max 1).
            export(module, inputs, names, outs, path, fp16=args.fp16,
                   batch_dim=name != "decoder")
        ins, outputs = graph_io(path, names, outs)
        g = {"file": name + ".onnx", "sha256": sha256_file(path), "inputs": ins, "outputs": outputs}
        if os.path.exists(path + ".data"):
            g["external_data"] = {"file": name + ".onnx.data", "sha256": sha256_file(path + ".data")}
        graphs[name] = g

    units_per_window = {"clip_f": CLIP_FPS * DURATION,
                        "sync_f": (SYNC_FPS * DURATION - SYNC_SEGMENT) // SYNC_STRIDE + 1}
    resolve_dims(graphs, units_per_window)
    tensors = {}
    empties = {
        "empty_clip": net.empty_clip_feat.detach(),      # [1, 1024]
        "empty_sync": net.empty_sync_feat.detach(),      # [1, 768]
        "empty_text": net.empty_string_feat.detach(),    # [77, 1024]
    }
    for name, value in empties.items():
        file = name + ".f32"
        np.ascontiguousarray(value.float().numpy(), dtype="<f4").tofile(os.path.join(args.out, file))
        tensors[name] = {"file": file, "sha256": sha256_file(os.path.join(args.out, file)),
                         "shape": list(value.shape)}
    write_tokenizer(fu, os.path.join(args.out, "tokenizer.json"))

    clip_mean = [0.0, 0.0, 0.0]  # CLIP's normalisation is inside clip_image
    manifest = {
        "format": "openx-sound-pack",
        "format_version": 2,
        "id": args.id or ("mmaudio-small-16k-fp16" if args.fp16 else "mmaudio-small-16k"),
        "version": "1",
        "kind": "iterative",
        "description": "MMAudio small_16k (hkchengrex/MMAudio), exported by pipelines/mmaudio/export.py"
                       + (" (float16 weights and arithmetic: for GPUs)" if args.fp16 else ""),
        "model": {"name": "MMAudio", "variant": "small_16k" + ("-fp16" if args.fp16 else ""),
                  "code": "https://github.com/hkchengrex/MMAudio",
                  "checkpoints": {role: {"file": f, "sha256": sha256_file(os.path.join(args.checkpoints, f))}
                                  for role, f in CHECKPOINTS.items()},
                  # Weights from random_checkpoints.py: the pack's audio is test audio.
                  **({"random_init": True}
                     if os.path.exists(os.path.join(args.checkpoints, "RANDOM_INIT.json")) else {})},
        "license": {"code": "MIT", "weights": "CC-BY-NC-4.0"},
        "audio": {"sample_rate": 16000, "window_samples": samples, "output_delay_samples": 0},
        "batch": {"max": 1},
        "video": [
            {"input": "clip_frames", "fps": CLIP_FPS, "window_frames": CLIP_FPS * DURATION,
             "size": [384, 384], "resize": "stretch", "filter": "bicubic", "range": [0.0, 1.0],
             "mean": clip_mean, "std": [1.0, 1.0, 1.0], "layout": "NTCHW"},
            {"input": "sync_frames", "fps": SYNC_FPS, "window_frames": SYNC_FPS * DURATION,
             "size": [224, 224], "resize": "short_side_center_crop", "filter": "bicubic",
             "range": [0.0, 1.0], "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5],
             "layout": "NTCHW"},
        ],
        "text": {"input": "text_tokens", "tokenizer": "tokenizer.json",
                 "sha256": sha256_file(os.path.join(args.out, "tokenizer.json")), "length": 77},
        "noise": {"input": "latent", "distribution": "standard_normal"},
        "tensors": tensors,
        "iterative": {
            "latent_shape": [seq[0], latent_dim], "solver": "euler", "steps": STEPS,
            "t_start": 0.0, "t_end": 1.0, "cfg_scale": CFG,
            "encoders": ["clip_image", "sync_video", "clip_text"],
            "conditioner": "conditions",
            "conditions": CONDITIONS,
            "uncond": {"features": {"clip_f": "empty_clip", "sync_f": "empty_sync",
                                    "text_f": "empty_text"}},
            # Units per run bound the activations: ViT-H at 384x384 holds ~35 MB of
            # attention per frame and layer, a Synchformer segment ~100 MB in all.
            "units": {"clip_image": {"frames": 1, "stride": 1, "chunk": CLIP_CHUNK},
                      "sync_video": {"frames": SYNC_SEGMENT, "stride": SYNC_STRIDE,
                                     "chunk": SYNC_CHUNK}},
        },
        "graphs": graphs,
    }
    with open(os.path.join(args.out, "pack.json"), "w") as f:
        json.dump(manifest, f, indent=2, sort_keys=True)
        f.write("\n")
    total = sum(os.path.getsize(os.path.join(args.out, x)) for x in os.listdir(args.out))
    print(f"pack written to {args.out}: {total / 1e9:.2f} GB")


if __name__ == "__main__":
    main()
