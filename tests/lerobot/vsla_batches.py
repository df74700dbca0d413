"""VSLADataset under a real torch DataLoader, batch size 8, over a whole dataset: every batch
has fixed shapes, each padded array's mask marks exactly the sample's own values, and the
batches hold every sample once.

    python vsla_batches.py DATASET PYTHON_PACKAGE_DIR
"""

import sys

import numpy as np
import torch

sys.path.insert(0, sys.argv[2])
from openx_sound import VSLADataset, collate  # noqa: E402


def main(root):
    ds = VSLADataset(root, t_win="0.5")
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, collate_fn=collate,
                                         generator=torch.Generator().manual_seed(0))
    seen = []
    for batch in loader:
        n = len(batch["t_k"])
        assert batch["audio_window"].shape == (n, 8000)
        assert batch["actions"].shape[:2] == (n, 32)
        for j in range(n):
            e, t = int(batch["episode_index"][j]), int(batch["t_k"][j])
            seen.append((e, t))
            one = ds[ds.index.index((e, t))]
            for key in ("packets", "future_audio", "state"):
                m = batch[key + "_mask"][j].numpy()
                assert m.sum() == len(one[key]) and m[: len(one[key])].all(), (key, e, t)
                assert np.array_equal(batch[key][j].numpy()[m], one[key]), (key, e, t)
            assert batch["frames"][j] == one["frames"]
    assert sorted(seen) == sorted(ds.index), "every sample once"
    print(f"VSLADataset in a DataLoader (batch 8, shuffled, collate): {len(seen)} samples in {len(loader)} batches, padded arrays masked exactly")


if __name__ == "__main__":
    main(sys.argv[1])
