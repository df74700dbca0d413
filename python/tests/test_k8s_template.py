"""The shipped Kubernetes Indexed Job template, run as its pods would be.

No cluster runs here, so the test plays the Job controller: it reads the manifest we ship,
checks the fields the build depends on, then runs each container's own command, script and
environment with JOB_COMPLETION_INDEX set per pod (all pods at once, as `parallelism`
allows), retries one failed index on its own (as `backoffLimitPerIndex` does), runs the
finalize Job, and compares the tree with a one-process build. The build has skipped
episodes and an unreadable source record, so the scripts' handling of exit status 1 is
what decides whether the Job succeeds.
"""
import filecmp
import json
import os
import pathlib
import shlex
import shutil
import struct
import subprocess

import yaml

from conftest import REPO, binary

TEMPLATE = REPO / "pipelines" / "k8s" / "build-indexed-job.yaml"



def jobs():
    docs = [d for d in yaml.safe_load_all(TEMPLATE.read_text()) if d]
    assert [d["kind"] for d in docs] == ["Job", "Job"]
    return docs


def container(job):
    [c] = job["spec"]["template"]["spec"]["containers"]
    return c


def mount(job, c):
    """The data volume's mount path; the claim it mounts."""
    [m] = c["volumeMounts"]
    [v] = [v for v in job["spec"]["template"]["spec"]["volumes"] if v["name"] == m["name"]]
    return m["mountPath"], v["persistentVolumeClaim"]["claimName"]


def invocation(c):
    """The openx-sound command line in a container's shell script."""
    assert c["command"] == ["/bin/sh", "-c"]
    [line] = [l for l in c["args"][0].splitlines() if l.startswith("openx-sound ")]
    return shlex.split(line)


def test_template_fields_agree():
    build, finalize = jobs()
    spec = build["spec"]
    c = container(build)
    env = {e["name"]: e["value"] for e in c["env"]}
    assert spec["completionMode"] == "Indexed"
    # The count is not in a pod's environment: OXS_WORKERS must carry the same number.
    assert spec["completions"] == spec["parallelism"] == int(env["OXS_WORKERS"])
    assert spec["backoffLimitPerIndex"] >= 1
    assert build["spec"]["template"]["spec"]["restartPolicy"] == "Never"
    argv = invocation(c)
    assert argv[:2] == ["openx-sound", "build"] and "--worker" not in argv
    # Both Jobs read the same manifest on the same claim.
    (path, claim), (fpath, fclaim) = mount(build, c), mount(finalize, container(finalize))
    assert (path, claim) == (fpath, fclaim)
    manifest = argv[argv.index("--manifest") + 1]
    assert manifest.startswith(path + "/")
    f = invocation(container(finalize))
    assert "--finalize" in f and f[f.index("--manifest") + 1] == manifest


def pod(c, data_path: str, volume: pathlib.Path):
    """A container's command on this machine: our binary, the volume at a temp dir."""
    script = "\n".join(
        shlex.quote(binary()) + l[len("openx-sound"):] if l.startswith("openx-sound ") else l
        for l in c["args"][0].splitlines()
    ).replace(data_path + "/", f"{volume}/")
    # The image's runtime path does not exist here; the binary finds ours without it.
    env = {e["name"]: e["value"] for e in c.get("env", []) if e["name"] != "ORT_DYLIB_PATH"}
    return [*c["command"], script], env


