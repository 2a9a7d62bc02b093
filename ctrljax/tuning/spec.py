"""The tuning config: schema, parsing, checks, trainables and scenario batches.

``build_setup(source)`` reads a TOML path or a dict (``docs/tuning.md``) into a :class:`TuneSetup`;
every error names the key, the value and the fix.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from dataclasses import dataclass
from typing import Mapping, Optional

import jax.numpy as jnp
import numpy as np

from .. import _float64  # noqa: F401  (ctrljax computes in float64; README, "Float64")
from ..config import Config, load_config, read_toml, validate
from ..observer import is_hurwitz
from ..params import N_SAVE_LIMIT, OPTION_FIELDS, ParameterError
from ..simulate import make_loop
from .reparam import Reparam

__all__ = [
    "TERMS", "TRAINABLE", "START_METHODS", "OPTIMIZERS", "TUNE_KEYS", "SOLVER_KEYS", "WEIGHT_DEFAULTS", "OBJECTIVE_DEFAULTS", "SCENARIO_KEYS",
    "TuneSettings", "Trainable", "TuneSetup", "parse_tune_config", "build_setup",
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

# ----------------------------------------------------------------------------- configuration
#: ``[tune] start`` (ctrljax.tuning.start): Adam from the initial parameters, from the best of a
#: Sobol multi-start, or from the best point of a short CMA-ES exploration
START_METHODS = ("init", "multistart", "cma", "values")

#: ``[tune] optimizer`` (ctrljax.tuning.step): Adam (clipped, constant or cosine step), or L-BFGS
#: with a backtracking (Armijo) line search whose every trial is a counted gradient on the training batch
OPTIMIZERS = ("adam", "lbfgs")


@dataclass
class TuneSettings:
    iterations: int = 30
    optimizer: str = "adam"         # adam | lbfgs (learning_rate, lr_schedule, lr_final_fraction, clip_norm: Adam's)
    lbfgs_memory: int = 10          # lbfgs: (step, gradient change) pairs kept for the inverse-Hessian estimate
    linesearch_steps: int = 6       # lbfgs: trials per iteration, step 1, 1/2, 1/4, ... along the L-BFGS direction
    learning_rate: float = 0.05
    lr_schedule: str = "cosine"     # constant | cosine
    lr_final_fraction: float = 0.1
    clip_norm: float = 1.0
    validate_every: int = 5
    patience: int = 3               # validations without improvement before stopping
    min_delta: float = 1e-4         # relative improvement that counts
    # an iterate where fewer training scenarios end ok than at the last accepted one, or whose
    # objective or gradient is not finite, is rejected: the step from the accepted iterate is
    # retried at half its length, up to this many times in a row; 0 = stop at the first such iterate
    max_backtracks: int = 4
    seed: int = 0
    adjoint: str = "auto"           # forward (diffrax.ForwardMode + jacfwd) | reverse (RecursiveCheckpointAdjoint) | auto
    cma_evaluations: int = 0        # candidate evaluations for the CMA-ES baseline (0: no baseline)
    cma_sigma0: float = 0.5
    cma_popsize: int = 6
    # where the gradient phase starts (ctrljax.tuning.start): init | multistart | cma | values (each
    # trainable's `start`, the reference of the objective and the reports staying at init)
    start: str = "init"
    starts: int = 16                # multistart: Sobol points in z0 +- start_radius (z0 included)
    start_radius: float = 1.5       # multistart: half-width of the Sobol cube in z (sigmoid/softplus units)
    explore_evaluations: int = 32   # cma: CMA-ES candidates before the gradient phase
    checkpoints: int = 0            # reverse mode: RecursiveCheckpointAdjoint(checkpoints=...); 0 = one per step (sized from the runs)
    # the final check (report.long_check): the validation before/after again on a longer horizon and
    # another model, e.g. the paper's 20 s on the default model; 0 = no check
    check_t1: float = 0.0
    check_set: list = dataclasses.field(default_factory=list)   # --set strings of the check's model (replaces `set`)


#: [tune] keys passed on to the base config as `--set` (solver and horizon), and the defaults that
#: differ from the example's: tuning solves short horizons on a coarse save grid
SOLVER_KEYS = ("t1", "n_save", "rtol", "atol", "max_steps", "dt0", "solver")
SOLVER_DEFAULTS = {"t1": 1.0, "n_save": 41, "max_steps": 400000}
#: [objective]: the weight of each term (TERMS), then the objective's options
WEIGHT_DEFAULTS = {"ISE_normalised": 1.0, "IAE": 0.0, "control_energy": 0.1, "max_u": 0.1, "funnel_barrier": 1.0, "observer_error": 0.0}
OBJECTIVE_DEFAULTS = {"max_u_p": 16.0, "margin_target": 0.2, "failure_penalty": 100.0, "normalise": True, "grid_power": 2.0, "metrics_n_save": 2001,
                      "max_u_limit": 0.0, "grid_start_points": 0, "metrics_start_points": 400}
#: [scenarios] keys (defaults where they are read, in _make_scenarios)
SCENARIO_KEYS = {"n_train", "n_val", "seed", "perturb", "scale", "ranges", "train", "val", "include_nominal"}
#: the most random scenarios per batch (each is one solve per iteration)
MAX_SCENARIOS = 4096
#: every [tune] key: the base config, solver keys and TuneSettings' fields
TUNE_KEYS = {"example", "controller", "set", *SOLVER_KEYS} | {f.name for f in dataclasses.fields(TuneSettings)}
assert list(WEIGHT_DEFAULTS) == list(TERMS)


@dataclass
class Trainable:
    name: str
    index: tuple            # flat indices into the parameter array (the entries that exist)
    shape: tuple
    lower: np.ndarray       # per entry
    upper: np.ndarray       # per entry (inf: no upper bound)
    init: np.ndarray        # per entry
    start: Optional[np.ndarray] = None   # per entry: where [tune] start = "values" begins (None: init)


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


def _table(doc: Mapping, key: str, where: str) -> dict:
    """``doc[key]`` (default: empty) as a dict; refused unless it is a TOML table."""
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        _err(f"{where}: {key} = {value!r} must be a table, e.g. [{key}] (or {key} = {{ ... }})")
    return dict(value)


def _number(value, where: str, low: float = -math.inf, high: float = math.inf, integer: bool = False, example="1",
            positive: bool = False):
    """``value`` if it is a finite number (an integer with ``integer``) in [low, high] (and > 0 with
    ``positive``), else a ParameterError."""
    kind = "an integer" if integer else "a finite number"
    ok = not isinstance(value, bool) and isinstance(value, int if integer else (int, float))
    ok = ok and (isinstance(value, int) or math.isfinite(value)) and low <= value <= high and (value > 0 or not positive)
    if not ok:
        rng = f" in [{low:g}, {high:g}]" if math.isfinite(low) and math.isfinite(high) else (
            f" >= {low:g}" if math.isfinite(low) else (f" <= {high:g}" if math.isfinite(high) else ""))
        _err(f"{where}={value!r}: must be {kind}{rng}{' and > 0' if positive else ''}; e.g. {example}")
    return value


def _check_keys(doc: Mapping, allowed: set, where: str):
    for key in doc:
        if key not in allowed:
            _err(f"tune config [{where}]: unknown key {key!r}; valid keys are {', '.join(sorted(allowed))}")


def parse_tune_config(source) -> dict:
    """Read a tuning config from a path or take a dict as is."""
    if isinstance(source, Mapping):
        return dict(source)
    return read_toml(source, "tune config")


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
    tdoc = _table(doc, "tune", "tune config")
    _check_keys(tdoc, TUNE_KEYS, "tune")
    if "example" not in tdoc:
        _err("tune config [tune]: 'example' is missing; e.g. example = \"ex1-feasible\"")
    for key in ("example", "controller"):
        if key in tdoc and not isinstance(tdoc[key], str):
            _err(f"[tune] {key}={tdoc[key]!r}: give a name in quotes, e.g. {key} = \"{'ex1-feasible' if key == 'example' else 'paper'}\"")
    sets = tdoc.get("set", [])
    if not (isinstance(sets, list) and all(isinstance(x, str) for x in sets)):
        _err(f"[tune] set={sets!r}: give a list of name=value strings, e.g. set = [\"tau=2.0\"]")
    sets = list(sets)
    for key in SOLVER_KEYS:
        if key in tdoc or key in SOLVER_DEFAULTS:
            sets.append(f"{key}={json.dumps(tdoc.get(key, SOLVER_DEFAULTS.get(key)))}")
    cfg = load_config(tdoc["example"], None, sets, tdoc.get("controller"))
    settings = TuneSettings()
    for key in dataclasses.fields(TuneSettings):
        if key.name in tdoc:
            setattr(settings, key.name, tdoc[key.name])
    _check_settings(settings)

    # trainables
    trdoc = _table(doc, "trainable", "tune config")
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
            _err(f"trainable {name}={entry!r}: give a table, e.g. {name} = {{ lower = 0.1, upper = 20.0 }} ({{}} for the default bounds)")
        for key in entry:
            if key not in ("lower", "upper", "init", "start"):
                _err(f"trainable {name}: unknown key {key!r}; use lower, upper, init, start")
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
        start = _entries(entry["start"], name, "start", n) if "start" in entry else None
        if start is not None and np.any((start <= lower) | (start >= upper)):
            _err(f"trainable {name}: start={start.tolist()} is not strictly inside [lower, upper] = "
                 f"[{lower.tolist()}, {upper.tolist()}]; widen the bounds or set start inside them")
        if start is not None and settings.start != "values":
            _err(f"trainable {name}: start={start.tolist()} is given but [tune] start = {settings.start!r}; set "
                 f"start = \"values\" in [tune] to begin there, or drop the trainable's start")
        trainables.append(Trainable(name, index, base.shape, lower, upper, init, start))
    # every iterate is checked too; positive l suffices only for n <= 2, so an init can fail here
    init = Reparam(trainables).with_values(np.concatenate([t.init for t in trainables]), cfg.params)
    problem = _hurwitz_problem(init, orders)
    if problem:
        _err(f"trainable l: init {problem}; give an init whose observer polynomial is Hurwitz (e.g. the example's l)")
    if settings.start == "values":
        if all(t.start is None for t in trainables):
            _err("[tune] start = \"values\": no trainable has a start; give e.g. tau = { lower = 0.1, upper = 20.0, start = 16.0 }")
        first = Reparam(trainables).with_values(np.concatenate([t.init if t.start is None else t.start for t in trainables]), cfg.params)
        problem = _hurwitz_problem(first, orders)
        if problem:
            _err(f"trainable l: start {problem}; give a start whose observer polynomial is Hurwitz (e.g. the example's l)")

    # objective
    odoc = _table(doc, "objective", "tune config")
    _check_keys(odoc, set(WEIGHT_DEFAULTS) | set(OBJECTIVE_DEFAULTS), "objective")
    weights = []
    for term in TERMS:
        w = odoc.get(term, WEIGHT_DEFAULTS[term])
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
            _err(f"objective weight {term}={w!r}: must be a finite number >= 0; e.g. {term} = 1.0")
        weights.append(float(w))
    if sum(weights) <= 0:
        _err("objective: all weights are 0; give at least one positive weight, e.g. ISE_normalised = 1.0")
    objective = {key: odoc.get(key, default) for key, default in OBJECTIVE_DEFAULTS.items()}
    # grid_power: save grid t1 (k/(n-1))^power; max_u_p: the p-norm approximating max |u|
    _number(objective["grid_power"], "objective grid_power", 1.0, 4.0, example="grid_power = 2")
    _number(objective["metrics_n_save"], "objective metrics_n_save", 2, N_SAVE_LIMIT, integer=True, example="metrics_n_save = 2001")
    # *_start_points: geometric points over the first second merged into the save / metrics grid
    # (objective.with_start_points), where the control peak of the first microseconds sits
    _number(objective["grid_start_points"], "objective grid_start_points", 0, N_SAVE_LIMIT, integer=True, example="grid_start_points = 400 (0: off)")
    _number(objective["metrics_start_points"], "objective metrics_start_points", 0, N_SAVE_LIMIT, integer=True, example="metrics_start_points = 400 (0: off)")
    _number(objective["max_u_p"], "objective max_u_p", 2.0, example="max_u_p = 16")
    _number(objective["margin_target"], "objective margin_target", 0.0, 1.0, example="margin_target = 0.2", positive=True)
    _number(objective["failure_penalty"], "objective failure_penalty", 0.0, example="failure_penalty = 100", positive=True)
    # max_u_limit > 0: each scenario's max_u term becomes a soft constraint at that multiple of its own value at the
    # initial parameters (objective.max_u_hinge, Problem._norm)
    _number(objective["max_u_limit"], "objective max_u_limit", 0.0, example="max_u_limit = 1.1 (0: off)")
    if not isinstance(objective["normalise"], bool):
        _err(f"objective normalise={objective['normalise']!r}: must be true or false")
    objective = {key: type(default)(objective[key]) for key, default in OBJECTIVE_DEFAULTS.items()}

    # scenarios
    sdoc = _table(doc, "scenarios", "tune config")
    _check_keys(sdoc, SCENARIO_KEYS, "scenarios")
    train, train_labels = _make_scenarios(cfg, sdoc, "train", trainables)
    val, val_labels = _make_scenarios(cfg, sdoc, "val", trainables)
    return TuneSetup(cfg, trainables, np.asarray(weights), objective, train, val, train_labels, val_labels, settings, doc)


def _check_settings(s: TuneSettings):
    for n in ("iterations", "validate_every", "patience", "cma_popsize"):
        _number(getattr(s, n), f"[tune] {n}", 1, integer=True, example=f"{n} = 10")
    for n in ("starts", "explore_evaluations", "lbfgs_memory", "linesearch_steps"):
        _number(getattr(s, n), f"[tune] {n}", 1, integer=True, example=f"{n} = 16")
    for n in ("cma_evaluations", "seed", "checkpoints", "max_backtracks"):
        _number(getattr(s, n), f"[tune] {n}", 0, integer=True, example=f"{n} = 0")
    for n in ("learning_rate", "clip_norm", "cma_sigma0", "start_radius"):
        _number(getattr(s, n), f"[tune] {n}", example=f"{n} = 0.5", positive=True)
    if not (isinstance(s.min_delta, (int, float)) and s.min_delta >= 0):
        _err(f"[tune] min_delta={s.min_delta!r}: must be >= 0")
    if not (isinstance(s.lr_final_fraction, (int, float)) and 0 < s.lr_final_fraction <= 1):
        _err(f"[tune] lr_final_fraction={s.lr_final_fraction!r}: must lie in (0, 1]")
    if s.lr_schedule not in ("constant", "cosine"):
        _err(f"[tune] lr_schedule={s.lr_schedule!r}: choose constant or cosine")
    if s.optimizer not in OPTIMIZERS:
        _err(f"[tune] optimizer={s.optimizer!r}: choose adam (clipped Adam, learning_rate and lr_schedule) or lbfgs "
             f"(L-BFGS with a backtracking line search, linesearch_steps trials per iteration)")
    if s.start not in START_METHODS:
        _err(f"[tune] start={s.start!r}: choose init (Adam from the initial parameters), multistart (best of `starts` "
             f"Sobol points), cma (best of `explore_evaluations` CMA-ES candidates) or values (each trainable's `start`)")
    if not (isinstance(s.check_t1, (int, float)) and not isinstance(s.check_t1, bool) and s.check_t1 >= 0):
        _err(f"[tune] check_t1={s.check_t1!r}: give a horizon in seconds >= 0 (0: no check), e.g. check_t1 = 20.0")
    if not (isinstance(s.check_set, list) and all(isinstance(x, str) for x in s.check_set)):
        _err(f"[tune] check_set={s.check_set!r}: give a list of name=value strings (the check's model), e.g. check_set = []")
    if s.adjoint not in ("forward", "reverse", "auto"):
        _err(f"[tune] adjoint={s.adjoint!r}: choose forward (diffrax.ForwardMode), reverse (RecursiveCheckpointAdjoint) or auto")


def _make_scenarios(cfg: Config, sdoc: dict, which: str, trainables):
    """Stack scenario parameter dicts: the nominal one (train only, if include_nominal), random
    ones (perturb: additive uniform noise per existing entry; scale: one uniform factor for the
    array; ranges: the whole array set to one uniform value) and explicit override lists."""
    n_key = f"n_{which}"
    n = _number(sdoc.get(n_key, 2), f"[scenarios] {n_key}", 0, MAX_SCENARIOS, integer=True, example=f"{n_key} = 4")
    explicit = sdoc.get(which, [])
    if not isinstance(explicit, list):
        _err(f"[scenarios] {which}={explicit!r}: give a list of override lists, e.g. {which} = [[\"c=4.5\"]]")
    include_nominal = sdoc.get("include_nominal", True)
    if not isinstance(include_nominal, bool):
        _err(f"[scenarios] include_nominal={include_nominal!r}: must be true or false")
    include_nominal = include_nominal and which == "train"
    trained = {t.name for t in trainables}
    specs = cfg.specs
    seed = _number(sdoc.get("seed", 0), "[scenarios] seed", 0, integer=True, example="seed = 0")
    rng = np.random.default_rng(seed + (0 if which == "train" else 1_000_003))
    perturb, scale, ranges = (_table(sdoc, k, "[scenarios]") for k in ("perturb", "scale", "ranges"))
    for kind, table in (("perturb", perturb), ("scale", scale), ("ranges", ranges)):
        for name, val in table.items():
            if name not in specs:
                _err(f"[scenarios.{kind}] {name!r}: unknown parameter; see `ctrljax params`")
            if name in trained:
                _err(f"[scenarios.{kind}] {name!r} is trainable; a scenario may not vary a tuned parameter")
            if kind == "perturb":
                _number(val, f"[scenarios.perturb] {name} (the noise half-width)", 0.0, example=f"{name} = 0.03")
            if kind in ("scale", "ranges"):
                finite = lambda v: not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)  # noqa: E731
                if not (isinstance(val, list) and len(val) == 2 and all(finite(v) for v in val) and val[0] <= val[1]):
                    _err(f"[scenarios.{kind}] {name}={val!r}: give [low, high], finite numbers with low <= high")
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


def _hurwitz_problem(arrays: dict, orders):
    """What is wrong with the observer gains l in ``arrays`` (None: Hurwitz, or l not trained)."""
    if "l" in arrays:
        for m, n in enumerate(orders):
            ok, eig = is_hurwitz(arrays["l"][m, :n])
            if not ok:
                return f"l[{m + 1},:]={arrays['l'][m, :n].tolist()} makes the observer non-Hurwitz (eigenvalues {np.round(eig, 4).tolist()})"
    return None
