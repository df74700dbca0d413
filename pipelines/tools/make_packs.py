#!/usr/bin/env python3
"""Builds the model packs openx-sound ships: the embedded reference V2A pack and the test packs.

    python pipelines/tools/make_packs.py OUT_ROOT      (OUT_ROOT = the repository root)

writes
    OUT_ROOT/pipelines/reference/{pack.json, reference.onnx}
    OUT_ROOT/tests/data/packs/iterative-linear/{pack.json, encoder.onnx, velocity.onnx, decoder.onnx}
    OUT_ROOT/tests/data/packs/diffusion-linear/{pack.json, encoder.onnx, velocity.onnx, decoder.onnx}
    OUT_ROOT/tests/data/packs/diff-foley-twin/{pack.json, encoder.onnx, velocity.onnx, decoder.onnx}
    OUT_ROOT/tests/data/packs/nan-above-4hz/{pack.json, model.onnx}
    OUT_ROOT/tests/data/packs/mmaudio-twin/{pack.json, six graphs, decoder.onnx.data,
                                            three .f32 tensors, tokenizer.json}
    OUT_ROOT/tests/data/packs/mmaudio-twin-whole/{the same files, encoders on whole windows}
    OUT_ROOT/tests/data/packs/sync-twin/{sync-model.json, sync.onnx}

Needs the `onnx` and `numpy` packages (scripts/setup.sh installs pinned versions). Output is
byte-reproducible for those versions; a test regenerates into a temp dir and compares.

The reference model ("oxs-reference") turns visual motion into plausible sound, so its output
is synchronized with the video by construction:
  * frames -> grey -> per-frame absolute difference -> 16x16 grid of cell motion energies;
  * a cell whose motion stops (clearly more motion in this control step than in the next one
    anywhere in or next to the cell, so motion that moves on is not a stop; the
    `frames_per_step` input, model fps / control rate, says how far the next step is) makes
    an impact: a damped multi-mode "knock" placed at that frame's first sample (a MatMul over
    frames: sample SPF*f + j sums amp[f - d] * knock[SPF*d + j], so the onset lands exactly
    at the frame time);
  * overall motion energy drives band-passed noise (sliding, moving);
  * a quiet band-passed noise bed keeps it from being silent.
The noise input makes every window's texture seed-dependent; the timing depends on frames only.
"""
import argparse
import hashlib
import json
import os


