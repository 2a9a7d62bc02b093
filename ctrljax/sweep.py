"""Batched Monte Carlo sweeps: ``ctrljax sweep CONFIG.toml --out DIR`` and :func:`run_sweep`.

A sweep config (TOML, or the same structure as a dict) names the base example, fixed
overrides and the axes to vary::

    [sweep]
    example = "ex1-feasible"      # ex1 | ex1-feasible | ex2
    controller = "paper"          # optional: paper | lf-ppc | lf-dsc
    config = "base.toml"          # optional: TOML of parameter overrides, relative to this file
    seed = 0
    samples = 1000                # rows of the random block (uniform / normal / lhs axes)
    chunk = 64                    # runs per vmapped solve (the last chunk is padded)
    trajectories = true           # store e and y on a decimated grid
    trajectory_points = 101

    [set]                         # fixed overrides, as `--set` (options too: t1, n_save, rtol ...)
    t1 = 5.0
    "gamma[1,1]" = 2.0

    [axes."x0[1,1]"]              # one table per axis, named like `--set` (1-based indices)
    kind = "lhs"
    low = 0.0
    high = 0.4

See :mod:`ctrljax.sampling` for the axis kinds and how axes combine, and docs/sweeps.md.

Execution: every run of a chunk goes through one jitted ``vmap`` of
:func:`ctrljax.solve_closed_loop` (``throw=False``, per-run status), sharded over the local
devices along the batch axis. Each finished chunk is written atomically to
``DIR/chunks/chunk_NNNNNN.npz``; ``resume=True`` skips those. At the end ``DIR`` holds
``results.nc`` (one row per run), ``summary.json``, ``plots/`` and the stored config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._float64 import float64
from ._optional import require
from .closed_loop import ClosedLoop
from .config import Config, load_config, read_toml_text, validate
from .io import atomic_path, atomic_write_bytes, atomic_write_text
from .metrics import METRIC_NAMES, METRIC_NOTES, run_metrics, signals, valid_rows, with_peak_points
from .params import OPTION_FIELDS, ParameterError
from .sampling import Axis, build_design, parse_axis
from .simulate import make_loop, solve_closed_loop
from .status import STATUS_MESSAGES, STATUS_NAMES, code, is_ok

__all__ = ["SweepSpec", "load_sweep", "run_sweep", "SweepInterrupted", "METRIC_NAMES", "input_names", "funnel_params"]

SWEEP_KEYS = {
    "example": "base example: ex1 | ex1-feasible | ex2",
    "controller": "controller variant (paper | lf-ppc | lf-dsc)",
    "config": "TOML file of parameter overrides, relative to the sweep file",
    "seed": "integer >= 0 seeding every random axis",
    "samples": "number of random draws (uniform / normal / lhs axes)",
    "chunk": "runs per vmapped solve (>= 1)",
    "trajectories": "store decimated e(t) and y(t) per run (true/false)",
    "trajectory_points": "points of the decimated trajectories (>= 2)",
    "first_pass_steps": "solver steps per run in the first pass; runs that need more continue together "
                        "in full chunks (integer >= 0; 0: one pass; default max_steps // 4)",
    "description": "free text: what the sweep answers",
}
TOP_KEYS = ("sweep", "set", "axes")


class SweepInterrupted(RuntimeError):
    """Raised by the internal stop hook after the requested number of chunks (tests)."""


# ----------------------------------------------------------------------------------------
# config
# ----------------------------------------------------------------------------------------
@dataclass
class SweepSpec:
    doc: dict                  # the sweep document, as read
    source_text: Optional[str] # the TOML text if read from a file
    base_text: Optional[str]   # text of [sweep].config, if any
    base: Config               # example + [sweep].config + [set]
    axes: list[Axis]
    design: dict               # axis name -> (n_runs,) values
    seed: int
    chunk: int
    trajectories: bool
    trajectory_points: int
    first_pass_steps: Optional[int] = None   # None: max_steps // 4 (first_pass_budget)

    @property
    def n_runs(self) -> int:
        return len(next(iter(self.design.values())))

    def identity(self) -> dict:
        """What must match for --resume: the document, the base-config text, the version."""
        from . import __version__

        return {"doc": _jsonable(self.doc), "base_text": self.base_text, "version": __version__}

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if hasattr(x, "isoformat"):
        return x.isoformat()
    return x


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def load_sweep(source, chunk: Optional[int] = None) -> SweepSpec:
    """Read and check a sweep config (path to TOML, TOML text via a Path, or a dict)."""
    source_text, root = None, Path.cwd()
    if isinstance(source, Mapping):
        doc = json.loads(json.dumps(_jsonable(source)))
    else:
        path = Path(source)
        doc, source_text = read_toml_text(path, "sweep config")
        root = path.resolve().parent
    unknown = [k for k in doc if k not in TOP_KEYS]
    if unknown:
        raise ParameterError(f"sweep config: unknown section(s) {unknown}; valid sections are [sweep], [set], [axes.\"NAME\"]")
    sw = doc.get("sweep")
    if not isinstance(sw, Mapping):
        raise ParameterError("sweep config: missing [sweep] table; add [sweep] with example = \"ex1-feasible\"")
    bad = [k for k in sw if k not in SWEEP_KEYS]
    if bad:
        raise ParameterError(
            f"[sweep]: unknown key(s) {bad}; valid keys are: " + "; ".join(f"{k} ({v})" for k, v in SWEEP_KEYS.items())
        )
    if "example" not in sw:
        raise ParameterError("[sweep]: missing example; add e.g. example = \"ex1-feasible\" (ex1 | ex1-feasible | ex2)")
    for key in ("example", "controller", "config", "description"):
        if key in sw and not isinstance(sw[key], str):
            raise ParameterError(f"[sweep] {key}={sw[key]!r}: must be a string in quotes; {SWEEP_KEYS[key]}")
    seed = sw.get("seed", 0)
    if not _is_int(seed) or seed < 0:
        raise ParameterError(f"[sweep] seed={seed!r}: must be an integer >= 0, e.g. seed = 0")
    chunk = sw.get("chunk", 64) if chunk is None else chunk
    if not _is_int(chunk) or chunk <= 0:
        raise ParameterError(f"chunk={chunk!r}: must be an integer >= 1 (runs per vmapped solve), e.g. --chunk 64")
    traj = sw.get("trajectories", True)
    if not isinstance(traj, bool):
        raise ParameterError(f"[sweep] trajectories={traj!r}: must be true or false")
    tpts = sw.get("trajectory_points", 101)
    if not _is_int(tpts) or tpts < 2:
        raise ParameterError(f"[sweep] trajectory_points={tpts!r}: must be an integer >= 2")
    first_pass = sw.get("first_pass_steps")
    if first_pass is not None and (not _is_int(first_pass) or first_pass < 0):
        raise ParameterError(
            f"[sweep] first_pass_steps={first_pass!r}: must be an integer >= 0 (solver steps per run before the runs "
            "that need more are re-batched; 0 turns re-batching off), e.g. first_pass_steps = 100000"
        )

    base_text, config_file = None, None
    if "config" in sw:
        config_file = (root / sw["config"]) if not Path(sw["config"]).is_absolute() else Path(sw["config"])
        try:
            base_text = config_file.read_text()
        except OSError:
            raise ParameterError(f"[sweep] config={sw['config']!r}: cannot read {str(config_file)!r}; give a path relative to the sweep file")
    try:
        base = load_config(sw["example"], config_file, controller=sw.get("controller"))
    except KeyError as err:
        raise ParameterError(f"[sweep] example={sw['example']!r}: unknown example ({err}); use ex1, ex1-feasible or ex2")
    sets = doc.get("set", {})
    if not isinstance(sets, Mapping):
        raise ParameterError("[set] must be a table of name = value")
    overrides = [f"{k}={_toml_value(k, v)}" for k, v in sets.items()]
    base = base.with_overrides(overrides)

    axes_doc = doc.get("axes", {})
    if not isinstance(axes_doc, Mapping) or not axes_doc:
        raise ParameterError("sweep config: no axes; add at least one table such as [axes.\"x0[1,1]\"] with kind = \"uniform\", low, high")
    specs = base.specs
    shapes = {k: v.shape for k, v in base.params.items()}
    axes = []
    for name, spec in axes_doc.items():
        if name in OPTION_FIELDS:
            raise ParameterError(f"axis {name!r}: {name} is a static option (one compile per value); set it in [set] and run one sweep per value")
        axes.append(parse_axis(name, spec, specs, shapes))
    targets = {}
    for a in axes:
        key = (a.param, a.index)
        for (p, idx), other in targets.items():
            if p == a.param and (idx is None or a.index is None or idx == a.index):
                raise ParameterError(f"axes {other!r} and {a.name!r} set the same entries of {p}; keep one")
        targets[key] = a.name
    design = build_design(axes, sw.get("samples"), seed)
    spec = SweepSpec(
        doc=doc, source_text=source_text, base_text=base_text, base=base, axes=axes, design=design,
        seed=seed, chunk=chunk, trajectories=traj, trajectory_points=tpts, first_pass_steps=first_pass,
    )
    _validate_design(spec)
    return spec


def _toml_value(name, v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(name, x) for x in v) + "]"
    raise ParameterError(f"[set] {name}={v!r}: give a number, a string or a nested list of numbers")


def run_params(spec: SweepSpec, rows, names=None) -> dict[str, np.ndarray]:
    """Parameter dict with a leading batch axis for the given run indices (only ``names``, if given)."""
    rows = np.asarray(rows)
    out = {k: np.broadcast_to(v, (len(rows),) + v.shape).copy() for k, v in spec.base.params.items() if names is None or k in names}
    for a in spec.axes:
        if a.param not in out:
            continue
        vals = spec.design[a.name][rows]
        target = out[a.param]
        if a.index is None:
            target[...] = vals.reshape((-1,) + (1,) * (target.ndim - 1))
        else:
            target[(slice(None),) + a.index] = vals
    return out


def _validate_design(spec: SweepSpec) -> None:
    """Every run must satisfy the paper's constraints; the error names the run, its inputs and value.

    The elementwise and pairwise constraints of :func:`ctrljax.config.validate` are checked for
    all runs at once with numpy; the runs that fail (the first of them), the runs at each
    axis's extremes and every distinct observer-gain row go through ``validate`` itself, so
    its messages (and any constraint this fast check does not know) are used."""
    n = spec.n_runs
    swept = {a.param for a in spec.axes}
    # only what the checks read: a million-run design must not copy every parameter a million times
    batch = run_params(spec, np.arange(n), names=swept | {"c", "D", "mu_inf", "mu0", "c_hat_min", "c_hat_max", "l"})
    orders = spec.base.example.plant.orders
    n_max = max(orders)
    exists = np.array([[j < k for j in range(n_max)] for k in orders])
    bad = np.zeros(n, dtype=bool)
    for name in swept:
        sp = spec.base.specs[name]
        v = batch[name].reshape(n, *batch[name].shape[1:])
        if sp.shape == "step":
            mask = exists.copy()
            if name == "varpi":
                mask[:, 0] = False
            v = v[:, mask]
        elif sp.shape == "weights":
            v = v[:, exists]
        v = v.reshape(n, -1)
        bad |= ~np.all(np.isfinite(v), axis=1)
        if sp.constraint == "positive":
            bad |= np.any(v <= 0, axis=1)
        elif sp.constraint == "nonnegative":
            bad |= np.any(v < 0, axis=1)
        elif sp.constraint == "gt1":
            bad |= np.any(v <= 1, axis=1)
        elif sp.constraint == "k":
            bad |= np.any((v <= 0) | (v > 1), axis=1)
    bad |= np.any(batch["c"] <= batch["D"], axis=1)
    bad |= batch["mu_inf"] >= batch["mu0"]
    bad |= np.any(batch["c_hat_min"] >= batch["c_hat_max"], axis=1)
    check = set(np.flatnonzero(bad).tolist())
    for a in spec.axes:
        check.add(int(np.argmin(spec.design[a.name])))
        check.add(int(np.argmax(spec.design[a.name])))
    if "l" in swept:
        _, first = np.unique(batch["l"].reshape(n, -1), axis=0, return_index=True)
        check.update(first.tolist())
    for i in sorted(check, key=lambda i: (not bad[i], i)):
        params = {**spec.base.params, **{k: v[i] for k, v in batch.items()}}
        try:
            validate(dataclasses.replace(spec.base, params=params))
        except ParameterError as err:
            values = ", ".join(f"{a.name}={spec.design[a.name][i]:.6g}" for a in spec.axes)
            raise ParameterError(
                f"run {i} of {n} ({values}) breaks a constraint: {err}. Narrow the axis range "
                f"(uniform/lhs low, high or normal low/high clip) so every sample is valid"
            ) from None


# ----------------------------------------------------------------------------------------
# the batched solve
# ----------------------------------------------------------------------------------------
def _canonical_loop(cfg: Config) -> ClosedLoop:
    """The loop with t1 and n_save normalised: the solve reads the horizon from ``ts`` only,
    so sweeps that differ only in horizon share one compiled function."""
    loop = make_loop(cfg)
    return ClosedLoop(plant=loop.plant, options=loop.options.replace(t1=1.0, n_save=2))


def _one_run(loop: ClosedLoop, p: dict, ts, max_steps: Optional[int] = None, resume=None):
    """One run's status, metrics (ctrljax.metrics) and e, y on the save grid ``ts`` (NaN after t_end),
    and its RawSolution (what a later pass continues from when the run stopped at ``max_steps``), which
    is on ``ts`` with the options' ``peak_points`` merged in (metrics.with_peak_points), as the maxima."""
    grid, save_index = with_peak_points(ts, loop.options.peak_points)
    raw = solve_closed_loop(loop, p, grid, max_steps=max_steps, resume=resume)
    sig = signals(loop, p, grid, raw.ys)
    valid = valid_rows(grid, raw.t_end, loop.infeasible_start(p))[save_index]
    y = jnp.where(valid[:, None], raw.ys.x[save_index, :, 0], jnp.nan)
    out = dict(status=raw.status, t_end=raw.t_end, num_steps=raw.num_steps, e=y - sig["y_ref"][save_index], y=y,
               **run_metrics(loop, p, raw, sig, save_index))
    return out, raw


