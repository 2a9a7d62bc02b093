"""Ops per vector-field evaluation (issue 12): ``python -m benchmarks.op_counts [--label L]``.

For ex1-feasible and ex2, each hysteresis formulation, counts on the flat vector field the solver
integrates (parameters baked in as constants, as ``benchmarks.common.flat_vector_field`` does):

- ``stablehlo_ops``: lines with `` = `` in the lowered StableHLO text (the issue's count);
- ``arithmetic_ops``: the same without constants, broadcasts, reshapes, converts, slices,
  concatenations and calls (the ops that compute, not the ones that move or name data);
- ``fusions``: kernels in the optimized HLO's entry computation (what XLA's CPU runtime launches);
- ``flops`` and ``transcendentals``: XLA's cost analysis;
- ``by_source``: the StableHLO ops per ``ctrljax`` source file, from the lowering's debug locations
  (constants apart; "(other)" are ops that no ctrljax frame is recorded for: implicit broadcasts,
  the selects and converts of ``jnp.where``).

On trees with the stage guard of ``ClosedLoop.flat_vector_field`` also ``stage_guard``: the same
counts for ex1-feasible's closed form without the guard, with its input or output ``where`` alone,
and with both; and, with ``--time``, what each costs in wall time: µs per evaluation in a chain of
evaluations that each feed the next (one state, best of ``REPEATS``), and µs per lane of the chain
vmapped over ``LANES`` states. The four variants are timed interleaved, round by round, so that a
change in the machine's load reaches all of them alike.

Works on this tree and on the tree before the vectorisation (commit be35277, where the state was a
raveled PyTree): ``git worktree add /tmp/old be35277 && PYTHONPATH=/tmp/old python
benchmarks/op_counts.py --label before`` run from this repository (as a script, so that ``ctrljax``
is the old tree's). ``--against REV`` times the current default field against commit REV's in one
process (REV's ``ctrljax`` imported under another name), interleaved round by round. Results go to
``benchmarks/results/op-counts.json`` under the label (default ``after``), with the commit.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "op-counts.json"
DATA_OPS = {"stablehlo.constant", "stablehlo.broadcast_in_dim", "stablehlo.reshape", "stablehlo.convert",
            "stablehlo.slice", "stablehlo.concatenate", "call", "func.return", "stablehlo.return"}


def _loop(example: str, hysteresis: str, pkg=None):
    """(loop, params as jnp arrays) of the installed ctrljax, or of ``pkg`` (another tree's, ``_tree_package``)."""
    import jax.numpy as jnp

    if pkg is None:
        import ctrljax as pkg

    cfg = pkg.load_config(example).with_overrides([], hysteresis=hysteresis)
    return pkg.make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}


def _flat_args(loop, params):
    """The flat field's arguments: (prepared params, y0, layout) on the trees of issue 12, and their
    ``FieldArgs`` (with the stage guard's fallback state) where the loop builds them."""
    prepared = loop.prepare(params)
    y0 = loop.initial_state(prepared)
    if hasattr(loop, "field_args"):
        return loop.field_args(prepared, y0)
    return prepared, y0, loop.layout(y0)


def flat_field(example: str, hysteresis: str, pkg=None):
    """(f(t, z), z0) on the flat state of the installed ctrljax or of ``pkg`` (the raveled State before issue 12)."""
    loop, params = _loop(example, hysteresis, pkg)
    if hasattr(loop, "flat_vector_field"):
        args = _flat_args(loop, params)
        return (lambda t, z: loop.flat_vector_field(t, z, args)), args[2].pack(args[1])
    from jax.flatten_util import ravel_pytree

    y0 = loop.initial_state(params)
    z0, unravel = ravel_pytree(y0)
    return (lambda t, z: ravel_pytree(loop.vector_field(t, unravel(z), params))[0]), z0


CHAIN, LANES, LANE_CHAIN, REPEATS = 4000, 256, 200, 7


