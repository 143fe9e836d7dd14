"""A real browser shows a run: the Rerun web viewer served on 127.0.0.1 with a run's
recording, opened in headless Chromium driven through its DevTools port.

Run as a script (``python tests/test_rerun_browser.py OUT_DIR``) it records a fresh run and
saves the screenshots used in docs/rerun.md.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_rerun_recording import free_port, record_fleet  # noqa: E402

from operator_console.recorder import web_url  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
WIDTH, HEIGHT = 1600, 1000
SETTLE_S = 25.0  # time series appeared after about 25 s of software-rendered WebGL2


class DevTools:
    """A minimal RFC 6455 client for one Chromium page (stdlib has no websocket)."""

    def __init__(self, ws_url: str):
        host, rest = ws_url[len("ws://") :].split("/", 1)
        h, p = host.split(":")
        self.sock = socket.create_connection((h, int(p)), timeout=120)  # loaded machine
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET /{rest} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        self.next_id = 0

    def _recv_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("devtools socket closed")
            buf += chunk
        return buf

    def _send(self, text: str) -> None:
        data = text.encode()
        head = bytes([0x81])
        n = len(data)
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)  # clients must mask every frame
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(head + mask + masked)

    def _recv(self) -> str:
        parts = []
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            payload = self._recv_exact(n)
            if b0 & 0x0F in (0x9, 0xA):  # ping/pong: ignore
                continue
            parts.append(payload)
            if b0 & 0x80:  # FIN
                return b"".join(parts).decode()

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def screenshot(self) -> tuple[np.ndarray, bytes]:
        """The page as an (H, W, 3) uint8 array and the PNG bytes."""
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return png_to_array(png), png

    def close(self) -> None:
        self.sock.close()


def png_to_array(png: bytes) -> np.ndarray:
    """Decode a PNG to (H, W, 3) uint8 (Pillow comes with matplotlib, a test dependency)."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


class Browser:
    """rerun --serve-web with one .rrd plus headless Chromium on DevTools, both on loopback."""

    def __init__(self, rrd: Path, tmp: Path):
        self.grpc, self.web, self.dbg = free_port(), free_port(), free_port()
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.viewer = self._start(
            "viewer",
            [
                sys.executable,
                "-m",
                "rerun",
                "--serve-web",
                "--bind",
                "127.0.0.1",
                "--port",
                str(self.grpc),
                "--web-viewer-port",
                str(self.web),
                str(rrd),
            ],
        )
        self.profile = tempfile.mkdtemp(prefix="chromium-", dir=tmp)
        self.chrome = self._start(
            "chromium",
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={self.profile}",
                f"--remote-debugging-port={self.dbg}",
                "--remote-debugging-address=127.0.0.1",
                f"--window-size={WIDTH},{HEIGHT}",
                "about:blank",
            ],
        )
        self.url = web_url(self.web, self.grpc)

    def _start(self, name: str, argv: list[str]) -> subprocess.Popen:
        out = open(self.tmp / f"{name}.log", "w")
        # Own session: `python -m rerun` runs the native viewer as a child, and chromium
        # forks helpers; both must go when the test ends, so close() signals the group.
        p = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(p)
        return p

    def page(self) -> DevTools:
        deadline = time.monotonic() + 20
        while True:
            try:
                pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{self.dbg}/json/list"))
                ws = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
                return DevTools(ws)
            except (OSError, StopIteration):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def wait_web(self) -> None:
        deadline = time.monotonic() + 20
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{self.web}/", timeout=2).read(64)
                return
            except OSError:
                assert time.monotonic() < deadline, (self.tmp / "viewer.log").read_text()
                time.sleep(0.2)

    def close(self) -> None:
        # Each process leads the group it was started in (start_new_session), so the
        # group id is its pid: this ends exactly what the test started, children included.
        for p in self.procs:
            _signal_group(p, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait()
            _signal_group(p, signal.SIGKILL)  # children that outlived their parent
        shutil.rmtree(self.profile, ignore_errors=True)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass


def capture(
    rrd: Path, tmp: Path, settle_s: float = SETTLE_S, max_wait_s: float = 35.0,
    stable: bool = False,
) -> tuple[dict, list[bytes]]:  # fmt: skip
    """Open the viewer; returns (facts, [png at 1 s, png after settle_s, or later (at most
    ``max_wait_s`` more) once the views have drawn their data])."""
    b = Browser(rrd, tmp)
    try:
        b.wait_web()
        page = b.page()
        page.call("Page.enable")
        page.call(
            "Emulation.setDeviceMetricsOverride",
            width=WIDTH,
            height=HEIGHT,
            deviceScaleFactor=1,
            mobile=False,
        )
        page.call("Page.navigate", url=b.url)
        time.sleep(1.0)
        early, early_png = page.screenshot()
        time.sleep(settle_s)
        late, late_png = page.screenshot()
        # A loaded machine can take longer to load the file: the empty layout ("no data")
        # has almost no saturated pixels, drawn data has many. Wait for it, bounded.
        deadline = time.monotonic() + max_wait_s
        while drawn_share(late) < DRAWN and time.monotonic() < deadline:
            time.sleep(5.0)
            late, late_png = page.screenshot()
        # For the docs: until the whole file is in (two shots 10 s apart look the same).
        while stable and time.monotonic() < deadline:
            time.sleep(10.0)
            try:
                again, again_png = page.screenshot()
            except TimeoutError:  # the renderer was starved (load 20+): try again
                continue
            same = (np.abs(again.astype(int) - late.astype(int)).max(axis=2) > 30).mean()
            late, late_png = again, again_png
            if same < 0.002:
                break
        title = page.call("Runtime.evaluate", expression="document.title")["result"].get("value")
        canvas = page.call(
            "Runtime.evaluate", expression="document.querySelectorAll('canvas').length"
        )["result"].get("value")
        page.close()
    finally:
        b.close()
    return {"early": early, "late": late, "title": title, "canvases": canvas}, [early_png, late_png]


DRAWN = 0.01  # share of saturated pixels once data is drawn (empty layout: 0.0008)


def drawn_share(img: np.ndarray) -> float:
    """Share of strongly coloured pixels below the top bar and above the time panel: the
    viewer's chrome is grey, the data (series, points, J's levels, the maze) is coloured."""
    body = img[40:-120].astype(int)
    return float(((body.max(axis=2) - body.min(axis=2)) > 80).mean())


def shows_the_run(img: np.ndarray) -> dict[str, float]:
    """Simple image facts: overall variance, distinct colours, and per-column-band detail
    (the blueprint has three columns of views, each must have drawn something)."""
    grey = img.astype(np.float64).mean(axis=2)
    bands = np.array_split(grey[60:-40], 3, axis=1)  # skip top bar and time panel
    colours = len(np.unique(img.reshape(-1, 3)[::7], axis=0))
    return {
        "std": float(grey.std()),
        "colours": colours,
        "band_std": [float(x.std()) for x in bands],
        "drawn": drawn_share(img),
    }


def chromium_or_skip() -> None:
    if not os.path.exists(CHROMIUM):
        reason = f"{CHROMIUM} is missing (run scripts/install-test-deps.sh)"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)


