"""The shipped Kubernetes Indexed Job template, run as its pods would be.

No cluster runs here, so the test plays the Job controller: it reads the manifest we ship,
checks the fields the build depends on, then runs each container's own command and
environment with JOB_COMPLETION_INDEX set per pod (all pods at once, as `parallelism`
allows), retries one failed index on its own (as `backoffLimitPerIndex` does), runs the
finalize Job, and compares the tree with a one-process build.
"""
import filecmp
import json
import os
import pathlib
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
    assert c["command"][:2] == ["openx-sound", "build"]
    # Both Jobs read the same manifest on the same claim.
    (path, claim), (fpath, fclaim) = mount(build, c), mount(finalize, container(finalize))
    assert (path, claim) == (fpath, fclaim)
    manifest = c["command"][c["command"].index("--manifest") + 1]
    assert manifest.startswith(path + "/")
    f = container(finalize)["command"]
    assert "--finalize" in f and f[f.index("--manifest") + 1] == manifest


def pod_command(c, data_path: str, volume: pathlib.Path):
    """A container's command on this machine: our binary, the volume at a temp dir."""
    cmd = [binary()] + [a.replace(data_path, str(volume)) for a in c["command"][1:]]
    # The image's runtime path does not exist here; the binary finds ours without it.
    env = {e["name"]: e["value"] for e in c.get("env", []) if e["name"] != "ORT_DYLIB_PATH"}
    return cmd, env


def test_indexed_job_pods_then_finalize_equal_one_process_build(tmp_path):
    build, finalize = jobs()
    c = container(build)
    data_path, _ = mount(build, c)
    manifest = pathlib.PurePosixPath(c["command"][c["command"].index("--manifest") + 1])
    body = (
        "version: 1\noutput: out\npipeline:\n  seed: 5\n  shard_mb: 1.5\n"
        f"datasets:\n  - path: {REPO / 'sample' / 'oxs_tabletop' / '1.0.0'}\n    control_hz: 10\n"
    )
    volume, single = tmp_path / "volume", tmp_path / "single"
    for d in (volume, single):
        (d / manifest.relative_to(data_path)).parent.mkdir(parents=True, exist_ok=True)
        (d / manifest.relative_to(data_path)).write_text(body)
    base = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OXS_TEST_"))}
    subprocess.run([binary(), "build", "--manifest", str(single / manifest.relative_to(data_path)), "-q"],
                   check=True, env=base)

    cmd, env = pod_command(c, data_path, volume)
    # The one-off planning pod the template's header asks for.
    subprocess.run([*cmd, "--plan-only"], check=True, env={**base, **env})
    n = build["spec"]["completions"]
    assert (volume / "out" / ".openx-sound" / "plan.json").is_file(), "the planning pod cached a plan"
    # Index 2 dies before writing (the test hook), the others finish.
    hook = {"OXS_TEST_ABORT_WORKER": "2", "OXS_TEST_ABORT_AFTER": "0"}
    pods = [
        subprocess.Popen(cmd, env={**base, **env, **hook, "JOB_COMPLETION_INDEX": str(i)},
                         stderr=subprocess.PIPE, text=True)
        for i in range(n)
    ]
    codes = [(p.wait(), p.stderr.read()) for p in pods]
    assert [i for i, (rc, _) in enumerate(codes) if rc != 0] == [2], codes
    fcmd, fenv = pod_command(container(finalize), data_path, volume)
    refused = subprocess.run(fcmd, env={**base, **fenv}, capture_output=True, text=True)
    assert refused.returncode != 0 and "not finished" in refused.stderr, refused.stderr
    # The controller retries index 2 alone, with the same environment.
    subprocess.run(cmd, check=True, env={**base, **env, "JOB_COMPLETION_INDEX": "2"})
    subprocess.run(fcmd, check=True, env={**base, **fenv})

    # Reports hold each run's timings and memory, the plan cache names paths: the rest is
    # the dataset, and must be byte-identical.
    ignore = ["reports", "report.json", "report.html", ".openx-sound"]
    cmp = filecmp.dircmp(single / "out", volume / "out", ignore=ignore)

    def same(d):
        _, mismatch, errors = filecmp.cmpfiles(d.left, d.right, d.common_files, shallow=False)
        assert not (d.left_only or d.right_only or mismatch or errors), (d.left, d.left_only, d.right_only, mismatch)
        for sub in d.subdirs.values():
            same(sub)

    same(cmp)
    # More pods than shards: the ones without a shard say so, and leave no run report.
    shards = len(json.loads((volume / "out" / "dataset.json").read_text())["shards"])
    assert 2 < shards < n
    idle = [i for i, (_, err) in enumerate(codes) if "has no shards to build" in err]
    assert idle == list(range(shards, n)), codes
    assert f"the plan has {shards} shards for {n} workers" in codes[n - 1][1]
    reports = sorted(p.name for p in (volume / "out" / "reports").glob("run-worker-*.json"))
    assert reports == [f"run-worker-{i:03}.json" for i in range(shards)]
