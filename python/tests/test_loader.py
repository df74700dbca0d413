"""The Python loader against the spec equations and against the Rust loader, value by value."""
import hashlib
import itertools
import json
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

from conftest import REPO, binary, observe
from openx_sound import Augment, Dataset, VSLADataset, window_samples


def digest(a):
    a = np.ascontiguousarray(a, dtype="<f4").reshape(-1)
    return {"len": int(a.size), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}


def queries_for(ds):
    qs = []
    for e in ds.episodes:
        T = e["num_steps"]
        for t_k, tau, t_win, prev, nxt, packet, horizon in itertools.product(
            [0, 1, 2, T // 2, T - 2, T - 1], [0, 1, 3, 50], ["4", "0.5", "10"], ["auto", None, 5], [None, 3], [640, 333], [32]
        ):
            prev_t = (t_k - 1 if t_k > 0 else None) if prev == "auto" else (None if prev is None else max(t_k - prev, 0))
            next_t = None if nxt is None else t_k + nxt
            qs.append({"episode": e["episode_index"], "t_k": t_k, "tau_sys": tau, "t_win": t_win, "prev_t_k": prev_t, "next_t_k": next_t, "packet": packet, "horizon": horizon})
    return qs


@pytest.mark.parametrize("hz", ["10", "12.5"])
def test_rust_and_python_loaders_agree(built, hz, tmp_path):
    root = built[hz]
    ds = Dataset(str(root))
    qs = queries_for(ds)[::3]
    rust = observe(root, qs, tmp_path)
    assert len(rust) == len(qs) > 100
    episodes = {}
    for q, r in zip(qs, rust):
        ep = episodes.setdefault(q["episode"], ds.episode(q["episode"]))
        o = ep.observation(q["t_k"], q["tau_sys"], q["t_win"], prev_t_k=q["prev_t_k"], next_t_k=q["next_t_k"], packet=q["packet"], horizon=q["horizon"])
        at = json.dumps(q)
        assert (o.t_k, o.tbar) == (r["t_k"], r["tbar"]), at
        # Rust sends sha256 digests of the little-endian float32 bytes: a bit-exact comparison.
        assert digest(o.audio_window) == r["audio_window"], at
        assert digest(o.packets) == r["packets"], at
        assert o.packet_samples == r["packet_samples"], at
        assert digest(o.future_audio) == r["future_audio"], at
        assert digest(o.actions) == r["actions"], at
        assert o.action_valid.tolist() == r["action_valid"], at
        assert np.array_equal(o.state, np.asarray(r["state"], np.float32)), at
        assert [[k, hashlib.sha256(b).hexdigest()] for k, b in o.frames] == r["frames"], at
        assert o.instruction == r["instruction"], at


@pytest.mark.parametrize("hz", ["10", "12.5"])
def test_observation_follows_the_equations_at_every_edge(built, hz):
    ds = Dataset(str(built[hz]))
    f_c = Fraction(hz)
    for e in ds.episodes:
        ep = ds.episode(e["episode_index"])
        T, audio = e["num_steps"], ep.audio
        n = lambda t: int(t * 16000 / f_c)  # noqa: E731  exact: Fraction arithmetic
        assert len(audio) == n(T) == e["num_samples"]
        assert ep.boundaries.tolist() == [n(t) for t in range(T + 1)]
        for t_k, tau, t_win in [(0, 0, "4"), (2, 5, "4"), (T - 1, 0, "4"), (T - 1, 3, "0.5"), (T // 2, 1, "10"), (1, 0, "0.001")]:
            o = ep.observation(t_k, tau, t_win)
            tbar = max(0, t_k - tau)
            assert o.tbar == tbar
            n_win = int(Fraction(t_win) * 16000)
            assert len(o.audio_window) == n_win == window_samples(t_win)
            for i in [0, n_win // 2, n_win - 1]:
                idx = n(tbar) - n_win + 1 + i
                want = audio[idx] if idx >= 0 else 0.0
                assert o.audio_window[i] == want, (t_k, tau, t_win, i)
            # Zero padding exactly where the index is negative.
            pad = max(0, n_win - 1 - n(tbar))
            assert not o.audio_window[:pad].any()
            # Streaming: samples since the previous delayed boundary, n_prev + 1 ..= n_now.
            prev = max(0, t_k - 1 - tau)
            start = 0 if t_k == 0 else n(prev) + 1
            want_new = audio[start : n(tbar) + 1] if start <= n(tbar) else audio[:0]
            assert o.packet_samples == len(want_new)
            assert np.array_equal(o.packets.reshape(-1)[: len(want_new)], want_new)
            # Action chunk of H from t_k, padded past the end.
            assert o.actions.shape[0] == 32
            assert o.action_valid.sum() == min(32, T - t_k)


def test_a_step_or_episode_outside_the_dataset_is_an_error_naming_the_range(built, tmp_path):
    ds = Dataset(str(built["10"]))
    e = ds.episodes[0]
    ep = ds.episode(e["episode_index"])
    T = e["num_steps"]
    for bad in [T, T + 1000, -5]:
        with pytest.raises(IndexError, match=f"is not one of its steps 0..{T - 1}"):
            ep.observation(bad)
    with pytest.raises(KeyError, match="episode indices are"):
        ds.episode(10**9)
    # The Rust loader (observe) refuses the same, naming the range.
    for bad in [T, -5]:
        q = tmp_path / "q.json"
        q.write_text(json.dumps([{"episode": e["episode_index"], "t_k": bad}]))
        r = subprocess.run([binary(), "observe", str(built["10"]), "--queries", str(q)], capture_output=True, text=True)
        assert r.returncode != 0 and "t_k" in r.stderr, r.stderr


def test_augmentation_is_seeded_and_in_range(built):
    ep = Dataset(str(built["10"])).episode(0)
    a = ep.observation(30, 0, "4", augment=Augment(seed=5)).audio_window
    b = ep.observation(30, 0, "4", augment=Augment(seed=5)).audio_window
    c = ep.observation(30, 0, "4", augment=Augment(seed=6)).audio_window
    clean = ep.observation(30, 0, "4").audio_window
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, clean)
    _, snr, gain = Augment(seed=5).apply(clean)
    assert 0 <= snr <= 20 and -6 <= gain <= 6


def test_vsla_dataset_works_without_torch(built):
    assert "torch" not in sys.modules
    d = VSLADataset(str(built["10"]), tau_sys=2, t_win=1, stride=4, augment_seed=1)
    assert len(d) == sum(-(-e["num_steps"] // 4) for e in d.ds.episodes)
    s = d[7]
    assert s["audio_window"].shape == (16000,) and s["actions"].shape == (32, 7) and len(s["frames"]) == 2
    assert "torch" not in sys.modules


def test_sync_verdicts_are_read_and_flagged_episodes_can_be_dropped(built, monkeypatch):
    ds = Dataset(str(built["10"]))
    v = ds.sync_verdicts()
    assert sorted(v) == sorted(e["episode_index"] for e in ds.episodes)
    assert set(v.values()) <= {"in_sync", "out_of_sync", "inconclusive"}
    # The reference pack is in sync by construction: nothing to drop here.
    assert "out_of_sync" not in v.values()
    full = VSLADataset(str(built["10"]), stride=4)
    assert len(VSLADataset(str(built["10"]), stride=4, drop_out_of_sync=True)) == len(full)
    # A flagged episode leaves the index, and only that one.
    bad = ds.episodes[1]
    monkeypatch.setattr(Dataset, "sync_verdicts", lambda self: {**v, bad["episode_index"]: "out_of_sync"})
    d = VSLADataset(str(built["10"]), stride=4, drop_out_of_sync=True)
    assert len(d) == len(full) - (-(-bad["num_steps"] // 4))
    assert all(i != bad["episode_index"] for i, _ in d.index)


def test_shards_read_without_custom_code(built):
    import duckdb
    import polars as pl
    import pyarrow.parquet as pq
    import datasets as hf

    root = built["10"]
    m = json.loads((root / "dataset.json").read_text())
    steps = [str(root / s["steps"]["path"]) for s in m["shards"]]
    episodes = [str(root / s["episodes"]["path"]) for s in m["shards"]]
    total_steps = sum(e["num_steps"] for e in m["episodes"])
    # pyarrow
    t = pq.read_table(steps[0])
    assert str(t.schema.field("action").type) == "fixed_size_list<item: float>[7]"
    assert sum(pq.ParquetFile(p).metadata.num_rows for p in steps) == total_steps
    e = pq.read_table(episodes[0])
    assert len(e.column("audio")[0]) == e.column("num_samples")[0].as_py()
    # polars
    df = pl.read_parquet(steps)
    assert df.height == total_steps and df.schema["observation.state"] == pl.Array(pl.Float32, 8)
    assert (df["audio_end"] - df["audio_start"]).min() == 1600
    # duckdb
    n, s = duckdb.sql(f"select count(*), sum(audio_end - audio_start) from read_parquet({steps!r})").fetchall()[0]
    assert n == total_steps and s == sum(e["num_samples"] for e in m["episodes"])
    assert duckdb.sql(f"select min(len(audio) = num_samples) from read_parquet({episodes!r})").fetchall()[0][0]
    # Hugging Face datasets: views come back as Image, tensors as fixed-length lists.
    ds = hf.Dataset.from_parquet(steps)
    assert ds.num_rows == total_steps
    assert isinstance(ds.features["observation.image"], hf.Image)
    assert ds.features["action"] == hf.List(hf.Value("float32"), length=7)
    img = ds[0]["observation.image"]
    assert img.size == (128, 128)
    ep = hf.Dataset.from_parquet(episodes)
    assert ep.num_rows == len(m["episodes"]) and len(ep[0]["audio"]) == ep[0]["num_samples"]


def test_dataset_json_follows_its_schema(built):
    import jsonschema

    schema = json.loads((REPO / "schemas" / "dataset.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    for root in built.values():
        doc = json.loads((root / "dataset.json").read_text())
        jsonschema.validate(doc, schema)
        doc["episodes"][0]["extra"] = 1
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(doc, schema)


def test_droid_and_fractal_style_proprioception_is_found_and_concatenated_in_order():
    import pyarrow as pa
    from openx_sound.loader import Episode

    def episode(columns):
        steps = pa.table(columns)
        return Episode(entry={"num_steps": 2, "episode_index": 0}, num=10, den=1,
                       audio=np.zeros(3200, dtype=np.float32), boundaries=np.array([0, 1600, 3200]),
                       instruction=None, steps=steps, row=pa.table({"x": [0]}))

    droid = episode({
        "observation.joint_position": pa.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]], type=pa.list_(pa.float32())),
        "observation.cartesian_position": pa.array([[9.0] * 6, [9.0] * 6], type=pa.list_(pa.float32())),
        "observation.gripper_position": pa.array([[0.5], [0.25]], type=pa.list_(pa.float32())),
    })
    o = droid.observation(t_k=1)
    assert o.state.tolist() == [3.0, 4.0, 5.0, 0.25]
    # Named columns win, as a list or a comma-separated string, in the order given.
    assert droid.observation(t_k=1, state_column=["observation.gripper_position", "observation.joint_position"]).state.tolist() == [0.25, 3.0, 4.0, 5.0]
    assert droid.observation(t_k=0, state_column="observation.cartesian_position").state.tolist() == [9.0] * 6
    fractal = episode({
        "observation.base_pose_tool_reached": pa.array([[1.0] * 7, [2.0] * 7], type=pa.list_(pa.float32())),
        "observation.gripper_closed": pa.array([[0.0], [1.0]], type=pa.list_(pa.float32())),
    })
    assert fractal.observation(t_k=1).state.tolist() == [2.0] * 7 + [1.0]


def test_a_dataset_naming_files_outside_its_folder_is_refused_by_both_loaders(built, tmp_path):
    import shutil
    for bad, why in [("../../../etc/passwd", "leads out"), ("/etc/passwd", "absolute"), ("link/passwd", "symlink")]:
        root = tmp_path / f"copy{abs(hash(bad))}"
        shutil.copytree(built["10"], root)
        (root / "link").symlink_to("/etc")
        m = json.loads((root / "dataset.json").read_text())
        m["shards"][0]["steps"]["path"] = bad
        (root / "dataset.json").write_text(json.dumps(m))
        with pytest.raises(ValueError, match=why):
            Dataset(str(root))
        r = subprocess.run([binary(), "validate", str(root)], capture_output=True, text=True)
        assert r.returncode == 2 and "shards[0].steps.path" in r.stdout and why in r.stdout, r.stdout


def _copy(built, tmp_path, name):
    import shutil
    root = tmp_path / name
    shutil.copytree(built["10"], root)
    return root


def test_a_fifo_among_the_shards_is_refused_not_waited_on(built, tmp_path):
    import os
    root = _copy(built, tmp_path, "fifo")
    m = json.loads((root / "dataset.json").read_text())
    shard = root / m["shards"][0]["steps"]["path"]
    shard.unlink()
    os.mkfifo(shard)
    ds = Dataset(str(root))
    with pytest.raises(ValueError, match="not a regular file"):
        ds.episode(m["episodes"][0]["episode_index"])
    # dataset.json itself as a FIFO: refused at once too.
    (root / "dataset.json").unlink()
    os.mkfifo(root / "dataset.json")
    with pytest.raises(ValueError, match="not a regular file"):
        Dataset(str(root))


def test_the_row_read_is_the_episode_asked_for(built, tmp_path):
    root = _copy(built, tmp_path, "rows")
    m = json.loads((root / "dataset.json").read_text())
    first = m["episodes"][0]["episode_index"]
    for key, value, why in [
        ("shard", -1, "not an index"),
        ("shard", True, "not an index"),
        ("row_group", 1000, "not an index"),
        ("num_steps", m["episodes"][0]["num_steps"] + 1, "num_steps"),
        ("num_samples", 7, "num_samples"),
    ]:
        bad = json.loads(json.dumps(m))
        bad["episodes"][0][key] = value
        (root / "dataset.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=why):
            Dataset(str(root)).episode(first)
    # Another episode's row group: its episode_index tells.
    same_shard = [e for e in m["episodes"] if e["shard"] == m["episodes"][0]["shard"]]
    if len(same_shard) > 1:
        bad = json.loads(json.dumps(m))
        bad["episodes"][0]["row_group"] = same_shard[1]["row_group"]
        (root / "dataset.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match="episode_index"):
            Dataset(str(root)).episode(first)


def test_a_flipped_byte_in_a_shard_is_caught_before_audio_is_returned(built, tmp_path):
    root = _copy(built, tmp_path, "flip")
    m = json.loads((root / "dataset.json").read_text())
    e = m["episodes"][3]
    path = root / m["shards"][e["shard"]]["episodes"]["path"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256"):
        Dataset(str(root)).episode(e["episode_index"])
