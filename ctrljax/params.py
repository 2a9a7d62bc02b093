"""Named parameters (the paper's symbols in ASCII) and static options.

Numeric parameters are a flat ``dict[str, np.ndarray]`` -- a PyTree, so ``vmap`` and
``grad`` treat gains like any array. Per-step arrays have shape (N, n_max) and are
indexed 1-based as in the paper: ``gamma[2,1]`` is gamma_{2,1}. Static choices (which
controller, which c_hat law, printed or consistent readings, solver) are :class:`Options`,
hashable, so each combination compiles once.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

import numpy as np

__all__ = [
    "ParamSpec",
    "Options",
    "ParameterError",
    "CONTROLLER_PARAM_SPECS",
    "CONTROLLERS",
    "C_HAT_LAWS",
    "SOLVERS",
    "parse_assignment",
]


class ParameterError(ValueError):
    """Bad user input: the message names the parameter, the value and the fix."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    shape: str          # "scalar" | "subsystem" (N,) | "step" (N, n_max) | "weights" (N, n_max, p) | "basis" (p,)
    meaning: str
    constraint: Optional[str] = None   # "positive" | "nonnegative" | "k" | "gt1" | None
    section: str = "controller"
    default: Optional[float] = None   # used where a TOML gives no value (parameters added after users' TOMLs were written)


