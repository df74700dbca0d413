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


# --- LeRobot v3.0: what LeRobotDataset checks, replayed with its own readers (HF datasets,
# pyarrow, ffprobe), and the audio window against our loader.

import shutil

import datasets as hf
import pyarrow as pa

from openx_sound.loader import Dataset as OxsDataset


def hf_features(features: dict) -> hf.Features:
    """lerobot's get_hf_features_from_features: video skipped, (1,) -> Value, (N,) -> Sequence(length=N)."""
    out = {}
    for k, f in features.items():
        if f["dtype"] == "video":
            continue
        if f["shape"] == [1]:
            out[k] = hf.Value(f["dtype"])
        else:
            assert len(f["shape"]) == 1, k
            out[k] = hf.Sequence(length=f["shape"][0], feature=hf.Value(f["dtype"]))
    return hf.Features(out)


@pytest.fixture(scope="module")
def lerobot_export(built, tmp_path_factory):
    return export(built["10"], "lerobot", tmp_path_factory.mktemp("lerobot") / "lr", "--audio-window-s", "0.5")


def test_lerobot_layout_loads_as_lerobot_reads_it(built, lerobot_export):
    root = lerobot_export / "oxs_tabletop"
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert all("/" not in k for k in info["features"])
    eps = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert info["total_episodes"] == len(eps) == len(episodes_table(built["10"]))
    # Episode indices 0..N-1, frame ranges contiguous and summing to total_frames.
    assert [e["episode_index"] for e in eps] == list(range(len(eps)))
    assert eps[0]["dataset_from_index"] == 0
    for a, b in zip(eps, eps[1:]):
        assert a["dataset_to_index"] == b["dataset_from_index"]
    assert eps[-1]["dataset_to_index"] == info["total_frames"]
    # LeRobot's own load path: Dataset.from_parquet with the features info.json declares.
    files = sorted(str(p) for p in (root / "data").glob("chunk-*/file-*.parquet"))
    data = hf.Dataset.from_parquet(files, features=hf_features(info["features"]))
    assert len(data) == info["total_frames"]
    table = pa.concat_tables([pq.read_table(f) for f in files])
    declared = {k for k, f in info["features"].items() if f["dtype"] != "video"}
    assert set(table.column_names) == declared
    ts, fi, ei, ix = (np.asarray(table.column(c).to_pylist()) for c in ["timestamp", "frame_index", "episode_index", "index"])
    assert np.all(np.abs(ts - fi / info["fps"]) < 1e-4)
    assert np.array_equal(ix, np.arange(len(ix)))
    for e in eps:
        rows = np.nonzero(ei == e["episode_index"])[0]
        assert rows[0] == e["dataset_from_index"] and rows[-1] + 1 == e["dataset_to_index"] and len(rows) == e["length"]
    # Tasks: the index is the task text, as lerobot's load_tasks expects.
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pandas()
    assert tasks.index.name == "task" and list(tasks["task_index"]) == list(range(info["total_tasks"]))
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert len(stats["observation.state"]["mean"]) == 8
    assert np.asarray(stats["observation.images.image"]["mean"]).shape == (3, 1, 1)


def test_lerobot_videos_hold_every_frame_at_its_time(lerobot_export):
    if shutil.which("ffprobe") is None:
        pytest.fail("ffprobe not found (scripts/setup.sh installs ffmpeg)")
    root = lerobot_export / "oxs_tabletop"
    info = json.loads((root / "meta" / "info.json").read_text())
    eps = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    for key, f in info["features"].items():
        if f["dtype"] != "video":
            continue
        by_file = {}
        for e in eps:
            by_file.setdefault((e[f"videos/{key}/chunk_index"], e[f"videos/{key}/file_index"]), []).append(e)
        assert sum(len(v) for v in by_file.values()) == len(eps)
        for (chunk, file), es in by_file.items():
            path = root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
            probe = json.loads(subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                                               "stream=codec_name,nb_read_frames,width,height,r_frame_rate", "-of", "json", str(path)],
                                              check=True, capture_output=True, text=True).stdout)["streams"][0]
            assert probe["codec_name"] == "h264" and probe["r_frame_rate"] == "10/1"
            assert [probe["height"], probe["width"]] == f["shape"][:2]
            assert int(probe["nb_read_frames"]) == sum(e["length"] for e in es)
            # Episodes follow each other in the file: from/to are frame counts / fps, exact.
            start = es[0]["dataset_from_index"]
            for e in es:
                assert e[f"videos/{key}/from_timestamp"] == (e["dataset_from_index"] - start) / 10
                assert e[f"videos/{key}/to_timestamp"] == (e["dataset_to_index"] - start) / 10


def test_lerobot_audio_window_is_the_loaders_causal_window(built, lerobot_export):
    root = lerobot_export / "oxs_tabletop"
    oxs = OxsDataset(str(built["10"]))
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    table = pa.concat_tables([pq.read_table(f, columns=["episode_index", "frame_index", "observation.audio"]) for f in files]).to_pylist()
    by_lerobot = {}
    for r in table:
        by_lerobot.setdefault(r["episode_index"], []).append(r)
    built_indices = sorted(episodes_table(built["10"]))
    info = json.loads((root / "meta" / "info.json").read_text())
    for le, rows in by_lerobot.items():
        ep = oxs.episode(built_indices[le])
        for r in rows[:: max(1, len(rows) // 7)]:
            want = ep.observation(r["frame_index"], tau_sys=0, t_win="0.5").audio_window
            assert np.array_equal(np.asarray(r["observation.audio"], dtype=np.float32), want), (le, r["frame_index"])
        # The whole track beside it, exactly: a 32-bit float WAV at 16 kHz.
        wav = (root / info["audio_path"].format(chunk_index=le // 1000, episode_index=le)).read_bytes()
        assert wav[:4] == b"RIFF" and wav[8:12] == b"WAVE"
        fmt = wav.index(b"fmt ")
        tag = int.from_bytes(wav[fmt + 8:fmt + 10], "little")
        # IEEE float, directly or as WAVE_FORMAT_EXTENSIBLE whose subformat GUID starts 03 00.
        assert tag == 3 or (tag == 0xFFFE and wav[fmt + 32:fmt + 34] == b"\x03\x00")
        assert int.from_bytes(wav[fmt + 12:fmt + 16], "little") == 16000
        data = wav.index(b"data")
        n = int.from_bytes(wav[data + 4:data + 8], "little")
        samples = np.frombuffer(wav[data + 8:data + 8 + n], dtype="<f4")
        assert np.array_equal(samples, np.asarray(episodes_table(built["10"])[built_indices[le]]["audio"], dtype=np.float32))


def test_lerobot_refuses_a_fractional_rate_and_names_the_options(built, tmp_path):
    r = subprocess.run([binary(), "export", "--dataset", str(built["12.5"]), "--format", "lerobot", "--out", str(tmp_path / "x"), "-q"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "12.5 Hz" in r.stderr and "--skip-fractional-fps" in r.stderr and "RLDS or MCAP" in r.stderr
    r = subprocess.run([binary(), "export", "--dataset", str(built["12.5"]), "--format", "lerobot", "--out", str(tmp_path / "y"), "-q", "--skip-fractional-fps"], capture_output=True, text=True)
    assert r.returncode == 1 and "skipped episode" in r.stderr
