"""audit/label_studio_project.py against hostile servers on loopback: its token stays with the
host it was given, answers are bounded, and a bad answer is a plain message, not a traceback."""
import http.server
import importlib.util
import threading

import pytest

from conftest import REPO

spec = importlib.util.spec_from_file_location("lsp", REPO / "audit" / "label_studio_project.py")
lsp = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lsp)


def serve(handler):
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv, f"http://127.0.0.1:{srv.server_address[1]}"


def test_the_token_never_follows_a_redirect_to_another_host():
    seen = []

    class Other(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            seen.append(self.headers.get("Authorization"))
            self.send_response(201)
            self.end_headers()
            self.wfile.write(b'{"id": 1}')

        def log_message(self, *a):
            pass

    other, other_url = serve(Other)

    class Redirect(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            self.send_response(302)
            self.send_header("Location", other_url + self.path)
            self.end_headers()

        def log_message(self, *a):
            pass

    srv, url = serve(Redirect)
    with pytest.raises(SystemExit) as e:
        lsp.api(url, "SECRET", "POST", "/api/projects", {})
    assert "another host" in str(e.value)
    assert seen == []
    srv.shutdown(), other.shutdown()


@pytest.mark.parametrize("body, why", [(b"null", "not a JSON object"), (b"[1]", "not a JSON object"), (b"<html>", "other than JSON")])
def test_a_bad_answer_is_a_message_not_a_traceback(body, why):
    class H(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            self.send_response(201)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    srv, url = serve(H)
    with pytest.raises(SystemExit) as e:
        lsp.api(url, "t", "POST", "/api/projects", {})
    assert why in str(e.value)
    srv.shutdown()


def test_an_endless_answer_is_not_read_whole():
    class Endless(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            self.send_response(200)
            self.end_headers()
            block = b" " * (1 << 20)
            try:
                for _ in range(64):
                    self.wfile.write(block)
            except OSError:
                pass

        def log_message(self, *a):
            pass

    srv, url = serve(Endless)
    with pytest.raises(SystemExit) as e:
        lsp.api(url, "t", "POST", "/api/projects", {})
    assert "over" in str(e.value)
    srv.shutdown()
