"""Sweep axes and the design matrix: grid, explicit list, uniform, normal, Latin hypercube.

An axis varies one parameter entry, named with the same 1-based index syntax as ``--set``
(``x0[1,1]``, ``gamma``, ``rho[2]``, ``d_amp[1,2]``). A name without an index sets every
entry of that parameter to the sampled value.

The design is the Cartesian product, in config order, of

* each ``grid`` axis (its values),
* the block of ``list`` axes, zipped together (all of the same length),
* the block of random axes (``uniform``, ``normal``, ``lhs``), ``samples`` rows drawn once.

So a grid x random design evaluates every grid point on the *same* random draws (common
random numbers). Random numbers come from ``numpy.random.default_rng([seed, k])`` for the
k-th axis in config order, so the same config and seed give the same design bit for bit.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

import numpy as np

from .params import ParameterError, parse_assignment

__all__ = ["Axis", "AXIS_KINDS", "parse_axis", "build_design", "latin_hypercube"]

AXIS_KINDS = {
    "grid": "values = [..] or start, stop, num (optional log = true)",
    "list": "values = [..]; list axes are zipped together (equal lengths)",
    "uniform": "low, high (low < high)",
    "normal": "mean, std (std > 0); optional low/high clip the draws",
    "lhs": "low, high (low < high): Latin hypercube over all lhs axes",
}
_ALLOWED = {
    "grid": {"kind", "values", "start", "stop", "num", "log"},
    "list": {"kind", "values"},
    "uniform": {"kind", "low", "high"},
    "normal": {"kind", "mean", "std", "low", "high"},
    "lhs": {"kind", "low", "high"},
}
RANDOM_KINDS = ("uniform", "normal", "lhs")
#: the most runs one sweep may have (its design alone is MAX_RUNS x 8 bytes per axis); split larger studies
MAX_RUNS = 10_000_000


@dataclass(frozen=True)
class Axis:
    name: str                      # as written, e.g. "x0[1,1]"
    param: str                     # "x0"
    index: Optional[tuple]         # 0-based index, or None for the whole array
    kind: str
    spec: dict = field(hash=False, compare=False)

    @property
    def var_name(self) -> str:
        """A netCDF-safe variable name: x0[1,1] -> x0_1_1."""
        if self.index is None:
            return self.param
        return self.param + "_" + "_".join(str(i + 1) for i in self.index)


def _num(axis, key, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"axis {axis!r}: {key}={value!r} must be a finite number")
    return float(value)


def parse_axis(name: str, spec: Any, specs: Mapping, param_shapes: Mapping[str, tuple]) -> Axis:
    """Check one ``[axes."NAME"]`` table against the parameter specs; no sampling yet."""
    if not isinstance(spec, Mapping):
        raise ParameterError(
            f"axis {name!r}: expected a table such as {{ kind = \"uniform\", low = 0.0, high = 1.0 }}, got {spec!r}"
        )
    pname, index, _ = parse_assignment(f"{name}=0")
    if pname not in specs:
        raise ParameterError(
            f"axis {name!r}: unknown parameter {pname!r}; valid names are: {', '.join(sorted(specs))} "
            f"(options such as t1 or solver are static: put them in [set])"
        )
    if pname == "rbf_centres":
        raise ParameterError(f"axis {name!r}: rbf_centres fixes the network size and cannot be swept; set it in [set]")
    shape = param_shapes[pname]
    zero = None
    if index is not None:
        if len(index) != len(shape):
            raise ParameterError(
                f"axis {name!r}: {pname} has shape {shape} and needs {len(shape)} index(es), got {len(index)}; "
                f"e.g. {pname}[{','.join(['1'] * len(shape))}] or {pname} for all entries"
            )
        for ax, (i, n) in enumerate(zip(index, shape)):
            if i > n:
                raise ParameterError(f"axis {name!r}: index {i} out of range for axis {ax + 1} of {pname} (size {n})")
        zero = tuple(i - 1 for i in index)
    kind = spec.get("kind")
    if kind not in AXIS_KINDS:
        raise ParameterError(
            f"axis {name!r}: kind={kind!r} is unknown; choose one of "
            + "; ".join(f"{k} ({v})" for k, v in AXIS_KINDS.items())
        )
    extra = set(spec) - _ALLOWED[kind]
    if extra:
        raise ParameterError(f"axis {name!r}: {sorted(extra)} not understood for kind {kind!r}; it takes {AXIS_KINDS[kind]}")
    s = dict(spec)
    if kind in ("grid", "list"):
        if "values" in s:
            if kind == "grid" and ({"start", "stop", "num"} & set(s)):
                raise ParameterError(f"axis {name!r}: give either values or start/stop/num, not both")
            vals = s["values"]
            if not isinstance(vals, list) or len(vals) == 0:
                raise ParameterError(f"axis {name!r}: values={vals!r} has no values; give a non-empty list, e.g. values = [1.0, 2.0]")
            s["values"] = [_num(name, "values[]", v) for v in vals]
        elif kind == "grid":
            missing = [k for k in ("start", "stop", "num") if k not in s]
            if missing:
                raise ParameterError(f"axis {name!r}: grid needs values = [..] or start, stop and num (missing {missing})")
            num = s["num"]
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_RUNS:
                raise ParameterError(f"axis {name!r}: num={num!r} must be an integer in [1, {MAX_RUNS:,}] (an axis needs values)")
            start, stop = _num(name, "start", s["start"]), _num(name, "stop", s["stop"])
            if s.get("log", False):
                if start <= 0 or stop <= 0:
                    raise ParameterError(f"axis {name!r}: log grid needs start, stop > 0 (got {start}, {stop})")
                s["values"] = np.geomspace(start, stop, num).tolist()
            else:
                s["values"] = np.linspace(start, stop, num).tolist()
        else:
            raise ParameterError(f"axis {name!r}: list needs values = [..]")
    elif kind in ("uniform", "lhs"):
        for k in ("low", "high"):
            if k not in s:
                raise ParameterError(f"axis {name!r}: {kind} needs low and high (missing {k})")
        lo, hi = _num(name, "low", s["low"]), _num(name, "high", s["high"])
        if not lo < hi:
            raise ParameterError(f"axis {name!r}: {kind} needs low < high, got low={lo}, high={hi}; swap or widen them")
    elif kind == "normal":
        for k in ("mean", "std"):
            if k not in s:
                raise ParameterError(f"axis {name!r}: normal needs mean and std (missing {k})")
        _num(name, "mean", s["mean"])
        std = _num(name, "std", s["std"])
        if std <= 0:
            raise ParameterError(f"axis {name!r}: normal needs std > 0, got std={std}; use a list or grid for a fixed value")
        if "low" in s and "high" in s and not _num(name, "low", s["low"]) < _num(name, "high", s["high"]):
            raise ParameterError(f"axis {name!r}: clip bounds need low < high, got low={s['low']}, high={s['high']}")
    return Axis(name=name, param=pname, index=zero, kind=kind, spec=s)


def latin_hypercube(rng: np.random.Generator, n: int) -> np.ndarray:
    """One LHS coordinate in [0, 1): each of the n strata [k/n, (k+1)/n) holds exactly one point."""
    return (rng.permutation(n) + rng.random(n)) / n


def _draw(axis: Axis, rng: np.random.Generator, n: int) -> np.ndarray:
    s = axis.spec
    if axis.kind == "uniform":
        return rng.uniform(float(s["low"]), float(s["high"]), n)
    if axis.kind == "lhs":
        lo, hi = float(s["low"]), float(s["high"])
        return lo + (hi - lo) * latin_hypercube(rng, n)
    if axis.kind == "normal":
        x = rng.normal(float(s["mean"]), float(s["std"]), n)
        if "low" in s or "high" in s:
            x = np.clip(x, float(s.get("low", -np.inf)), float(s.get("high", np.inf)))
        return x
    raise AssertionError(axis.kind)


def build_design(axes: list[Axis], samples: Optional[int], seed: int) -> dict[str, np.ndarray]:
    """Axis name -> (n_runs,) float64 values, in run order (see the module docstring)."""
    if not axes:
        raise ParameterError("the sweep has no axes; add at least one [axes.\"NAME\"] table (e.g. [axes.\"x0[1,1]\"])")
    random_axes = [a for a in axes if a.kind in RANDOM_KINDS]
    if random_axes:
        if samples is None:
            raise ParameterError(
                f"axes {[a.name for a in random_axes]} are random but [sweep] has no samples; add e.g. samples = 1000"
            )
        if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_RUNS:
            raise ParameterError(f"samples={samples!r}: must be an integer in [1, {MAX_RUNS:,}]")
    list_axes = [a for a in axes if a.kind == "list"]
    lengths = {a.name: len(a.spec["values"]) for a in list_axes}
    if len(set(lengths.values())) > 1:
        raise ParameterError(f"list axes are zipped and need equal lengths, got {lengths}; use grid for a product")
    sizes = [len(a.spec["values"]) for a in axes if a.kind == "grid"] + list(lengths.values())[:1] + ([samples] if random_axes else [])
    if math.prod(sizes) > MAX_RUNS:
        raise ParameterError(
            f"the design has {' x '.join(map(str, sizes))} = {math.prod(sizes):,} runs, more than {MAX_RUNS:,}; "
            f"split the study into several sweeps (e.g. one per grid value)"
        )
    # blocks: (axis names, (rows, len(names)) values)
    blocks = []
    list_done = rand_done = False
    for k, a in enumerate(axes):
        if a.kind == "grid":
            blocks.append(([a.name], np.asarray(a.spec["values"], dtype=np.float64)[:, None]))
        elif a.kind == "list" and not list_done:
            list_done = True
            blocks.append(([b.name for b in list_axes], np.stack([np.asarray(b.spec["values"], np.float64) for b in list_axes], 1)))
        elif a.kind in RANDOM_KINDS and not rand_done:
            rand_done = True
            cols = []
            for b in random_axes:
                rng = np.random.default_rng([int(seed), axes.index(b)])
                cols.append(_draw(b, rng, samples))
            blocks.append(([b.name for b in random_axes], np.stack(cols, 1)))
    index_sets = itertools.product(*[range(len(v)) for _, v in blocks])
    rows = np.array(list(index_sets), dtype=np.int64).reshape(-1, len(blocks))
    out = {}
    for b, (names, vals) in enumerate(blocks):
        for c, name in enumerate(names):
            out[name] = vals[rows[:, b], c]
    return {a.name: np.ascontiguousarray(out[a.name]) for a in axes}