def _chunk(loop: ClosedLoop, params: dict, ts, max_steps: Optional[int] = None):
    # the RawSolutions are returned also where nothing continues from them (Dask, one pass): the
    # same outputs compile to the same arithmetic, so Dask and in-process results stay bit-identical
    return jax.vmap(lambda p: _one_run(loop, p, ts, max_steps))(params)


def _continued_chunk(loop: ClosedLoop, params: dict, ts, raws, max_steps: int):
    return jax.vmap(lambda p, r: _one_run(loop, p, ts, max_steps, r)[0])(params, raws)


#: one compile per (loop options, chunk size, n_save, step budget): padding keeps the chunk size fixed
_solve_chunk = eqx.filter_jit(_chunk)
_continue_chunk = eqx.filter_jit(_continued_chunk)


def first_pass_budget(spec: "SweepSpec") -> Optional[int]:
    """Steps per run of the first pass (None: one pass). A chunk is one vmapped adaptive solve that
    runs until its slowest lane is done, so one stiff run makes its whole chunk pay for its steps
    (measured on the ready Monte Carlo sweep: 5 of 64 runs hit max_steps = 400,000 where the others
    took 41,000-56,000, and each chunk holding one took 8x as long; benchmarks/README.md, "Lock-step
    waste"). So every run first gets ``first_pass_steps`` (default max_steps // 4); the runs that
    need more continue from where they stopped, re-batched into full chunks (:func:`_rebatched_chunks`)."""
    most = spec.base.options.max_steps
    budget = most // 4 if spec.first_pass_steps is None else spec.first_pass_steps
    return budget if 0 < budget < most else None


