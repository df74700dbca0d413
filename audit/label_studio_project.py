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
import urllib.parse
import urllib.request
from pathlib import Path


# Label Studio's answers here are a project, a storage or an import summary: kilobytes. An
# answer past this is not one, and is not read into memory.
MAX_ANSWER_BYTES = 16 << 20


class _SameOrigin(urllib.request.HTTPRedirectHandler):
    """Follows a redirect only to the scheme, host and port asked: the API token is sent with
    every request, and urllib would copy it to any host a redirect names."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        old, new = urllib.parse.urlsplit(req.full_url), urllib.parse.urlsplit(newurl)
        if (old.scheme, old.hostname, old.port) != (new.scheme, new.hostname, new.port):
            raise urllib.error.HTTPError(
                newurl, code, f"redirect to another host ({new.scheme}://{new.netloc}) refused: the token stays with {old.netloc}", headers, None)
        return super().redirect_request(req, fp, code, msg, headers, newurl)


_OPENER = urllib.request.build_opener(_SameOrigin)


def _bounded(r):
    body = r.read(MAX_ANSWER_BYTES + 1)
    if len(body) > MAX_ANSWER_BYTES:
        raise ValueError(f"an answer over {MAX_ANSWER_BYTES} bytes")
    return body


def api(base, token, method, path, body=None):
    """One API call; its answer must be a JSON object. Anything else exits with why."""
    req = urllib.request.Request(
        base.rstrip("/") + path,
        method=method,
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": f"Token {token}", "Content-Type": "application/json"},
    )
    try:
        with _OPENER.open(req, timeout=120) as r:
            text = _bounded(r)
    except urllib.error.HTTPError as e:
        detail = (e.read(2000).decode(errors="replace") if e.fp else "") or str(e.msg)
        sys.exit(f"Label Studio refused {method} {path} ({e.code}): {detail}")
    except urllib.error.URLError as e:
        sys.exit(f"cannot reach Label Studio at {base}: {e.reason}")
    except ValueError as e:
        sys.exit(f"Label Studio's answer to {method} {path} is not one: {e}")
    try:
        answer = json.loads(text)
    except ValueError as e:
        sys.exit(f"Label Studio answered {method} {path} with something other than JSON: {e}")
    if not isinstance(answer, dict):
        sys.exit(f"Label Studio answered {method} {path} with {json.dumps(answer)[:200]}, not a JSON object")
    return answer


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
    pid = project.get("id")
    if not isinstance(pid, int):
        sys.exit(f"Label Studio created no project: {json.dumps(project)[:200]}")
    # The storage at media/, never the audit root: key.json must not be served.
    storage = api(a.url, a.token, "POST", "/api/storages/localfiles", {
        "project": pid,
        "title": "openx-sound audit media",
        "path": str(media),
        "use_blob_urls": False,
    })
    imported = api(a.url, a.token, "POST", f"/api/projects/{pid}/import", tasks)
    count = imported.get("task_count")
    if count != len(tasks):
        sys.exit(f"imported {count} tasks of {len(tasks)}: {imported}")
    print(json.dumps({"project": pid, "storage": storage.get("id"), "tasks": count,
                      "url": f"{a.url.rstrip('/')}/projects/{pid}/data"}))


if __name__ == "__main__":
    main()
