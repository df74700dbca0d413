"""A shuffled epoch over a LeRobot export, as training runs it: a torch DataLoader with
shuffle=True and batch_size=32. Every frame comes exactly once, at its own timestamp, and each
camera's picture equals the one read in order (a seek that lands on a neighbouring frame would
differ, or raise LeRobot's FrameTimestampError).

    python shuffled.py LEROBOT_ROOT
"""

import sys
import time

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main(root):
    lr = LeRobotDataset("local/openx-sound", root=root)
    cameras = list(lr.meta.video_keys)
    assert cameras, "the export has no video"
    t0 = time.time()
    in_order = {}
    for i in range(len(lr)):
        item = lr[i]
        in_order[i] = [item[c].double().sum().item() for c in cameras]
    sequential = len(lr) / (time.time() - t0)
    loader = torch.utils.data.DataLoader(lr, batch_size=32, shuffle=True, generator=torch.Generator().manual_seed(0))
    seen = []
    t0 = time.time()
    for batch in loader:
        for j, i in enumerate(batch["index"].tolist()):
            seen.append(i)
            frame = int(batch["frame_index"][j])
            assert abs(float(batch["timestamp"][j]) - frame / lr.fps) < 1e-4, (i, frame)
            got = [batch[c][j].double().sum().item() for c in cameras]
            assert got == in_order[i], (i, got, in_order[i])
    shuffled = len(seen) / (time.time() - t0)
    assert sorted(seen) == list(range(len(lr))), "an epoch must give every frame once"
    print(f"shuffled epoch over {root}: {len(seen)} frames, {len(cameras)} camera(s), every picture "
          f"the one read in order; {shuffled:.0f} frames/s shuffled, {sequential:.0f} in order")


if __name__ == "__main__":
    main(sys.argv[1])
