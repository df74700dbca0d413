#!/usr/bin/env python3
"""Diff-Foley's own DPM-Solver on a closed-form model, for the pack sampler's parity test.

    python pipelines/diff_foley/sampler_reference.py --diff-foley-src DIR --out FILE

Runs `diff_foley/models/diffusion/dpm_solver/dpm_solver.py` from Diff-Foley's source folder
exactly as its `DPMSolverSampler.sample` calls it (the discrete VP schedule from
alphas_cumprod of Stage2_LDM.yaml's linear betas, classifier-free guidance, DPM-Solver++
multistep order 2, time-uniform steps, lower-order final) with a noise-prediction model
whose answer is known: data x0 ~ N(0, v) gives E[eps | x_t] = sigma x / (alpha^2 v + sigma^2),
and an "unconditional" pass at another v, so the guidance rule is exercised too. Writes the
inputs and the sampled values (float32) as JSON; tests/data/diff_foley_dpm_reference.json is
its output, which src/transform/synth/diffusion.rs's test compares against.
"""
import argparse
import json
import os
import sys


def parser():
    """The command line, built before torch is imported so --help needs none of it."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--diff-foley-src", required=True, help="Diff-Foley's source folder (holding diff_foley/)")
    ap.add_argument("--out", required=True, help="the JSON file to write")
    return ap


if __name__ == "__main__":
    parser().parse_args()

import importlib.util  # noqa: E402

import torch  # noqa: E402

V_COND, V_UNCOND, SCALE = 0.25, 1.0, 4.5
STEPS = [25, 12]


def main():
    a = parser().parse_args()
    path = os.path.join(a.diff_foley_src, "diff_foley/models/diffusion/dpm_solver/dpm_solver.py")
    spec = importlib.util.spec_from_file_location("dpm_solver", path)
    dpm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dpm)
    torch.set_default_dtype(torch.float32)
    # As ddpm.py's register_schedule makes them: make_beta_schedule("linear") in float64,
    # alphas_cumprod by cumprod, then float32 (DPMSolverSampler's to_torch).
    betas = torch.linspace(0.00085 ** 0.5, 0.012 ** 0.5, 1000, dtype=torch.float64) ** 2
    alphas_cumprod = torch.cumprod(1.0 - betas, dim=0).to(torch.float32)
    ns = dpm.NoiseScheduleVP("discrete", alphas_cumprod=alphas_cumprod)

    def eps(x, t_input, v):
        t = t_input / 1000.0 + 1.0 / ns.total_N
        alpha, sigma = ns.marginal_alpha(t).reshape(-1, 1), ns.marginal_std(t).reshape(-1, 1)
        return sigma / (alpha * alpha * v + sigma * sigma) * x

    def model(x, t_input, c):
        # c is 0 for the unconditional row and 1 for the conditional one.
        v = torch.where(c.reshape(-1, 1) > 0.5, torch.tensor(V_COND), torch.tensor(V_UNCOND))
        return eps(x, t_input, v)

    x = torch.tensor([[(i * 37 % 64) / 32.0 - 1.0 for i in range(64)]], dtype=torch.float32)
    out = {"v_cond": V_COND, "v_uncond": V_UNCOND, "cfg_scale": SCALE, "x": x[0].tolist(), "runs": []}
    for steps in STEPS:
        fn = dpm.model_wrapper(model, ns, model_type="noise", guidance_type="classifier-free",
                               condition=torch.ones(1), unconditional_condition=torch.zeros(1),
                               guidance_scale=SCALE)
        solver = dpm.DPM_Solver(fn, ns, predict_x0=True, thresholding=False)
        y = solver.sample(x.clone(), steps=steps, skip_type="time_uniform", method="multistep",
                          order=2, lower_order_final=True)
        out["runs"].append({"steps": steps, "x0": y[0].tolist()})
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