def _check_device_count(devices) -> None:
    if devices is not None and (not _is_int(devices) or devices < 1):
        raise ParameterError(f"--devices {devices!r}: must be an integer >= 1")


def _devices(devices):
    local = jax.local_devices()
    _check_device_count(devices)
    if devices is None:
        return local
    if devices > len(local):
        raise ParameterError(
            f"--devices {devices}: only {len(local)} local device(s) ({local[0].platform}); use --devices {len(local)} or fewer"
        )
    return local[:devices]


def _place(params: dict, ts, devs):
    if len(devs) == 1:
        return jax.device_put(params, devs[0]), jax.device_put(ts, devs[0])
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    mesh = Mesh(np.asarray(devs), ("batch",))
    return jax.device_put(params, NamedSharding(mesh, P("batch"))), jax.device_put(ts, NamedSharding(mesh, P()))


def _host_record(out: dict) -> dict:
    """Chunk arrays as stored: status codes, failure time (NaN for ok, 0 for an infeasible start)."""
    status = out["status"].astype(np.int64)
    failure_time = np.where(is_ok(status), np.nan, np.where(status == code("infeasible_start"), 0.0, out["t_end"]))
    rec = {k: v for k, v in out.items() if k not in ("e", "y")}
    rec.update(status=status.astype(np.int8), failure_time=failure_time, num_steps=out["num_steps"].astype(np.int64))
    rec["_e"], rec["_y"] = out["e"], out["y"]
    return rec