def test_indexed_job_pods_then_finalize_equal_one_process_build(tmp_path):
    build, finalize = jobs()
    c = container(build)
    data_path, _ = mount(build, c)
    argv = invocation(c)
    manifest = pathlib.PurePosixPath(argv[argv.index("--manifest") + 1]).relative_to(data_path)
    # The sample with its first record corrupt (unreadable when planned), and the NaN test
    # pack, whose output is NaN above 4 Hz: the sample's episodes are skipped, ds_b's land.
    source = tmp_path / "source"
    shutil.copytree(REPO / "sample" / "oxs_tabletop" / "1.0.0", source)
    shard = source / "oxs_tabletop-train.tfrecord-00000-of-00002"
    b = bytearray(shard.read_bytes())
    b[12 + struct.unpack("<Q", b[:8])[0] // 2] ^= 0x55
    shard.write_bytes(b)
    # The RT-1-like generated test set, written by the binary as the Rust tests write it.
    subprocess.run([binary(), "make-sample", "--test-set", "ds_b", "--out", str(tmp_path / "fx")],
                   check=True, stdout=subprocess.DEVNULL)
    body = (
        f"version: 1\noutput: out\npipeline:\n  seed: 5\n  shard_mb: 3\n"
        f"  pack: {REPO / 'tests' / 'data' / 'packs' / 'nan-above-4hz'}\n"
        f"datasets:\n  - path: {source}\n    control_hz: 10\n    splits: [train, val]\n"
        f"  - path: {tmp_path / 'fx' / 'ds_b' / '1.0.0'}\n    control_hz: 3\n"
    )
    volume, single = tmp_path / "volume", tmp_path / "single"
    for d in (volume, single):
        (d / manifest).parent.mkdir(parents=True, exist_ok=True)
        (d / manifest).write_text(body)
    base = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OXS_", "JOB_"))}
    one = subprocess.run([binary(), "build", "--manifest", str(single / manifest), "-q"], env=base)
    assert one.returncode == 1, "episodes were skipped"

    cmd, env = pod(c, data_path, volume)
    # The one-off planning pod the template's header asks for: the pods' invocation, --plan-only.
    plan = [binary()] + [a.replace(data_path + "/", f"{volume}/") for a in argv[1:]] + ["--plan-only"]
    planned = subprocess.run(plan, env=base, capture_output=True, text=True)
    assert planned.returncode == 0 and "skipped while planning" in planned.stderr, planned.stderr
    n = build["spec"]["completions"]
    # Index 2 dies before writing (the test hook), the others finish.
    hook = {"OXS_TEST_ABORT_WORKER": "2", "OXS_TEST_ABORT_AFTER": "0"}
    pods = [
        subprocess.Popen(cmd, env={**base, **env, **hook, "JOB_COMPLETION_INDEX": str(i)},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(n)
    ]
    outs = [p.communicate() for p in pods]
    runs = [(p.returncode, o, e) for p, (o, e) in zip(pods, outs)]
    assert [i for i, (rc, _, _) in enumerate(runs) if rc != 0] == [2], runs
    fcmd, fenv = pod(container(finalize), data_path, volume)
    refused = subprocess.run(fcmd, env={**base, **fenv}, capture_output=True, text=True)
    assert refused.returncode != 0 and "not finished" in refused.stderr, refused.stderr
    # The controller retries index 2 alone, with the same environment.
    retry = subprocess.run(cmd, env={**base, **env, "JOB_COMPLETION_INDEX": "2"}, capture_output=True, text=True)
    assert retry.returncode == 0, retry.stderr
    runs[2] = (0, retry.stdout, retry.stderr)
    done = subprocess.run(fcmd, env={**base, **fenv}, capture_output=True, text=True)
    # Skipped episodes and the unreadable record are reported, and the Job still succeeds.
    assert done.returncode == 0, done.stderr
    assert "1 unreadable while planning" in done.stdout and "skipped while planning" in done.stderr

    # Reports hold each run's timings and memory, the plan cache names paths: the rest is
    # the dataset, and must be byte-identical.
    ignore = ["reports", "report.json", "report.html", ".openx-sound"]

    def same(d):
        _, mismatch, errors = filecmp.cmpfiles(d.left, d.right, d.common_files, shallow=False)
        assert not (d.left_only or d.right_only or mismatch or errors), (d.left, d.left_only, d.right_only, mismatch)
        for sub in d.subdirs.values():
            same(sub)

    same(filecmp.dircmp(single / "out", volume / "out", ignore=ignore))
    d = json.loads((volume / "out" / "dataset.json").read_text())
    shards = len(d["shards"])
    assert [(x["written"], x["skipped"], len(x["unreadable"])) for x in d["datasets"]] == [(0, 5, 1), (4, 0, 0)]
    # The pods whose shards hold the skipped episodes exited 1 inside the script, 0 outside.
    said = [i for i, (_, out, _) in enumerate(runs) if "finished with skipped episodes" in out]
    owners = sorted({i % n for i, s in enumerate(d["shards"]) if s["dataset"] == "oxs_tabletop"})
    assert said == owners, runs
    # More pods than shards: the ones without a shard say so, and leave no run report.
    assert 2 < shards < n
    idle = [i for i, (_, _, err) in enumerate(runs) if "has no shards to build" in err]
    assert idle == list(range(shards, n)), runs
    assert f"the plan has {shards} shards for {n} workers" in runs[n - 1][2]
    reports = sorted(p.name for p in (volume / "out" / "reports").glob("run-worker-*.json"))
    assert reports == [f"run-worker-{i:03}.json" for i in range(shards)]
