"""Hugging Face `datasets` views of a build: its steps and episodes tables, each checked
against dataset.json's sha256 first, and the track as an `Audio` feature.

    from openx_sound import hf
    d = hf.load("out/demo")             # DatasetDict: "steps" and "episodes"
    episodes = hf.with_audio(d["episodes"])

The two tables have different columns, so they are two datasets: one `load_dataset("parquet",
data_files={"steps": ..., "episodes": ...})` takes them for two splits of one dataset,
which must share their features, and fails with a CastError.
"""
from __future__ import annotations

import os
import struct

import numpy as np

from .loader import Dataset

TABLES = ("steps", "episodes")


def _checked(root: str, verify: bool) -> Dataset:
    """The dataset at `root` with every shard checked (both its files, once) unless `verify`
    is False."""
    ds = Dataset(root, verify=verify)
    for i in range(len(ds.manifest["shards"])):
        ds._check_shard(i)
    return ds


def _paths(ds: Dataset, table: str) -> list:
    if table not in TABLES:
        raise ValueError(f"table {table!r} is not one of {TABLES}")
    return [os.path.join(ds.root, shard[table]["path"]) for shard in ds.manifest["shards"]]


def files(root: str, table: str, verify: bool = True) -> list:
    """The Parquet files of `table` ("steps" or "episodes") in shard order, each checked
    against the sha256 dataset.json records unless `verify` is False."""
    if table not in TABLES:
        raise ValueError(f"table {table!r} is not one of {TABLES}")
    return _paths(_checked(root, verify), table)


def load(root: str, verify: bool = True, **kwargs):
    """A `datasets.DatasetDict` with the build's "steps" and "episodes" tables, each loaded
    with `load_dataset("parquet", data_files=..., split="train")` (kwargs pass on to it).
    Every shard is checked once, before either table is read."""
    import datasets

    ds = _checked(root, verify)
    return datasets.DatasetDict(
        {t: datasets.load_dataset("parquet", data_files=_paths(ds, t), split="train", **kwargs) for t in TABLES}
    )


def wav_bytes(samples, sample_rate: int) -> bytes:
    """A mono 32-bit float WAV of `samples`: the track without rounding to 16-bit PCM."""
    x = np.asarray(samples, dtype="<f4")
    fmt = struct.pack("<HHIIHH", 3, 1, sample_rate, sample_rate * 4, 4, 32)  # IEEE float
    return (
        b"RIFF" + struct.pack("<I", 4 + 8 + len(fmt) + 8 + x.nbytes) + b"WAVE"
        + b"fmt " + struct.pack("<I", len(fmt)) + fmt
        + b"data" + struct.pack("<I", x.nbytes) + x.tobytes()
    )


def with_audio(episodes, column: str = "track"):
    """`episodes` with `column` added as a `datasets.Audio` feature (a float WAV of each
    episode's `audio` at its `sample_rate`), stored undecoded. Cast it to `Audio()` to decode:
    decoding needs `torchcodec`, which `datasets` does not install."""
    import datasets

    def one(e):
        return {column: {"bytes": wav_bytes(e["audio"], e["sample_rate"]), "path": None}}

    out = episodes.map(one)
    return out.cast_column(column, datasets.Audio(sampling_rate=None, decode=False))
