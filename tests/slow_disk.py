"""A slow disk, for real: an ext4 file system on a loop device whose writes the kernel's
block throttle holds to a given rate (cgroup v1 blkio, ``blkio.throttle.write_bps_device``
of the root group, which the flusher's writeback runs in; dirty pages, fsync and the
journal all meet it). No hook in any writer. Device-mapper's dm-delay would be the usual
tool; this kernel has no device-mapper (/dev/mapper/control: no such device).

Used by tests/test_checkpoint_slow_disk.py and bench/slow_disk_stop.py. Needs root,
losetup, mkfs.ext4 and the v1 blkio controller (``Unavailable`` says which is missing).
"""

import os
import shutil
import subprocess
import time
from pathlib import Path


class Unavailable(RuntimeError):
    pass


THROTTLE = Path("/sys/fs/cgroup/blkio/blkio.throttle.write_bps_device")


class SlowDisk:
    def __init__(self, root: Path):
        missing = [t for t in ("losetup", "mkfs.ext4", "mount", "umount") if not shutil.which(t)]
        if os.geteuid() != 0 or missing or not THROTTLE.exists():
            raise Unavailable(f"a throttled loop device needs root, {THROTTLE} and {missing}")
        self.image, self.mount = root / "disk.img", root / "slow"
        with open(self.image, "wb") as f:
            f.truncate(64 << 20)
        run = lambda *a: subprocess.run(a, check=True, capture_output=True, text=True)  # noqa: E731
        self.dev = run("losetup", "--find", "--show", str(self.image)).stdout.strip()
        run("mkfs.ext4", "-q", self.dev)
        self.mount.mkdir()
        run("mount", self.dev, str(self.mount))
        self.majmin = Path(f"/sys/block/{Path(self.dev).name}/dev").read_text().strip()

    def throttle(self, bytes_per_s: int) -> None:
        """Writes to the device at most this fast (0: unthrottled)."""
        THROTTLE.write_text(f"{self.majmin} {bytes_per_s}\n")

    def close(self) -> None:
        self.throttle(0)  # first: a killed writer still in fsync then finishes at once
        deadline = time.monotonic() + 30
        while subprocess.run(["umount", str(self.mount)], capture_output=True).returncode:
            if time.monotonic() > deadline:
                break
            time.sleep(0.2)
        subprocess.run(["losetup", "-d", self.dev], capture_output=True)
        self.image.unlink(missing_ok=True)
