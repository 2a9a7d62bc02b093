"""Time `make test` and `make demo` on a fresh clone: ``python scripts/ci_timing.py [--no-demo]``.

Clones the committed HEAD into a temporary folder, runs ``bash .ci/run`` there (what CI runs: the
venv install from the package index or pip's cache, then ``make test``), then ``make demo`` in the
same clone (venv installed), and writes ``benchmarks/results/ci-timing.json``; the README's
``ci-timing`` block is rendered from it by ``scripts/readme_tables.py``. The tests run with the plugin
``tests/compile_report.py``, so the JSON also says how much of the suite was JAX tracing, lowering and
XLA compiling (``compile_report``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "ci-timing.json"


def _timed(cmd: list[str], cwd: Path, log: Path, env=None) -> dict:
    start = time.perf_counter()
    with open(log, "wb") as fh:
        rc = subprocess.run(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, env=env).returncode
    wall = time.perf_counter() - start
    tail = log.read_text(errors="replace")[-4000:]
    print(f"{' '.join(cmd)}: rc={rc}, {wall:.0f} s", file=sys.stderr)
    return {"command": " ".join(cmd), "rc": rc, "wall_s": round(wall, 1), "tail": tail}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-demo", action="store_true", help="time make test only")
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory(prefix="ctrljax-ci-") as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        report = Path(tmp) / "compile-report"
        report.mkdir()
        env = dict(os.environ, PYTEST_ADDOPTS="-p tests.compile_report", CTRLJAX_COMPILE_REPORT=str(report))
        test = _timed(["bash", ".ci/run"], clone, Path(tmp) / "test.log", env=env)
        sys.path.insert(0, str(ROOT))
        from tests.compile_report import pooled

        test["compile_report"] = pooled(report)
        found = re.findall(r"(\d+) passed", test["tail"])
        test["passed"] = int(found[-1]) if found else None
        failed = re.findall(r"(\d+) failed", test["tail"])
        test["failed"] = int(failed[-1]) if failed else 0
        test["failures"] = re.findall(r"^(?:FAILED|ERROR) .*$", test["tail"], flags=re.M)
        test["slowest"] = [{"s": float(s), "phase": ph, "test": name}      # make test's --durations table
                           for s, ph, name in re.findall(r"^(\d+\.\d+)s (call|setup|teardown) +(\S+)$", test["tail"], flags=re.M)]
        for line in test["failures"]:
            print(line, file=sys.stderr)
        demo = None if args.no_demo else _timed(["make", "demo"], clone, Path(tmp) / "demo.log")
    doc = {
        "commit": commit,
        "uncommitted_changes_not_measured": bool(dirty),
        "date": dt.date.today().isoformat(),
        "cpu_count": os.cpu_count(),
        "make_test": {k: v for k, v in test.items() if k != "tail"},
        "make_demo": None if demo is None else {k: v for k, v in demo.items() if k != "tail"},
    }
    from ctrljax.io import atomic_write_text

    atomic_write_text(OUT, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}", file=sys.stderr)
    return 0 if test["rc"] == 0 and (demo is None or demo["rc"] == 0) else 1


if __name__ == "__main__":
    sys.exit(main())
