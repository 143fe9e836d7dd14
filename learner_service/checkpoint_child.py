"""The process that puts one checkpoint on disk: ``python -I -S checkpoint_child.py PATH``.

It reads the finished file from stdin (its length as 8 bytes, little-endian, then its
bytes), writes them to ``.<name>.tmp-<its pid>`` next to ``PATH``, fsyncs, renames the
file over ``PATH`` and fsyncs the directory. The length is what tells a whole file from
the part a dying learner got into the pipe: the kernel closes a dead learner's end of the
pipe before it sends this process the parent-death signal, so the end of input comes
first, and without the length that part was renamed over the checkpoint (on CI: one pipe
buffer, 65,536 bytes). It is a
process of its own, not a thread of the learner, because a thread blocked in fsync on a
slow disk holds its whole process: measured on a loop device throttled to 256 KB/s, a
Python process whose thread was in fsync of 2 MB took 8.2 s to exit after ``os._exit(0)``
at 1 s (the kernel waits for every thread, and fsync's wait for writeback is not
interruptible). A learner that gives up on this process at its stop bound therefore
exits on time. It tells this process to stop with SIGTERM, and so does the kernel when the
learner dies (``PR_SET_PDEATHSIG``): the signal takes effect when the blocked call
returns, before the rename, and the temporary file is removed; so an orphan can never
rename a checkpoint over one that a resumed learner wrote since, and leaves nothing behind.
Every file-system call on the checkpoint's disk is made here, none by the learner: on a
slow disk even a rename or an unlink can wait minutes for the journal (measured: 604 s
for a 100-byte write and rename while a 1 MB fsync crawled at 2 KB/s).

Stdlib only and no site-packages (``-I -S``): it starts in tens of milliseconds. Exit 0:
written; 1: an OSError, its one-line reason on stderr; 2: stopped by SIGTERM or the input
ended early (said on stderr), not renamed;
no temporary file is left behind but by a SIGKILL of this process.

``checkpoint_child.py --probe DIR PPID`` is the learner's start-up check of the same disk,
for the same reason: it creates DIR, removes the temporary files of writers that no
longer run, and writes, fsyncs and removes a 1-byte file. It prints one line per finding
(``removed NAME``, ``error REASON``) and exits 0. On a disk that is slow before the
learner starts, that fsync waits behind everything already queued for the disk (measured:
more than 60 s behind another writer's 200 KB at 1 KB/s); in the learner it held the
learning loop and SIGTERM for all of it.
"""

import os
import signal
import struct
import sys


def _die_with_parent(parent: int) -> None:
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the learner's own kill still applies
        pass
    if os.getppid() != parent:  # the parent died before the prctl
        os._exit(3)


def _stop(signum, frame):
    raise SystemExit(2)


def main() -> int:
    path = sys.argv[1]
    directory = os.path.dirname(path) or "."
    tmp = os.path.join(directory, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        os.makedirs(directory, exist_ok=True)  # a removed directory comes back
        with open(tmp, "wb") as f:
            head = sys.stdin.buffer.read(8)
            want = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
            got = 0
            while chunk := sys.stdin.buffer.read(1 << 20):
                f.write(chunk)
                got += len(chunk)
            if got != want:
                print(f"incomplete input: {got:,} of {want:,} bytes", file=sys.stderr)
                raise SystemExit(2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, SystemExit) as exc:
        if isinstance(exc, OSError):
            print(exc.strerror or exc, file=sys.stderr, flush=True)
        try:
            os.unlink(tmp)
        except OSError:
            pass
        return 1 if isinstance(exc, OSError) else 2
    try:  # the rename made durable; the file is in place whatever this says
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    return 0


TMP_MARK = ".tmp-"  # gpp.train.TMP_MARK: this process imports nothing of the project


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def probe(directory: str) -> int:
    """The start-up check of ``directory`` (see the module docstring)."""
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        print(f"error cannot be created ({exc.strerror or exc})", flush=True)
        return 0
    try:
        names = os.listdir(directory)
    except OSError:
        names = []
    for name in names:  # as gpp.train.clean_stale_tmp: ".<name>.tmp-<pid>" of a dead pid
        pid = name.rsplit(TMP_MARK, 1)[-1] if name.startswith(".") else ""
        if TMP_MARK in name and pid.isdigit() and not _alive(int(pid)):
            try:
                os.unlink(os.path.join(directory, name))
                print(f"removed {name}", flush=True)
            except OSError:
                pass
    path = os.path.join(directory, f".checkpoint.npz.probe{TMP_MARK}{os.getpid()}")
    try:
        with open(path, "wb") as f:
            f.write(b"\0")
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        print(f"error is not writable ({exc.strerror or exc})", flush=True)
    except SystemExit:  # SIGTERM in the write: the file is removed below all the same
        pass
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _stop)
    if sys.argv[1] == "--probe":
        _die_with_parent(int(sys.argv[3]))
        sys.exit(probe(sys.argv[2]))
    _die_with_parent(int(sys.argv[2]))
    sys.exit(main())
