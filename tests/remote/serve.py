"""HTTP server with range requests, ETags and injected faults, for the remote-source tests.

Serves ROOT on 127.0.0.1 (port 0: the chosen port is printed on the first line of stdout).
Faults hit every Nth ranged GET of a `.tfrecord` object (`--every N`), or every one of them
(`--every 1`):
  drop      close the connection without answering
  truncate  send a Content-Length for the whole range, then half of it, then close
  delay     wait `--delay-ms` before answering
  error     answer 503
  endless   answer a ranged GET with the range's bytes and then zeros without end (its
            Content-Length says 1 TiB: the body ends when the client hangs up)
  oversize  say in HEAD that a `.tfrecord` object is 1 TiB (every HEAD), and answer a GET
            like `endless`
  drip      send the headers, then one byte a second
  flip      flip one byte in the middle of the body, on the first ranged GET of each object
            from its start for 64 KiB or more (a cache fetch; a skim's small reads pass): a transfer
            spoiled on the way (`--every` is ignored)
`--redirect-to URL` answers every request for a `.tfrecord` object with 302 to the same path
under URL (another server).
`--mbps R` caps what the server sends, all connections together, at R MB/s (a link, for
benchmarks). Every request is logged to `--log` as `METHOD PATH RANGE FAULT`, so a test can
check that its faults really happened.
"""

import argparse
import hashlib
import http.server
import os
import re
import sys
import threading
import time

parser = argparse.ArgumentParser()
parser.add_argument("root")
parser.add_argument("--fault", choices=["none", "drop", "truncate", "delay", "error", "endless", "oversize", "drip", "flip"], default="none")
parser.add_argument("--every", type=int, default=0)
parser.add_argument("--delay-ms", type=int, default=300)
parser.add_argument("--log", default=os.devnull)
parser.add_argument("--mbps", type=float, default=0)
parser.add_argument("--redirect-to", default="")
args = parser.parse_args()

# The link: the time at which it is next free, shared by every connection.
link = {"free": 0.0}


def send(wfile, body):
    if args.mbps <= 0:
        wfile.write(body)
        return
    piece = 64 << 10
    for i in range(0, len(body), piece):
        chunk = body[i : i + piece]
        with lock:
            now = time.monotonic()
            start = max(now, link["free"])
            link["free"] = start + len(chunk) / (args.mbps * 1e6)
            wait = link["free"] - now
        time.sleep(wait)
        wfile.write(chunk)

lock = threading.Lock()
count = {"ranged": 0}
flipped = set()
log = open(args.log, "a", buffering=1)


def etag(path):
    st = os.stat(path)
    return '"%s"' % hashlib.sha256(f"{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:16]


class Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    # Headers and body are separate writes: with Nagle's algorithm the body waits for the
    # client's delayed ACK of the headers, 40 ms per response on loopback.
    disable_nagle_algorithm = True

    def log_message(self, *a):
        pass

    def target(self):
        rel = self.path.split("?", 1)[0].lstrip("/")
        path = os.path.normpath(os.path.join(args.root, rel))
        if not path.startswith(os.path.abspath(args.root)) or not os.path.isfile(path):
            return None
        return path

    def do_HEAD(self):
        self.answer(head=True)

    def do_GET(self):
        self.answer(head=False)

    def answer(self, head):
        path = self.target()
        if path is None:
            log.write(f"{self.command} {self.path} - 404\n")
            self.send_response(404)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        if args.redirect_to and ".tfrecord" in path:
            log.write(f"{self.command} {self.path} - redirect\n")
            self.send_response(302)
            self.send_header("Location", args.redirect_to.rstrip("/") + self.path)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        size = os.path.getsize(path)
        tag = etag(path)
        want = self.headers.get("If-Match")
        if want is not None and want != tag and want != "*":
            log.write(f"{self.command} {self.path} - 412\n")
            self.send_response(412)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        if args.fault == "oversize" and ".tfrecord" in path:
            size = 1 << 40
            if head:
                fault = "oversize"
        start, end = 0, size
        rng = self.headers.get("Range")
        m = re.fullmatch(r"bytes=(\d+)-(\d*)", rng or "")
        if m:
            start = int(m.group(1))
            end = min(size, int(m.group(2)) + 1) if m.group(2) else size
        fault = "none"
        if args.fault == "flip" and m and not head and ".tfrecord" in path and start == 0 and end - start >= 65536:
            with lock:
                if path not in flipped:
                    flipped.add(path)
                    fault = "flip"
        elif m and not head and ".tfrecord" in path and args.every > 0:
            with lock:
                count["ranged"] += 1
                n = count["ranged"]
            if n % args.every == 0:
                fault = args.fault
        log.write(f"{self.command} {self.path} {rng or '-'} {fault}\n")
        if fault == "drop":
            self.close_connection = True
            self.connection.shutdown(2)
            return
        if fault == "error":
            self.send_response(503)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        if fault == "delay":
            time.sleep(args.delay_ms / 1000)
        if fault in ("endless", "oversize", "drip") and not head:
            self.endless(path, start, end, size, tag, fault)
            return
        self.send_response(206 if m else 200)
        self.send_header("Content-Length", str(end - start))
        self.send_header("ETag", tag)
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Last-Modified", self.date_time_string(os.path.getmtime(path)))
        if m:
            self.send_header("Content-Range", f"bytes {start}-{end - 1}/{size}")
        if fault == "truncate":
            self.send_header("Connection", "close")
        self.end_headers()
        if head:
            return
        with open(path, "rb") as f:
            f.seek(start)
            body = f.read(end - start)
        if fault == "truncate":
            send(self.wfile, body[: len(body) // 2])
            self.wfile.flush()
            self.close_connection = True
            return
        if fault == "flip" and body:
            body = bytearray(body)
            body[len(body) // 2] ^= 0xFF
            body = bytes(body)
        send(self.wfile, body)


    def endless(self, path, start, end, size, tag, fault):
        self.send_response(206)
        self.send_header("ETag", tag)
        self.send_header("Content-Range", f"bytes {start}-{end - 1}/{size}")
        # A drip is honest about its length; an endless body claims one it never ends.
        length = end - start if fault == "drip" else 1 << 40
        self.send_header("Content-Length", str(length))
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        try:
            if fault == "drip":
                with open(path, "rb") as f:
                    f.seek(start)
                    for b in f.read(end - start):
                        self.wfile.write(bytes([b]))
                        self.wfile.flush()
                        time.sleep(1)
                return
            with open(path, "rb") as f:
                f.seek(start)
                self.wfile.write(f.read(max(0, end - start)))
            zeros = bytes(64 << 10)
            while True:
                self.wfile.write(zeros)
        except OSError:
            pass  # the client hung up: the end of an endless body


class Server(http.server.ThreadingHTTPServer):
    # The default backlog of 5 drops connects when a client opens dozens at once (a skim
    # reads 64 shards together), and each dropped SYN costs a second.
    request_queue_size = 256

    def handle_error(self, request, client_address):
        # A client that hangs up early (a read-ahead cancelled by a seek) is not news.
        pass


server = Server(("127.0.0.1", 0), Handler)
server.daemon_threads = True
print(server.server_address[1], flush=True)
sys.stdout.close()
server.serve_forever()