def guard_wall(fields: dict, z0) -> dict:
    """µs per evaluation of each field of ``fields`` (name -> f(t, z)) in a chain of CHAIN
    evaluations, z <- z + 1e-9 f(t, z) (nothing can be hoisted or skipped), and µs per lane of a
    LANE_CHAIN-long chain vmapped over LANES states; the minimum over REPEATS interleaved rounds."""
    import time

    import jax
    import jax.numpy as jnp

    def chain(f, n):
        return lambda z: jax.lax.fori_loop(0, n, lambda i, zz: zz + 1e-9 * f(i * 1e-6, zz), z)

    zb = z0[None, :] * (1.0 + 1e-6 * jnp.arange(LANES, dtype=z0.dtype)[:, None])
    jobs = {}
    for name, f in fields.items():
        one = jax.jit(chain(f, CHAIN))
        lanes = jax.jit(chain(jax.vmap(f, in_axes=(None, 0)), LANE_CHAIN))
        jax.block_until_ready(one(z0)), jax.block_until_ready(lanes(zb))  # compile
        jobs[name] = ((one, z0, CHAIN), (lanes, zb, LANES * LANE_CHAIN))
    best = {name: [float("inf"), float("inf")] for name in fields}
    for _ in range(REPEATS):
        for name, pair in jobs.items():
            for k, (fn, arg, n) in enumerate(pair):
                t0 = time.perf_counter()
                jax.block_until_ready(fn(arg))
                best[name][k] = min(best[name][k], (time.perf_counter() - t0) / n * 1e6)
    return {"chain": CHAIN, "lanes": LANES, "lane_chain": LANE_CHAIN, "repeats": REPEATS,
            **{name: {"us_per_eval": b[0], "us_per_lane_eval": b[1]} for name, b in best.items()}}


def guard_variants(example: str = "ex1-feasible", hysteresis: str = "closed-form", time_them: bool = False) -> dict:
    """Counts of the flat field without the stage guard of ``ClosedLoop.flat_vector_field``, with
    only its input ``where`` (a stage beyond STAGE_LIMIT replaced by y0, ``FieldArgs.fallback``), only its output ``where``
    (nan derivative there), and with both (the field itself)."""
    import jax.numpy as jnp

    from ctrljax.closed_loop import STAGE_LIMIT

    loop, raw = _loop(example, hysteresis)
    args = _flat_args(loop, raw)
    params, y0, layout, fallback = args
    usable = lambda z: jnp.all(jnp.abs(z[: layout.span("cost").start]) < STAGE_LIMIT)
    rates = lambda t, z: layout.pack(loop._rates(t, layout.unpack(z, y0), params))
    fields = {
        "none": rates,
        "input": lambda t, z: rates(t, jnp.where(usable(z), z, fallback)),
        "output": lambda t, z: jnp.where(usable(z), rates(t, z), jnp.nan),
        "both": lambda t, z: loop.flat_vector_field(t, z, args),
    }
    out = {name: {k: v for k, v in counts(f, layout.pack(y0)).items() if k not in ("most_common", "by_source")} for name, f in fields.items()}
    if time_them:
        wall = guard_wall(fields, layout.pack(y0))
        for name in fields:
            out[name].update(wall.pop(name))
        out["timing"] = wall
    return {"workload": f"{example} / {hysteresis}", **out}


def _tree_package(rev: str):
    """``ctrljax`` at commit ``rev`` of this repository, imported under another name (``ctrljax_<rev>``)
    so that it can run in the same process as the current tree (its modules import each other
    relatively; its data files are read from the installed ``ctrljax``)."""
    import importlib
    import io
    import tarfile
    import tempfile

    name = "ctrljax_" + "".join(c if c.isalnum() else "_" for c in rev)
    tmp = Path(tempfile.mkdtemp(prefix="ctrljax-tree-"))
    blob = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "ctrljax"], capture_output=True, check=True).stdout
    tarfile.open(fileobj=io.BytesIO(blob)).extractall(tmp)
    (tmp / "ctrljax").rename(tmp / name)
    sys.path.insert(0, str(tmp))
    return importlib.import_module(name)


def against(rev: str) -> dict:
    """Wall time of each example's default field in this tree and at commit ``rev``, interleaved in
    one process (``guard_wall``), and both trees' op counts: what a change of the field costs or saves."""
    old = _tree_package(rev)
    rows = {}
    for example in ("ex1-feasible", "ex2"):
        f_old, _ = flat_field(example, "closed-form", old)
        f_new, z0 = flat_field(example, "closed-form")
        wall = guard_wall({"rev": f_old, "tree": f_new}, z0)
        rows[example] = {
            "rev": {**wall["rev"], "stablehlo_ops": counts(f_old, z0)["stablehlo_ops"]},
            "tree": {**wall["tree"], "stablehlo_ops": counts(f_new, z0)["stablehlo_ops"]},
        }
        print("against", rev, example, rows[example], flush=True)
    return {"rev": rev, "chain": CHAIN, "lanes": LANES, "lane_chain": LANE_CHAIN, "repeats": REPEATS, "rows": rows}


