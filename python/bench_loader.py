"""Observations per second of the Python loader on a built dataset (decisions at every step),
with the loader's integrity check (each shard's sha256 before its first episode is read, the
default) and without it, each in a fresh dataset object.

    python python/bench_loader.py OUT_DIR
"""
import sys
import time

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from openx_sound import VSLADataset  # noqa: E402

root = sys.argv[1]
for verify in (True, False):
    d = VSLADataset(root, tau_sys=2, t_win=4, stride=1)
    d.ds.verify = verify
    t = time.perf_counter()
    for i in range(len(d)):
        d[i]
    dt = time.perf_counter() - t
    what = "verified (default)" if verify else "unverified"
    print(f"{what:<19} {len(d)} observations in {dt:.2f} s: {len(d) / dt:.0f} observations/s (T_win 4 s, L 640, H 32, episode reads included)")