def _padded(rows: np.ndarray, chunk: int) -> np.ndarray:
    return np.concatenate([rows, np.full(chunk - len(rows), rows[0], dtype=rows.dtype)])


def _run_chunk(loop, spec: SweepSpec, rows: np.ndarray, ts_np: np.ndarray, devs, max_steps: Optional[int] = None):
    """Solve ``rows`` (padded to spec.chunk by repeating the first row) with at most ``max_steps``
    steps per run (default: the options'); return host arrays and the RawSolutions (on device)."""
    p_dev, ts_dev = _place(run_params(spec, _padded(rows, spec.chunk)), jnp.asarray(ts_np), devs)
    out, raws = jax.block_until_ready(_solve_chunk(loop, p_dev, ts_dev, max_steps))
    return _host_record(jax.tree_util.tree_map(lambda a: np.asarray(a)[:len(rows)], out)), raws


def _continue_runs(loop, spec: SweepSpec, rows: np.ndarray, raws, ts_np, devs, max_steps: int) -> dict:
    """Continue the runs ``rows`` from their first-pass RawSolutions ``raws`` (stacked, one per row)
    for at most ``max_steps`` more steps, in one padded chunk; return their host arrays."""
    pad = _padded(np.arange(len(rows)), spec.chunk)
    p_dev, ts_dev = _place(run_params(spec, rows[pad]), jnp.asarray(ts_np), devs)
    r_dev, _ = _place(jax.tree_util.tree_map(lambda a: a[pad], raws), ts_dev, devs)
    out = jax.block_until_ready(_continue_chunk(loop, p_dev, ts_dev, r_dev, max_steps))
    return _host_record(jax.tree_util.tree_map(lambda a: np.asarray(a)[:len(rows)], out))


# ----------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------
def _chunk_path(out_dir: Path, k: int) -> Path:
    return out_dir / "chunks" / f"chunk_{k:06d}.npz"


def _write_chunk(path: Path, rows: np.ndarray, res: dict, wall: float, keep_traj: Optional[np.ndarray]) -> None:
    arrays = {k: v for k, v in res.items() if not k.startswith("_")}
    if keep_traj is not None:
        arrays["e"] = res["_e"][:, keep_traj]
        arrays["y"] = res["_y"][:, keep_traj]
    buf = io.BytesIO()
    np.savez(buf, rows=rows, wall=np.float64(wall), **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _read_chunk(path: Path, rows: np.ndarray) -> Optional[dict]:
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
    except Exception:
        return None
    if "rows" not in data or not np.array_equal(data["rows"], rows):
        return None
    return data


def _device_layout(devs) -> dict:
    devs = devs if devs is not None else jax.local_devices()
    return {"count": len(devs), "platform": devs[0].platform}


def _prepare_dir(out_dir: Path, spec: SweepSpec, resume: bool, devs=None) -> None:
    from . import __version__

    ident_path = out_dir / "sweep.json"
    if out_dir.exists() and not out_dir.is_dir():
        raise ParameterError(f"--out {str(out_dir)!r} is a file; give a folder")
    if resume:
        if not ident_path.exists():
            raise ParameterError(f"--resume: {str(out_dir)!r} holds no sweep (no sweep.json); run without --resume to start one")
        stored = json.loads(ident_path.read_text())
        if stored.get("identity") != json.loads(json.dumps(spec.identity())):
            diff = [k for k in ("doc", "base_text", "version") if stored.get("identity", {}).get(k) != spec.identity()[k]]
            raise ParameterError(
                f"--resume: the config differs from the one stored in {str(ident_path)!r} (differs in: {', '.join(diff) or 'format'}); "
                f"resume with the stored config (copy {out_dir}/sweep.toml) or start a new --out"
            )
        layout = _device_layout(devs)
        if stored.get("devices", layout) != layout:
            raise ParameterError(
                f"--resume: the sweep was started on {stored['devices']['count']} {stored['devices']['platform']} device(s), "
                f"now {layout['count']} {layout['platform']}; the sharding changes the solver's step sequences in the last "
                f"bits, so resume with --devices {stored['devices']['count']} on that platform (or start a new --out)"
            )
        if stored.get("chunk") != spec.chunk:
            raise ParameterError(
                f"--resume: chunk={spec.chunk} differs from the stored chunk={stored.get('chunk')}; pass --chunk {stored.get('chunk')} or omit --chunk"
            )
        return
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ParameterError(
            f"--out {str(out_dir)!r} already exists and is not empty; pass --resume to continue that sweep, or choose a new folder "
            f"(nothing was overwritten)"
        )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "chunks").mkdir(exist_ok=True)
        meta = {
            "identity": spec.identity(),
            "fingerprint": spec.fingerprint(),
            "chunk": spec.chunk,
            "devices": _device_layout(devs),
            "n_runs": spec.n_runs,
            "ctrljax_version": __version__,
            "jax_version": jax.__version__,
        }
        atomic_write_text(ident_path, json.dumps(meta, indent=2) + "\n")
        if spec.source_text is not None:
            atomic_write_text(out_dir / "sweep.toml", spec.source_text)
        if spec.base_text is not None:
            atomic_write_text(out_dir / "base_config.toml", spec.base_text)
    except OSError as err:
        raise ParameterError(f"--out {str(out_dir)!r}: cannot write there ({err.strerror or err}); choose a writable folder") from None


