"""Writing outputs so that a reader never sees a torn file or folder.

* :func:`atomic_path` -- write to a temporary file in the same folder, then rename it over the
  target (:func:`atomic_write_bytes`, :func:`atomic_write_text`, figures and ``results.nc``
  all go through it);
* :func:`staging_dir` / :func:`commit_dir` -- build a whole output folder beside ``--out`` and
  rename it into place when it is complete;
* :func:`install_signal_cleanup` -- for the command line: on SIGINT / SIGTERM, even while the
  main thread is inside a long XLA call, remove every temporary file and unfinished staging
  folder and exit with 128 + the signal number. Renames hold a lock, so a signal never lands
  between the two renames of :func:`commit_dir`.
* :func:`code_provenance` -- which code wrote an output (git commit, the last commit that changed
  ``ctrljax/``, local changes), recorded in results files so that a table can say what measured it.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "staging_dir", "commit_dir", "discard_dir",
           "install_signal_cleanup", "code_provenance"]

_LOCK = threading.RLock()
_PENDING: set[str] = set()   # temporary files and staging folders not yet renamed into place


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        try:
            os.unlink(path)
        except OSError:
            pass


@contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path beside ``path``; on a clean exit rename it to ``path``, else remove it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    with _LOCK:
        _PENDING.add(tmp)
    try:
        yield Path(tmp)
        with _LOCK:
            os.replace(tmp, path)
            _PENDING.discard(tmp)
    finally:
        with _LOCK:
            if tmp in _PENDING:
                _PENDING.discard(tmp)
                _remove(tmp)


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def staging_dir(out) -> Path:
    """A new hidden folder beside ``out`` to build it in (removed by a signal until committed)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with _LOCK:
        path = tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent)
        _PENDING.add(path)
    return Path(path)


def commit_dir(staging: Path, out: Path) -> None:
    """Replace ``out`` by the finished ``staging`` folder (renames; the old one removed after)."""
    staging, out = Path(staging), Path(out)
    with _LOCK:
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, old / out.name)
            os.replace(staging, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, out)
        _PENDING.discard(str(staging))


def discard_dir(staging: Path) -> None:
    """Remove an unfinished staging folder."""
    with _LOCK:
        _PENDING.discard(str(staging))
        shutil.rmtree(staging, ignore_errors=True)


def install_signal_cleanup() -> None:
    """On SIGINT / SIGTERM: remove what is pending, print one line, exit 128 + signum.

    A Python signal handler runs only when the main thread returns to the interpreter, which
    a 20 s solve inside one XLA call does not do; so the C-level handler's wakeup byte is read
    by a watcher thread, which acts at once. Call from the main thread of the CLI process only."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: None)   # the watcher does the work

    def watch():
        signum = os.read(r, 1)[0]
        with _LOCK:
            for path in list(_PENDING):
                _remove(path)
            _PENDING.clear()
            name = signal.Signals(signum).name
            print(f"ctrljax: interrupted by {name}; no partial output was left (finished files and chunks are kept)",
                  file=sys.stderr, flush=True)
            os._exit(128 + signum)

    threading.Thread(target=watch, name="ctrljax-signal-cleanup", daemon=True).start()


def code_provenance() -> dict:
    """The code that is running: the git commit of the checkout ``ctrljax`` is imported from, the last
    commit that changed its ``ctrljax/`` (two results measured at different commits with the same one
    ran the same code), whether ``ctrljax/`` differs from that commit, and the package version.
    Outside a git checkout (an installed wheel, no ``git``) the three git fields are None and only the
    version says which code it was. Written into results files (``metrics.json`` of ``ctrljax tune``,
    the benchmarks' JSON) and read by ``scripts/readme_tables.py``."""
    import subprocess

    from . import __version__

    src = Path(__file__).resolve().parents[1]

    def git(*args):
        try:
            r = subprocess.run(["git", *args], capture_output=True, text=True, cwd=src, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout.strip() if r.returncode == 0 else None

    commit = git("rev-parse", "--short", "HEAD") or None
    last = git("log", "-1", "--format=%h", "--", "ctrljax") if commit else None
    dirty = git("status", "--porcelain", "ctrljax") if commit else None
    return {"commit": commit, "ctrljax_commit": last or None, "ctrljax_dirty": None if dirty is None else bool(dirty),
            "version": __version__}