CONTROLLER_PARAM_SPECS: tuple[ParamSpec, ...] = (
    # prescribed performance (15)-(17)
    ParamSpec("mu0", "scalar", "mu(0) of the performance function (15)", "positive", "funnel"),
    ParamSpec("mu_inf", "scalar", "mu(inf) of the performance function (15)", "positive", "funnel"),
    ParamSpec("a", "scalar", "decay rate of the performance function (15)", "positive", "funnel"),
    ParamSpec("k", "scalar", "asymmetry of the funnel (16),(17), 0 < k <= 1", "k", "funnel"),
    # nonlinear gain function (19)
    ParamSpec("o", "scalar", "base of the logarithm in the gain function (19), o > 1", "gt1", "gain"),
    ParamSpec("m_bar", "scalar", "joint point of the gain function (19)", "positive", "gain"),
    ParamSpec("joint_width", "scalar", "width of the C^1 joint of C_d at |i| = m_bar under gain_joint = smooth (a deviation from (20))", "positive", "gain"),
    # controller (29)-(58)
    ParamSpec("gamma", "step", "virtual-control gains gamma_{m,j} (29),(39),(57)", "positive"),
    ParamSpec("m", "step", "gains m_{m,j} in gamma (C_f(s) + s/m) (29),(39),(57)", "positive"),
    ParamSpec("delta", "step", "NN adaptation gains delta_{m,j} (30),(40),(58)", "positive"),
    ParamSpec("r", "step", "NN sigma-modification gains r_{m,j} (30),(40),(58)", "positive"),
    ParamSpec("varpi", "step", "DSC filter time constants varpi_{m,j}, j>=2 (32),(42),(52)", "positive"),
    ParamSpec("tau", "scalar", "Young's-inequality constant tau in (29),(39)", "positive"),
    # observer (7)
    ParamSpec("l", "step", "observer gains l_{m,j} (7); checked by A_m being Hurwitz", None, "observer"),
    ParamSpec("Q_scale", "scalar", "Q_m = Q_scale I in A^T P + P A = -Q (for ||P|| in (59))", "positive", "observer"),
    # RBF networks (Section 2.2)
    ParamSpec("rbf_centres", "basis", "scalar RBF centres c_q (mu_q = c_q (1,..,1))", None, "rbf"),
    ParamSpec("rbf_width", "scalar", "RBF width sigma", "positive", "rbf"),
    # c_hat adaptation (59) and alternatives
    ParamSpec("c_hat0", "subsystem", "initial estimate c_hat_m(0) of the hysteresis slope", "positive", "c_hat"),
    ParamSpec("c_hat_min", "subsystem", "projection floor of c_hat (keeps v = .../c_hat finite)", "positive", "c_hat"),
    ParamSpec("c_hat_max", "subsystem", "projection ceiling of c_hat (output-error law)", "positive", "c_hat"),
    ParamSpec("eps", "subsystem", "epsilon_m of the printed law (59)", "positive", "c_hat"),
    ParamSpec("q", "subsystem", "q_m of the printed law (59)", "positive", "c_hat"),
    ParamSpec("a_c", "subsystem", "a_m (leakage) of the printed law (59)", "positive", "c_hat"),
    ParamSpec("gamma_c", "subsystem", "adaptation gain of the swapping / output-error c_hat laws", "positive", "c_hat"),
    ParamSpec("gamma_d", "subsystem", "initial covariance of the offset d_hat (least-squares c_hat law)", "positive", "c_hat"),
    ParamSpec("omega_c", "subsystem", "corner (rad/s) above which v's energy drives the hf-energy / funnel-balance c_hat laws", "positive", "c_hat"),
    ParamSpec("kappa_c", "subsystem", "dead zone of the hf-energy / funnel-balance c_hat laws (normalised energy of v above omega_c, in [0, 1))", "positive", "c_hat"),
    ParamSpec("gamma_e", "subsystem", "largest relative rate (1/s) of the funnel-use term of the funnel-balance c_hat law", "positive", "c_hat"),
    # UNPRINTED, funnel-floor law only: 10 gamma_c (300/s), so the floor ends within ~10 % of the c_hat that
    # stopped the chatter (c_f/c_hat -> k/(k+1), k = gamma_f/gamma_c; controller.py); a default, so TOMLs without it load
    ParamSpec("gamma_f", "subsystem", "rate (1/s per unit of excess energy) at which the funnel-floor law's floor follows c_hat while v chatters", "positive", "c_hat",
              default=3000.0),
    ParamSpec("eps_e", "subsystem", "target funnel use |e|/mu of the funnel-balance c_hat law, in (0, 1)", "positive", "c_hat"),
    ParamSpec("sigma_c", "subsystem", "leakage of the swapping / output-error laws towards c_hat0", "nonnegative", "c_hat"),
    # hysteresis (2)
    ParamSpec("rho", "subsystem", "hysteresis rate rho_m (2)", "positive", "hysteresis"),
    ParamSpec("c", "subsystem", "hysteresis slope c_m (2), c > D", "positive", "hysteresis"),
    ParamSpec("D", "subsystem", "hysteresis parameter D_m (2), c > D", "positive", "hysteresis"),
    ParamSpec("u0", "subsystem", "initial hysteresis output u_m(0)", None, "hysteresis"),
    # initial state and estimates
    ParamSpec("x0", "step", "plant initial state x_{m,j}(0)", None, "initial"),
    ParamSpec("x_hat0", "step", "observer initial state x_hat_{m,j}(0)", None, "initial"),
    ParamSpec("W0", "weights", "initial NN weights W_{m,j}(0)", None, "initial"),
    # reference and disturbances
    ParamSpec("ref_scale", "scalar", "amplitude factor on the reference y_d(t)", "positive", "reference"),
    ParamSpec("d_amp", "step", "amplitude of the disturbance d_{m,j}(t)", None, "disturbance"),
)

CONTROLLERS = ("paper", "lf-ppc", "lf-dsc")
C_HAT_LAWS = ("fixed", "funnel-balance", "funnel-floor", "hf-energy", "least-squares", "swapping", "output-error", "printed")
READINGS = ("consistent", "printed")
HYSTERESIS_FORMS = ("closed-form", "rate")
GAIN_JOINTS = ("printed", "smooth")
SOLVERS = ("tsit5", "dopri5", "dopri8", "kvaerno5", "kvaerno4", "bosh3")
TOL_SCALES = ("state", "law")