# ----------------------------------------------------------------------------------------
# the sweep
# ----------------------------------------------------------------------------------------
@float64
def run_sweep(
    config_path_or_dict,
    out_dir,
    resume: bool = False,
    chunk: Optional[int] = None,
    devices: Optional[int] = None,
    progress: bool = True,
    plots: bool = True,
    client=None,
    format: str = "netcdf",
    _stop_after: Optional[int] = None,
    _print: bool = True,
):
    """Run (or resume) a sweep into ``out_dir`` and return the xarray Dataset (one row per run).

    ``chunk`` overrides ``[sweep].chunk``; ``devices`` limits the local devices used (default:
    all; with ``client``: the devices per chunk on a worker, default 1); ``plots=False`` skips the
    figures; ``client`` (a ``distributed.Client``) solves the chunks as tasks on its workers
    (:mod:`ctrljax.cluster`); ``format="zarr"`` writes ``results.zarr`` chunk by chunk (for sweeps
    bigger than memory) instead of ``results.nc``. ``_stop_after`` (internal) raises :class:`SweepInterrupted` after that many new chunks.
    """
    out_dir = Path(out_dir)
    if format not in RESULT_FORMATS:
        raise ParameterError(f"--format {format!r}: choose {' or '.join(RESULT_FORMATS)}")
    if format == "zarr":
        require("zarr", "zarr", "--format zarr")
    if resume and chunk is None and (out_dir / "sweep.json").exists():
        try:
            chunk = json.loads((out_dir / "sweep.json").read_text()).get("chunk")
        except (OSError, ValueError):
            chunk = None
    spec = load_sweep(config_path_or_dict, chunk=chunk)
    devs = _devices(devices) if client is None else _worker_devices(client, devices)
    if spec.chunk % len(devs):
        k = len(devs)
        raise ParameterError(
            f"chunk={spec.chunk} is not a multiple of the {k} devices; use --chunk {math.ceil(spec.chunk / k) * k} or --devices 1"
        )
    fit = math.ceil(spec.n_runs / len(devs)) * len(devs)
    if spec.chunk > fit:   # a chunk larger than the sweep would solve (and allocate) padding only
        spec = dataclasses.replace(spec, chunk=fit)
    _prepare_dir(out_dir, spec, resume, devs)

    opts = spec.base.options
    ts_np = np.linspace(0.0, opts.t1, opts.n_save)
    keep = None
    if spec.trajectories:
        keep = np.unique(np.round(np.linspace(0, opts.n_save - 1, min(spec.trajectory_points, opts.n_save))).astype(int))
    loop = _canonical_loop(spec.base)
    n, c = spec.n_runs, spec.chunk
    n_chunks = math.ceil(n / c)
    chunk_rows = [np.arange(k * c, min(n, (k + 1) * c)) for k in range(n_chunks)]

    done = {}
    if resume:
        for k, rows in enumerate(chunk_rows):
            if _chunk_path(out_dir, k).exists():
                d = _read_chunk(_chunk_path(out_dir, k), rows)
                if d is not None:
                    done[k] = {"status": d["status"], "wall": d["wall"]}   # the arrays are read again at the end
    failures = sum(int(np.sum(~is_ok(d["status"]))) for d in done.values())
    bar = _progress(n, sum(len(chunk_rows[k]) for k in done), failures, progress)
    pending = [k for k in range(n_chunks) if k not in done]
    try:
        for k, res, wall in _solved_chunks(pending, chunk_rows, loop, spec, ts_np, devs, client, _stop_after):
            rows = chunk_rows[k]
            try:
                _write_chunk(_chunk_path(out_dir, k), rows, res, wall, keep)
            except OSError as err:
                raise ParameterError(
                    f"could not write chunk {k} to {str(_chunk_path(out_dir, k))!r} ({err.strerror or err}); the "
                    f"{len(done)} finished chunk(s) are intact: free space or fix permissions and rerun with --resume"
                ) from None
            done[k] = {"status": res["status"], "wall": wall}
            failures += int(np.sum(~is_ok(res["status"])))
            if bar is not None:
                bar.update(len(rows))
                bar.set_postfix(failures=failures, chunk=f"{wall:.1f}s")
    finally:
        if bar is not None:
            bar.close()

    try:
        if format == "zarr":
            ds = _write_zarr(spec, chunk_rows, out_dir, ts_np, keep)
        else:
            ds = _assemble(spec, [_read_chunk(_chunk_path(out_dir, k), rows) for k, rows in enumerate(chunk_rows)], ts_np, keep)
            _write_dataset(ds, out_dir / "results.nc")
        summary = summarize(ds, spec)
        summary["timing"] = {
            "chunk_wall_s": [float(done[k]["wall"]) for k in range(n_chunks)],
            "devices": [str(d) for d in devs],
            "note": "wall time per chunk; the first chunk of a process (of each Dask worker) includes compilation",
        }
        atomic_write_text(out_dir / "summary.json", json.dumps(_no_nan(summary), indent=2, allow_nan=False) + "\n")
        if plots:
            write_plots(ds, spec, out_dir / "plots")
    except OSError as err:
        raise ParameterError(f"could not write results in {str(out_dir)!r} ({err.strerror or err}); chunks are intact, rerun with --resume") from None
    if _print:
        print(format_table(summary))
    return ds


