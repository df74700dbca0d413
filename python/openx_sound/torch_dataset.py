"""A PyTorch-style map dataset of VSLA samples that does not need torch to import.

Samples differ in length where the data does: the streaming `packets` and `future_audio`
(how many samples arrived since the last decision), `state` (its width differs between
datasets) and `frames` (views, as encoded bytes). Batch them with `collate`:

    loader = torch.utils.data.DataLoader(VSLADataset(root), batch_size=8, collate_fn=collate)

It pads each variable-length array to the longest in the batch and adds `<key>_mask` (True
where real), stacks the fixed ones, and keeps `frames` and `instruction` as lists. torch's
default collate cannot batch them and raises on the first uneven pair.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .loader import Augment, Dataset


class VSLADataset:
    """One sample per (episode, decision step), decisions every `stride` steps."""

    def __init__(self, root: str, tau_sys: int = 0, t_win=4, packet: int = 640, horizon: int = 32, stride: int = 1,
                 augment_seed: Optional[int] = None, drop_out_of_sync: bool = False):
        """`drop_out_of_sync` leaves out episodes the build's sync check flagged."""
        self.ds = Dataset(root)
        flagged = set()
        if drop_out_of_sync:
            flagged = {i for i, v in self.ds.sync_verdicts().items() if v == "out_of_sync"}
        self.kw = dict(tau_sys=tau_sys, t_win=t_win, packet=packet, horizon=horizon)
        self.stride = stride
        self.augment_seed = augment_seed
        self.index = [(e["episode_index"], t) for e in self.ds.episodes if e["episode_index"] not in flagged
                      for t in range(0, int(e["num_steps"]), stride)]
        self._cache = (None, None)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        ep_index, t = self.index[i]
        if self._cache[0] != ep_index:
            self._cache = (ep_index, self.ds.episode(ep_index))
        ep = self._cache[1]
        aug = None if self.augment_seed is None else Augment(seed=self.augment_seed * 1_000_003 + i)
        o = ep.observation(t, prev_t_k=t - self.stride if t >= self.stride else None, next_t_k=t + self.stride, augment=aug, **self.kw)
        return {
            "episode_index": ep_index,
            "t_k": o.t_k,
            "tbar": o.tbar,
            "frames": [b for _, b in o.frames],
            "state": o.state if o.state is not None else np.zeros(0, np.float32),
            "instruction": o.instruction or "",
            "audio_window": o.audio_window,
            "packets": o.packets,
            "future_audio": o.future_audio,
            "actions": o.actions,
            "action_valid": o.action_valid,
        }


# Keys whose arrays vary in length along their first axis, padded by `collate`.
_RAGGED = ("packets", "future_audio", "state")
# Keys kept as one Python list per batch.
_LISTS = ("frames", "instruction")


def collate(batch: list) -> dict:
    """Batches `VSLADataset` samples into torch tensors: ragged arrays padded with a mask."""
    import torch  # only when batching: the dataset itself needs no torch

    out = {}
    for key in batch[0]:
        values = [b[key] for b in batch]
        if key in _LISTS:
            out[key] = values
        elif key in _RAGGED:
            longest = max(len(v) for v in values)
            shape = (len(values), longest) + values[0].shape[1:]
            padded = np.zeros(shape, dtype=values[0].dtype)
            mask = np.zeros((len(values), longest), dtype=bool)
            for i, v in enumerate(values):
                padded[i, : len(v)] = v
                mask[i, : len(v)] = True
            out[key] = torch.from_numpy(padded)
            out[key + "_mask"] = torch.from_numpy(mask)
        else:
            out[key] = torch.from_numpy(np.stack([np.asarray(v) for v in values]))
    return out