def parser():
    """The command line, built before numpy and onnx are imported so --help needs neither."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_root", metavar="OUT_ROOT", help="where to write (the repository root)")
    return ap


if __name__ == "__main__":
    parser().parse_args()

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17

# Reference pack constants.
SR = 24000  # model output rate (the pipeline resamples to 16 kHz)
FPS = 25
WINDOW_S = 8
T = FPS * WINDOW_S  # 200 frames per window
SPF = SR // FPS  # 960 samples per frame
S = T * SPF  # 192000 samples per window
H = W = 64
CELL = 4
CELLS = (H // CELL) * (W // CELL)
DILATE = 5  # cells: motion that moves on by up to 2 cells (8 px of 64) is not a stop
MAX_LOOKAHEAD = 16  # model frames: control steps of up to 0.64 s (rates >= 1.6 Hz)
KNOCK = 4800  # 0.2 s impact kernel (a whole number of frames)
PHASES = 32  # polyphase split of the noise band-pass filters
IMPACT_GAIN = 8.0
STOP_THRESHOLD = 0.02
STOP_RATIO = 2.0
MOTION_GAIN = 30.0


def const(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name)


def knock_kernel():
    n = np.arange(KNOCK, dtype=np.float64)
    modes = [(190.0, 0.060, 1.0), (470.0, 0.035, 0.7), (1230.0, 0.018, 0.45), (2900.0, 0.006, 0.3)]
    k = np.zeros(KNOCK)
    for f, tau, a in modes:
        k += a * np.exp(-n / (tau * SR)) * np.sin(2 * np.pi * f * n / SR)
    attack = np.minimum(1.0, n / 24.0)  # 1 ms attack, no click at sample 0 from a discontinuity
    k *= attack
    k /= np.abs(k).max()
    return k.astype(np.float32).reshape(1, 1, KNOCK)


def bandpass(taps, lo, hi, sr):
    m = np.arange(taps) - (taps - 1) / 2
    h = (2 * hi / sr) * np.sinc(2 * hi / sr * m) - (2 * lo / sr) * np.sinc(2 * lo / sr * m)
    h *= np.hanning(taps)
    h /= np.sqrt((h**2).sum())
    return h.astype(np.float32).reshape(1, 1, taps)


def hann_overlap_kernel():
    # Periodic Hann of 2*SPF: windows at stride SPF sum to exactly 1.
    n = np.arange(2 * SPF)
    return (0.5 - 0.5 * np.cos(2 * np.pi * n / (2 * SPF))).astype(np.float32).reshape(1, 1, 2 * SPF)


def polyphase_bandpass(filters, phases):
    """Weights of one Conv over `phases` interleaved phases of the noise that computes every
    `filters` FIR (odd taps, centred) at once: out channel f*P + r holds y_f[P*q + r].

    A 1-channel, 63-tap Conv over 192000 samples is a GEMM with one row, which ONNX Runtime's
    kernels run at a few GFLOP/s; this form is a 64-row GEMM doing the same sums, several
    times faster. Returns (weights [F*P, P, D], left pad)."""
    P = phases
    lo = min(-((k.size - 1) // 2) for k in filters)
    hi = max(P - 1 + (k.size - 1) // 2 for k in filters)
    dmin, dmax = lo // P, hi // P
    w = np.zeros((len(filters) * P, P, dmax - dmin + 1), dtype=np.float32)
    for f, k in enumerate(filters):
        taps, pad = k.size, (k.size - 1) // 2
        for r in range(P):
            for s_ in range(P):
                for j, d in enumerate(range(dmin, dmax + 1)):
                    i = P * d + s_ - r + pad
                    if 0 <= i < taps:
                        w[f * P + r, s_, j] = k[i]
    return w, -dmin


def shift_rows(shifts):
    """Conv weights [D, 1, D] that turn a sequence x [B, 1, L] (left padded by D-1) into
    rows x[f - d] for d < D, so a kernel placed at every frame becomes one small MatMul."""
    e = np.zeros((shifts, 1, shifts), dtype=np.float32)
    for d in range(shifts):
        e[d, 0, shifts - 1 - d] = 1.0
    return e


def reference_graph():
    nodes, inits = [], []

    def c(name, arr):
        inits.append(const(name, arr))
        return name

    def n(op, ins, outs, **attrs):
        nodes.append(helper.make_node(op, ins, outs, **attrs))
        return outs[0]

    i64 = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
    f32 = lambda v: np.array(v, dtype=np.float32)  # noqa: E731

    gray = n("ReduceMean", ["frames"], ["gray"], axes=[2], keepdims=0)  # [B,T,H,W]
    first = n("Slice", [gray, c("s0", i64([0])), c("s1", i64([1])), c("ax1", i64([1]))], ["first"])
    head = n("Slice", [gray, c("h0", i64([0])), c("hm1", i64([-1])), "ax1"], ["head"])
    prev = n("Concat", [first, head], ["prev"], axis=1)
    diff = n("Abs", [n("Sub", [gray, prev], ["delta"])], ["diff"])
    cells = n("AveragePool", [diff], ["cells"], kernel_shape=[CELL, CELL], strides=[CELL, CELL])  # [B,T,8,8]
    ct = n("Reshape", [cells, c("shp_btc", i64([0, -1, CELLS]))], ["ct"])
    cm = n("Transpose", [ct], ["cm"], perm=[0, 2, 1])  # [B,CELLS,T]
    # Motion of the next control step: the maximum over the next ceil(frames_per_step) model
    # frames (held frames repeat a step, so their difference is zero and says nothing).
    padded = n("Pad", [cm, c("pads_fut", i64([0, 0, 0, 0, 0, MAX_LOOKAHEAD]))], ["padded"])  # [B,CELLS,T+M]
    # Motion is >= 0, so the masked maximum is one variadic Max over the shifted copies, each
    # zeroed when its offset is past the step (a [B,1,1] mask): no [B,CELLS,M,T] stack.
    lim = n("Reshape", [n("Add", ["frames_per_step", c("one_f", f32(1.0))], ["lim0"]), c("shp_lim", i64([-1, 1, 1]))], ["lim"])
    terms = []
    for m in range(1, MAX_LOOKAHEAD + 1):
        # Ends counted from the end of the padded axis (T + M), so any window length T works.
        end = m - MAX_LOOKAHEAD if m < MAX_LOOKAHEAD else np.iinfo(np.int64).max
        sh = n("Slice", [padded, c(f"sh{m}a", i64([m])), c(f"sh{m}b", i64([end])), c(f"ax2_{m}", i64([2]))], [f"shift{m}"])
        mk = n("Cast", [n("Less", [c(f"off{m}", f32(m)), lim], [f"in_step{m}"])], [f"mask{m}"], to=TensorProto.FLOAT)  # [B,1,1]
        terms.append(n("Mul", [sh, mk], [f"masked{m}"]))
    fnext = n("Max", terms, ["fnext"])  # [B,CELLS,T]
    # Dilate the next step's motion over neighbouring cells: motion that moves on into a
    # neighbouring cell is not a stop.
    fgrid = n("Transpose", [n("Reshape", [fnext, c("shp_grid", i64([0, H // CELL, W // CELL, -1]))], ["fgrid0"])], ["fgrid"], perm=[0, 3, 1, 2])
    fdil = n("MaxPool", [fgrid], ["fdil"], kernel_shape=[DILATE, DILATE], strides=[1, 1], pads=[DILATE // 2] * 4)  # [B,T,16,16]
    fmax = n("Transpose", [n("Reshape", [fdil, "shp_btc"], ["fdil_c"])], ["fmax"], perm=[0, 2, 1])  # [B,CELLS,T]
    # A stop: this step's motion clearly above the next step's, by a factor and a threshold
    # (so constant motion, sub-pixel jitter and compression noise are not impacts).
    decel = n("Sub", [cm, n("Mul", [fmax, c("kappa", f32(STOP_RATIO))], ["fmax_k"])], ["decel"])
    stop_b = n("Relu", [n("Sub", [decel, c("theta", f32(STOP_THRESHOLD))], ["decel_t"])], ["stop_b"])
    # Sums over cells run along the last axis: ONNX Runtime picks its reduction loop by the
    # shape around the reduced axis, and over a middle axis a batch of 1 and of 2 took
    # different loops (different rounding), so an episode's audio depended on its batch.
    stop2 = n("Transpose", [n("Mul", [stop_b, stop_b], ["stop2_ct"])], ["stop2"], perm=[0, 2, 1])  # [B,T,CELLS]
    energy = n("Reshape", [n("ReduceSum", [stop2, c("ax2r", i64([2]))], ["energy_t"], keepdims=1), c("shp_b1t", i64([0, 1, -1]))], ["energy"])  # [B,1,T]
    amp = n("Tanh", [n("Mul", [n("Sqrt", [energy], ["mag"]), c("g_imp", f32(IMPACT_GAIN))], ["amp_lin"])], ["amp"])
    c("ax2", i64([2]))
    # Knock at every frame start: sample SPF*f + j is sum_d amp[f - d] * knock[SPF*d + j]
    # (the ConvTranspose with stride SPF, written as a MatMul over frames).
    dk = KNOCK // SPF
    amp_rows = n("Transpose", [n("Conv", [amp, c("w_shift_k", shift_rows(dk))], ["amp_sh"], pads=[dk - 1, 0])], ["amp_rows"], perm=[0, 2, 1])  # [B,T,dk]
    knock_mat = c("knock_mat", knock_kernel().reshape(dk, SPF))
    impact = n("Reshape", [n("MatMul", [amp_rows, knock_mat], ["impact_f"]), c("shp_b1s", i64([0, 1, -1]))], ["impact"])  # [B,1,S]

    motion = n("Reshape", [n("ReduceMean", [ct], ["motion_t"], axes=[2], keepdims=1), "shp_b1t"], ["motion"])  # [B,1,T]
    smooth = n("AveragePool", [motion], ["smooth"], kernel_shape=[5], strides=[1], pads=[2, 2], count_include_pad=1)
    menv = n("Tanh", [n("Mul", [smooth, c("g_mot", f32(MOTION_GAIN))], ["menv_lin"])], ["menv"])
    menv_p = n("Pad", [menv, c("pads_env", i64([0, 0, 0, 0, 0, 1]))], ["menv_p"])
    # Overlapping Hanns at stride SPF, as the knocks above: [B,T+2,SPF] rows, then flattened.
    env_rows = n("Transpose", [n("Conv", [menv_p, c("w_shift_h", shift_rows(2))], ["menv_sh"], pads=[1, 1])], ["env_rows"], perm=[0, 2, 1])  # [B,T+2,2]
    hann_mat = c("hann_mat", hann_overlap_kernel().reshape(2, SPF))
    env_full = n("Reshape", [n("MatMul", [env_rows, hann_mat], ["env_f"]), c("shp_b1x", i64([0, 1, -1]))], ["env_full"])
    # Centre each frame's Hann on the middle of the interval its motion happened in.
    env = n("Slice", [env_full, c("e0", i64([SPF + SPF // 2])), c("e1", i64([-(SPF // 2)])), "ax2"], ["env"])

    nz = n("Reshape", ["noise", c("shp_noise", i64([0, 1, -1]))], ["nz"])
    # Both band-passes (31 and 63 taps) as one polyphase Conv over PHASES interleaved phases.
    w_poly, pad_poly = polyphase_bandpass([bandpass(31, 300.0, 3500.0, SR).ravel(), bandpass(63, 80.0, 600.0, SR).ravel()], PHASES)
    phases = n("Transpose", [n("Reshape", ["noise", c("shp_ph", i64([0, -1, PHASES]))], ["nz_q"])], ["nz_ph"], perm=[0, 2, 1])  # [B,P,S/P]
    banded = n("Conv", [phases, c("w_poly", w_poly)], ["banded_ph"], pads=[pad_poly, w_poly.shape[2] - 1 - pad_poly])  # [B,2P,S/P]
    banded_4 = n("Reshape", [banded, c("shp_2pq", i64([0, 2, PHASES, -1]))], ["banded_4"])
    banded_t = n("Transpose", [banded_4], ["banded_t"], perm=[0, 1, 3, 2])
    bands = n("Reshape", [banded_t, c("shp_2s", i64([0, 2, -1]))], ["bands"])  # [B,2,S]
    scrape = n("Slice", [bands, c("b0", i64([0])), c("b1", i64([1])), c("ax1c", i64([1]))], ["scrape"])
    bed = n("Slice", [bands, "b1", c("b2", i64([2])), "ax1c"], ["bed"])
    textured = n("Mul", [impact, n("Add", [c("one", f32(1.0)), n("Mul", [nz, c("g_tex", f32(0.25))], ["tex"])], ["tex1"])], ["impact_tex"])
    moving = n("Mul", [n("Mul", [env, scrape], ["moving_raw"]), c("g_move", f32(0.08))], ["moving"])
    ambient = n("Mul", [bed, c("g_bed", f32(0.02))], ["ambient"])
    mix = n("Add", [n("Add", [textured, moving], ["mix0"]), ambient], ["mix"])
    out = n("Reshape", [n("Tanh", [mix], ["mix_t"]), c("shp_out", i64([0, -1]))], ["audio"])
    assert out == "audio"

    g = helper.make_graph(
        nodes,
        "oxs_reference",
        [
            helper.make_tensor_value_info("frames", TensorProto.FLOAT, ["B", "T", 3, H, W]),
            helper.make_tensor_value_info("noise", TensorProto.FLOAT, ["B", "S"]),
            helper.make_tensor_value_info("frames_per_step", TensorProto.FLOAT, ["B", 1]),
        ],
        [helper.make_tensor_value_info("audio", TensorProto.FLOAT, ["B", "S"])],
        initializer=inits,
    )
    return model_of(g)


def model_of(graph):
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="openx-sound make_packs.py")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def video_input(fps, frames, h, w, filter=None):
    """A `frames` video input in [0, 1], stretched to h x w, NTCHW (both packs use this form).
    `filter` is the resize kernel; absent means bilinear."""
    v = {"input": "frames", "fps": fps, "window_frames": frames, "size": [h, w], "resize": "stretch",
         "range": [0.0, 1.0], "mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0], "layout": "NTCHW"}
    if filter:
        v["filter"] = filter
    return v


def io(shape, dtype="float32"):
    return {"dtype": dtype, "shape": shape}


def save(m, path):
    data = m.SerializeToString()
    with open(path, "wb") as f:
        f.write(data)
    return hashlib.sha256(data).hexdigest()


def write_json(obj, path):
    with open(path, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")


def window_block(granule_frames, min_frames, max_frames, samples_per_frame, context_frames=0):
    """The `window` section of a pack whose graphs take any window length (dynamic T and S)."""
    return {"granule_frames": granule_frames, "granule_samples": granule_frames * samples_per_frame,
            "min_frames": min_frames, "max_frames": max_frames, "context_frames": context_frames}


def oneshot_pack_json(out, file, sha, ident, version, description, weights, sr, window, video, batch, dynamic=None):
    """pack.json of a one-shot pack over frames, noise and frames_per_step (both one-shot
    packs take those three inputs and give `audio`). With `dynamic` (a `window` section),
    the time dims are symbolic."""
    t, (h, w) = video["window_frames"], video["size"]
    if dynamic:
        t, window_dim = "T", "S"
    else:
        window_dim = window
    extra = {"window": dynamic} if dynamic else {}
    write_json(
        {
            **extra,
            "format": "openx-sound-pack",
            "format_version": 1,
            "id": ident,
            "version": version,
            "description": description,
            "license": {"code": "Apache-2.0", "weights": weights},
            "kind": "oneshot",
            "audio": {"sample_rate": sr, "window_samples": window, "output_delay_samples": 0},
            "video": [video],
            "noise": {"input": "noise", "distribution": "standard_normal"},
            "conditioning": [{"input": "frames_per_step", "value": "model_frames_per_control_step"}],
            "batch": batch,
            "graphs": {
                "model": {
                    "file": file,
                    "sha256": sha,
                    "inputs": {"frames": io(["B", t, 3, h, w]), "noise": io(["B", window_dim]), "frames_per_step": io(["B", 1])},
                    "outputs": {"audio": io(["B", window_dim])},
                }
            },
        },
        os.path.join(out, "pack.json"),
    )


def reference_pack(out):
    os.makedirs(out, exist_ok=True)
    sha = save(reference_graph(), os.path.join(out, "reference.onnx"))
    oneshot_pack_json(
        out,
        "reference.onnx",
        sha,
        "oxs-reference",
        "1.3.0",
        "Embedded reference V2A model: motion stops -> impact knocks, motion energy -> band-passed noise, plus a quiet bed. Synchronized with the video by construction.",
        "Apache-2.0 (no learned weights; all kernels are generated by pipelines/tools/make_packs.py)",
        SR,
        S,
        # Area averaging: the model measures motion as cell means anyway, and it is the
        # cheapest kernel that does not alias.
        video_input(FPS, T, H, W, filter="box"),
        # The graph takes any batch; on a CPU one window per run is faster (200 episodes:
        # model 1.3-1.4 s against 1.6-1.7 s in pairs, the pairs' 20 MB tensors falling out of
        # cache) and holds a smaller arena.
        {"max": 2, "cpu": 1},
        # Any whole number of 0.2 s granules from 1 s to the 8 s window: a 2 s episode runs
        # on 2.2 s of model work, not 8. The graph's ops are local in time; the motion
        # smoothing (5 frames) reaches 2 frames past the end, so windows cover 2 more.
        dynamic=window_block(5, 25, T, SPF, context_frames=2),
    )


# Iterative test pack: v(x, t, c) = (c + B0) * (1 + t) * x, so Euler has a closed form.
IT_SR = 16000
IT_FPS = 4
IT_WINDOW_S = 2
IT_T = IT_FPS * IT_WINDOW_S
IT_S = IT_SR * IT_WINDOW_S
IT_HW = 4
B0 = 0.5


def mean_encoder():
    """The iterative test packs' encoder: cond = mean(frames), one value per window."""
    return helper.make_graph(
        [
            helper.make_node("ReduceMean", ["frames"], ["m"], axes=[1, 2, 3, 4], keepdims=0),
            helper.make_node("Reshape", ["m", "shp"], ["cond"]),
        ],
        "encoder",
        [helper.make_tensor_value_info("frames", TensorProto.FLOAT, ["B", "T", 3, IT_HW, IT_HW])],
        [helper.make_tensor_value_info("cond", TensorProto.FLOAT, ["B", 1])],
        initializer=[const("shp", np.array([-1, 1], dtype=np.int64))],
    )


