"""The audit's Label Studio project against a real Label Studio on 127.0.0.1.

Builds the embedded sample, makes an audit of it, starts Label Studio (from the venv given
as LS_VENV) on loopback with a fresh data dir, its document root at the audit folder, and
sets the project up with audit/label_studio_project.py as the README says (config, a Local
Files storage at media/, tasks); reads the tasks back, fetches one video and one picture
through Label Studio and checks key.json is not served; then annotates every task through
the API, exports the project as Label Studio writes it and scores that export with
`openx-sound audit score`. Run by scripts/test.sh from a pinned venv (about 1 GB).
"""

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BIN = os.environ["OXS_BIN"]
VENV = Path(os.environ["LS_VENV"])
TOKEN = "0123456789abcdef0123456789abcdef01234567"


def sh(*args, cwd=None):
    r = subprocess.run(args, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{args} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r.stdout


def api(port, method, path, body=None):
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}{path}",
        method=method,
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": f"Token {TOKEN}", "Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=60) as r:
        text = r.read()
        return r.status, (json.loads(text) if text else None)


def fetch(port, url):
    """(status, body) of a GET through Label Studio, logged in by the token."""
    req = urllib.request.Request(f"http://127.0.0.1:{port}{url}", headers={"Authorization": f"Token {TOKEN}"})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, b""


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main():
    work = Path(tempfile.mkdtemp(prefix="oxs-ls-"))
    manifest = work / "subset.yaml"
    manifest.write_text(
        f"version: 1\noutput: out\ndatasets:\n  - path: {REPO / 'sample/oxs_tabletop/1.0.0'}\n    control_hz: 10\n    splits: [train, val]\n"
    )
    sh(BIN, "build", "-q", "--manifest", str(manifest), "--jobs", "2")
    sh(BIN, "audit", "-q", "--dataset", str(work / "out"), "--out", str(work / "audit"), "--sample", "6")
    audit = work / "audit"
    key = json.loads((audit / "key.json").read_text())
    config = (audit / "label-studio/config.xml").read_text()
    tasks = json.loads((audit / "label-studio/tasks.json").read_text())

    port = free_port()
    env = dict(
        os.environ,
        LABEL_STUDIO_BASE_DATA_DIR=str(work / "ls-data"),
        LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN="true",
        LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED="true",
        LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=str(audit),
    )
    log = open(work / "ls.log", "w")
    server = subprocess.Popen(
        [str(VENV / "bin/label-studio"), "start", "--host", "127.0.0.1", "--port", str(port),
         "--no-browser", "--username", "admin@example.com", "--password", "audit-pass-1",
         "--user-token", TOKEN],
        env=env, stdout=log, stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.time() + 240
        while True:
            try:
                if urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5).status == 200:
                    break
            except Exception:
                pass
            if time.time() > deadline or server.poll() is not None:
                sys.exit("Label Studio did not start:\n" + (work / "ls.log").read_text()[-3000:])
            time.sleep(2)
        made = json.loads(sh(sys.executable, str(REPO / "audit/label_studio_project.py"), str(audit),
                             "--url", f"http://127.0.0.1:{port}", "--token", TOKEN))
        pid = made["project"]
        assert made["tasks"] == len(tasks), made
        _, listed = api(port, "GET", f"/api/tasks?project={pid}&page_size=1000")
        listed = listed["tasks"] if isinstance(listed, dict) else listed
        got = sorted(t["data"]["item_id"] for t in listed)
        assert got == sorted(i["item_id"] for i in key["items"]), got
        # The media play: Label Studio serves them under the storage, byte for byte.
        first = listed[0]["data"]
        for field, ext in (("video", "mp4"), ("picture", "png")):
            status, body = fetch(port, first[field])
            want = (audit / "media" / f"{first['item_id']}.{ext}").read_bytes()
            assert status == 200 and body == want, (field, first[field], status, len(body), len(want))
        # The key is outside every storage: never served.
        status, _ = fetch(port, "/data/local-files/?d=key.json")
        assert status in (403, 404), status
        # Annotate every task as a person would in the labeling config, then export.
        for t in listed:
            result = [
                {"from_name": "synchronized", "to_name": "video", "type": "choices", "value": {"choices": ["yes"]}},
                {"from_name": "relevant", "to_name": "video", "type": "choices", "value": {"choices": ["yes"]}},
                {"from_name": "notes", "to_name": "video", "type": "textarea", "value": {"text": ["fine"]}},
            ]
            status, _ = api(port, "POST", f"/api/tasks/{t['id']}/annotations", {"result": result})
            assert status == 201, status
        _, export = api(port, "GET", f"/api/projects/{pid}/export?exportType=JSON")
        assert len(export) == len(tasks), len(export)
        (work / "export.json").write_text(json.dumps(export))
        scored = json.loads(sh(BIN, "audit", "score", "--json", "--key", str(audit / "key.json"),
                               "--html", str(work / "score.html"), str(work / "export.json")))
        real = sum(1 for i in key["items"] if i["selected"] == "stratified")
        assert scored["synchronized"]["k"] == real and scored["synchronized"]["n"] == real, scored["synchronized"]
        assert len(scored["annotators"]) == 1
        print(f"Label Studio {pid}: project, media storage and {len(tasks)} tasks made by label_studio_project.py, read back; "
              f"a video and a picture served, key.json refused; "
              f"{len(export)} annotations exported and scored ({scored['annotators'][0]['annotator']}: "
              f"{scored['synchronized']['k']}/{scored['synchronized']['n']} synchronized)")
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    main()
