"""Observations per second of the Python loader on a built dataset (decisions at every step).

    python python/bench_loader.py OUT_DIR
"""
import sys
import time

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from openx_sound import VSLADataset  # noqa: E402

root = sys.argv[1]
d = VSLADataset(root, tau_sys=2, t_win=4, stride=1)
t = time.perf_counter()
for i in range(len(d)):
    d[i]
dt = time.perf_counter() - t
print(f"{len(d)} observations in {dt:.2f} s: {len(d) / dt:.0f} observations/s (T_win 4 s, L 640, H 32, episode reads included)")
