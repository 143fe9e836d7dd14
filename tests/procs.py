"""Real OS processes for the system tests: free loopback ports and a small supervisor that
starts `gpp` subcommands with their output in files and stops every one by its pid."""

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GPP = [sys.executable, "-m", "cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """Processes started by one test; output captured to files; all stopped by pid."""

    def __init__(self, tmp: Path):
        self.tmp, self.procs = tmp, []

    def start(self, name: str, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        out = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([*GPP, *args], stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd)
        p.name, p.logfile = name, out
        self.procs.append(p)
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def wait(self, p: subprocess.Popen, timeout: float) -> int:
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{p.name} did not finish in {timeout} s:\n{self.log(p.name)[-3000:]}")

    def stop_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait()
            p.logfile.close()


def client_config(port: int):
    """A Zenoh client config for the router on 127.0.0.1:``port`` (no scouting)."""
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_when_up(open_, timeout: float, log: str = ""):
    """``open_()`` retried until the router a test process starts is listening."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        try:
            return open_()
        except Exception:
            if time.monotonic() > deadline:
                pytest.fail(f"nothing to connect to after {timeout} s:\n{log}")
            time.sleep(0.2)
