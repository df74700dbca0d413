"""Exports read by their consumers' own code: MCAP by the `mcap` package (with its protobuf
decoder), against the built dataset's own shards."""

import json
import pathlib
import subprocess
from fractions import Fraction

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from conftest import binary


def export(root: pathlib.Path, fmt: str, out: pathlib.Path, *extra: str) -> pathlib.Path:
    subprocess.run([binary(), "export", "--dataset", str(root), "--format", fmt, "--out", str(out), "-q", *extra], check=True)
    return out


def episodes_table(root: pathlib.Path):
    """Every episode row of the built dataset (audio, boundaries, control rate)."""
    rows = {}
    for f in sorted((root / "data").glob("*/episodes-*.parquet")):
        t = pq.read_table(f, columns=["episode_index", "dataset", "audio", "audio_boundaries", "control_hz_num", "control_hz_den", "num_steps"]).to_pylist()
        for r in t:
            rows[r["episode_index"]] = r
    return rows


def pcm16(x: np.ndarray) -> bytes:
    """The export's rule: clip, scale in float32, round half away from zero."""
    v = (np.clip(x, -1.0, 1.0).astype(np.float32) * np.float32(32767.0)).astype(np.float64)
    return (np.sign(v) * np.floor(np.abs(v) + 0.5)).astype("<i2").tobytes()


@pytest.fixture(scope="module")
def mcap_export(built, tmp_path_factory):
    return {hz: export(root, "mcap", tmp_path_factory.mktemp(f"mcap{hz}") / "mcap") for hz, root in built.items()}


@pytest.mark.parametrize("hz", ["10", "12.5"])
def test_mcap_channels_audio_and_times_match_the_dataset(built, mcap_export, hz):
    rows = episodes_table(built[hz])
    files = sorted(mcap_export[hz].glob("*/episode-*.mcap"))
    assert len(files) == len(rows) > 0
    for f in files:
        index = int(f.stem.split("-")[1])
        row = rows[index]
        steps = row["num_steps"]
        rate = Fraction(row["control_hz_num"], row["control_hz_den"])
        with open(f, "rb") as fh:
            r = make_reader(fh, decoder_factories=[DecoderFactory()])
            s = r.get_summary()
            assert s.chunk_indexes, "chunked, with an index Foxglove seeks by"
            assert all(c.compression == "zstd" for c in s.chunk_indexes)
            topics = {c.topic: (s.schemas[c.schema_id].name, s.statistics.channel_message_counts[c.id]) for c in s.channels.values()}
            assert topics == {
                "/camera/observation.image": ("foxglove.CompressedImage", steps),
                "/camera/observation.wrist_image": ("foxglove.CompressedImage", steps),
                "/audio": ("foxglove.RawAudio", steps),
                "/step": ("openx_sound.Step", steps),
            }
            audio = bytearray()
            k = 0
            for schema, channel, message, decoded in r.iter_decoded_messages(topics=["/audio", "/camera/observation.image"]):
                if channel.topic == "/audio":
                    want_ns = int(Fraction(k) / rate * 10**9)
                    assert message.log_time == want_ns == decoded.timestamp.seconds * 10**9 + decoded.timestamp.nanos
                    assert (decoded.format, decoded.sample_rate, decoded.number_of_channels) == ("pcm-s16", 16000, 1)
                    b = row["audio_boundaries"]
                    assert len(decoded.data) == 2 * (b[k + 1] - b[k])
                    audio += decoded.data
                    k += 1
                else:
                    assert decoded.format == "jpeg" and decoded.data[:3] == b"\xff\xd8\xff"
            assert k == steps
            assert bytes(audio) == pcm16(np.asarray(row["audio"], dtype=np.float32))
            for _, channel, message in r.iter_messages(topics=["/step"]):
                step = json.loads(message.data)
                assert len(step["observation.state"]) == 8 and "action" in step
            meta = {m.name: m.metadata for m in r.iter_metadata()}
            assert meta["openx_sound.episode"]["episode_index"] == str(index)
            assert meta["openx_sound.episode"]["instruction"]


def test_mcap_export_is_the_same_bytes_across_jobs_and_reruns(built, tmp_path):
    root = built["10"]
    a = export(root, "mcap", tmp_path / "a", "-j", "1")
    b = export(root, "mcap", tmp_path / "b", "-j", "2")
    names = lambda d: sorted(p.relative_to(d) for p in d.rglob("*") if p.is_file())
    assert names(a) == names(b)
    for n in names(a):
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    # A rerun keeps every file, and a file removed is made again, the same.
    files = sorted(a.glob("*/episode-*.mcap"))
    before = files[0].read_bytes()
    files[0].unlink()
    out = subprocess.run([binary(), "export", "--dataset", str(root), "--format", "mcap", "--out", str(a), "-q"], check=True, capture_output=True, text=True).stdout
    assert f"({len(files) - 1} kept from an earlier run)" in out, out
    assert files[0].read_bytes() == before


def test_an_export_folder_of_another_export_is_refused(built, tmp_path):
    export(built["10"], "mcap", tmp_path / "x")
    r = subprocess.run([binary(), "export", "--dataset", str(built["12.5"]), "--format", "mcap", "--out", str(tmp_path / "x"), "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and "holds another export" in r.stderr