MAX_STEPS_LIMIT = 1_000_000_000   # int32-safe bound on the solver's step counter
N_SAVE_LIMIT = 1_000_000          # 1e6 saved points x ~50 states x 8 bytes = 0.4 GB per run


@dataclass(frozen=True)
class Options:
    """Static choices; each distinct Options compiles its own vector field."""

    controller: str = "paper"          # paper | lf-ppc | lf-dsc
    c_hat_law: str = "fixed"           # fixed | swapping | output-error | printed
    step1_term: str = "consistent"     # E1: consistent C_f/g or printed C_f/g^2
    last_step: str = "consistent"      # E2: consistent signs in (57) or printed ones
    hysteresis: str = "closed-form"    # (3) from a per-step memory point, or the rate form (2)
    gain_joint: str = "printed"        # C_d of (20) as printed (a kink at |i| = m_bar), or smooth (C^1, width joint_width)
    solver: str = "tsit5"
    rtol: float = 1e-6
    atol: float = 1e-8
    tol_scale: str = "state"           # state: every state's error against atol + rtol |y|; law: the chatter detector's filters against the law's scales
    max_steps: int = 2_000_000
    t1: float = 20.0
    n_save: int = 2001
    peak_points: int = 400             # geometric points over [1e-7 s, min(1 s, t1)] saved for the maxima (metrics.peak_points); 0: off
    dt0: float = 1e-4
    dt_max: float = 0.0                # the longest step the controller may take (s); 0: no cap
    stall_ratio: float = 1e-13         # a proposed step below stall_ratio * t ends the run as solver_failed; 0: off
    e_max: float = 10.0

    def __post_init__(self):
        _choice("controller", self.controller, CONTROLLERS)
        _choice("c_hat_law", self.c_hat_law, C_HAT_LAWS)
        _choice("step1_term", self.step1_term, READINGS)
        _choice("last_step", self.last_step, READINGS)
        _choice("solver", self.solver, SOLVERS)
        _choice("hysteresis", self.hysteresis, HYSTERESIS_FORMS)
        _choice("gain_joint", self.gain_joint, GAIN_JOINTS)
        _choice("tol_scale", self.tol_scale, TOL_SCALES)
        for name, example in (("rtol", "1e-9"), ("atol", "1e-11"), ("t1", "20"), ("dt0", "1e-4"), ("e_max", "10")):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and not isinstance(val, bool) and val > 0 and np.isfinite(val)):
                raise ParameterError(f"{name}={val!r}: must be a positive finite number; e.g. --set {name}={example}")
        if not (isinstance(self.dt_max, (int, float)) and not isinstance(self.dt_max, bool) and 0 <= self.dt_max < np.inf):
            raise ParameterError(f"dt_max={self.dt_max!r}: must be a finite number >= 0 (the longest solver step in s; 0: "
                                 "no cap); e.g. --set dt_max=1e-3")
        if not (isinstance(self.stall_ratio, (int, float)) and not isinstance(self.stall_ratio, bool) and 0 <= self.stall_ratio < 1e-3):
            raise ParameterError(f"stall_ratio={self.stall_ratio!r}: must be a number in [0, 1e-3) (the shortest step, as a fraction "
                                 "of t, before a run counts as stalled; 0 turns the check off); e.g. --set stall_ratio=1e-13")
        for name, most, why in (("max_steps", MAX_STEPS_LIMIT, "a longer run needs a shorter horizon or a looser rtol"),
                                ("n_save", N_SAVE_LIMIT, "every saved point holds the whole state; save fewer points")):
            val = getattr(self, name)
            if not (isinstance(val, int) and not isinstance(val, bool) and 2 <= val <= most):
                raise ParameterError(f"{name}={val!r}: must be an integer in [2, {most:,}] ({why}); e.g. --set {name}=2001")
        if not (isinstance(self.peak_points, int) and not isinstance(self.peak_points, bool) and 0 <= self.peak_points <= N_SAVE_LIMIT):
            raise ParameterError(f"peak_points={self.peak_points!r}: must be an integer in [0, {N_SAVE_LIMIT:,}] (the geometric points "
                                 "over [1e-7 s, min(1 s, t1)] saved for max |u|, |v| and the funnel ratio; 0: the save grid only); "
                                 "e.g. --set peak_points=400")

    @property
    def gain_kind(self) -> str:
        if self.controller != "paper":
            return "linear"
        return "smooth" if self.gain_joint == "smooth" else "nonlinear"

    @property
    def ppc(self) -> bool:
        return self.controller != "lf-dsc"

    def replace(self, **kw) -> "Options":
        return dataclasses.replace(self, **kw)