def _source_file(loc: str, locs: dict, depth: int = 0) -> str:
    """The innermost ``ctrljax/`` file of a StableHLO location (``#locN``, resolved through ``locs``:
    names, fused and call-site locations), or "(other)" where no ctrljax frame is recorded."""
    text = locs.get(loc, loc)
    m = re.search(r'"[^"]*ctrljax/([^"]+)":\d+', text)
    if m:
        return m.group(1)
    for ref in re.findall(r"#loc\d+", text) if depth < 30 else ():
        found = _source_file(ref, locs, depth + 1)
        if found != "(other)":
            return found
    return "(other)"


def _op_lines(lowered):
    """(op name, source file) of each op line of the lowered StableHLO, one parse of its debug text:
    the source is the innermost ``ctrljax/`` file of the op's location, "(constants)" for constants
    (the parameters baked into the field and the literals of the code)."""
    text = lowered.as_text(debug_info=True)
    locs = dict(re.findall(r"^(#loc\d+) = loc\((.*)\)$", text, flags=re.M))
    for line in text.splitlines():
        m = re.search(r" = (\"?[\w.]+)", line)
        if not m or line.startswith("#"):
            continue
        op = m.group(1).strip('"')
        where = re.search(r"loc\((#loc\d+)\)\s*$", line)
        yield op, ("(constants)" if op == "stablehlo.constant"
                   else _source_file(where.group(1), locs) if where else "(other)")


def counts(f, z0) -> dict:
    import jax
    import jax.numpy as jnp

    # t as the solver passes it: a float64 array, not a weakly typed Python number (which adds converts)
    lowered = jax.jit(f).lower(jnp.zeros((), z0.dtype), z0)
    kinds, sources = collections.Counter(), collections.Counter()
    for op, source in _op_lines(lowered):
        kinds[op] += 1
        sources[source] += 1
    compiled = lowered.compile()
    text = compiled.as_text()
    entry = text[text.index("\nENTRY"):]
    entry = entry[:entry.index("\n}")]
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return {
        "stablehlo_ops": sum(kinds.values()),
        "arithmetic_ops": sum(v for k, v in kinds.items() if k not in DATA_OPS),
        "fusions": sum(1 for line in entry.splitlines() if " fusion(" in line),
        "flops": float(ca.get("flops", float("nan"))),
        "transcendentals": float(ca.get("transcendentals", 0.0)),
        "state_size": int(z0.shape[0]),
        "most_common": kinds.most_common(8),
        "by_source": dict(sources.most_common()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.op_counts", description=__doc__)
    ap.add_argument("--label", default="after")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--time", action="store_true", help="also time the stage guard's variants (a quiet machine, ~1 min)")
    ap.add_argument("--against", metavar="REV", help="also time the default field against commit REV's, in one process (~2 min)")
    a = ap.parse_args(argv)
    import ctrljax

    src = Path(ctrljax.__file__).resolve().parents[1]
    commit = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "-C", str(src), "status", "--porcelain", "ctrljax"], capture_output=True, text=True).stdout.strip())
    rows = {}
    for example in ("ex1-feasible", "ex2"):
        for hysteresis in ("rate", "closed-form"):
            rows[f"{example} / {hysteresis}"] = counts(*flat_field(example, hysteresis))
            print(a.label, example, hysteresis, {k: v for k, v in rows[f"{example} / {hysteresis}"].items() if k not in ("most_common", "by_source")}, flush=True)
    doc = json.loads(a.out.read_text()) if a.out.exists() else {"doc": __doc__}
    doc[a.label] = {"ctrljax_source": str(src), "commit": commit + ("+local changes" if dirty else ""), "rows": rows}
    import ctrljax.closed_loop as cl

    if hasattr(cl, "STAGE_LIMIT"):  # the trees since the stage guard
        doc[a.label]["stage_guard"] = guard_variants(time_them=a.time)
    if a.against:
        doc[a.label]["against"] = against(a.against)
        print(a.label, "stage guard", doc[a.label]["stage_guard"], flush=True)
    from ctrljax.io import atomic_write_text

    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.out} [{a.label}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
