"""Gradient-based gain tuning through diffrax (optax), with a CMA-ES baseline.

``ctrljax tune CONFIG.toml --out DIR [--resume]`` or ``tune(config, out_dir)`` from Python.

The tuning config (TOML, see ``docs/tuning.md`` and ``sweeps/tune_*.toml``) names the base
example, the trainable parameters with their bounds, the objective weights, the training and
validation scenarios and the optimiser. The trainable parameters live in an unconstrained
vector ``z``; each entry maps to its parameter by ``lower + (upper - lower) sigmoid(z)`` (finite
box) or ``lower + softplus(z)`` (no upper bound), so positivity and bounds hold by construction
and the gradient never dies on a clipped bound. The objective is the weighted sum of
per-term values, each divided by its value at the initial parameters on the training batch
(``normalise = true``), averaged over a ``vmap``-ed batch of scenarios. Runs that end early
(funnel violated, blow-up, max_steps) score a large penalty instead of NaN.
"""

from __future__ import annotations

import csv
import dataclasses
import io as _io
import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._float64 import float64
from ._optional import require
from .config import Config, load_config, validate
from .io import atomic_write_bytes, atomic_write_text
from .observer import is_hurwitz
from .params import OPTION_FIELDS, ParameterError
from .metrics import run_metrics, signals
from .simulate import make_loop, solve_closed_loop
from .status import STATUS_NAMES, RunStatus

__all__ = [
    "TERMS",
    "TRAINABLE",
    "TuneSetup",
    "TuneResult",
    "Reparam",
    "parse_tune_config",
    "build_setup",
    "tune",
    "cma_baseline",
]

#: objective terms, in the order of the weight vector
TERMS = ("ISE_normalised", "IAE", "control_energy", "max_u", "funnel_barrier", "observer_error")

#: parameters that may be trained (design parameters; plant/scenario data may not)
TRAINABLE = (
    "gamma", "delta", "r", "l", "varpi", "m", "tau",          # controller and observer gains
    "gamma_c", "sigma_c", "eps", "q", "a_c", "c_hat0",          # c_hat laws
    "mu_inf", "a", "k",                                        # funnel, if the user allows
    "m_bar", "rbf_width", "Q_scale",
)

_TUNE_KEYS = {
    "example", "controller", "set", "t1", "n_save", "rtol", "atol", "max_steps", "dt0", "solver",
    "adjoint", "iterations", "learning_rate", "lr_schedule", "lr_final_fraction", "clip_norm",
    "validate_every", "patience", "min_delta", "seed", "cma_evaluations", "cma_sigma0", "cma_popsize",
}
_OBJECTIVE_KEYS = set(TERMS) | {"max_u_p", "margin_target", "failure_penalty", "normalise", "grid_power", "metrics_n_save"}
_SCENARIO_KEYS = {"n_train", "n_val", "seed", "perturb", "scale", "ranges", "train", "val", "include_nominal"}


# ----------------------------------------------------------------------------- configuration
@dataclass
class TuneSettings:
    iterations: int = 30
    learning_rate: float = 0.05
    lr_schedule: str = "cosine"     # constant | cosine
    lr_final_fraction: float = 0.1
    clip_norm: float = 1.0
    validate_every: int = 5
    patience: int = 3               # validations without improvement before stopping
    min_delta: float = 1e-4         # relative improvement that counts
    seed: int = 0
    adjoint: str = "auto"           # forward (diffrax.ForwardMode + jacfwd) | reverse (RecursiveCheckpointAdjoint) | auto
    cma_evaluations: int = 0        # candidate evaluations for the CMA-ES baseline (0: no baseline)
    cma_sigma0: float = 0.5
    cma_popsize: int = 6


@dataclass
class Trainable:
    name: str
    index: tuple            # flat indices into the parameter array (the entries that exist)
    shape: tuple
    lower: np.ndarray       # per entry
    upper: np.ndarray       # per entry (inf: no upper bound)
    init: np.ndarray        # per entry


@dataclass
class TuneSetup:
    cfg: Config                     # base config (tuning horizon and tolerances applied)
    trainables: list
    weights: np.ndarray             # (len(TERMS),)
    objective: dict                 # max_u_p, margin_target, failure_penalty, normalise
    train: dict                     # stacked scenario params (B, ...)
    val: dict
    train_labels: list
    val_labels: list
    settings: TuneSettings
    raw: dict                       # the parsed config document (for the record)

    @property
    def reparam(self) -> "Reparam":
        return Reparam(self.trainables)


def _err(msg: str):
    raise ParameterError(msg)


def _check_keys(doc: Mapping, allowed: set, where: str):
    for key in doc:
        if key not in allowed:
            _err(f"tune config [{where}]: unknown key {key!r}; valid keys are {', '.join(sorted(allowed))}")


def parse_tune_config(source) -> dict:
    """Read a tuning config from a path or take a dict as is."""
    if isinstance(source, Mapping):
        return dict(source)
    path = Path(source)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        _err(f"tune config {str(path)!r}: file not found; give the path of a TOML file")
    except tomllib.TOMLDecodeError as err:
        _err(f"tune config {str(path)!r}: malformed TOML ({err}); fix the file's syntax")


def _live_mask(spec_shape: str, name: str, shape: tuple, orders) -> np.ndarray:
    mask = np.ones(shape, dtype=bool)
    if spec_shape == "step":
        mask[:] = False
        for m, n in enumerate(orders):
            mask[m, (1 if name == "varpi" else 0):n] = True
    return mask


def _default_bounds(name: str, constraint: Optional[str], params: dict):
    lower = {"positive": 0.0, "nonnegative": 0.0, "gt1": 1.0, "k": 0.0}.get(constraint, -np.inf)
    upper = {"k": 1.0}.get(constraint, np.inf)
    if name == "mu_inf":
        upper = float(params["mu0"])
    return lower, upper