OPTION_FIELDS = {f.name: f for f in dataclasses.fields(Options)}
OPTION_MEANINGS = {
    "controller": "controller variant: " + " | ".join(CONTROLLERS),
    "c_hat_law": "hysteresis-slope estimate law: " + " | ".join(C_HAT_LAWS),
    "step1_term": "step-1 term of (29): consistent C_f/((1-F)^2 phi) or printed C_f/((1-F)^4 phi^2) (E1)",
    "last_step": "signs inside the bracket of (57): consistent or printed (E2)",
    "hysteresis": "hysteresis formulation: closed-form (3) from a per-step memory point | rate (2) with exact dv/dt",
    "gain_joint": "joint of the gain function at |i| = m_bar: printed (19)-(20) | smooth (C^1 C_d over joint_width; for gradients)",
    "solver": "diffrax solver: " + " | ".join(SOLVERS),
    "rtol": "solver relative tolerance",
    "atol": "solver absolute tolerance",
    "tol_scale": ("error scale of the chatter detector's filters: state (atol + rtol |y|, as every state) | law (atol + "
                  "rtol (|y| + s), s = kappa_c for hf_energy and 1 for v_lp, the scales at which the c_hat law reads them)"),
    "max_steps": "maximum solver steps",
    "t1": "horizon in seconds",
    "n_save": "number of saved time points",
    "peak_points": ("geometric time points over [1e-7 s, min(1 s, t1)] saved besides the save grid, where the maxima "
                    "(max |u|, |v|, |e|/bound) also look: the control kick of the first microseconds; 0 = the save grid only"),
    "dt0": "initial step size",
    "dt_max": "longest solver step in s (0: no cap)",
    "stall_ratio": "a proposed step shorter than stall_ratio * t ends the run as solver_failed (a stall); 0 = off",
    "e_max": "stop with status 'diverged' once any |e| exceeds this",
}


def _choice(name, value, choices):
    if value not in choices:
        raise ParameterError(f"{name}={value!r}: unknown; choose one of {', '.join(choices)}")


_INDEX = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[([0-9 ,]+)\])?$")


def parse_assignment(text: str) -> tuple[str, Optional[tuple[int, ...]], Any]:
    """Parse ``name=value`` or ``name[i,j]=value`` (1-based indices); value is TOML."""
    if "=" not in text:
        raise ParameterError(f"--set {text!r}: expected name=value, e.g. --set gamma[1,2]=2.0")
    lhs, rhs = text.split("=", 1)
    match = _INDEX.match(lhs.strip())
    if not match:
        raise ParameterError(f"--set {text!r}: cannot read the name {lhs!r}; use name or name[i,j]")
    name, idx = match.group(1), match.group(2)
    index = None
    if idx is not None:
        index = tuple(int(p) for p in idx.replace(" ", "").split(",") if p)
        if any(i < 1 for i in index):
            raise ParameterError(f"--set {text!r}: indices are 1-based (as in the paper), got {index}")
    rhs = rhs.strip()
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs  # bare word, e.g. c_hat_law=printed
    return name, index, value
