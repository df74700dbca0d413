"""openx_sound.hf: Hugging Face `datasets` over a build, checked before it is read."""

import shutil
import struct

import numpy as np
import pytest

from openx_sound import Dataset, hf


def test_load_gives_both_tables_and_the_track_as_a_float_wav(built, tmp_path, monkeypatch):
    built = built["12.5"]  # 3 shards, a rate that is not an integer
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    d = hf.load(str(built))
    ds = Dataset(str(built))
    assert d["episodes"].num_rows == len(ds)
    assert d["steps"].num_rows == sum(e["num_steps"] for e in ds.episodes)
    assert "audio_start" in d["steps"].column_names and "audio" not in d["steps"].column_names
    episodes = hf.with_audio(d["episodes"])
    assert type(episodes.features["track"]).__name__ == "Audio"
    for row in episodes.select(range(3)):
        wav = row["track"]["bytes"]
        assert wav[:4] == b"RIFF" and wav[8:12] == b"WAVE"
        fmt, channels, rate = struct.unpack("<HHI", wav[20:28])
        assert (fmt, channels, rate) == (3, 1, 16000)
        samples = np.frombuffer(wav[44:], dtype="<f4")
        want = ds.episode(row["episode_index"]).audio
        assert np.array_equal(samples, want)


def test_a_damaged_shard_is_refused_before_datasets_reads_it(built, tmp_path, monkeypatch):
    built = built["10"]
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    copy = tmp_path / "copy"
    shutil.copytree(built, copy)
    shard = Dataset(str(copy)).manifest["shards"][0]["episodes"]["path"]
    raw = bytearray((copy / shard).read_bytes())
    raw[len(raw) // 2] ^= 0x01
    (copy / shard).write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="sha256"):
        hf.load(str(copy))
    with pytest.raises(ValueError, match="not one of"):
        hf.files(str(copy), "frames")