def identity_decoder():
    """The iterative test packs' decoder: the latent is the audio."""
    return helper.make_graph(
        [helper.make_node("Identity", ["x"], ["audio"])],
        "decoder",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B", "S"])],
        [helper.make_tensor_value_info("audio", TensorProto.FLOAT, ["B", "S"])],
    )


def iterative_pack(out):
    os.makedirs(out, exist_ok=True)
    enc = mean_encoder()
    vel = helper.make_graph(
        [
            helper.make_node("Add", ["cond", "b0"], ["a"]),
            helper.make_node("Unsqueeze", ["t", "ax1"], ["t2"]),
            helper.make_node("Add", ["t2", "one"], ["tp1"]),
            helper.make_node("Mul", ["a", "tp1"], ["k"]),
            helper.make_node("Mul", ["x", "k"], ["v"]),
        ],
        "velocity",
        [
            helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B", "S"]),
            helper.make_tensor_value_info("t", TensorProto.FLOAT, ["B"]),
            helper.make_tensor_value_info("cond", TensorProto.FLOAT, ["B", 1]),
        ],
        [helper.make_tensor_value_info("v", TensorProto.FLOAT, ["B", "S"])],
        initializer=[const("b0", np.array(B0, dtype=np.float32)), const("one", np.array(1.0, dtype=np.float32)), const("ax1", np.array([1], dtype=np.int64))],
    )
    dec = identity_decoder()
    shas = {name: save(model_of(g), os.path.join(out, f"{name}.onnx")) for name, g in [("encoder", enc), ("velocity", vel), ("decoder", dec)]}
    write_json(
        {
            "format": "openx-sound-pack",
            "format_version": 1,
            "id": "test-iterative-linear",
            "version": "1.0.0",
            "description": f"Test pack: velocity v = (cond + {B0}) * (1 + t) * x, cond = mean(frames); Euler's result has a closed form.",
            "license": {"code": "Apache-2.0", "weights": "Apache-2.0"},
            "kind": "iterative",
            # Half-second granules (2 frames at 4 fps) from one granule to the 2 s window.
            "window": window_block(2, 2, IT_T, IT_SR // IT_FPS),
            "audio": {"sample_rate": IT_SR, "window_samples": IT_S, "output_delay_samples": 0},
            "video": [video_input(IT_FPS, IT_T, IT_HW, IT_HW)],
            "noise": {"input": "x", "distribution": "standard_normal"},
            "batch": {"max": 4},
            "iterative": {
                "latent_shape": [IT_S],
                "solver": "euler",
                "steps": 10,
                "t_start": 0.0,
                "t_end": 1.0,
                "cfg_scale": 3.0,
                "conditions": ["cond"],
                "uncond": "zeros",
            },
            "graphs": {
                "encoder": {"file": "encoder.onnx", "sha256": shas["encoder"], "inputs": {"frames": io(["B", "T", 3, IT_HW, IT_HW])}, "outputs": {"cond": io(["B", 1])}},
                "velocity": {
                    "file": "velocity.onnx",
                    "sha256": shas["velocity"],
                    "inputs": {"x": io(["B", "S"]), "t": io(["B"]), "cond": io(["B", 1])},
                    "outputs": {"v": io(["B", "S"])},
                },
                "decoder": {"file": "decoder.onnx", "sha256": shas["decoder"], "inputs": {"x": io(["B", "S"])}, "outputs": {"audio": io(["B", "S"])}},
            },
        },
        os.path.join(out, "pack.json"),
    )


def diffusion_linear_pack(out):
    """The iterative test pack as a diffusion model: its model graph predicts the noise,
    eps = (cond + B0) * x, and the pack declares DPM-Solver++ 2M over Diff-Foley's schedule,
    so the sampler's result has a closed form the tests compute."""
    os.makedirs(out, exist_ok=True)
    enc = mean_encoder()
    # t is an input (the discrete step index), unused by this closed form but for its shape.
    noise = helper.make_graph(
        [
            helper.make_node("Add", ["cond", "b0"], ["k"]),
            helper.make_node("Mul", ["x", "k"], ["e"]),
            helper.make_node("Unsqueeze", ["t", "ax1"], ["t2"]),
            helper.make_node("Mul", ["t2", "zero"], ["t0"]),
            helper.make_node("Add", ["e", "t0"], ["eps"]),
        ],
        "velocity",
        [
            helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B", "S"]),
            helper.make_tensor_value_info("t", TensorProto.FLOAT, ["B"]),
            helper.make_tensor_value_info("cond", TensorProto.FLOAT, ["B", 1]),
        ],
        [helper.make_tensor_value_info("eps", TensorProto.FLOAT, ["B", "S"])],
        initializer=[const("b0", np.array(B0, dtype=np.float32)), const("zero", np.array(0.0, dtype=np.float32)), const("ax1", np.array([1], dtype=np.int64))],
    )
    dec = identity_decoder()
    shas = {name: save(model_of(g), os.path.join(out, f"{name}.onnx")) for name, g in [("encoder", enc), ("velocity", noise), ("decoder", dec)]}
    write_json(
        {
            "format": "openx-sound-pack",
            "format_version": 1,
            "id": "test-diffusion-linear",
            "version": "1.0.0",
            "description": f"Test pack: noise prediction eps = (cond + {B0}) * x, cond = mean(frames), sampled by DPM-Solver++ 2M over Diff-Foley's schedule; the result has a closed form.",
            "license": {"code": "Apache-2.0", "weights": "Apache-2.0"},
            "kind": "iterative",
            "window": window_block(2, 2, IT_T, IT_SR // IT_FPS),
            "audio": {"sample_rate": IT_SR, "window_samples": IT_S, "output_delay_samples": 0},
            "video": [video_input(IT_FPS, IT_T, IT_HW, IT_HW)],
            "noise": {"input": "x", "distribution": "standard_normal"},
            "batch": {"max": 4},
            "iterative": {
                "latent_shape": [IT_S],
                "solver": "dpm_solver++_2m",
                "steps": 10,
                "t_start": 1.0,
                "t_end": 0.001,
                "cfg_scale": 3.0,
                "conditions": ["cond"],
                "uncond": "zeros",
                "diffusion": {"schedule": "scaled_linear", "beta_start": 0.00085, "beta_end": 0.012, "train_steps": 1000, "prediction": "epsilon"},
            },
            "graphs": {
                "encoder": {"file": "encoder.onnx", "sha256": shas["encoder"], "inputs": {"frames": io(["B", "T", 3, IT_HW, IT_HW])}, "outputs": {"cond": io(["B", 1])}},
                "velocity": {
                    "file": "velocity.onnx",
                    "sha256": shas["velocity"],
                    "inputs": {"x": io(["B", "S"]), "t": io(["B"]), "cond": io(["B", 1])},
                    "outputs": {"eps": io(["B", "S"])},
                },
                "decoder": {"file": "decoder.onnx", "sha256": shas["decoder"], "inputs": {"x": io(["B", "S"])}, "outputs": {"audio": io(["B", "S"])}},
            },
        },
        os.path.join(out, "pack.json"),
    )


# Diff-Foley-shaped twin: its video contract (CAVP frames at 4 fps, 224x224 resized, 32 per
# 8 s window), a context of 768 per frame, a latent of 4 x 16 x 62 per window (128 mel bands and
# 8 s of 256-sample hops, each down by 8 as its VAE's three downsamplings would give),
# DPM-Solver++ 2M with 25 steps and CFG 4.5 over its schedule, and fixed 8 s windows
# at 16 kHz; closed-form graphs: cond = mean(frames), eps = 0.2 (mean(context) + B0) * x, audio =
# the latent's values repeated to the window.
DF_FPS, DF_T, DF_HW, DF_CTX = 4, 32, 224, 768
DF_LATENT = [4, 16, 62]
DF_SAMPLES = 128000
# eps = DF_KSCALE (mean(context) + B0) x: a noise prediction well below the noise, so the
# sampled latent keeps a level (near 1 the data variance is 0 and the latent collapses).
DF_KSCALE = 0.2


def diff_foley_twin_pack(out):
    os.makedirs(out, exist_ok=True)
    n_latent = int(np.prod(DF_LATENT))
    enc = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["frames"], ["m"], axes=[2, 3, 4], keepdims=0),
            helper.make_node("Unsqueeze", ["m", "ax2"], ["m3"]),
            helper.make_node("Mul", ["m3", "row"], ["context"]),
        ],
        "encoder",
        [helper.make_tensor_value_info("frames", TensorProto.FLOAT, ["B", DF_T, 3, DF_HW, DF_HW])],
        [helper.make_tensor_value_info("context", TensorProto.FLOAT, ["B", DF_T, DF_CTX])],
        initializer=[const("ax2", np.array([2], dtype=np.int64)), const("row", np.ones((1, 1, DF_CTX), dtype=np.float32))],
    )
    unet = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["context"], ["c"], axes=[1, 2], keepdims=1),
            helper.make_node("Reshape", ["c", "shp"], ["c4"]),
            helper.make_node("Add", ["c4", "b0"], ["k1"]),
            helper.make_node("Mul", ["k1", "kscale"], ["k"]),
            helper.make_node("Mul", ["x", "k"], ["e"]),
            helper.make_node("Reshape", ["t", "tshp"], ["t4"]),
            helper.make_node("Mul", ["t4", "zero"], ["t0"]),
            helper.make_node("Add", ["e", "t0"], ["eps"]),
        ],
        "velocity",
        [
            helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B"] + DF_LATENT),
            helper.make_tensor_value_info("t", TensorProto.FLOAT, ["B"]),
            helper.make_tensor_value_info("context", TensorProto.FLOAT, ["B", DF_T, DF_CTX]),
        ],
        [helper.make_tensor_value_info("eps", TensorProto.FLOAT, ["B"] + DF_LATENT)],
        initializer=[const("shp", np.array([-1, 1, 1, 1], dtype=np.int64)), const("tshp", np.array([-1, 1, 1, 1], dtype=np.int64)),
                     const("b0", np.array(B0, dtype=np.float32)), const("zero", np.array(0.0, dtype=np.float32)),
                     const("kscale", np.array(DF_KSCALE, dtype=np.float32))],
    )
    # 3968 latent values, each held for 32 samples: 126 976, then the first 1024 again.
    reps = DF_SAMPLES // n_latent + 1
    dec = helper.make_graph(
        [
            helper.make_node("Reshape", ["x", "flat"], ["f"]),
            helper.make_node("Unsqueeze", ["f", "ax2"], ["f3"]),
            helper.make_node("Tile", ["f3", "reps"], ["tiled"]),
            helper.make_node("Reshape", ["tiled", "flat"], ["long"]),
            helper.make_node("Slice", ["long", "starts", "ends", "axes"], ["cut"]),
            helper.make_node("Mul", ["cut", "gain"], ["audio"]),
        ],
        "decoder",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B"] + DF_LATENT)],
        [helper.make_tensor_value_info("audio", TensorProto.FLOAT, ["B", DF_SAMPLES])],
        initializer=[const("flat", np.array([0, -1], dtype=np.int64)), const("ax2", np.array([2], dtype=np.int64)),
                     const("reps", np.array([1, 1, reps], dtype=np.int64)), const("starts", np.array([0], dtype=np.int64)),
                     const("ends", np.array([DF_SAMPLES], dtype=np.int64)), const("axes", np.array([1], dtype=np.int64)),
                     const("gain", np.array(0.1, dtype=np.float32))],
    )
    shas = {name: save(model_of(g), os.path.join(out, f"{name}.onnx")) for name, g in [("encoder", enc), ("velocity", unet), ("decoder", dec)]}
    video = video_input(DF_FPS, DF_T, DF_HW, DF_HW, filter="bicubic")
    write_json(
        {
            "format": "openx-sound-pack",
            "format_version": 2,
            "id": "test-diff-foley-twin",
            "version": "1.0.0",
            "kind": "iterative",
            "description": "Test pack of Diff-Foley's shape (CAVP frames at 4 fps 224x224, 32 per 8 s window, context 768, a 4x16x62 latent, DPM-Solver++ 2M 25 steps, CFG 4.5, fixed 8 s windows at 16 kHz), with closed-form graphs.",
            "model": {"name": "Diff-Foley twin", "variant": "test", "code": "pipelines/tools/make_packs.py", "checkpoints": {}},
            "license": {"code": "Apache-2.0", "weights": "Apache-2.0 (no learned weights)"},
            "audio": {"sample_rate": 16000, "window_samples": DF_SAMPLES, "output_delay_samples": 0},
            "video": [video],
            "noise": {"input": "x", "distribution": "standard_normal"},
            "batch": {"max": 2, "cpu": 1},
            "iterative": {
                "latent_shape": DF_LATENT,
                "solver": "dpm_solver++_2m",
                "steps": 25,
                "t_start": 1.0,
                "t_end": 0.001,
                "cfg_scale": 4.5,
                "conditions": ["context"],
                "uncond": "zeros",
                "diffusion": {"schedule": "scaled_linear", "beta_start": 0.00085, "beta_end": 0.012, "train_steps": 1000, "prediction": "epsilon"},
            },
            "graphs": {
                "encoder": {"file": "encoder.onnx", "sha256": shas["encoder"], "inputs": {"frames": io(["B", DF_T, 3, DF_HW, DF_HW])}, "outputs": {"context": io(["B", DF_T, DF_CTX])}},
                "velocity": {
                    "file": "velocity.onnx",
                    "sha256": shas["velocity"],
                    "inputs": {"x": io(["B"] + DF_LATENT), "t": io(["B"]), "context": io(["B", DF_T, DF_CTX])},
                    "outputs": {"eps": io(["B"] + DF_LATENT)},
                },
                "decoder": {"file": "decoder.onnx", "sha256": shas["decoder"], "inputs": {"x": io(["B"] + DF_LATENT)}, "outputs": {"audio": io(["B", DF_SAMPLES])}},
            },
        },
        os.path.join(out, "pack.json"),
    )