def _entries(value, name: str, what: str, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        _err(f"trainable {name}: {what}={value!r} is not numeric; give a number or a list of numbers")
    if arr.size == 1:
        return np.full(n, arr[0])
    if arr.size != n:
        _err(f"trainable {name}: {what} has {arr.size} entries but {name} has {n} trainable entries; give one number or {n}")
    return arr


def build_setup(source) -> TuneSetup:
    """Parse and check a tuning config; every error names the key, the value and the fix."""
    doc = parse_tune_config(source)
    for section in doc:
        if section not in ("tune", "trainable", "objective", "scenarios"):
            _err(f"tune config: unknown section [{section}]; valid sections are [tune], [trainable], [objective], [scenarios]")
    tdoc = dict(doc.get("tune", {}))
    _check_keys(tdoc, _TUNE_KEYS, "tune")
    if "example" not in tdoc:
        _err("tune config [tune]: 'example' is missing; e.g. example = \"ex1-feasible\"")
    sets = list(tdoc.get("set", []))
    for key in ("t1", "n_save", "rtol", "atol", "max_steps", "dt0", "solver"):
        if key in tdoc:
            sets.append(f"{key}={json.dumps(tdoc[key])}")
    if "t1" not in tdoc:
        sets.append("t1=1.0")
    if "n_save" not in tdoc:
        sets.append("n_save=41")
    if "max_steps" not in tdoc:
        sets.append("max_steps=400000")
    cfg = load_config(tdoc["example"], None, sets, tdoc.get("controller"))
    settings = TuneSettings()
    for key in dataclasses.fields(TuneSettings):
        if key.name in tdoc:
            setattr(settings, key.name, tdoc[key.name])
    _check_settings(settings)

    # trainables
    trdoc = doc.get("trainable", {})
    if not trdoc:
        _err("tune config [trainable]: no trainable parameters; add e.g. gamma = { lower = 0.1, upper = 20.0 }")
    specs = cfg.specs
    orders = cfg.example.plant.orders
    trainables = []
    for name, entry in trdoc.items():
        if name not in specs:
            _err(f"trainable {name!r}: unknown parameter; trainable names are {', '.join(TRAINABLE)}")
        if name not in TRAINABLE:
            _err(f"trainable {name!r}: not a design parameter (plant, scenario or initial data); trainable names are {', '.join(TRAINABLE)}")
        if not isinstance(entry, Mapping):
            entry = {}
        for key in entry:
            if key not in ("lower", "upper", "init"):
                _err(f"trainable {name}: unknown key {key!r}; use lower, upper, init")
        base = cfg.params[name]
        mask = _live_mask(specs[name].shape, name, base.shape, orders)
        index = tuple(int(i) for i in np.flatnonzero(mask.reshape(-1)))
        n = len(index)
        dlo, dhi = _default_bounds(name, specs[name].constraint, cfg.params)
        lower = _entries(entry.get("lower", dlo), name, "lower", n)
        upper = _entries(entry.get("upper", dhi), name, "upper", n)
        init = _entries(entry["init"], name, "init", n) if "init" in entry else base.reshape(-1)[list(index)]
        if not np.all(np.isfinite(lower)):
            _err(f"trainable {name}: lower={lower.tolist()} must be finite; give lower = <number>")
        if np.any(lower < dlo):
            _err(f"trainable {name}: lower={lower.tolist()} is below the parameter's constraint ({dlo}); raise lower to >= {dlo}")
        if np.any(upper > dhi):
            _err(f"trainable {name}: upper={upper.tolist()} is above the parameter's limit ({dhi}); lower upper to <= {dhi}")
        if np.any(lower >= upper):
            _err(f"trainable {name}: lower={lower.tolist()} >= upper={upper.tolist()}; give lower < upper")
        if np.any((init <= lower) | (init >= upper)):
            _err(
                f"trainable {name}: init={init.tolist()} is not strictly inside [lower, upper] = "
                f"[{lower.tolist()}, {upper.tolist()}]; widen the bounds or set init inside them"
            )
        trainables.append(Trainable(name, index, base.shape, lower, upper, init))
    # every iterate is checked too; positive l suffices only for n <= 2, so an init can fail here
    init = Reparam(trainables).with_values(np.concatenate([t.init for t in trainables]), cfg.params)
    problem = _hurwitz_problem(init, orders)
    if problem:
        _err(f"trainable l: init {problem}; give an init whose observer polynomial is Hurwitz (e.g. the example's l)")

    # objective
    odoc = dict(doc.get("objective", {}))
    _check_keys(odoc, _OBJECTIVE_KEYS, "objective")
    defaults = {"ISE_normalised": 1.0, "IAE": 0.0, "control_energy": 0.1, "max_u": 0.1, "funnel_barrier": 1.0, "observer_error": 0.0}
    weights = []
    for term in TERMS:
        w = odoc.get(term, defaults[term])
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
            _err(f"objective weight {term}={w!r}: must be a finite number >= 0; e.g. {term} = 1.0")
        weights.append(float(w))
    if sum(weights) <= 0:
        _err("objective: all weights are 0; give at least one positive weight, e.g. ISE_normalised = 1.0")
    objective = {
        "max_u_p": float(odoc.get("max_u_p", 16.0)),
        "margin_target": float(odoc.get("margin_target", 0.2)),
        "failure_penalty": float(odoc.get("failure_penalty", 100.0)),
        "normalise": bool(odoc.get("normalise", True)),
        "grid_power": float(odoc.get("grid_power", 2.0)),
        "metrics_n_save": int(odoc.get("metrics_n_save", 2001)),
    }
    if not (1.0 <= objective["grid_power"] <= 4.0):
        _err(f"objective grid_power={objective['grid_power']}: must lie in [1, 4] (save grid t1 (k/(n-1))^power); e.g. 2")
    if objective["metrics_n_save"] < 2:
        _err(f"objective metrics_n_save={objective['metrics_n_save']}: must be >= 2; e.g. 2001")
    if objective["max_u_p"] < 2:
        _err(f"objective max_u_p={objective['max_u_p']}: must be >= 2 (p-norm approximating max |u|); e.g. 16")
    if not (0 < objective["margin_target"] <= 1):
        _err(f"objective margin_target={objective['margin_target']}: must lie in (0, 1]; e.g. 0.2")
    if objective["failure_penalty"] <= 0:
        _err(f"objective failure_penalty={objective['failure_penalty']}: must be > 0; e.g. 100")

    # scenarios
    sdoc = dict(doc.get("scenarios", {}))
    _check_keys(sdoc, _SCENARIO_KEYS, "scenarios")
    train, train_labels = _make_scenarios(cfg, sdoc, "train", trainables)
    val, val_labels = _make_scenarios(cfg, sdoc, "val", trainables)
    return TuneSetup(cfg, trainables, np.asarray(weights), objective, train, val, train_labels, val_labels, settings, doc)


def _check_settings(s: TuneSettings):
    def pos_int(name, allow_zero=False):
        v = getattr(s, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if allow_zero else 1):
            _err(f"[tune] {name}={v!r}: must be an integer >= {0 if allow_zero else 1}")

    def pos(name):
        v = getattr(s, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or not math.isfinite(v):
            _err(f"[tune] {name}={v!r}: must be a positive number")

    for n in ("iterations", "validate_every", "patience", "cma_popsize"):
        pos_int(n)
    pos_int("cma_evaluations", True)
    pos_int("seed", True)
    for n in ("learning_rate", "clip_norm", "cma_sigma0"):
        pos(n)
    if not (isinstance(s.min_delta, (int, float)) and s.min_delta >= 0):
        _err(f"[tune] min_delta={s.min_delta!r}: must be >= 0")
    if not (isinstance(s.lr_final_fraction, (int, float)) and 0 < s.lr_final_fraction <= 1):
        _err(f"[tune] lr_final_fraction={s.lr_final_fraction!r}: must lie in (0, 1]")
    if s.lr_schedule not in ("constant", "cosine"):
        _err(f"[tune] lr_schedule={s.lr_schedule!r}: choose constant or cosine")
    if s.adjoint not in ("forward", "reverse", "auto"):
        _err(f"[tune] adjoint={s.adjoint!r}: choose forward (diffrax.ForwardMode), reverse (RecursiveCheckpointAdjoint) or auto")


def _make_scenarios(cfg: Config, sdoc: dict, which: str, trainables):
    """Stack scenario parameter dicts: the nominal one (train only, if include_nominal), random
    ones (perturb: additive uniform noise per existing entry; scale: one uniform factor for the
    array; ranges: the whole array set to one uniform value) and explicit override lists."""
    n_key = f"n_{which}"
    n = sdoc.get(n_key, 2)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        _err(f"[scenarios] {n_key}={n!r}: must be an integer >= 0")
    explicit = sdoc.get(which, [])
    include_nominal = bool(sdoc.get("include_nominal", True)) and which == "train"
    trained = {t.name for t in trainables}
    specs = cfg.specs
    rng = np.random.default_rng(int(sdoc.get("seed", 0)) + (0 if which == "train" else 1_000_003))
    perturb, scale, ranges = (dict(sdoc.get(k, {})) for k in ("perturb", "scale", "ranges"))
    for kind, table in (("perturb", perturb), ("scale", scale), ("ranges", ranges)):
        for name, val in table.items():
            if name not in specs:
                _err(f"[scenarios.{kind}] {name!r}: unknown parameter; see `ctrljax params`")
            if name in trained:
                _err(f"[scenarios.{kind}] {name!r} is trainable; a scenario may not vary a tuned parameter")
            if kind == "perturb" and not (isinstance(val, (int, float)) and val >= 0):
                _err(f"[scenarios.perturb] {name}={val!r}: give the noise half-width, a number >= 0")
            if kind in ("scale", "ranges"):
                if not (isinstance(val, list) and len(val) == 2 and all(isinstance(v, (int, float)) for v in val) and val[0] <= val[1]):
                    _err(f"[scenarios.{kind}] {name}={val!r}: give [low, high] with low <= high")
    orders = cfg.example.plant.orders
    cfgs, labels = [], []
    if include_nominal:
        cfgs.append(cfg)
        labels.append("nominal")
    for i in range(n):
        params = {k: v.copy() for k, v in cfg.params.items()}
        parts = []
        for name, half in perturb.items():
            mask = _live_mask(specs[name].shape, name, params[name].shape, orders)
            noise = rng.uniform(-half, half, size=params[name].shape) * mask
            params[name] = params[name] + noise
        for name, (lo, hi) in scale.items():
            f = rng.uniform(lo, hi)
            params[name] = params[name] * f
            parts.append(f"{name}x{f:.3g}")
        for name, (lo, hi) in ranges.items():
            v = rng.uniform(lo, hi)
            params[name] = np.full_like(params[name], v)
            parts.append(f"{name}={v:.3g}")
        c = dataclasses.replace(cfg, params=params)
        try:
            validate(c)
        except ParameterError as err:
            _err(f"[scenarios] random {which} scenario {i + 1} is invalid ({err}); narrow the ranges")
        cfgs.append(c)
        labels.append(f"{which}{i + 1}: " + (", ".join(parts) or "perturbed"))
    for j, ov in enumerate(explicit):
        if not isinstance(ov, list) or not all(isinstance(s, str) for s in ov):
            _err(f"[scenarios] {which}[{j}]={ov!r}: give a list of name=value strings, e.g. [\"c=4.5\"]")
        for s in ov:
            if s.split("=")[0].split("[")[0].strip() in trained:
                _err(f"[scenarios] {which}[{j}]: {s!r} sets a trainable parameter; a scenario may not vary a tuned parameter")
            if s.split("=")[0].strip() in OPTION_FIELDS:
                _err(f"[scenarios] {which}[{j}]: {s!r} is an option; scenarios vary parameters only")
        cfgs.append(cfg.with_overrides(ov))
        labels.append(f"{which}: " + ", ".join(ov))
    if not cfgs:
        _err(
            f"[scenarios] the {dict(train='training', val='validation')[which]} batch has zero scenarios; set {n_key} >= 1"
            + (" or include_nominal = true" if which == "train" else "")
        )
    loop = make_loop(cfg)
    for c, lab in zip(cfgs, labels):
        if bool(loop.infeasible_start({k: jnp.asarray(v) for k, v in c.params.items()})):
            _err(f"[scenarios] {lab}: |e(0)| >= mu0, outside the funnel at t = 0; reduce the x0 perturbation")
    stacked = {k: np.stack([c.params[k] for c in cfgs]) for k in cfg.params}
    return stacked, labels


# ----------------------------------------------------------------------------- parametrisation
def _softplus_inv(y):
    y = np.asarray(y, dtype=np.float64)
    return y + np.log(-np.expm1(-y))


class Reparam:
    """Unconstrained vector z <-> bounded trainable parameters.

    box [lower, upper]: x = lower + (upper - lower) sigmoid(z); half-line (upper = inf):
    x = lower + softplus(z). Both are smooth bijections, so bounds hold for every z.
    """

    def __init__(self, trainables):
        self.trainables = list(trainables)
        self.sizes = [len(t.index) for t in self.trainables]
        self.lower = np.concatenate([t.lower for t in self.trainables])
        self.upper = np.concatenate([t.upper for t in self.trainables])
        self.box = np.isfinite(self.upper)

    @property
    def size(self) -> int:
        return int(sum(self.sizes))

    def bounds(self):
        return jnp.asarray(self.lower), jnp.asarray(np.where(self.box, self.upper, self.lower + 1.0))

    def to_z(self, values: np.ndarray) -> np.ndarray:
        x = np.asarray(values, dtype=np.float64)
        frac = (x - self.lower) / np.where(self.box, self.upper - self.lower, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            z_box = np.log(frac) - np.log1p(-frac)
            z_half = _softplus_inv(np.maximum(x - self.lower, 1e-300))
        return np.where(self.box, z_box, z_half)

    def init_z(self) -> np.ndarray:
        return self.to_z(np.concatenate([t.init for t in self.trainables]))

    def values(self, z, lower=None, upper_safe=None):
        """Flat bounded values (jnp), differentiable in z."""
        if lower is None:
            lower, upper_safe = self.bounds()
        box = jnp.asarray(self.box)
        x_box = lower + (upper_safe - lower) * jax.nn.sigmoid(z)
        x_half = lower + jax.nn.softplus(z)
        return jnp.where(box, x_box, x_half)

    def values_np(self, z) -> np.ndarray:
        return np.asarray(self.values(jnp.asarray(z)))

    def split(self, flat) -> dict:
        out, i = {}, 0
        for t, n in zip(self.trainables, self.sizes):
            out[t.name] = flat[i:i + n]
            i += n
        return out

    def layout(self) -> tuple:
        """Hashable description (name, flat indices, shape) used as a static jit argument."""
        return tuple((t.name, t.index, t.shape) for t in self.trainables)

    def as_arrays(self, z, base: dict) -> dict:
        """Full parameter arrays (numpy) of the trainable names for iterate z."""
        return self.with_values(self.values_np(z), base)

    def with_values(self, flat, base: dict) -> dict:
        """Full parameter arrays (numpy) of the trainable names holding the flat values ``flat``."""
        out = {}
        for name, vals in self.split(flat).items():
            t = next(t for t in self.trainables if t.name == name)
            arr = np.array(base[name], dtype=np.float64).reshape(-1)
            arr[list(t.index)] = vals
            out[name] = arr.reshape(t.shape)
        return out


def _insert(params: dict, flat, layout) -> dict:
    params = dict(params)
    i = 0
    for name, index, shape in layout:
        n = len(index)
        arr = params[name].reshape(-1).at[np.asarray(index, dtype=np.int32)].set(flat[i:i + n])
        params[name] = arr.reshape(shape)
        i += n
    return params


# ----------------------------------------------------------------------------- objective
@dataclass(frozen=True)
class _Static:
    loop: Any
    layout: tuple
    adjoint: str
    max_u_p: float
    margin_target: float
    failure_penalty: float


#: "auto" uses forward mode up to this many trainable entries, reverse mode above (measured:
#: ForwardMode costs ~2 + 1 forward solves per entry, reverse ~8 regardless; docs/tuning.md)
AUTO_FORWARD_MAX = 6


def resolve_adjoint(kind: str, n_trainable: int) -> str:
    if kind == "auto":
        return "forward" if n_trainable <= AUTO_FORWARD_MAX else "reverse"
    return kind


def _adjoint(kind: str):
    return diffrax.ForwardMode() if kind == "forward" else diffrax.RecursiveCheckpointAdjoint()


def _scenario(z, lower, upper_safe, box, params, ts, static: _Static):
    """Objective terms of one scenario, whether it ended ok, and its end time."""
    loop = static.loop
    x_box = lower + (upper_safe - lower) * jax.nn.sigmoid(z)
    x_half = lower + jax.nn.softplus(z)
    flat = jnp.where(box, x_box, x_half)
    params = _insert(params, flat, static.layout)
    raw = solve_closed_loop(loop, params, ts, adjoint=_adjoint(static.adjoint))
    ok = raw.result == RunStatus.ok
    fin = lambda a: jnp.where(jnp.isfinite(a), a, 0.0)
    ys = jax.tree_util.tree_map(fin, raw.ys)
    cost = fin(raw.y_end.cost)
    mask = loop.step_mask()
    # smooth max |u|: p-norm over the save grid and the outputs (>= max, <= (T N)^(1/p) max)
    absu = jnp.sqrt(ys.u**2 + 1e-12)
    scale = jax.lax.stop_gradient(jnp.max(absu))
    p = static.max_u_p
    max_u_smooth = scale * jnp.sum((absu / scale) ** p) ** (1.0 / p)
    margin = jax.vmap(lambda t, y: loop.funnel_margin(t, y, params))(ts, ys)
    # time averages on the (non-uniform) save grid: trapezoid weights summing to 1
    dt = jnp.diff(ts)
    tw = (jnp.concatenate([dt, jnp.zeros(1)]) + jnp.concatenate([jnp.zeros(1), dt])) / (2.0 * ts[-1])
    tgt = static.margin_target
    k = 10.0 / tgt
    barrier = jnp.sum(tw * (jax.nn.softplus(k * (tgt - margin)) / k / tgt) ** 2)
    obs = jnp.sum(tw * jnp.sum(((ys.x - ys.x_hat) * mask) ** 2, axis=(1, 2)))
    terms = jnp.stack([jnp.sum(cost[:, 2]), jnp.sum(cost[:, 1]), jnp.sum(cost[:, 3]), max_u_smooth, barrier, obs])
    return terms, ok, jax.lax.stop_gradient(raw.t_end)


def _batch_objective(z, lower, upper_safe, box, batch, ts, weights, norm, static: _Static):
    terms, ok, t_end = jax.vmap(_scenario, in_axes=(None, None, None, None, 0, None, None))(
        z, lower, upper_safe, box, batch, ts, static
    )
    per = jnp.sum(weights * terms / norm, axis=1)
    t1 = ts[-1]
    penalty = static.failure_penalty * (2.0 - t_end / t1)
    per = jnp.where(ok, per, penalty)
    J = jnp.mean(per)
    okf = ok.astype(float)
    mean_terms = jnp.sum(terms * okf[:, None], axis=0) / jnp.maximum(jnp.sum(okf), 1.0)
    return J, dict(J=J, terms=mean_terms, per_scenario=per, ok=ok)


@eqx.filter_jit
def _objective_jit(z, lower, upper_safe, box, batch, ts, weights, norm, static):
    return _batch_objective(z, lower, upper_safe, box, batch, ts, weights, norm, static)


@eqx.filter_jit
def _value_and_grad_jit(z, lower, upper_safe, box, batch, ts, weights, norm, static):
    f = lambda zz: _batch_objective(zz, lower, upper_safe, box, batch, ts, weights, norm, static)
    if static.adjoint == "forward":
        g, aux = jax.jacfwd(f, has_aux=True)(z)
    else:
        (_, aux), g = jax.value_and_grad(f, has_aux=True)(z)
    return aux, g


class Problem:
    """A tuning problem ready to evaluate: objective and gradient on the train / val batches."""

    def __init__(self, setup: TuneSetup):
        self.setup = setup
        self.reparam = setup.reparam
        cfg = setup.cfg
        self.loop = make_loop(cfg)
        # save grid t1 (k/(n-1))^power: dense at the start, where the control peak sits (~10 ms)
        self.ts = jnp.asarray(cfg.options.t1 * np.linspace(0.0, 1.0, cfg.options.n_save) ** setup.objective["grid_power"])
        self.lower, self.upper_safe = self.reparam.bounds()
        self.box = jnp.asarray(self.reparam.box)
        self.adjoint = resolve_adjoint(setup.settings.adjoint, self.reparam.size)
        self.static = _Static(
            self.loop, self.reparam.layout(), self.adjoint,
            setup.objective["max_u_p"], setup.objective["margin_target"], setup.objective["failure_penalty"],
        )
        self.batches = {k: {n: jnp.asarray(v) for n, v in b.items()} for k, b in (("train", setup.train), ("val", setup.val))}
        self.weights = jnp.asarray(setup.weights)
        self.norm = jnp.ones(len(TERMS))
        self.n_sims = 0

    def batch_size(self, which):
        return int(next(iter(self.batches[which].values())).shape[0])

    def set_norm(self, norm):
        self.norm = jnp.asarray(norm)

    def objective(self, z, which="train") -> dict:
        aux = _objective_jit(jnp.asarray(z), self.lower, self.upper_safe, self.box, self.batches[which], self.ts, self.weights, self.norm, self.static)[1]
        self.n_sims += self.batch_size(which)
        return jax.tree_util.tree_map(np.asarray, aux)

    def value_and_grad(self, z):
        aux, g = _value_and_grad_jit(jnp.asarray(z), self.lower, self.upper_safe, self.box, self.batches["train"], self.ts, self.weights, self.norm, self.static)
        self.n_sims += self.batch_size("train")
        return jax.tree_util.tree_map(np.asarray, aux), np.asarray(g)

    def initial_norm(self, z0) -> np.ndarray:
        """Per-term normalisers: the initial parameters' mean terms on the training batch."""
        if not self.setup.objective["normalise"]:
            return np.ones(len(TERMS))
        aux = self.objective(z0, "train")
        if not np.any(aux["ok"]):
            _err("the initial parameters fail on every training scenario; shorten t1 or change init")
        norm = np.maximum(np.abs(aux["terms"]), 1e-12)
        # the barrier is dimensionless (~1 at margin 0) and ~0 at sound gains: dividing by its
        # initial value would turn it into a hard wall of arbitrary height, so it is not normalised
        norm[TERMS.index("funnel_barrier")] = 1.0
        return norm


# ----------------------------------------------------------------------------- optimiser
def make_optimizer(settings: TuneSettings):
    optax = require("optax", "tune", "tuning")

    if settings.lr_schedule == "cosine":
        lr = optax.cosine_decay_schedule(settings.learning_rate, settings.iterations, alpha=settings.lr_final_fraction)
    else:
        lr = optax.constant_schedule(settings.learning_rate)
    return optax.chain(optax.clip_by_global_norm(settings.clip_norm), optax.adam(lr))


def _save_checkpoint(path: Path, state: dict, opt_state) -> None:
    leaves = jax.tree_util.tree_leaves(opt_state)
    arrays = {f"opt_{i}": np.asarray(a) for i, a in enumerate(leaves)}
    for key in ("z", "best_z", "norm"):
        arrays[key] = np.asarray(state[key])
    meta = {k: v for k, v in state.items() if k not in ("z", "best_z", "norm")}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = _io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path: Path, opt_template):
    with np.load(path) as data:
        meta = json.loads(bytes(data["meta"]).decode())
        state = dict(meta)
        for key in ("z", "best_z", "norm"):
            state[key] = np.array(data[key])
        treedef = jax.tree_util.tree_structure(opt_template)
        n = treedef.num_leaves
        leaves = [jnp.asarray(data[f"opt_{i}"]) for i in range(n)]
    return state, jax.tree_util.tree_unflatten(treedef, leaves)


@dataclass
class TuneResult:
    params: dict              # tuned parameter arrays (by name) -- the best validated iterate
    z: np.ndarray             # its unconstrained vector
    history: list             # one dict per iteration
    stop_reason: str
    out_dir: Path
    metrics: dict = field(default_factory=dict)   # validation metrics before/after
    cma: Optional[dict] = None


def _progress(iterable, total, enabled, desc):
    if not enabled:
        return iterable
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    return tqdm(iterable, total=total, desc=desc)


def _hurwitz_problem(arrays: dict, orders):
    """What is wrong with the observer gains l in ``arrays`` (None: Hurwitz, or l not trained)."""
    if "l" in arrays:
        for m, n in enumerate(orders):
            ok, eig = is_hurwitz(arrays["l"][m, :n])
            if not ok:
                return f"l[{m + 1},:]={arrays['l'][m, :n].tolist()} makes the observer non-Hurwitz (eigenvalues {np.round(eig, 4).tolist()})"
    return None


@float64
def tune(
    config, out_dir, resume: bool = False, progress: bool = True, baseline: Optional[bool] = None, figures: bool = True,
    callback: Optional[Callable[[str, dict], None]] = None,
) -> TuneResult:
    """Tune the trainable parameters by optax on the gradient through diffrax.

    Writes to ``out_dir``: ``checkpoint.npz`` (every iteration), ``history.json``/``.csv``,
    ``tuned.toml``, ``metrics.json``, figures (``figures=False``: no figures, and the validation
    metrics on the objective's save grid instead of a fine uniform grid); with ``cma_evaluations > 0`` also the CMA-ES
    baseline (``cma_history.json``, ``comparison.png``). ``resume=True`` continues from the
    checkpoint along the same iterate trajectory.

    ``callback(stage, record)`` is called after every gradient iteration (``stage="gradient"``,
    the history record) and every CMA-ES generation (``stage="cma"``); e.g.
    :class:`ctrljax.notebook.LiveObjective` redraws a plot of the objective in Jupyter.
    """
    optax = require("optax", "tune", "tuning")
    require("tomli_w", "tune", "writing tuned.toml")  # checked now, not after the run
    setup = build_setup(config)
    run_cma = (setup.settings.cma_evaluations > 0) if baseline is None else baseline
    if run_cma:
        require("cma", "tune", "the CMA-ES baseline")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = setup.settings
    prob = Problem(setup)
    reparam = prob.reparam
    opt = make_optimizer(s)
    ckpt = out / "checkpoint.npz"
    z0 = reparam.init_z()
    opt_state = opt.init(jnp.asarray(z0))
    if resume and ckpt.exists():
        state, opt_state = _load_checkpoint(ckpt, opt_state)
        if state["z"].shape != z0.shape:
            _err(f"--resume: {ckpt} holds {state['z'].shape[0]} trainable entries but the config has {z0.shape[0]}; use a fresh --out")
        prob.set_norm(state["norm"])
        prob.n_sims = state["n_sims"]
    else:
        if resume:
            print(f"ctrljax tune: no checkpoint in {out}; starting from the initial parameters")
        norm = prob.initial_norm(z0)
        prob.set_norm(norm)
        prob.n_sims = 0
        state = dict(z=z0, best_z=z0, norm=norm, iteration=0, best_val=None, best_iteration=0, bad_validations=0,
                     history=[], stop_reason=None, n_sims=0, wall_s=0.0)
    history = state["history"]
    z = np.asarray(state["z"])
    base = setup.cfg.params
    orders = setup.cfg.example.plant.orders
    update = jax.jit(opt.update)
    stop_reason = state.get("stop_reason")
    start_it = int(state["iteration"])
    bar = _progress(range(start_it, s.iterations), s.iterations - start_it, progress and stop_reason is None, "tune")
    for it in bar:
        if stop_reason is not None:
            break
        t0 = time.perf_counter()
        aux, g = _evaluate(prob, z)
        rec = dict(
            iteration=it, objective=float(aux["J"]), grad_norm=float(np.linalg.norm(g)),
            n_ok=int(np.sum(aux["ok"])), n_sims=prob.n_sims, train_sims=(it + 1) * prob.batch_size("train"),
            **{f"term_{k}": float(v) for k, v in zip(TERMS, aux["terms"])},
            params={k: v.tolist() for k, v in reparam.split(reparam.values_np(z)).items()},
        )
        if not (np.isfinite(aux["J"]) and np.all(np.isfinite(g))):
            bad = [f"z[{i}]" for i in np.flatnonzero(~np.isfinite(g))]
            stop_reason = (
                f"non-finite objective or gradient at iteration {it} (objective={float(aux['J'])!r}, "
                f"non-finite entries {bad[:6]}); stopped, kept the last good parameters"
            )
            rec["event"] = stop_reason
            history.append(rec)
            print(f"ctrljax tune: {stop_reason}")
            break
        # validation on the iterate the gradient was taken at
        if it % s.validate_every == 0 or it == s.iterations - 1:
            vaux = prob.objective(z, "val")
            val = float(vaux["J"])
            rec["val_objective"] = val
            rec["val_n_ok"] = int(np.sum(vaux["ok"]))
            if state["best_val"] is None or val < state["best_val"] * (1 - s.min_delta):
                state["best_val"], state["best_z"], state["best_iteration"] = val, z.copy(), it
                state["bad_validations"] = 0
            else:
                state["bad_validations"] += 1
        updates, opt_state = update(jnp.asarray(g), opt_state, jnp.asarray(z))
        z_new = np.asarray(optax.apply_updates(jnp.asarray(z), updates))
        msg = _hurwitz_problem(reparam.as_arrays(z_new, base), orders)
        if msg is not None:
            stop_reason = f"iteration {it}: the step {msg}; stopped, kept the last good parameters"
            rec["event"] = stop_reason
        else:
            z = z_new
        rec["wall_s"] = time.perf_counter() - t0
        state["wall_s"] = state.get("wall_s", 0.0) + rec["wall_s"]
        history.append(rec)
        if stop_reason is None and state["bad_validations"] >= s.patience:
            stop_reason = f"early stop at iteration {it}: no validation improvement in {s.patience} validations"
        state.update(z=z, iteration=it + 1, history=history, stop_reason=stop_reason, n_sims=prob.n_sims)
        _save_checkpoint(ckpt, state, opt_state)
        _write_history(out, history)
        if callback is not None:
            callback("gradient", rec)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(J=f"{rec['objective']:.4g}", val=f"{state['best_val']:.4g}" if state["best_val"] is not None else "-")
    if stop_reason is None:
        stop_reason = f"completed {s.iterations} iterations"
    # make sure the final iterate is validated too
    if history and "val_objective" not in history[-1] and not history[-1].get("event", "").startswith("non-finite"):
        vaux = prob.objective(z, "val")
        val = float(vaux["J"])
        if state["best_val"] is None or val < state["best_val"] * (1 - s.min_delta):
            state["best_val"], state["best_z"], state["best_iteration"] = val, z.copy(), int(state["iteration"])
        history.append(dict(iteration=int(state["iteration"]), val_objective=val, n_sims=prob.n_sims, final=True))
    state.update(stop_reason=stop_reason, history=history, n_sims=prob.n_sims)
    _save_checkpoint(ckpt, state, opt_state)
    _write_history(out, history)
    best_z = np.asarray(state["best_z"])
    tuned = reparam.as_arrays(best_z, base)
    write_tuned_toml(out / "tuned.toml", setup, tuned, info=dict(best_iteration=state["best_iteration"], best_val_objective=state["best_val"]))
    metrics = _before_after(prob, z0, best_z, dense=figures)
    metrics.update(stop_reason=stop_reason, best_iteration=state["best_iteration"], best_val_objective=state["best_val"],
                   n_sims_gradient=prob.n_sims, wall_s_gradient=state.get("wall_s", 0.0), adjoint=prob.adjoint)
    result = TuneResult(params=tuned, z=best_z, history=history, stop_reason=stop_reason, out_dir=out, metrics=metrics)
    if run_cma:
        result.cma = cma_baseline(prob, z0, s, out, progress, callback)
        metrics["cma"] = {k: v for k, v in result.cma.items() if k != "history"}
        metrics["comparison"] = _compare(history, result.cma)
        if figures:
            _plot_comparison(out, history, result.cma)
    atomic_write_text(out / "metrics.json", json.dumps(_jsonable(metrics), indent=2) + "\n")
    if figures:
        _plot_before_after(out, prob, z0, best_z)
    return result


def _evaluate(prob: Problem, z):
    """Objective and gradient on the training batch (a seam for tests)."""
    return prob.value_and_grad(z)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def _write_history(out: Path, history: list):
    atomic_write_text(out / "history.json", json.dumps(_jsonable(history), indent=1) + "\n")
    cols = ["iteration", "objective", "val_objective", "grad_norm", "n_ok", "n_sims", "wall_s"] + [f"term_{k}" for k in TERMS]
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for rec in history:
        w.writerow([rec.get(c, "") for c in cols])
    atomic_write_text(out / "history.csv", buf.getvalue())


def write_tuned_toml(path, setup: TuneSetup, tuned: dict, info: Optional[dict] = None) -> None:
    """Tuned parameters as a TOML for ``ctrljax simulate --config`` (and sweeps): one section
    ``[tuned]`` with full arrays; the options the tuning changed (controller, c_hat_law) in
    ``[options]``; horizon and tolerances are left to the example."""
    tomli_w = require("tomli_w", "tune", "writing tuned.toml")

    ex_default = load_config(setup.cfg.example.name)
    doc = {}
    opts = {}
    for name in ("controller", "c_hat_law", "step1_term", "last_step"):
        if getattr(setup.cfg.options, name) != getattr(ex_default.options, name):
            opts[name] = getattr(setup.cfg.options, name)
    if opts:
        doc["options"] = opts
    # parameters changed from the example's defaults by [tune] set = [...]
    base = {k: v for k, v in setup.cfg.params.items() if not np.array_equal(v, ex_default.params[k]) and k not in tuned}
    if base:
        doc["base"] = {k: np.asarray(v).tolist() for k, v in base.items()}
    doc["tuned"] = {k: (np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in tuned.items()}
    header = f"# tuned by `ctrljax tune` for example {setup.cfg.example.name!r}"
    if info:
        header += "\n# " + ", ".join(f"{k}={v}" for k, v in info.items())
    header += f"\n# use: ctrljax simulate --example {setup.cfg.example.name} --config {Path(path).name} --out DIR\n"
    atomic_write_text(path, header + tomli_w.dumps(doc))


@eqx.filter_jit
def _report_batch(loop, batch, ts):
    """Forward solves of a scenario batch on the grid ``ts``: solution, funnel margin, e and the
    run metrics (ctrljax.metrics), for the report and the figures."""

    def one(params):
        raw = solve_closed_loop(loop, params, ts)
        sig = signals(loop, params, ts, raw.ys)
        margin = jax.vmap(lambda t, y: loop.funnel_margin(t, y, params))(ts, raw.ys)
        return raw, margin, raw.ys.x[:, :, 0] - sig["y_ref"], run_metrics(loop, params, raw, sig)

    return jax.vmap(one)(batch)


def _params_batch(prob: Problem, z, which: str) -> dict:
    arrays = prob.reparam.as_arrays(z, prob.setup.cfg.params)
    batch = dict(prob.batches[which])
    B = prob.batch_size(which)
    for k, v in arrays.items():
        batch[k] = jnp.broadcast_to(jnp.asarray(v), (B,) + v.shape)
    return batch


def _before_after(prob: Problem, z0, z1, dense: bool = True) -> dict:
    """Validation metrics at the initial and the returned parameters.

    ``dense``: max |u| and the funnel margin on a uniform grid of ``metrics_n_save`` points over
    [0, t1] (forward solves, default adjoint); otherwise on the objective's save grid. The
    integrals (ISE_normalised, IAE, control_energy) are the solver's running integrals either way."""
    out = {}
    if dense:
        n_dense = prob.setup.objective["metrics_n_save"]
        ts = jnp.linspace(0.0, prob.setup.cfg.options.t1, n_dense)
        grid = f"uniform grid of {n_dense} points over [0, {prob.setup.cfg.options.t1}] s"
    else:
        ts = prob.ts
        grid = f"objective save grid ({prob.ts.shape[0]} points, power {prob.setup.objective['grid_power']})"
    for label, z in (("before", z0), ("after", z1)):
        aux = prob.objective(z, "val")
        raw, margin, _, m = jax.tree_util.tree_map(np.asarray, _report_batch(prob.loop, _params_batch(prob, z, "val"), ts))
        max_u = np.max(m["max_abs_u"], axis=1)  # per scenario, over outputs
        rec = dict(
            objective=float(aux["J"]),
            n_ok=int(np.sum(aux["ok"])),
            terms={k: float(v) for k, v in zip(TERMS, aux["terms"])},
            ISE_normalised=float(np.mean(np.sum(m["ISE_normalised"], axis=1))),
            IAE=float(np.mean(np.sum(m["IAE"], axis=1))),
            control_energy=float(np.mean(np.sum(m["control_energy"], axis=1))),
            max_abs_u=float(np.max(max_u)),
            max_abs_u_per_scenario=max_u.tolist(),
            min_funnel_margin=float(np.nanmin(margin)),
            metrics_grid=grid,
            status=[STATUS_NAMES[int(s)] for s in raw.status],
            params={k: v.tolist() for k, v in prob.reparam.split(prob.reparam.values_np(z)).items()},
        )
        out[label] = rec
    b, a = out["before"], out["after"]
    out["change"] = dict(
        ISE_normalised_pct=100.0 * (a["ISE_normalised"] / b["ISE_normalised"] - 1.0),
        max_abs_u_pct=100.0 * (a["max_abs_u"] / b["max_abs_u"] - 1.0),
        control_energy_pct=100.0 * (a["control_energy"] / b["control_energy"] - 1.0),
    )
    out["note"] = "means over the held-out validation scenarios; max_abs_u is the max over scenarios, time and outputs"
    return {"validation": out}


# ----------------------------------------------------------------------------- CMA-ES baseline
def cma_baseline(prob: Problem, z0, settings: TuneSettings, out: Optional[Path] = None, progress: bool = False,
                 callback: Optional[Callable[[str, dict], None]] = None) -> dict:
    """CMA-ES (``cma``) on the same objective, parametrisation and training batch."""
    cma = require("cma", "tune", "the CMA-ES baseline")

    start_sims = prob.n_sims
    es = cma.CMAEvolutionStrategy(
        list(np.asarray(z0, dtype=float)), settings.cma_sigma0,
        {"popsize": settings.cma_popsize, "seed": settings.seed + 1, "maxfevals": settings.cma_evaluations, "verbose": -9},
    )
    history, best_f, best_z = [], np.inf, np.asarray(z0)
    n_eval, gen = 0, 0
    t0 = time.perf_counter()
    total = int(math.ceil(settings.cma_evaluations / settings.cma_popsize))
    bar = _progress(range(total), total, progress, "cma-es")
    for _ in bar:
        if es.stop() and gen > 0:
            break
        cands = es.ask()
        fs = []
        for c in cands:
            f = float(prob.objective(np.asarray(c), "train")["J"])
            fs.append(f if np.isfinite(f) else 1e6)
        es.tell(cands, fs)
        n_eval += len(cands)
        i = int(np.argmin(fs))
        if fs[i] < best_f:
            best_f, best_z = fs[i], np.asarray(cands[i])
        rec = dict(generation=gen, evaluations=n_eval, n_sims=prob.n_sims - start_sims, best_objective=best_f,
                   generation_best=float(fs[i]))
        if gen % settings.validate_every == 0 or n_eval >= settings.cma_evaluations:
            rec["val_objective"] = float(prob.objective(best_z, "val")["J"])
            prob.n_sims -= prob.batch_size("val")  # validation is not counted as search cost
        history.append(rec)
        if callback is not None:
            callback("cma", rec)
        gen += 1
        if n_eval >= settings.cma_evaluations:
            break
    if "val_objective" not in history[-1]:
        history[-1]["val_objective"] = float(prob.objective(best_z, "val")["J"])
        prob.n_sims -= prob.batch_size("val")
    res = dict(history=history, best_objective=best_f, final_val_objective=history[-1]["val_objective"],
               n_sims=prob.n_sims - start_sims, evaluations=n_eval, wall_s=time.perf_counter() - t0,
               params={k: v.tolist() for k, v in prob.reparam.split(prob.reparam.values_np(best_z)).items()})
    if out is not None:
        atomic_write_text(Path(out) / "cma_history.json", json.dumps(_jsonable(res), indent=1) + "\n")
    return res


def _compare(history: list, cma_res: dict) -> dict:
    """Training simulations the gradient tuner needs to reach CMA-ES's validation objectives.

    For CMA-ES's final validation objective and for each of its intermediate validation points:
    the simulations CMA-ES spent, and the simulations the gradient tuner had spent on gradients
    when its validation objective first got at or below that value (None: never reached)."""
    b = _train_batch(history)

    def reach(target):
        for rec in history:
            if "val_objective" in rec and rec["val_objective"] <= target:
                return rec["iteration"] * b   # gradients taken before this iterate
        return None

    target = cma_res["final_val_objective"]
    r = reach(target)
    g_val = min((rec["val_objective"] for rec in history if "val_objective" in rec), default=float("nan"))
    milestones = []
    for rec in cma_res["history"]:
        if "val_objective" in rec:
            rr = reach(rec["val_objective"])
            milestones.append(dict(cma_sims=rec["n_sims"], cma_val_objective=rec["val_objective"], gradient_sims=rr,
                                   ratio=(rec["n_sims"] / rr) if rr else (float("inf") if rr == 0 else None)))
    return dict(
        cma_final_val_objective=target,
        cma_sims=cma_res["n_sims"],
        gradient_best_val_objective=g_val,
        gradient_gap_to_cma_pct=100.0 * (g_val / target - 1.0),
        gradient_sims_to_reach_cma=r,
        sims_ratio=(cma_res["n_sims"] / r) if r else (float("inf") if r == 0 else None),
        milestones=milestones,
        note="simulations = scenario solves on the training batch; one gradient (all parameters) counts as one solve per scenario",
    )


def _train_batch(history):
    """Training-batch size: n_sims counts validation solves too, so take the smallest increment."""
    recs = [r for r in history if "objective" in r]
    incs = [b["n_sims"] - a["n_sims"] for a, b in zip(recs, recs[1:])]
    return min(incs) if incs else (recs[0]["n_sims"] if recs else 1)


# ----------------------------------------------------------------------------- figures
def _plot_comparison(out: Path, history, cma_res):
    from .plots import new_figure, save_figure

    b = _train_batch(history)
    g = [(r["iteration"] * b + b, r["objective"]) for r in history if "objective" in r]
    gv = [(r["iteration"] * b, r["val_objective"]) for r in history if "val_objective" in r]
    c = [(r["n_sims"], r["best_objective"]) for r in cma_res["history"]]
    cv = [(r["n_sims"], r["val_objective"]) for r in cma_res["history"] if "val_objective" in r]
    fig, ax = new_figure(figsize=(7, 4), layout="tight")
    if g:
        ax.plot(*zip(*g), "-o", ms=3, label="gradient (optax Adam): train objective")
    if gv:
        ax.plot(*zip(*gv), "s--", label="gradient: validation")
    ax.plot(*zip(*c), "-", label="CMA-ES: best train objective")
    if cv:
        ax.plot(*zip(*cv), "^--", label="CMA-ES: validation of best")
    ax.set_xlabel("number of simulations (training-scenario solves)")
    ax.set_ylabel("objective (normalised)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "comparison.png")


def _plot_before_after(out: Path, prob: Problem, z0, z1):
    from .funnel import funnel_bounds
    from .plots import new_figure, save_figure

    loop = prob.loop
    ts = jnp.linspace(0.0, prob.setup.cfg.options.t1, prob.setup.objective["metrics_n_save"])
    tsn = np.asarray(ts)
    N = len(loop.orders)
    fig, axes = new_figure(2, N, figsize=(5 * N, 6), layout="tight", squeeze=False)
    for label, z in (("paper values", z0), ("tuned", z1)):
        batch = _params_batch(prob, z, "val")
        raw, _, e, _ = jax.tree_util.tree_map(np.asarray, _report_batch(loop, batch, ts))
        for m in range(N):
            axes[0, m].plot(tsn, e[0, :, m], label=f"e, {label}")
            axes[1, m].plot(tsn, raw.ys.u[0, :, m], label=f"u, {label}")
    params = {k: jnp.asarray(v[0]) for k, v in prob.batches["val"].items()}
    up, lo, _, _ = jax.vmap(lambda t: funnel_bounds(t, loop.initial_error_sign(params), params["mu0"], params["mu_inf"], params["a"], params["k"]))(ts)
    for m in range(N):
        axes[0, m].plot(tsn, np.asarray(up)[:, m], "k--", lw=0.8, label="funnel")
        axes[0, m].plot(tsn, np.asarray(lo)[:, m], "k--", lw=0.8)
        axes[0, m].set_title(f"tracking error e{m + 1} (validation scenario 1)")
        axes[1, m].set_title(f"actuator output u{m + 1}")
        axes[1, m].set_xlabel("t [s]")
        for a in axes[:, m]:
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
    save_figure(fig, out / "before_after.png")


# ----------------------------------------------------------------------------- gradient check
@float64
def finite_difference_check(setup_or_config, z=None, h: float = 1e-4, which: str = "train") -> dict:
    """Gradient of the training objective against central finite differences in z."""
    setup = setup_or_config if isinstance(setup_or_config, TuneSetup) else build_setup(setup_or_config)
    prob = Problem(setup)
    z = prob.reparam.init_z() if z is None else np.asarray(z)
    prob.set_norm(prob.initial_norm(z))
    aux, g = prob.value_and_grad(z)
    fd = np.zeros_like(z)
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h
        fd[i] = (prob.objective(z + e)["J"] - prob.objective(z - e)["J"]) / (2 * h)
    rel = np.linalg.norm(g - fd) / max(np.linalg.norm(fd), 1e-300)
    return dict(grad=g, fd=fd, rel_error=float(rel), objective=float(aux["J"]))
