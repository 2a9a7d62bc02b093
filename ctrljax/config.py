"""Loading, overriding and validating an example's parameters.

``load_config("ex1-feasible", config_file=..., overrides=["gamma[1,2]=2", "c_hat_law=printed"])``
returns a :class:`Config` with a flat ``params`` dict (numpy float64 arrays of fixed shapes)
and static :class:`~ctrljax.params.Options`. Every check names the parameter, the value and
the fix, and raises :class:`~ctrljax.params.ParameterError`.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

import numpy as np

from . import _float64  # noqa: F401  (ctrljax computes in float64; README, "Float64")
from .examples import Example, get_example
from .observer import is_hurwitz
from .params import (
    CONTROLLER_PARAM_SPECS,
    OPTION_FIELDS,
    OPTION_MEANINGS,
    Options,
    ParameterError,
    ParamSpec,
    parse_assignment,
)

__all__ = ["Config", "load_config", "param_table", "apply_overrides", "read_toml", "read_toml_text"]

OPTION_SECTIONS = ("options", "solver")


@dataclass(frozen=True)
class Config:
    example: Example
    params: dict
    options: Options

    @property
    def specs(self) -> dict[str, ParamSpec]:
        return _specs(self.example)

    def with_overrides(self, overrides: Iterable[str] = (), **option_changes) -> "Config":
        cfg = apply_overrides(self, overrides)
        if option_changes:
            cfg = dataclasses.replace(cfg, options=_make_options({**dataclasses.asdict(cfg.options), **option_changes}))
        validate(cfg)
        return cfg


def _specs(example: Example) -> dict[str, ParamSpec]:
    specs = {s.name: s for s in CONTROLLER_PARAM_SPECS}
    for s in example.plant_param_specs:
        if s.name in specs or s.name in OPTION_FIELDS:
            raise ParameterError(f"plant parameter {s.name!r} of {example.name!r} clashes with a controller name; rename it")
        specs[s.name] = s
    return specs


def _flatten(doc: Mapping[str, Any], origin: str, specs) -> tuple[dict, dict]:
    """Split a TOML document (sections or top-level keys) into (params, options)."""
    params, options = {}, {}
    for key, value in doc.items():
        if isinstance(value, dict):
            for sub, sub_value in value.items():
                _assign_raw(sub, sub_value, origin, specs, params, options)
        else:
            if key == "example":
                continue
            _assign_raw(key, value, origin, specs, params, options)
    return params, options


def _assign_raw(name, value, origin, specs, params, options):
    if name in OPTION_FIELDS:
        options[name] = value
    elif name in specs:
        params[name] = value
    else:
        raise ParameterError(_unknown(name, origin, specs))


def _unknown(name, origin, specs) -> str:
    valid = sorted(list(specs) + list(OPTION_FIELDS))
    return f"{origin}: unknown parameter {name!r}; valid names are: {', '.join(valid)} (see `ctrljax params`)"


def _shape(spec: ParamSpec, N: int, n_max: int, p: int) -> tuple:
    return {"scalar": (), "subsystem": (N,), "step": (N, n_max), "weights": (N, n_max, p), "basis": (p,)}[spec.shape]


def read_toml(path, what: str) -> dict:
    """The document in the TOML file ``path``; every failure a ParameterError naming ``what`` and the path."""
    return read_toml_text(path, what)[0]


def read_toml_text(path, what: str) -> tuple[dict, str]:
    """(document, text) of the TOML file ``path``."""
    path = Path(path)
    where = f"{what} {str(path)!r}"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParameterError(f"{where}: file not found; give the path of a TOML file") from None
    except IsADirectoryError:
        raise ParameterError(f"{where} is a folder; give the path of a TOML file") from None
    except UnicodeDecodeError as err:
        raise ParameterError(f"{where}: not UTF-8 text (byte {err.start}); TOML files are UTF-8, save it as such") from None
    except OSError as err:
        raise ParameterError(f"{where}: cannot read it ({err.strerror or err}); check its permissions") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise ParameterError(f"{where}: malformed TOML ({err}); fix the file's syntax") from None


def _to_array(name, value, shape, origin) -> np.ndarray:
    """``value`` as a float64 array of ``shape``: a scalar (every entry) or exactly that shape.

    Partial broadcasting is refused on purpose: for a (subsystem, step) parameter numpy would
    read ``[1, 2]`` as one value per *step* for every subsystem, and ``[[1, 2]]`` as the same row
    for each subsystem, where a user may well have meant one value per subsystem. Index the
    entries instead (``gamma[2]=[1, 2]``, ``gamma[2,1]=1``); README, "Bad input, output folders, interruptions"."""
    if _has_bool(value):
        raise ParameterError(f"{origin}: {name}={value!r} is a boolean; give a number or a nested list of numbers")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{origin}: {name}={value!r} is not a number or a rectangular nested list of numbers; e.g. {name}=1.0"
        ) from None
    if arr.shape == tuple(shape):
        return arr.copy()
    if arr.ndim == 0:
        return np.full(shape, float(arr))
    raise ParameterError(
        f"{origin}: {name} has shape {arr.shape} but needs {tuple(shape)}; give a scalar (every entry), the full "
        f"{tuple(shape)} nested list, or index the entries, e.g. --set {name}[1]=... (1-based)"
    )


def _has_bool(value) -> bool:
    return isinstance(value, bool) or (isinstance(value, (list, tuple)) and any(_has_bool(v) for v in value))


def _centres(value, origin) -> np.ndarray:
    """rbf_centres: a list of p >= 1 numbers (p is free; W0 must then have p entries per network)."""
    arr = np.asarray(value, dtype=object)
    if arr.ndim != 1 or arr.shape[0] < 1:
        raise ParameterError(
            f"{origin}: rbf_centres={value!r} must be a list of at least one number, e.g. rbf_centres=[-1.0, 0.0, 1.0]"
        )
    return _to_array("rbf_centres", value, arr.shape, origin)


def _make_options(raw: Mapping[str, Any]) -> Options:
    kw = {}
    for name, value in raw.items():
        typ = OPTION_FIELDS[name].type
        try:
            if typ in ("int", int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                if not isinstance(value, int) or isinstance(value, bool):
                    raise TypeError
            elif typ in ("float", float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise TypeError
                value = float(value)
            elif typ in ("str", str):
                value = str(value)
        except TypeError:
            raise ParameterError(f"{name}={value!r}: expected {typ}; {OPTION_MEANINGS[name]}")
        kw[name] = value
    return Options(**kw)


def load_config(
    example: str,
    config_file: Optional[str | Path] = None,
    overrides: Iterable[str] = (),
    controller: Optional[str] = None,
) -> Config:
    """Defaults of ``example`` <- ``config_file`` (TOML) <- ``overrides`` (``name[i,j]=value``)."""
    ex = get_example(example)
    specs = _specs(ex)
    raw_params, raw_options = {}, {}
    for i, text in enumerate(ex.tomls):
        p, o = _flatten(tomllib.loads(text), f"built-in parameters of {example}", specs)
        raw_params.update(p)
        raw_options.update(o)
    if config_file is not None:
        path = Path(config_file)
        doc = read_toml(path, "--config")
        p, o = _flatten(doc, f"--config {path}", specs)
        raw_params.update(p)
        raw_options.update(o)
    if controller is not None:
        raw_options["controller"] = controller
    for name, spec in specs.items():
        if name not in raw_params and spec.default is not None:
            raw_params[name] = spec.default
    missing = [name for name in specs if name not in raw_params]
    if missing:
        raise ParameterError(f"example {example!r}: parameters {missing} have no value; add them to its TOML")
    N, n_max = ex.plant.num_subsystems, ex.plant.max_order
    raw_params["rbf_centres"] = _centres(raw_params["rbf_centres"], "parameter")
    p = raw_params["rbf_centres"].shape[0]
    params = {name: _to_array(name, raw_params[name], _shape(specs[name], N, n_max, p), f"parameter") for name in specs}
    cfg = Config(example=ex, params=params, options=_make_options(raw_options))
    cfg = apply_overrides(cfg, overrides)
    validate(cfg)
    return cfg


def apply_overrides(cfg: Config, overrides: Iterable[str]) -> Config:
    specs = cfg.specs
    params = {k: v.copy() for k, v in cfg.params.items()}
    options = dataclasses.asdict(cfg.options)
    for text in overrides:
        name, index, value = parse_assignment(text)
        origin = f"--set {text}"
        if name in OPTION_FIELDS:
            if index is not None:
                raise ParameterError(f"{origin}: option {name!r} takes no index")
            options[name] = value
            continue
        if name not in specs:
            raise ParameterError(_unknown(name, "--set", specs))
        if name == "rbf_centres" and index is None:
            params[name] = _centres(value, origin)
            continue
        target = params[name]
        if index is None:
            params[name] = _to_array(name, value, target.shape, origin)
            continue
        if len(index) > target.ndim:
            raise ParameterError(f"{origin}: {name} has {target.ndim} index(es) but {len(index)} were given")
        zero_based = tuple(i - 1 for i in index)
        for axis, i in enumerate(zero_based):
            if i >= target.shape[axis]:
                raise ParameterError(
                    f"{origin}: index {index[axis]} out of range for axis {axis + 1} of {name} (size {target.shape[axis]})"
                )
        target[zero_based] = _to_array(name, value, target[zero_based].shape, origin)
    return dataclasses.replace(cfg, params=params, options=_make_options(options))


def validate(cfg: Config) -> None:
    """Check every constraint the paper states; raise ParameterError naming the fix."""
    ex, params, specs = cfg.example, cfg.params, cfg.specs
    orders = ex.plant.orders
    p = params["rbf_centres"].shape[0]
    if params["W0"].shape[-1] != p:
        raise ParameterError(
            f"W0 has {params['W0'].shape[-1]} weights per network but the basis has p={p} centres; "
            f"give W0 with {p} entries per (m, j) or change rbf_centres"
        )
    for name, spec in specs.items():
        value = params[name]
        if spec.shape == "step":  # only the entries that exist for each subsystem
            value = np.concatenate([value[m, :n] for m, n in enumerate(orders)])
            if name == "varpi":
                value = np.concatenate([params[name][m, 1:n] for m, n in enumerate(orders)])
        if not np.all(np.isfinite(value)):
            raise ParameterError(f"{name}={value.tolist()}: must be finite")
        bad = None
        if spec.constraint == "positive" and np.any(value <= 0):
            bad = "must be > 0 (the paper requires a positive design parameter)"
        elif spec.constraint == "nonnegative" and np.any(value < 0):
            bad = "must be >= 0"
        elif spec.constraint == "gt1" and np.any(value <= 1):
            bad = "must be > 1"
        elif spec.constraint == "k" and np.any((value <= 0) | (value > 1)):
            bad = "must lie in (0, 1] (funnel asymmetry of (16),(17))"
        if bad:
            raise ParameterError(f"{name}={_fmt(params[name])}: {bad}; e.g. --set {name}=<value>")
    if np.any(params["c"] <= params["D"]):
        raise ParameterError(f"c={_fmt(params['c'])}, D={_fmt(params['D'])}: hysteresis (2) needs c > D; raise c or lower D")
    if params["mu_inf"] >= params["mu0"]:
        raise ParameterError(f"mu_inf={float(params['mu_inf'])} >= mu0={float(params['mu0'])}: the funnel must shrink; lower mu_inf")
    if np.any(params["c_hat_min"] >= params["c_hat_max"]):
        raise ParameterError(f"c_hat_min={_fmt(params['c_hat_min'])} >= c_hat_max={_fmt(params['c_hat_max'])}; lower c_hat_min")
    for m, n in enumerate(orders):
        ok, eig = is_hurwitz(params["l"][m, :n])
        if not ok:
            raise ParameterError(
                f"l[{m + 1},:]={params['l'][m, :n].tolist()}: observer matrix A_{m + 1} of (7) is not Hurwitz "
                f"(eigenvalues {np.round(eig, 4).tolist()}); choose l so that s^n + l_1 s^(n-1) + ... + l_n is Hurwitz"
            )


def _fmt(a) -> str:
    a = np.asarray(a)
    return str(a.item()) if a.ndim == 0 else str(a.tolist())


def param_table(cfg: Config) -> list[tuple[str, str, str, str]]:
    """(name, section, value, meaning) for every parameter and option."""
    rows = []
    for name, spec in cfg.specs.items():
        rows.append((name, spec.section, _fmt(cfg.params[name]), spec.meaning))
    for name in OPTION_FIELDS:
        rows.append((name, "options", repr(getattr(cfg.options, name)), OPTION_MEANINGS[name]))
    return rows