# NaN test pack: audio = 0.1 * noise * sqrt(frames_per_step - 1) (+ 0 * mean(frames), so the
# frames are an input): finite at control rates up to its 4 fps, NaN above, so a build over
# datasets of both kinds skips whole datasets' episodes for a model output that is not finite.
NAN_FPS = 4


def nan_pack(out):
    os.makedirs(out, exist_ok=True)
    g = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["frames"], ["m"], axes=[1, 2, 3, 4], keepdims=0),
            helper.make_node("Reshape", ["m", "shp"], ["m1"]),
            helper.make_node("Mul", ["m1", "zero"], ["m0"]),
            helper.make_node("Sub", ["frames_per_step", "one"], ["slack"]),
            helper.make_node("Sqrt", ["slack"], ["gate"]),
            helper.make_node("Add", ["gate", "m0"], ["gate_m"]),
            helper.make_node("Mul", ["noise", "gate_m"], ["loud"]),
            helper.make_node("Mul", ["loud", "gain"], ["audio"]),
        ],
        "nan_above_4hz",
        [
            helper.make_tensor_value_info("frames", TensorProto.FLOAT, ["B", IT_T, 3, IT_HW, IT_HW]),
            helper.make_tensor_value_info("noise", TensorProto.FLOAT, ["B", IT_S]),
            helper.make_tensor_value_info("frames_per_step", TensorProto.FLOAT, ["B", 1]),
        ],
        [helper.make_tensor_value_info("audio", TensorProto.FLOAT, ["B", IT_S])],
        initializer=[
            const("shp", np.array([-1, 1], dtype=np.int64)),
            const("zero", np.array(0.0, dtype=np.float32)),
            const("one", np.array(1.0, dtype=np.float32)),
            const("gain", np.array(0.1, dtype=np.float32)),
        ],
    )
    sha = save(model_of(g), os.path.join(out, "model.onnx"))
    oneshot_pack_json(
        out,
        "model.onnx",
        sha,
        "test-nan-above-4hz",
        "1.0.0",
        f"Test pack: audio = 0.1 * noise * sqrt(frames_per_step - 1); NaN for control rates above {NAN_FPS} Hz.",
        "Apache-2.0",
        IT_SR,
        IT_S,
        video_input(NAN_FPS, IT_T, IT_HW, IT_HW),
        {"max": 4},
    )


