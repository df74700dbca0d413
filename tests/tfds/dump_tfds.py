#!/usr/bin/env python3
"""Dump what TensorFlow Datasets decodes from a TFDS build, in the canonical form of `openx-sound dump`.

One JSON line per episode (splits in dataset_info order, records in file order): per feature
key the value count, the storage type, sha256 of the canonical little-endian bytes, and the
first values. Images are read undecoded (SkipDecoding) so their bytes can be hashed, and the
first frame is also decoded by TensorFlow to compare pixel means.

Canonical bytes (must match `Values::canonical_bytes` in src/model.rs):
  floats with encoding none -> float32 LE;  bytes/zlib float64 -> float64 LE
  bool and ints             -> int64 LE;    uint64 -> uint64 LE
  text, strings, images     -> for each entry: u64 LE length, then the bytes

Usage: python dump_tfds.py VERSION_DIR > out.jsonl   (needs tensorflow-cpu, tensorflow-datasets)
"""
import hashlib
import json
import os
import struct
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
import tensorflow_datasets as tfds  # noqa: E402


def leaves(node, prefix="", per_step=False):
    """(key, per_step, kind, dtype, encoding) for every leaf of a features.json node."""
    if "featuresDict" in node:
        for name, child in node["featuresDict"]["features"].items():
            yield from leaves(child, f"{prefix}/{name}" if prefix else name, per_step)
    elif "sequence" in node:
        yield from leaves(node["sequence"]["feature"], prefix, True)
    elif "tensor" in node:
        t = node["tensor"]
        yield prefix, per_step, "tensor", t["dtype"], t.get("encoding", "none")
    elif "image" in node:
        yield prefix, per_step, "image", node["image"]["dtype"], "none"
    elif "text" in node:
        yield prefix, per_step, "text", "string", "none"
    elif "classLabel" in node:
        yield prefix, per_step, "class_label", "int64", "none"


def nested_set(d, path, value):
    for p in path[:-1]:
        d = d.setdefault(p, {})
    d[path[-1]] = value


def get(d, key):
    # Walk the nested dict by the schema path; names may contain "/", so try longest matches.
    parts = key.split("/")
    i = 0
    while i < len(parts):
        for j in range(len(parts), i, -1):
            k = "/".join(parts[i:j])
            if isinstance(d, dict) and k in d:
                d = d[k]
                i = j
                break
        else:
            raise KeyError(key)
    return d


def canonical(kind, dtype, encoding, values):
    if kind in ("image", "text") or dtype == "string":
        out = b"".join(struct.pack("<Q", len(v)) + bytes(v) for v in values)
        return out, "bytes"
    arr = np.asarray(values)
    if dtype.startswith("float"):
        if encoding != "none" and dtype == "float64":
            return arr.astype("<f8").tobytes(), "float64"
        return arr.astype("<f4").tobytes(), "float32"
    if dtype == "uint64":
        return arr.astype("<u8").tobytes(), "uint64"
    return arr.astype("<i8").tobytes(), "int64"


def main(path):
    features = json.load(open(os.path.join(path, "features.json")))
    schema = sorted(leaves(features))
    steps_key = None
    for name, child in features["featuresDict"]["features"].items():
        if "sequence" in child:
            steps_key = name
    decoders = {}
    for key, per_step, kind, _, _ in schema:
        if kind == "image":
            rel = key[len(steps_key) + 1:] if per_step else key
            path_parts = ([steps_key] if per_step else []) + rel.split("/")
            nested_set(decoders, path_parts, tfds.decode.SkipDecoding())
    builder = tfds.builder_from_directory(path)
    for split in builder.info.splits.keys():
        ds = builder.as_dataset(split=split, shuffle_files=False, decoders=decoders)
        for index, ep in enumerate(tfds.as_numpy(ds)):
            steps = list(ep[steps_key]) if steps_key else []
            feats = {}
            for key, per_step, kind, dtype, encoding in schema:
                if per_step:
                    rel = key[len(steps_key) + 1:]
                    vals = [get(s, rel) for s in steps]
                    if kind in ("image", "text") or dtype == "string":
                        flat = vals
                    else:
                        flat = np.asarray(vals).reshape(-1) if vals else np.zeros(0)
                else:
                    v = get(ep, key)
                    flat = [v] if kind in ("image", "text") or dtype == "string" else np.asarray(v).reshape(-1)
                raw, storage = canonical(kind, dtype, encoding, flat)
                entry = {"count": len(flat), "storage": storage, "sha256": hashlib.sha256(raw).hexdigest()}
                if storage == "bytes":
                    if kind == "image" and len(flat):
                        raw0 = bytes(flat[0])
                        if raw0[:3] == b"\xff\xd8\xff":
                            # The accurate integer IDCT (libjpeg's default); TF's default
                            # "fast" IDCT is biased by about one grey level.
                            img = tf.io.decode_jpeg(raw0, channels=3, dct_method="INTEGER_ACCURATE").numpy()
                        else:
                            img = tf.io.decode_png(raw0, channels=3).numpy()
                        entry["first_frame"] = {"width": int(img.shape[1]), "height": int(img.shape[0]), "mean": float(img.mean())}
                    elif len(flat):
                        entry["first"] = bytes(flat[0]).decode("utf-8", "replace")
                else:
                    entry["head"] = [v.item() for v in np.asarray(flat)[:8]]
                feats[key] = entry
            print(json.dumps({"split": split, "index": index, "num_steps": len(steps), "features": feats}, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1])