#: how often a Dask sweep submits its unfinished chunks again after the cluster lost the scattered spec
DASK_LOST_SPEC_RETRIES = 2


def _solved_chunks(pending, chunk_rows, loop, spec, ts_np, devs, client, stop_after):
    """Yield ``(k, host arrays, wall s)`` for every pending chunk: in process, in order, or as Dask
    tasks, as they finish (the rest are cancelled if the caller stops early)."""
    if client is None:
        yield from _rebatched_chunks(pending, chunk_rows, loop, spec, ts_np, devs, stop_after)
        return
    import uuid

    from distributed import as_completed
    from distributed.client import FutureCancelledError

    from .cluster import solve_chunk_task

    left, n = list(pending), 0
    for attempt in range(1 + DASK_LOST_SPEC_RETRIES):
        # the spec goes to every worker once; a task that needs it after the last worker holding it
        # died is cancelled by the scheduler ("lost scattered data": seen with a worker killed on a
        # loaded machine, broadcast or not), so the unfinished chunks are submitted again with it
        spec_future = client.scatter(spec, broadcast=True, hash=False)
        tag = uuid.uuid4().hex[:8]
        futures = {client.submit(solve_chunk_task, spec_future, chunk_rows[k], ts_np, len(devs), key=f"ctrljax-chunk-{k:06d}-{tag}"): k
                   for k in left}
        lost = None
        try:
            for fut in as_completed(futures):
                if stop_after is not None and n >= stop_after:
                    raise SweepInterrupted(f"stopped after {n} chunk(s) (test hook)")
                try:
                    res, wall = fut.result()
                except FutureCancelledError as err:
                    if attempt == DASK_LOST_SPEC_RETRIES:
                        raise
                    lost = err
                    break
                n += 1
                left.remove(futures[fut])
                yield futures[fut], res, wall
        finally:
            client.cancel(list(futures))
        if lost is None:
            return
        print(f"ctrljax sweep: {lost}; submitting the {len(left)} unfinished chunk(s) again with the spec scattered anew "
              f"(try {attempt + 2} of {1 + DASK_LOST_SPEC_RETRIES})", file=sys.stderr, flush=True)


def _rebatched_chunks(pending, chunk_rows, loop, spec, ts_np, devs, stop_after):
    """In process: every chunk's first pass gets ``first_pass_budget(spec)`` steps per run; the runs
    still unfinished then (status max_steps below the options' max_steps) wait in a pool, and every
    ``spec.chunk`` of them (the rest at the end) continue together, from where each stopped, for the
    remaining steps. A chunk is yielded once all its runs are done; its wall time is its first pass
    plus its runs' share of the continuation batches they were in."""
    budget = first_pass_budget(spec)
    later = code("max_steps")
    held, pool = {}, []        # k -> [record, runs left, wall]; pool: (k, index in chunk, raw on device)

    def continue_pool(n):
        batch, pool[:] = pool[:n], pool[n:]
        rows = np.array([chunk_rows[k][i] for k, i, _ in batch])
        raws = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[r for _, _, r in batch])
        start = time.perf_counter()
        rec = _continue_runs(loop, spec, rows, raws, ts_np, devs, spec.base.options.max_steps - budget)
        share = (time.perf_counter() - start) / spec.chunk
        for j, (k, i, _) in enumerate(batch):
            entry = held[k]
            for name, arr in rec.items():
                entry[0][name][i] = arr[j]
            entry[1] -= 1
            entry[2] += share

    def finished():
        for k in [k for k, entry in held.items() if entry[1] == 0]:
            rec, _, wall = held.pop(k)
            yield k, rec, wall

    for n, k in enumerate(pending):
        if stop_after is not None and n >= stop_after:
            raise SweepInterrupted(f"stopped after {n} chunk(s) (test hook)")
        start = time.perf_counter()
        rec, raws = _run_chunk(loop, spec, chunk_rows[k], ts_np, devs, budget)
        wall = time.perf_counter() - start
        left = np.flatnonzero(rec["status"] == later) if budget is not None else np.zeros(0, int)
        if len(left):   # writable copies: the continued runs' rows are filled in later
            rec = {name: np.array(arr) for name, arr in rec.items()}
        held[k] = [rec, len(left), wall]
        pool.extend((k, int(i), jax.tree_util.tree_map(lambda a: a[i], raws)) for i in left)
        del raws   # only the continued runs' states stay on the device, not the whole chunk's
        while len(pool) >= spec.chunk:
            continue_pool(spec.chunk)
        yield from finished()
    while pool:
        continue_pool(spec.chunk)
    yield from finished()


class _WorkerDevice:
    """What a chunk is solved on, per worker: ``count`` devices of ``platform`` (for the layout)."""

    def __init__(self, platform):
        self.platform = platform

    def __repr__(self):
        return f"a {self.platform} device of a Dask worker"


def _worker_devices(client, devices) -> list:
    """Devices per chunk on the workers (default 1), checked on every worker now, not mid-sweep."""
    _check_device_count(devices)
    n = devices or 1

    def probe():
        import jax

        return [d.platform for d in jax.local_devices()]

    found = client.run(probe)
    if not found:
        raise ParameterError("--dask: the cluster has no workers yet; start some (or wait for them) and rerun")
    short = {w: len(p) for w, p in found.items() if len(p) < n}
    if short:
        raise ParameterError(f"--devices {n}: worker(s) {short} have fewer local devices; use --devices {min(short.values())}")
    platforms = {p[0] for p in found.values()}
    if len(platforms) > 1:
        raise ParameterError(f"--dask: the workers mix platforms {sorted(platforms)}; a sweep's chunks must be solved alike")
    return [_WorkerDevice(platforms.pop())] * n