# MMAudio twin: a pack of the shape pipelines/mmaudio/export.py writes (format 2: the same six
# graph names, input and output names, dtypes and ranks, two video inputs at 8 and 25 fps with
# their resize rules, CLIP-style text tokens, learned empty features for the unconditional
# pass, a conditioner, a graph with external data), with tiny dims and closed-form graphs, so
# CI runs every path a real MMAudio pack takes through the pipeline in seconds.
TW_SR = 16000
TW_WINDOW_S = 4
TW_SAMPLES = TW_SR * TW_WINDOW_S
TW_HOP = 512  # samples per latent (MMAudio 16k: 8 s -> 250 latents)
TW_L = TW_SAMPLES // TW_HOP  # 125
TW_D = 4  # latent and condition width
TW_CLIP_T, TW_SYNC_T = 8 * TW_WINDOW_S, 25 * TW_WINDOW_S
# Synchformer's cut: 16-frame segments 8 apart, 8 feature tokens each (MMAudio 8 s: 24
# segments, 192 tokens; here 11, 88).
TW_SEG, TW_SEG_STRIDE, TW_SEG_TOKENS = 16, 8, 8
TW_SEGMENTS = (TW_SYNC_T - TW_SEG) // TW_SEG_STRIDE + 1
TW_SYNC_N = TW_SEGMENTS * TW_SEG_TOKENS
# Units per encoder run: 3 does not divide 32 frames, so a short last chunk is run too.
TW_CLIP_CHUNK, TW_SYNC_CHUNK = 3, 2
TW_PX = 8
TW_TEXT = 77
TW_WORDS = ["pick", "up", "the", "red", "green", "blue", "block", "and", "drop", "it", "put",
            "pot", "on", "stove", "open", "drawer", "move", "cup", "them", "one", "by"]


