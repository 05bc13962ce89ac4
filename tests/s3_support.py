"""A real S3-compatible server for the tests: moto's standalone server in its own process.

`MotoServer` starts `moto.server` on 127.0.0.1 (a free port), waits until it answers, and
stops it; moto implements PutObject's `IfNoneMatch` and `IfMatch`. `FaultProxy` is a real
HTTP proxy in front of it that answers chosen requests with a 503 (`SlowDown`), to test the
client's bounded retries. Nothing here mocks S3 inside the test process.
"""

from __future__ import annotations

import contextlib
import http.client
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    # generous: moto answers in milliseconds when idle, but a loaded 2-core machine can stall it
    # for seconds, and a read that timed out 4 times is a failed test (tests that need a timeout
    # set a short one of their own)
    "GOALBANK_S3_TIMEOUT": "20",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MotoServer:
    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        return {**CREDENTIALS, "AWS_ENDPOINT_URL": self.url}

    def start(self) -> MotoServer:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(self.port)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError):
                conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=1)
                conn.request("GET", "/moto-api/")
                conn.getresponse().read()
                return self
            time.sleep(0.1)
        self.stop()
        raise RuntimeError("moto's server did not start")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(10)
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc = None

    def client(self) -> Any:
        import boto3

        return boto3.client("s3", endpoint_url=self.url, region_name="us-east-1",
                            aws_access_key_id="testing", aws_secret_access_key="testing")

    def new_bucket(self) -> str:
        name = f"gb-{uuid.uuid4().hex[:12]}"
        self.client().create_bucket(Bucket=name)
        return name


class FaultProxy:
    """Forwards HTTP to `target_port`; the next `fail_next` requests get a 503 SlowDown."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.fail_next = 0
        self.fail_status, self.fail_code = 503, "SlowDown"
        self.strip_conditions = False  # drop If-None-Match / If-Match: a server without conditional writes
        self.lose_replies = 0  # forward the next PUTs matching `lose_match`, then answer 500: a lost reply
        self.lose_match = ""
        self.requests = 0
        self.log: list[tuple[str, str, str | None]] = []  # (method, path, Range) of each request
        self.lock = threading.Lock()
        proxy = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a: Any) -> None:
                pass

            def _any(self) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
                with proxy.lock:
                    proxy.requests += 1
                    proxy.log.append((self.command, self.path, self.headers.get("Range")))
                    fail = proxy.fail_next > 0
                    proxy.fail_next -= int(fail)
                if fail:
                    code = proxy.fail_code.encode()
                    msg = b"<Error><Code>" + code + b"</Code><Message>injected by FaultProxy</Message></Error>"
                    self.send_response(proxy.fail_status)
                    self.send_header("Content-Length", str(len(msg)))
                    self.end_headers()
                    self.wfile.write(msg)
                    return
                with proxy.lock:
                    lose = self.command == "PUT" and proxy.lose_replies > 0 and proxy.lose_match in self.path
                    proxy.lose_replies -= int(lose)
                conn = http.client.HTTPConnection("127.0.0.1", proxy.target_port, timeout=30)
                dropped = {"host"} | ({"if-none-match", "if-match"} if proxy.strip_conditions else set())
                headers = {k: v for k, v in self.headers.items() if k.lower() not in dropped}
                headers["Host"] = f"127.0.0.1:{proxy.target_port}"
                conn.request(self.command, self.path, body=body, headers=headers)
                resp = conn.getresponse()
                data = resp.read()
                if lose:  # the server stored it; the client never hears so
                    msg = b"<Error><Code>InternalError</Code><Message>reply lost by FaultProxy</Message></Error>"
                    self.send_response(500)
                    self.send_header("Content-Length", str(len(msg)))
                    self.end_headers()
                    self.wfile.write(msg)
                    return
                self.send_response(resp.status)
                for k, v in resp.getheaders():
                    if k.lower() not in ("transfer-encoding", "connection", "content-length"):
                        self.send_header(k, v)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            do_GET = do_PUT = do_POST = do_HEAD = do_DELETE = _any

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def s3_snapshot(bank: Any) -> dict[str, str]:
    """Every object under the bank's prefix and its ETag (hidden ones included)."""
    st = bank.storage
    out = {}
    pages = st.client.get_paginator("list_objects_v2").paginate(Bucket=st.bucket, Prefix=f"{st.prefix}/")
    for page in pages:
        for obj in page.get("Contents", []):
            out[obj["Key"][len(st.prefix) + 1 :]] = obj["ETag"]
    return out


__all__ = ["CREDENTIALS", "FaultProxy", "MotoServer", "free_port", "os", "s3_snapshot"]
