#!/usr/bin/env python3
"""Writes the five MMAudio small_16k checkpoints at random init, built by MMAudio's own code.

    python pipelines/mmaudio/random_checkpoints.py --mmaudio-src DIR --out DIR [--seed 0]

The files have the names and layouts MMAudio's docs give for the real ones, so the exporter
reads both the same way:
    mmaudio_small_16k.pth          the flow network (state dict)
    v1-16.pth                      the 16 kHz VAE (state dict)
    best_netG.pt                   the 16 kHz BigVGAN ({"generator": state dict})
    synchformer_state_dict.pth     Synchformer (state dict)
    open_clip_pytorch_model.bin    DFN5B CLIP ViT-H-14-384 (open_clip state dict)

Nothing is downloaded. MMAudio zero-initialises its output and modulation layers (the
network then predicts v = 0 whatever the conditions), so every parameter that its
constructor leaves all-zero is refilled from the seeded generator: a parity check over
these weights exercises every layer. The latent mean/std (NaN until a checkpoint sets them)
get mean 0 and a positive std.
"""
import argparse
import json
import os
import sys


def parser():
    """The command line, built before the heavy imports below so that --help needs none of them."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mmaudio-src", help="MMAudio source folder (the one holding mmaudio/)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    return ap


if __name__ == "__main__":
    parser().parse_args()  # --help (or a wrong argument) ends here, without torch

import torch


def main():
    args = parser().parse_args()
    if args.mmaudio_src:
        sys.path.insert(0, os.path.abspath(args.mmaudio_src))
    from mmaudio.ext.autoencoder.vae import get_my_vae
    from mmaudio.ext.bigvgan.bigvgan import _bigvgan_vocoder_path
    from mmaudio.ext.bigvgan.models import BigVGANVocoder
    from mmaudio.ext.synchformer import Synchformer
    from mmaudio.model.networks import get_my_mmaudio
    from omegaconf import OmegaConf
    import open_clip

    os.makedirs(args.out, exist_ok=True)
    g = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)

    net = get_my_mmaudio("small_16k")
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name in ("latent_mean", "latent_std"):
                continue
            if not p.any():
                p.copy_(torch.randn(p.shape, generator=g) * 0.02)
        net.latent_mean.copy_(torch.randn(net.latent_mean.shape, generator=g) * 0.1)
        net.latent_std.copy_(0.5 + torch.rand(net.latent_std.shape, generator=g))
    # The rotation tables are recomputed from the sequence lengths; MMAudio's loader drops them.
    sd = {k: v for k, v in net.state_dict().items() if k not in ("latent_rot", "clip_rot")}
    torch.save(sd, os.path.join(args.out, "mmaudio_small_16k.pth"))

    torch.save(get_my_vae("16k").state_dict(), os.path.join(args.out, "v1-16.pth"))
    vocoder = BigVGANVocoder(OmegaConf.load(_bigvgan_vocoder_path))
    torch.save({"generator": vocoder.state_dict()}, os.path.join(args.out, "best_netG.pt"))
    torch.save(Synchformer().state_dict(), os.path.join(args.out, "synchformer_state_dict.pth"))
    clip = open_clip.create_model("ViT-H-14-378-quickgelu", pretrained=None)
    torch.save(clip.state_dict(), os.path.join(args.out, "open_clip_pytorch_model.bin"))
    # A marker the exporter copies into pack.json (`model.random_init`), so audio made from
    # these weights is said to be test audio wherever it goes.
    with open(os.path.join(args.out, "RANDOM_INIT.json"), "w") as f:
        json.dump({"by": "pipelines/mmaudio/random_checkpoints.py", "seed": args.seed}, f)
        f.write("\n")
    for f in sorted(os.listdir(args.out)):
        print(f"{f}: {os.path.getsize(os.path.join(args.out, f)) / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