def test_web_viewer_shows_the_run(tmp_path):
    chromium_or_skip()
    run_dir = record_fleet(tmp_path / "run", episodes=20_000)  # the view, not the curve
    facts, pngs = capture(run_dir / "run.rrd", tmp_path)
    (tmp_path / "late.png").write_bytes(pngs[1])
    early, late = facts["early"], facts["late"]
    assert late.shape == (HEIGHT, WIDTH, 3)
    assert facts["title"] and "rerun" in facts["title"].lower(), facts["title"]
    assert facts["canvases"] >= 1
    stats = shows_the_run(late)
    # Not the loading screen: it changed since the 1 s shot, and it is busy everywhere.
    changed = np.abs(late.astype(int) - early.astype(int)).max(axis=2) > 30
    assert changed.mean() > 0.05, (changed.mean(), stats)
    assert stats["colours"] > 200, stats
    assert min(stats["band_std"]) > 5.0, stats
    assert stats["drawn"] > DRAWN, stats  # the views show data, not "no data available"


# The docs screenshots, one per problem: (file, problem argv for the learner, episodes).
SHOTS = [
    ("rerun-viewer.png", ["vrp", "n=2", "m=3"], 100_000),
    ("rerun-maze.png",
     ["--learner", "q_lambda", "--policy", "egreedy", "--greedy-prob", "0.5", "--alpha", "0.5",
      "--batch", "32", "maze"], 4000),
    ("rerun-taxi.png", ["taxi"], 1000),  # the taxi preset's own budget (about 80 s)
]  # fmt: skip


if __name__ == "__main__":  # the docs screenshots: python tests/test_rerun_browser.py DIR [NAME]
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/screenshots")
    only = sys.argv[2:]
    out.mkdir(parents=True, exist_ok=True)
    for name, problem, episodes in SHOTS:
        if only and not any(o in name for o in only):
            continue
        with tempfile.TemporaryDirectory() as d:
            run_dir = record_fleet(Path(d), problem=problem, episodes=episodes, learner_timeout=600)
            settle = float(os.environ.get("SETTLE_S", SETTLE_S))
            facts, pngs = capture(
                run_dir / "run.rrd", Path(d), settle_s=settle, max_wait_s=300, stable=True
            )
            (out / name).write_bytes(pngs[1])
            print(name, json.dumps(shows_the_run(facts["late"])), facts["title"], file=sys.stderr)
