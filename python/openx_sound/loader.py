"""Episodes, steps and the VSLA observation of docs/time.md, read from the Parquet shards.

The index rules mirror openx-sound's `time.rs` exactly (integer arithmetic, no float
accumulation): n_t = floor(t * 16000 / f_c) with f_c = num/den, tbar = max(0, t_k - tau_sys),
N_win = floor(16000 * T_win), A[i] = audio[n_tbar - N_win + 1 + i] (0 before the start).
"""
from __future__ import annotations

import hashlib
import json
import os
import stat
from dataclasses import dataclass, field
from fractions import Fraction
from typing import List, Optional, Tuple

import numpy as np
import pyarrow.parquet as pq

SAMPLE_RATE = 16000


def window_samples(t_win) -> int:
    """N_win = floor(16000 * T_win), with T_win taken as the exact decimal it was written as."""
    return int(Fraction(str(t_win)) * SAMPLE_RATE)


@dataclass
class Augment:
    """Seeded training augmentation: white noise at an SNR drawn from `snr_db`, then a gain from `gain_db`."""

    seed: int
    snr_db: Tuple[float, float] = (0.0, 20.0)
    gain_db: Tuple[float, float] = (-6.0, 6.0)

    def apply(self, x: np.ndarray) -> Tuple[np.ndarray, float, float]:
        rng = np.random.default_rng(self.seed)
        snr = rng.uniform(*self.snr_db)
        gain = rng.uniform(*self.gain_db)
        power = float(np.mean(x.astype(np.float64) ** 2)) if x.size else 0.0
        sigma = np.sqrt(power / 10 ** (snr / 10))
        y = (x + sigma * rng.standard_normal(x.shape)) * 10 ** (gain / 20)
        return y.astype(np.float32), snr, gain


@dataclass
class Observation:
    t_k: int
    tbar: int
    frames: List[Tuple[str, bytes]]
    state: Optional[np.ndarray]
    instruction: Optional[str]
    audio_window: np.ndarray
    packets: np.ndarray  # [num_packets, L]
    packet_samples: int
    future_audio: np.ndarray
    actions: np.ndarray  # [H, action_dim]
    action_valid: np.ndarray  # [H] bool


# Where episodes keep proprioception, by dataset family (the Rust loader's STATE_GROUPS):
# the first group whose first column the steps table has is the state, its columns that
# exist concatenated in this order. `state_column` overrides it: one name, a
# comma-separated string or a list.
STATE_GROUPS = [
    ["observation.state"],
    ["observation.robot_state"],
    ["observation.joint_states"],
    ["observation.robot_obs"],
    ["observation.joint_position", "observation.gripper_position"],
    ["observation.base_pose_tool_reached", "observation.gripper_closed"],
    ["observation.gripper_pose", "observation.gripper_closed", "observation.gripper_distance"],
]