def _no_nan(x):
    """Strict JSON: NaN / inf become null."""
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_no_nan(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _progress(total, initial, failures, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    bar = tqdm(total=total, initial=initial, unit="run", desc="sweep", file=sys.stderr, dynamic_ncols=True)
    bar.set_postfix(failures=failures)
    return bar


def _assemble(spec: SweepSpec, chunks: list[dict], ts_np: np.ndarray, keep, whole: bool = True) -> "xarray.Dataset":
    """The dataset of ``chunks`` (all of the sweep's, in order; ``whole=False``: consecutive ones)."""
    import xarray as xr

    from . import __version__

    cat = lambda k: np.concatenate([c[k] for c in chunks])
    rows = cat("rows")
    assert np.array_equal(rows, np.arange(spec.n_runs) if whole else np.arange(rows[0], rows[0] + len(rows)))
    orders = spec.base.example.plant.orders
    N, n_max = len(orders), max(orders)
    coords = {"run": rows, "output": [f"y{m + 1}" for m in range(N)], "step": np.arange(1, n_max + 1)}
    data = {}
    # the sampled inputs are coordinates on `run`: ds.set_index(run=[...]).unstack("run") makes a grid an N-d array
    for a in spec.axes:
        coords[a.var_name] = ("run", spec.design[a.name][rows], {"parameter": a.name, "kind": a.kind, "role": "input",
                                                           **{k: _attr(v) for k, v in a.spec.items() if k != "kind"}})
    data["status"] = ("run", cat("status"), {
        "flag_values": np.arange(len(STATUS_NAMES), dtype=np.int8), "flag_meanings": " ".join(STATUS_NAMES)})
    data["status_name"] = ("run", np.array([STATUS_NAMES[s] for s in cat("status")], dtype=object))
    data["status_message"] = ("run", np.array([STATUS_MESSAGES[s] for s in cat("status")], dtype=object),
                              {"long_name": "what the status means and what to change"})
    data["failure_time"] = ("run", cat("failure_time"), {"units": "s", "note": "NaN for ok runs; 0 for infeasible_start"})
    data["t_end"] = ("run", cat("t_end"), {"units": "s"})
    data["num_steps"] = ("run", cat("num_steps"))
    for m in METRIC_NAMES:
        data[m] = (("run", "output"), cat(m), {"role": "metric"})
    data["observer_error_rms"] = (("run", "output", "step"), cat("observer_error_rms"), {"role": "metric"})
    if keep is not None:
        coords["time"] = ("time", ts_np[keep], {"units": "s", "long_name": "time"})
        data["e"] = (("run", "time", "output"), cat("e"), {"long_name": "tracking error e = y - y_d", "note": "NaN after t_end"})
        data["y"] = (("run", "time", "output"), cat("y"), {"long_name": "output y"})
    p = spec.base.params
    attrs = {
        "title": "ctrljax sweep",
        "example": spec.base.example.name,
        "controller": spec.base.options.controller,
        "c_hat_law": spec.base.options.c_hat_law,
        "seed": spec.seed,
        "chunk": spec.chunk,
        "t1": spec.base.options.t1,
        "n_save": spec.base.options.n_save,
        "peak_points": spec.base.options.peak_points,   # where the maxima also look (ctrljax.metrics)
        "solver": f"{spec.base.options.solver} rtol={spec.base.options.rtol} atol={spec.base.options.atol}",
        "ctrljax_version": __version__,
        "sweep_config": json.dumps(spec.identity()["doc"]),   # nested: netCDF has no attribute type for it
        **{f"funnel_{k}": float(p[k]) for k in FUNNEL_PARAMS},
        "metric_notes": METRIC_NOTES,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


#: the performance function (15)'s parameters, stored as attributes funnel_mu0, ... of a dataset
FUNNEL_PARAMS = ("mu0", "mu_inf", "a", "k")


def _attr(v):
    """An axis setting as a netCDF attribute: numbers and lists of numbers as they are, booleans as 0/1."""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, list):
        return np.asarray(v, dtype=np.float64)
    return v


def input_names(ds) -> list[str]:
    """The varied inputs of a sweep dataset (one per axis): coordinates on `run` (data variables in
    datasets written before they became coordinates)."""
    return [v for v in list(ds.coords) + list(ds.data_vars) if ds[v].attrs.get("role") == "input"]


def funnel_params(ds) -> dict:
    """mu0, mu_inf, a, k of the dataset's funnel (15)."""
    if "funnel" in ds.attrs:   # written before the attributes were plain values
        return json.loads(ds.attrs["funnel"])
    return {k: float(ds.attrs[f"funnel_{k}"]) for k in FUNNEL_PARAMS}


def netcdf_engine() -> str:
    """h5netcdf where h5py is importable, else netCDF4 (both write netCDF-4/HDF5 files)."""
    import importlib.util

    if importlib.util.find_spec("h5netcdf") is not None and importlib.util.find_spec("h5py") is not None:
        return "h5netcdf"
    if importlib.util.find_spec("netCDF4") is not None:
        return "netcdf4"
    raise ParameterError("writing results.nc needs h5netcdf + h5py or netCDF4; pip install h5py")


RESULT_FORMATS = ("netcdf", "zarr")


def _write_zarr(spec: SweepSpec, chunk_rows, out_dir: Path, ts_np, keep):
    """results.zarr, appended one chunk at a time along `run` (only one chunk in memory), built in a
    hidden folder beside it and renamed into place; returns the store opened lazily."""
    import xarray as xr

    from .io import commit_dir, discard_dir, staging_dir

    target = out_dir / "results.zarr"
    staging = staging_dir(target)
    try:
        for k, rows in enumerate(chunk_rows):
            part = _assemble(spec, [_read_chunk(_chunk_path(out_dir, k), rows)], ts_np, keep, whole=False)
            part.to_zarr(staging, mode="w" if k == 0 else "a", append_dim=None if k == 0 else "run", zarr_format=2)
        commit_dir(staging, target)
    finally:
        discard_dir(staging)
    return xr.open_zarr(target)


def _write_dataset(ds, path: Path) -> None:
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine=netcdf_engine())


def load_results(out_dir):
    """The dataset of a finished sweep folder (results.zarr opened lazily, if the sweep wrote one)."""
    import xarray as xr

    if (Path(out_dir) / "results.zarr").is_dir():
        return xr.open_zarr(Path(out_dir) / "results.zarr")
    with xr.open_dataset(Path(out_dir) / "results.nc", engine=netcdf_engine()) as ds:
        return ds.load()


# ----------------------------------------------------------------------------------------
# summary, table, plots
# ----------------------------------------------------------------------------------------
QUANTILES = (0.0, 0.05, 0.5, 0.95, 1.0)


def summarize(ds, spec: Optional[SweepSpec] = None, worst: int = 5) -> dict:
    status = ds["status"].values
    n = len(status)
    counts = {name: int(np.sum(status == i)) for i, name in enumerate(STATUS_NAMES)}
    okm = is_ok(status)
    inputs = input_names(ds)
    out = {
        "n_runs": n,
        "status_counts": counts,
        "status_messages": {name: STATUS_MESSAGES[code(name)] for name, k in counts.items() if k and name != "ok"},
        "success_rate": counts["ok"] / n if n else float("nan"),
        "quantiles": [f"q{int(q * 100):02d}" for q in QUANTILES],
        "metrics_ok_runs": {},
    }
    for m in METRIC_NAMES:
        out["metrics_ok_runs"][m] = {}
        for o in ds["output"].values:
            vals = ds[m].sel(output=o).values[okm]
            vals = vals[np.isfinite(vals)]
            out["metrics_ok_runs"][m][str(o)] = [float(np.quantile(vals, q)) for q in QUANTILES] if len(vals) else None
    ratio = np.nanmax(np.where(np.isfinite(ds["max_funnel_ratio"].values), ds["max_funnel_ratio"].values, np.nan), axis=1) \
        if n else np.array([])
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    ft = np.where(okm, np.inf, ds["failure_time"].values)
    isen = np.nansum(ds["ISE_normalised"].values, axis=1) if n else np.array([])
    # failures first (earliest first), then the largest max funnel ratio, then int (e/mu)^2
    order = np.lexsort((-isen, -ratio, ft, okm))
    out["worst_runs"] = []
    for i in order[:worst]:
        out["worst_runs"].append({
            "run": int(ds["run"].values[i]),
            "status": STATUS_NAMES[int(status[i])],
            "failure_time": None if okm[i] else float(ds["failure_time"].values[i]),
            "max_funnel_ratio": [float(x) for x in ds["max_funnel_ratio"].values[i]],
            "ISE_normalised": [float(x) for x in ds["ISE_normalised"].values[i]],
            "inputs": {ds[v].attrs["parameter"]: float(ds[v].values[i]) for v in inputs},
        })
    return out


def format_table(summary: dict) -> str:
    lines = []
    c = summary["status_counts"]
    lines.append(f"{summary['n_runs']} runs: success rate {summary['success_rate']:.1%}  ("
                 + ", ".join(f"{k} {v}" for k, v in c.items() if v) + ")")
    lines.append("metric quantiles over ok runs: " + "  ".join(summary["quantiles"]))
    for m, per in summary["metrics_ok_runs"].items():
        for o, q in per.items():
            if q is None:
                continue
            lines.append(f"  {m + ' ' + o:<22}" + " ".join(f"{x:>10.4g}" for x in q))
    lines.append("worst runs:")
    for w in summary["worst_runs"]:
        ft = "" if w["failure_time"] is None else f" at t={w['failure_time']:.4g}s"
        ins = ", ".join(f"{k}={v:.4g}" for k, v in w["inputs"].items())
        lines.append(f"  run {w['run']:>6}: {w['status']}{ft}  max|e|/bound={max(w['max_funnel_ratio']):.3f}  "
                     f"sum int(e/mu)^2={sum(w['ISE_normalised']):.4g}  {ins}")
    return "\n".join(lines)


def write_plots(ds, spec: SweepSpec, plot_dir: Path) -> list[Path]:
    """The figures of :mod:`ctrljax.analysis`, saved into ``plot_dir``."""
    from . import analysis
    from .plots import save_figure

    paths = []
    if "e" in ds:
        paths.append(save_figure(analysis.envelope_figure(ds), plot_dir / "funnel_envelope.png"))
    paths.append(save_figure(analysis.histogram_figure(ds), plot_dir / "metric_histograms.png"))
    inputs = analysis.input_names(ds)
    for v in inputs:
        paths.append(save_figure(analysis.metrics_vs_input_figure(ds, v), plot_dir / f"metrics_vs_{v}.png"))
    if inputs:
        paths.append(save_figure(analysis.failure_map_figure(ds), plot_dir / "failure_map.png"))
        if len(ds["run"]) >= 3:
            paths.append(save_figure(analysis.sensitivity_figure(ds), plot_dir / "sensitivity.png"))
    return paths
