"""Loads an RLDS write-back with TensorFlow Datasets and compares it with its source build
and the OpenX-Sound dataset it came from: episode and step counts, every original feature,
and the audio (per step and whole) against the built tracks.

    python check_write_back.py WRITE_BACK_VERSION_DIR SOURCE_VERSION_DIR OPENX_SOUND_DATASET
"""

import glob
import sys

import numpy as np
import pyarrow.parquet as pq
import tensorflow_datasets as tfds


def tracks(root):
    out = {}
    for f in sorted(glob.glob(f"{root}/data/*/episodes-*.parquet")):
        for r in pq.read_table(f, columns=["source_sha256", "split", "audio", "audio_boundaries"]).to_pylist():
            out.setdefault(r["split"], []).append(r)
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b))


def main(back_dir, source_dir, dataset):
    back = tfds.builder_from_directory(back_dir)
    source = tfds.builder_from_directory(source_dir)
    built = tracks(dataset)
    episodes = steps = 0
    for split, rows in built.items():
        got = list(tfds.as_numpy(back.as_dataset(split=split)))
        src = list(tfds.as_numpy(source.as_dataset(split=split)))
        assert len(got) == len(rows), (split, len(got), len(rows))
        # The write-back holds the built episodes in order; match each to its source episode
        # by content (the source may hold more, when the manifest selected some).
        for g, r in zip(got, rows):
            audio = g.pop("audio")
            g_steps = g.pop("steps")
            match = [s for s in src if same({k: v for k, v in s.items() if k != "steps"}, g)
                     and len(list(s["steps"])) == len(list(g_steps))]
            assert match, f"{split}: no source episode has these features"
            want = np.asarray(r["audio"], dtype=np.float32)
            assert np.array_equal(audio, want)
            b = r["audio_boundaries"]
            src_steps = list(match[0]["steps"])
            for t, s in enumerate(g_steps):
                a = s.pop("audio")
                assert np.array_equal(a, want[b[t]:b[t + 1]]), (split, t)
                assert same(s, src_steps[t]), (split, t)
                steps += 1
            episodes += 1
    print(f"write-back loads with TFDS {tfds.__version__}: {episodes} episodes, {steps} steps, every original feature and the audio equal")


if __name__ == "__main__":
    main(*sys.argv[1:])