@dataclass
class Episode:
    entry: dict
    num: int
    den: int
    audio: np.ndarray
    boundaries: np.ndarray
    instruction: Optional[str]
    steps: "pyarrow.Table"  # noqa: F821
    row: "pyarrow.Table"  # noqa: F821
    _cache: dict = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.entry["num_steps"])

    def n(self, t: int) -> int:
        """Sample index of step t: floor(t * 16000 * den / num)."""
        return t * SAMPLE_RATE * self.den // self.num

    def _span(self, start: int, length: int) -> np.ndarray:
        out = np.zeros(length, dtype=np.float32)
        lo, hi = max(start, 0), min(start + length, len(self.audio))
        if hi > lo:
            out[lo - start : hi - start] = self.audio[lo:hi]
        return out

    def _column(self, name: str) -> Optional[np.ndarray]:
        if name not in self._cache:
            if name not in self.steps.column_names:
                self._cache[name] = None
            else:
                col = self.steps.column(name).combine_chunks()
                values = col.to_numpy(zero_copy_only=False)
                self._cache[name] = np.stack([np.asarray(v, dtype=np.float32).reshape(-1) for v in values]) if values.dtype == object else values.astype(np.float32).reshape(len(values), -1)
        return self._cache[name]

    def frames(self, t: int) -> List[Tuple[str, bytes]]:
        out = []
        for f in self.steps.schema:
            if str(f.type).startswith("struct<bytes"):
                out.append((f.name, self.steps.column(f.name)[t]["bytes"].as_py()))
        return out

    def _actions(self, column: Optional[str]) -> Optional[np.ndarray]:
        if column is not None:
            return self._column(column)
        if "action" in self.steps.column_names:
            return self._column("action")
        names = sorted(n for n in self.steps.column_names if n.startswith("action."))
        if not names:
            return None
        return np.concatenate([self._column(n) for n in names], axis=1)

    def observation(self, t_k: int, tau_sys: int = 0, t_win=4, prev_t_k: Optional[int] = "auto", next_t_k: Optional[int] = None,
                    packet: int = 640, horizon: int = 32, state_column: Optional[str] = None, action_column: Optional[str] = None,
                    augment: Optional[Augment] = None) -> Observation:
        if not 0 <= t_k < self.num_steps:
            # Never the last step silently: a t_k past the end is a bug in the caller.
            raise IndexError(f"episode {self.entry['episode_index']}: t_k = {t_k} is not one of its steps 0..{self.num_steps - 1} ({self.num_steps} steps)")
        last = max(self.num_steps - 1, 0)
        if prev_t_k == "auto":
            prev_t_k = t_k - 1 if t_k > 0 else None
        tbar = max(0, t_k - tau_sys)
        n_win = window_samples(t_win)
        window = self._span(self.n(tbar) - n_win + 1, n_win)
        if augment is not None:
            window, _, _ = augment.apply(window)
        start = 0 if prev_t_k is None else self.n(max(0, min(prev_t_k, last) - tau_sys)) + 1
        start = min(start, self.n(tbar) + 1)
        fresh = self._span(start, self.n(tbar) + 1 - start)
        packet = max(packet, 1)
        count = -(-len(fresh) // packet)
        packets = np.zeros((count, packet), dtype=np.float32)
        packets.reshape(-1)[: len(fresh)] = fresh
        nxt = min(t_k + 1 if next_t_k is None else next_t_k, last)
        n_next = max(self.n(max(0, nxt - tau_sys)), self.n(tbar))
        future = self._span(self.n(tbar) + 1, n_next - self.n(tbar))
        acts = self._actions(action_column)
        width = 0 if acts is None else acts.shape[1]
        actions = np.zeros((horizon, width), dtype=np.float32)
        valid = np.zeros(horizon, dtype=bool)
        for h in range(horizon):
            t = t_k + h
            if acts is not None and t <= last:
                actions[h] = acts[t]
                valid[h] = True
        names = self.steps.column_names
        if state_column is None:
            group = next((g for g in STATE_GROUPS if g[0] in names), [])
            columns = [c for c in group if c in names]
        elif isinstance(state_column, str):
            columns = [c.strip() for c in state_column.split(",")]
        else:
            columns = list(state_column)
        parts = [self._column(c) for c in columns]
        state = None if not parts or any(p is None for p in parts) else np.concatenate([p[tbar] for p in parts])
        return Observation(t_k, tbar, self.frames(tbar), state, self.instruction, window, packets, len(fresh), future, actions, valid)


# dataset.json holds ~1 KB an episode: a million episodes fit.
MAX_DATASET_JSON_BYTES = 2 << 30


def _open_regular(path: str, max_bytes: int):
    """`path` opened for reading only if it is a regular file of at most `max_bytes`: a FIFO
    planted among a dataset's files would block the open forever, and a device such as
    /dev/zero never ends. The type is checked before the open (stat never blocks) and again
    on the opened file."""
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: not a regular file (a FIFO, device or folder)")
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{path}: not a regular file (a FIFO, device or folder)")
        if st.st_size > max_bytes:
            raise ValueError(f"{path}: {st.st_size} bytes, above the {max_bytes} such a file can hold")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _row_group(path: str, rg: int, size: int):
    with _open_regular(path, size) as f:
        return pq.ParquetFile(f).read_row_group(rg)


def _index(e: dict, key: str, bound: int, where: str) -> int:
    """A non-negative integer below `bound` that dataset.json gives in `key` (never -1, which
    Python would read from the end, nor a bool or a float)."""
    v = e.get(key)
    if type(v) is not int or not 0 <= v < bound:
        raise ValueError(f"{where}: {key} {v!r} is not an index from 0 to {bound - 1}")
    return v


def _sha256(path: str, size: int) -> str:
    h = hashlib.sha256()
    with _open_regular(path, size) as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _confined(root: str, rel: str, field: str) -> str:
    """root/rel for a path dataset.json names: a downloaded dataset is untrusted input, so an
    absolute path, a `..` or a symlink leading out of root is refused, naming the field."""
    where = f"{os.path.join(root, 'dataset.json')}: {field} {rel!r}"
    if not rel or os.path.isabs(rel):
        raise ValueError(f"{where} is empty or absolute: a dataset's files are named inside its folder")
    if ".." in rel.replace("\\", "/").split("/"):
        raise ValueError(f"{where} leads out of the dataset's folder (`..`)")
    path = os.path.join(root, rel)
    real_root = os.path.realpath(root)
    if os.path.commonpath([os.path.realpath(path), real_root]) != real_root:
        raise ValueError(f"{where} leads out of the dataset's folder through a symlink")
    return path


class Dataset:
    """An OpenX-Sound dataset directory (the one holding dataset.json)."""

    def __init__(self, root: str, verify: bool = True):
        """`verify` (on by default): each shard's two files are checked against the sha256
        dataset.json records the first time an episode of it is read, so a damaged or
        altered shard is an error naming the file, never audio returned from it."""
        self.root = root
        with _open_regular(os.path.join(root, "dataset.json"), MAX_DATASET_JSON_BYTES) as f:
            self.manifest = json.load(f)
        for i, shard in enumerate(self.manifest["shards"]):
            for part in ("steps", "episodes"):
                _confined(root, shard[part]["path"], f"shards[{i}].{part}.path")
        self.episodes = self.manifest["episodes"]
        self._by_index = {}
        for i, e in enumerate(self.episodes):
            if e["episode_index"] in self._by_index:
                raise ValueError(f"{os.path.join(root, 'dataset.json')}: episodes[{i}] repeats episode_index {e['episode_index']}")
            self._by_index[e["episode_index"]] = e
        self.verify = verify
        self._checked = {}

    def _check_shard(self, i: int) -> None:
        if not self.verify or i in self._checked:
            if self._checked.get(i) is not None:
                raise ValueError(self._checked[i])
            return
        shard = self.manifest["shards"][i]
        for part in ("steps", "episodes"):
            f = shard[part]
            path = os.path.join(self.root, f["path"])
            sha = _sha256(path, f["bytes"])
            if sha != f["sha256"]:
                self._checked[i] = (
                    f"{path}: sha256 {sha} is not the {f['sha256']} dataset.json records: "
                    "the file was damaged or changed after the build"
                )
                raise ValueError(self._checked[i])
        self._checked[i] = None

    def __len__(self) -> int:
        return len(self.episodes)

    def sync_verdicts(self) -> dict:
        """episode_index -> the build's sync-check verdict ("in_sync", "out_of_sync",
        "inconclusive", or None where no check ran). Reads two small columns per shard."""
        out = {}
        for shard in self.manifest["shards"]:
            path = os.path.join(self.root, shard["episodes"]["path"])
            with _open_regular(path, shard["episodes"]["bytes"]) as f:
                names = pq.ParquetFile(f).schema_arrow.names
                cols = ["episode_index"] + (["sync_verdict"] if "sync_verdict" in names else [])
                f.seek(0)
                t = pq.read_table(f, columns=cols)
            verdicts = t.column("sync_verdict").to_pylist() if len(cols) == 2 else [None] * t.num_rows
            out.update(zip(t.column("episode_index").to_pylist(), verdicts))
        return out

    def episode(self, episode_index: int) -> Episode:
        e = self._by_index.get(episode_index)
        if e is None:
            known = sorted(self._by_index)
            span = f"{known[0]}..{known[-1]} ({len(known)} episodes)" if known else "none"
            raise KeyError(f"no episode {episode_index} in {self.root}: episode indices are {span}")
        where = f"{os.path.join(self.root, 'dataset.json')}: episode {episode_index}"
        i = _index(e, "shard", len(self.manifest["shards"]), where)
        shard = self.manifest["shards"][i]
        rg = _index(e, "row_group", shard["episodes"]["row_groups"], where)
        self._check_shard(i)
        row = _row_group(os.path.join(self.root, shard["episodes"]["path"]), rg, shard["episodes"]["bytes"])
        steps = _row_group(os.path.join(self.root, shard["steps"]["path"]), rg, shard["steps"]["bytes"])
        audio = np.asarray(row.column("audio")[0].values.to_numpy(zero_copy_only=False), dtype=np.float32)
        boundaries = np.asarray(row.column("audio_boundaries")[0].values.to_numpy(zero_copy_only=False), dtype=np.int64)
        # The row read must be the episode asked for, with what dataset.json says it holds.
        held = {
            "episode_index": int(row.column("episode_index")[0].as_py()),
            "num_steps": steps.num_rows,
            "num_samples": len(audio),
        }
        for key, value in held.items():
            if value != e[key]:
                raise ValueError(f"{where}: the shard holds {key} {value}, dataset.json says {e[key]}")
        num = int(row.column("control_hz_num")[0].as_py())
        den = int(row.column("control_hz_den")[0].as_py())
        return Episode(e, num, den, audio, boundaries, row.column("instruction")[0].as_py(), steps, row)
