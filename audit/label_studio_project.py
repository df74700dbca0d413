#!/usr/bin/env python3
"""Creates an audit's Label Studio project: its labeling config, a Local Files storage that
serves the audit's `media/` folder (and nothing else: `key.json` stays out of reach), and its
tasks.

Label Studio must run with local file serving on and its document root at the audit folder:

    LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED=true \\
    LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=/abs/path/to/audit \\
    label-studio start

then

    python3 audit/label_studio_project.py /abs/path/to/audit --url http://localhost:8080 --token TOKEN

TOKEN is the account's legacy API token (Account & Settings, or `--user-token` at start;
Label Studio 1.23 needs LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN=true for it). Label Studio serves
a local file only when it lies under a project's Local Files storage, so the storage is what
makes the videos and pictures play. It is never synced: tasks come from tasks.json, which
names each item's media. Only the Python standard library is used.
"""

import argparse
import json
import sys
import urllib.error
import urllib.request
from pathlib import Path


def api(base, token, method, path, body=None):
    req = urllib.request.Request(
        base.rstrip("/") + path,
        method=method,
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": f"Token {token}", "Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            text = r.read()
            return json.loads(text) if text else None
    except urllib.error.HTTPError as e:
        sys.exit(f"Label Studio refused {method} {path} ({e.code}): {e.read().decode(errors='replace')[:2000]}")
    except urllib.error.URLError as e:
        sys.exit(f"cannot reach Label Studio at {base}: {e.reason}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("audit", type=Path, help="the audit folder (openx-sound audit --out)")
    p.add_argument("--url", default="http://localhost:8080", help="Label Studio's address")
    p.add_argument("--token", required=True, help="the account's legacy API token")
    p.add_argument("--title", help="project title [default: audit <audit_id>]")
    a = p.parse_args()
    audit = a.audit.resolve()
    try:
        key = json.loads((audit / "key.json").read_text())
        config = (audit / "label-studio/config.xml").read_text()
        tasks = json.loads((audit / "label-studio/tasks.json").read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"{audit} is not an openx-sound audit folder: {e}")
    media = audit / "media"
    if not media.is_dir():
        sys.exit(f"{media} does not exist: run openx-sound audit first")
    project = api(a.url, a.token, "POST", "/api/projects",
                  {"title": a.title or f"audit {key['audit_id']}", "label_config": config})
    pid = project["id"]
    # The storage at media/, never the audit root: key.json must not be served.
    storage = api(a.url, a.token, "POST", "/api/storages/localfiles", {
        "project": pid,
        "title": "openx-sound audit media",
        "path": str(media),
        "use_blob_urls": False,
    })
    imported = api(a.url, a.token, "POST", f"/api/projects/{pid}/import", tasks)
    count = imported.get("task_count") if isinstance(imported, dict) else None
    if count != len(tasks):
        sys.exit(f"imported {count} tasks of {len(tasks)}: {imported}")
    print(json.dumps({"project": pid, "storage": storage["id"], "tasks": count,
                      "url": f"{a.url.rstrip('/')}/projects/{pid}/data"}))


if __name__ == "__main__":
    main()