def f32(a):
    return np.asarray(a, dtype=np.float32)


def twin_tokenizer(path):
    """A tokenizers JSON like CLIP's in what the pipeline sees: lower-cased words, start and
    end tokens around them, truncated and padded to 77 ids."""
    vocab = {"[PAD]": 0, "[UNK]": 1, "<sot>": 2, "<eot>": 3}
    for w in TW_WORDS:
        vocab[w] = len(vocab)
    special = lambda t: {"SpecialToken": {"id": t, "type_id": 0}}
    write_json(
        {
            "version": "1.0",
            "truncation": {"direction": "Right", "max_length": TW_TEXT, "strategy": "LongestFirst", "stride": 0},
            "padding": {"strategy": {"Fixed": TW_TEXT}, "direction": "Right", "pad_to_multiple_of": None,
                        "pad_id": 0, "pad_type_id": 0, "pad_token": "[PAD]"},
            "added_tokens": [],
            "normalizer": {"type": "Lowercase"},
            "pre_tokenizer": {"type": "Whitespace"},
            "post_processor": {
                "type": "TemplateProcessing",
                "single": [special("<sot>"), {"Sequence": {"id": "A", "type_id": 0}}, special("<eot>")],
                "pair": [special("<sot>"), {"Sequence": {"id": "A", "type_id": 0}},
                         {"Sequence": {"id": "B", "type_id": 0}}, special("<eot>")],
                "special_tokens": {t: {"id": t, "ids": [vocab[t]], "tokens": [t]} for t in ("<sot>", "<eot>")},
            },
            "decoder": None,
            "model": {"type": "WordLevel", "vocab": vocab, "unk_token": "[UNK]"},
        },
        path,
    )


def nearest_exact(n_in, n_out):
    """The [n_in, n_out] one-hot matrix of torch's nearest-exact resize along time."""
    m = np.zeros((n_in, n_out), dtype=np.float32)
    for j in range(n_out):
        m[min(int((j + 0.5) * n_in / n_out), n_in - 1), j] = 1.0
    return m


def twin_encoders(units):
    """CLIP: each frame's mean colour times w. Synchformer: each 16-frame segment's frame
    means, pairs averaged into 8 tokens. With `units`, the graphs read one unit each
    ([N, 1, ...] frames, [N, 16, ...] segments), as export.py's do; without, whole windows,
    which they cut into the same units first (as MMAudio's encode_video_with_* do), so the
    two forms give the same bits."""
    vi = helper.make_tensor_value_info
    F = TensorProto.FLOAT
    w = const("w", f32([[1, 0, 0, 0.5], [0, 1, 0, -0.5], [0, 0, 1, 0.25]]))
    clip_t = 1 if units else TW_CLIP_T
    clip = helper.make_graph(
        [helper.make_node("ReduceMean", ["clip_frames"], ["m"], axes=[3, 4], keepdims=0),
         helper.make_node("MatMul", ["m", "w"], ["clip_f"])],
        "clip_image",
        [vi("clip_frames", F, ["B", clip_t, 3, TW_PX, TW_PX])],
        [vi("clip_f", F, ["B", clip_t, TW_D])],
        initializer=[w],
    )
    pairs = [helper.make_node("ReduceMean", ["seg"], ["m"], axes=[3, 4], keepdims=0),
             helper.make_node("Reshape", ["m", "pairs"], ["p"]),
             helper.make_node("ReduceMean", ["p"], ["tok"], axes=[2], keepdims=0)]
    inits = [const("pairs", np.array([-1, TW_SEG_TOKENS, TW_SEG // TW_SEG_TOKENS, 3], np.int64))]
    if units:
        nodes = [helper.make_node("Identity", ["sync_frames"], ["seg"])] + pairs + [
            helper.make_node("Identity", ["tok"], ["sync_f"])]
        sync_in, sync_out = [1 * TW_SEG], [TW_SEG_TOKENS]
    else:
        idx = np.array([[i * TW_SEG_STRIDE + f for f in range(TW_SEG)] for i in range(TW_SEGMENTS)], np.int64)
        nodes = [helper.make_node("Gather", ["sync_frames", "idx"], ["g"], axis=1),
                 helper.make_node("Reshape", ["g", "segs"], ["seg"])] + pairs + [
            helper.make_node("Reshape", ["tok", "back"], ["sync_f"])]
        inits += [const("idx", idx), const("segs", np.array([-1, TW_SEG, 3, TW_PX, TW_PX], np.int64)),
                  const("back", np.array([-1, TW_SYNC_N, 3], np.int64))]
        sync_in, sync_out = [TW_SYNC_T], [TW_SYNC_N]
    sync = helper.make_graph(
        nodes, "sync_video",
        [vi("sync_frames", F, ["B", sync_in[0], 3, TW_PX, TW_PX])],
        [vi("sync_f", F, ["B", sync_out[0], 3])],
        initializer=inits,
    )
    return clip, sync


def twin_graphs(units=True):
    vi = helper.make_tensor_value_info
    F, I64 = TensorProto.FLOAT, TensorProto.INT64
    clip, sync = twin_encoders(units)
    text = helper.make_graph(
        [helper.make_node("Cast", ["text_tokens"], ["f"], to=F),
         helper.make_node("Unsqueeze", ["f", "ax"], ["f3"]),
         helper.make_node("Mul", ["f3", "w"], ["text_f"])],
        "clip_text",
        [vi("text_tokens", I64, ["B", TW_TEXT])],
        [vi("text_f", F, ["B", TW_TEXT, TW_D])],
        initializer=[const("ax", np.array([2], np.int64)), const("w", f32([0.05, -0.02, 0.03, 0.04]))],
    )
    cond = helper.make_graph(
        [helper.make_node("Identity", ["clip_f"], ["clip_c"]),
         helper.make_node("Transpose", ["sync_f"], ["st"], perm=[0, 2, 1]),
         helper.make_node("MatMul", ["st", "up"], ["su"]),
         helper.make_node("Transpose", ["su"], ["sl"], perm=[0, 2, 1]),
         helper.make_node("MatMul", ["sl", "proj"], ["sync_c"]),
         helper.make_node("Identity", ["text_f"], ["text_c"]),
         helper.make_node("ReduceMean", ["clip_f"], ["clip_c_global"], axes=[1], keepdims=0),
         helper.make_node("ReduceMean", ["text_f"], ["text_c_global"], axes=[1], keepdims=0)],
        "conditions",
        [vi("clip_f", F, ["B", TW_CLIP_T, TW_D]), vi("sync_f", F, ["B", TW_SYNC_N, 3]),
         vi("text_f", F, ["B", TW_TEXT, TW_D])],
        [vi("clip_c", F, ["B", TW_CLIP_T, TW_D]), vi("sync_c", F, ["B", TW_L, TW_D]),
         vi("text_c", F, ["B", TW_TEXT, TW_D]), vi("clip_c_global", F, ["B", TW_D]),
         vi("text_c_global", F, ["B", TW_D])],
        initializer=[const("up", nearest_exact(TW_SYNC_N, TW_L)),
                     const("proj", f32([[1, 0, 0, 1], [0, 1, 0, -1], [0, 0, 1, 0.5]]))],
    )
    # v = sync_c + global + mean(clip_c) + mean(text_c) - (1 + t) * latent: every condition
    # moves the result, so a wrong or missing one shows.
    vel = helper.make_graph(
        [helper.make_node("Add", ["clip_c_global", "text_c_global"], ["g"]),
         helper.make_node("Unsqueeze", ["g", "ax1"], ["g3"]),
         helper.make_node("ReduceMean", ["clip_c"], ["cm"], axes=[1], keepdims=1),
         helper.make_node("ReduceMean", ["text_c"], ["tm"], axes=[1], keepdims=1),
         helper.make_node("Add", ["sync_c", "g3"], ["a"]),
         helper.make_node("Add", ["a", "cm"], ["b"]),
         helper.make_node("Add", ["b", "tm"], ["c"]),
         helper.make_node("Unsqueeze", ["t", "ax12"], ["t3"]),
         helper.make_node("Add", ["t3", "one"], ["tp1"]),
         helper.make_node("Mul", ["latent", "tp1"], ["d"]),
         helper.make_node("Sub", ["c", "d"], ["v"])],
        "velocity",
        [vi("latent", F, ["B", TW_L, TW_D]), vi("t", F, ["B"]), vi("clip_c", F, ["B", TW_CLIP_T, TW_D]),
         vi("sync_c", F, ["B", TW_L, TW_D]), vi("text_c", F, ["B", TW_TEXT, TW_D]),
         vi("clip_c_global", F, ["B", TW_D]), vi("text_c_global", F, ["B", TW_D])],
        [vi("v", F, ["B", TW_L, TW_D])],
        initializer=[const("ax1", np.array([1], np.int64)), const("ax12", np.array([1, 2], np.int64)),
                     const("one", f32(1.0))],
    )
    # Each latent becomes TW_HOP samples: its mean times a raised-cosine tap (the tap is the
    # graph's external data, as a real decoder's weights are).
    tap = f32(0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(TW_HOP) + 0.5) / TW_HOP))
    dec = helper.make_graph(
        [helper.make_node("ReduceMean", ["latent"], ["m"], axes=[2], keepdims=1),
         helper.make_node("Mul", ["m", "tap"], ["frames"]),
         helper.make_node("Mul", ["frames", "gain"], ["g"]),
         helper.make_node("Reshape", ["g", "shp"], ["audio"])],
        "decoder",
        [vi("latent", F, ["B", TW_L, TW_D])],
        [vi("audio", F, ["B", TW_SAMPLES])],
        initializer=[const("tap", tap), const("gain", f32(0.1)),
                     const("shp", np.array([0, -1], np.int64))],
    )
    return {"clip_image": clip, "sync_video": sync, "clip_text": text, "conditions": cond,
            "velocity": vel, "decoder": dec}


def sha256_of(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def twin_io(g):
    kinds = {TensorProto.FLOAT: "float32", TensorProto.INT64: "int64"}

    def spec(v):
        dims = [d.dim_param if d.dim_param else d.dim_value for d in v.type.tensor_type.shape.dim]
        return {"dtype": kinds[v.type.tensor_type.elem_type], "shape": dims}

    return {v.name: spec(v) for v in g.input}, {v.name: spec(v) for v in g.output}


def mmaudio_twin_pack(out, units=True):
    os.makedirs(out, exist_ok=True)
    graphs = {}
    for name, g in twin_graphs(units).items():
        m = model_of(g)
        path = os.path.join(out, f"{name}.onnx")
        ins, outs = twin_io(g)
        entry = {"file": f"{name}.onnx", "inputs": ins, "outputs": outs}
        if name == "decoder":
            data = f"{name}.onnx.data"
            # The tap (2 KB) goes out, the small shape constants stay inline (ONNX Runtime's
            # shape inference reads them), as export.py's 1 KB threshold does for MMAudio.
            onnx.external_data_helper.convert_model_to_external_data(
                m, all_tensors_to_one_file=True, location=data, size_threshold=1024)
            # onnx appends to an existing data file: regenerating in place must start afresh.
            if os.path.exists(os.path.join(out, data)):
                os.remove(os.path.join(out, data))
            onnx.save_model(m, path)
            entry["external_data"] = {"file": data, "sha256": sha256_of(os.path.join(out, data))}
        else:
            save(m, path)
        entry["sha256"] = sha256_of(path)
        graphs[name] = entry
    rng = np.random.default_rng(7)
    tensors = {}
    for name, shape in [("empty_clip", [1, TW_D]), ("empty_sync", [1, 3]), ("empty_text", [TW_TEXT, TW_D])]:
        file = f"{name}.f32"
        rng.normal(0, 0.2, shape).astype("<f4").tofile(os.path.join(out, file))
        tensors[name] = {"file": file, "sha256": sha256_of(os.path.join(out, file)), "shape": shape}
    twin_tokenizer(os.path.join(out, "tokenizer.json"))
    write_json(
        {
            "format": "openx-sound-pack",
            "format_version": 2,
            "id": "test-mmaudio-twin" if units else "test-mmaudio-twin-whole",
            "version": "1.0.0",
            "kind": "iterative",
            "description": "Test pack of the shape pipelines/mmaudio/export.py writes (graph names, inputs, conditioning, text, external data, unit encoders), with tiny closed-form graphs." if units else "The MMAudio twin with its encoders on whole windows: the same audio as the unit encoders, bit for bit.",
            "model": {"name": "MMAudio twin", "variant": "test", "code": "pipelines/tools/make_packs.py",
                      "checkpoints": {}},
            "license": {"code": "Apache-2.0", "weights": "Apache-2.0 (no learned weights)"},
            "audio": {"sample_rate": TW_SR, "window_samples": TW_SAMPLES, "output_delay_samples": 0},
            "batch": {"max": 2, "cpu": 1},
            "video": [
                {"input": "clip_frames", "fps": 8, "window_frames": TW_CLIP_T, "size": [TW_PX, TW_PX],
                 "resize": "stretch", "filter": "bicubic", "range": [0.0, 1.0], "mean": [0.0, 0.0, 0.0],
                 "std": [1.0, 1.0, 1.0], "layout": "NTCHW"},
                {"input": "sync_frames", "fps": 25, "window_frames": TW_SYNC_T, "size": [TW_PX, TW_PX],
                 "resize": "short_side_center_crop", "filter": "bicubic", "range": [0.0, 1.0],
                 "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5], "layout": "NTCHW"},
            ],
            "text": {"input": "text_tokens", "tokenizer": "tokenizer.json",
                     "sha256": sha256_of(os.path.join(out, "tokenizer.json")), "length": TW_TEXT},
            "noise": {"input": "latent", "distribution": "standard_normal"},
            "tensors": tensors,
            "iterative": {
                "latent_shape": [TW_L, TW_D], "solver": "euler", "steps": 25, "t_start": 0.0, "t_end": 1.0,
                "cfg_scale": 4.5, "encoders": ["clip_image", "sync_video", "clip_text"],
                "conditioner": "conditions",
                "conditions": ["clip_c", "sync_c", "text_c", "clip_c_global", "text_c_global"],
                "uncond": {"features": {"clip_f": "empty_clip", "sync_f": "empty_sync", "text_f": "empty_text"}},
                **({"units": {
                    "clip_image": {"frames": 1, "stride": 1, "chunk": TW_CLIP_CHUNK},
                    "sync_video": {"frames": TW_SEG, "stride": TW_SEG_STRIDE, "chunk": TW_SYNC_CHUNK},
                }} if units else {}),
            },
            "graphs": graphs,
        },
        os.path.join(out, "pack.json"),
    )


# The sync-model twin: Synchformer's IO (sync-model.json as pipelines/synchformer/export.py
# writes it) at test size, with a closed form: logits[k] = G * mean(audio^2) * (k - 10)
# - |k - 10| + 0 * mean(frames). A silent window is the 0.0 s class, a loud one +2.0 s.
SYNC_PX, SYNC_T, SYNC_S = 8, 120, 76800
SYNC_GAIN = 1000.0


def sync_twin(out):
    os.makedirs(out, exist_ok=True)
    ramp = np.arange(21, dtype=np.float32) - 10
    nodes = [
        helper.make_node("Mul", ["audio", "audio"], ["sq"]),
        helper.make_node("ReduceMean", ["sq"], ["ms"], axes=[1], keepdims=1),
        helper.make_node("ReduceMean", ["frames"], ["fm"], axes=[1, 2, 3, 4], keepdims=0),
        helper.make_node("Mul", ["fm", "zero"], ["f0"]),
        helper.make_node("Reshape", ["f0", "col"], ["fz"]),
        helper.make_node("Mul", ["ms", "gain_ramp"], ["lean"]),
        helper.make_node("Sub", ["lean", "abs_ramp"], ["l0"]),
        helper.make_node("Add", ["l0", "fz"], ["logits"]),
    ]
    graph = helper.make_graph(
        nodes, "sync_twin",
        [helper.make_tensor_value_info("frames", TensorProto.FLOAT, ["B", SYNC_T, 3, SYNC_PX, SYNC_PX]),
         helper.make_tensor_value_info("audio", TensorProto.FLOAT, ["B", SYNC_S])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["B", 21])],
        [const("zero", np.zeros((), np.float32)), const("col", np.array([-1, 1], np.int64)),
         const("gain_ramp", (SYNC_GAIN * ramp).reshape(1, 21)),
         const("abs_ramp", np.abs(ramp).reshape(1, 21))],
    )
    sha = save(model_of(graph), os.path.join(out, "sync.onnx"))
    write_json(
        {
            "format": "openx-sound-sync-model", "format_version": 1, "id": "test-sync-twin",
            "model": "Synchformer twin test", "random_init": False,
            "graph": {"file": "sync.onnx", "sha256": sha,
                      "inputs": {"frames": io(["B", SYNC_T, 3, SYNC_PX, SYNC_PX]), "audio": io(["B", SYNC_S])},
                      "outputs": {"logits": io(["B", 21])}},
            "video": {"input": "frames", "fps": 25, "window_frames": SYNC_T, "size": [SYNC_PX, SYNC_PX],
                      "resize": "short_side_center_crop", "filter": "bicubic", "range": [0.0, 1.0],
                      "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5], "layout": "NTCHW"},
            "audio": {"input": "audio", "sample_rate": 16000, "samples": SYNC_S},
            "output": "logits",
            "offsets_s": [round(-2.0 + 0.2 * i, 1) for i in range(21)],
        },
        os.path.join(out, "sync-model.json"),
    )


if __name__ == "__main__":
    root = parser().parse_args().out_root
    reference_pack(os.path.join(root, "pipelines", "reference"))
    iterative_pack(os.path.join(root, "tests", "data", "packs", "iterative-linear"))
    diffusion_linear_pack(os.path.join(root, "tests", "data", "packs", "diffusion-linear"))
    diff_foley_twin_pack(os.path.join(root, "tests", "data", "packs", "diff-foley-twin"))
    nan_pack(os.path.join(root, "tests", "data", "packs", "nan-above-4hz"))
    mmaudio_twin_pack(os.path.join(root, "tests", "data", "packs", "mmaudio-twin"))
    mmaudio_twin_pack(os.path.join(root, "tests", "data", "packs", "mmaudio-twin-whole"), units=False)
    sync_twin(os.path.join(root, "tests", "data", "packs", "sync-twin"))
