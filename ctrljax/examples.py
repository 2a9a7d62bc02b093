"""The paper's two examples as plants of the form (1).

``ex1``: the 2x2 nonstrict-feedback system of eq. (70), exactly as printed.
``ex1-feasible``: the same plant with the reference scaled by 0.5 (E6: the printed reference
    leaves the exact-tracking manifold at t ~ 1.2 s; the scaled one stays regular over 20 s).
``ex2``: the Humusoft CE 150 helicopter (71) with LuGre friction on both axes (E8, NOTES 10).

Each plant is built from plain JAX functions; a new plant needs no change to the controller.
Numbers live in ``ctrljax/data/<name>.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Callable

import jax.numpy as jnp

from .params import ParamSpec
from .plant import NonstrictFeedbackPlant

__all__ = ["Example", "EXAMPLES", "get_example", "register_example"]


@dataclass(frozen=True)
class Example:
    name: str
    plant: NonstrictFeedbackPlant
    tomls: tuple                       # default parameter files' texts, later ones override
    description: str
    plant_param_specs: tuple = ()      # plant-specific parameters (names must not clash)


# --------------------------------------------------------------------------- Example 1 (70)
def _ex1_f(t, xs, z, params):
    (x11, x12), (x21, x22) = xs
    x11_x12 = x11 * x12
    p = x11_x12 * x21 * x22
    cos_p = jnp.cos(p)
    f11 = 1.0 - cos_p + x11
    f12 = 2.0 * x11 * jnp.cos(x11_x12) + p * jnp.exp(x12)
    f21 = 2.0 - cos_p + 3.0 * p          # E7: printed "2 ? cos p" read as 2 - cos p
    f22 = x21 * x22 * jnp.exp(x22) + x11_x12 * x22
    return jnp.stack([f11, f12, f21, f22]).reshape(2, 2)


def _ex1_reference(t, params):
    sin_t = jnp.sin(t)
    y1 = 0.5 * sin_t + 0.5 * jnp.sin(t / 2.0)
    y2 = 0.5 * sin_t - 0.25 * jnp.cos(2.0 * t)
    return jnp.stack([y1, y2])


def _sine_disturbance(t, params):
    """d_{m,j}(t) = d_amp[m,j] sin t (the paper prints no disturbance for Example 1), as one (2, 2) array."""
    return params["d_amp"][:, :2] * jnp.sin(t)


EX1_PLANT = NonstrictFeedbackPlant(
    orders=(2, 2), f=_ex1_f, reference=_ex1_reference, d=_sine_disturbance, name="ex1"
)


# --------------------------------------------------------------------------- Example 2 (71)
def _ce150_constants(params):
    """I and m g l_c of (71): from ``params`` where ``ClosedLoop.prepare`` put them
    (``EX2_PLANT.constants``), else from the geometry."""
    if "_ce150_inertia" in params:
        return params["_ce150_inertia"], params["_ce150_mglc"]
    return _ce150_geometry(params)


def _ce150_prepared(params):
    """The derived constants of Example 2, once per run (``NonstrictFeedbackPlant.constants``)."""
    inertia, mglc = _ce150_geometry(params)
    return {"_ce150_inertia": inertia, "_ce150_mglc": mglc}


def _ce150_geometry(params):
    """I and m g l_c of (71) from the (assumed) geometry, NOTES section 10."""
    L1, L2, l1, l2 = params["L1"], params["L2"], params["l1"], params["l2"]
    m1, m2, ml, grav = params["m1"], params["m2"], params["m_l"], params["g_acc"]
    mass = ml + m1 + m2
    inertia = ml * (L1**3 + L2**3) / (3.0 * (L1 + L2)) + m1 * L1**2 + m2 * L2**2
    l_c = (ml * (L1 - L2) + m1 * l1 - m2 * l2) / mass
    return inertia, mass * grav * l_c


def _lugre(omega, z, params):
    """LuGre friction of both axes, (dz/dt, T_f) with g(w) = T_c + (T_s - T_c) exp(-(w/w_s)^2);
    ``omega`` and ``z`` are (azimuth, elevation) pairs, as are the parameters."""
    s0, s1, s2 = params["sigma0"], params["sigma1"], params["sigma2"]
    Tc, Ts, ws = params["T_c"], params["T_s"], params["omega_s"]
    g = Tc + (Ts - Tc) * jnp.exp(-((omega / ws) ** 2))
    z_dot = omega - s0 * jnp.abs(omega) * z / g
    return z_dot, s0 * z + s1 * z_dot + s2 * omega


def _ex2_signals(xs, z, params):
    """What f, b and internal of Example 2 share at one state: (dz/dt, T_f) of the LuGre friction and
    (cos, sin) of the elevation; from ``params`` where ``dynamics`` put them (``EX2_PLANT.shared``),
    else computed."""
    if "_ex2_signals" in params:
        return params["_ex2_signals"]
    theta = xs[1][0]
    return (*_lugre(jnp.stack([xs[0][1], xs[1][1]]), z, params), jnp.cos(theta), jnp.sin(theta))


def _ex2_shared(t, xs, z, params):
    """``NonstrictFeedbackPlant.shared`` of Example 2: its signals once per evaluation."""
    return {"_ex2_signals": _ex2_signals(xs, z, params)}


def _ex2_f(t, xs, z, params):
    (_, phi_dot), (_, theta_dot) = xs
    inertia, mglc = _ce150_constants(params)
    _, T_f, cos, sin = _ex2_signals(xs, z, params)
    T_az, T_el = -T_f / inertia
    # azimuth: I cos^2 th phi'' - 2 I cos th sin th th' phi' = tau1 - T_f1, u1 = tau1 / I
    f12 = T_az / cos**2 + 2.0 * (sin / cos) * theta_dot * phi_dot
    # elevation: I th'' + I cos th sin th phi'^2 + m g l_c cos th = tau2 - T_f2, u2 = tau2 / I
    f22 = T_el - cos * sin * phi_dot**2 - (mglc / inertia) * cos
    return jnp.concatenate([jnp.zeros((2, 1)), jnp.stack([f12, f22])[:, None]], axis=1)  # f_{m,1} = 0


def _ex2_b(t, xs, z, params):
    """Input gains: u_m is torque / I, so the azimuth keeps 1/cos^2(theta) >= 1 (unknown to the controller)."""
    cos = _ex2_signals(xs, z, params)[2]
    return jnp.stack([1.0 / cos**2, jnp.ones_like(cos)])


def _ex2_internal(t, xs, z, params):
    return _ex2_signals(xs, z, params)[0]


def _ex2_reference(t, params):
    return jnp.broadcast_to(jnp.sin(t), (2,))


def _ex2_disturbance(t, params):
    """d_{1,2} = 0.01 cos t, d_{2,2} = 0.02 sin t (paper), as d_amp times cos t / sin t, one (2, 2) array."""
    return params["d_amp"][:, :2] * jnp.stack([jnp.cos(t), jnp.sin(t)])[:, None]


EX2_PLANT = NonstrictFeedbackPlant(
    orders=(2, 2),
    f=_ex2_f,
    reference=_ex2_reference,
    d=_ex2_disturbance,
    b=_ex2_b,
    internal=_ex2_internal,
    num_internal=2,
    name="ex2",
    constants=_ce150_prepared,
    shared=_ex2_shared,
)

_AXES = "(azimuth, elevation)"
EX2_SPECS = (
    ParamSpec("L1", "scalar", "CE 150 main-rotor arm length [m] (assumed)", "positive", "plant"),
    ParamSpec("L2", "scalar", "CE 150 tail-rotor arm length [m] (assumed)", "positive", "plant"),
    ParamSpec("l1", "scalar", "main-rotor mass arm [m] (assumed)", "positive", "plant"),
    ParamSpec("l2", "scalar", "tail-rotor mass arm [m] (assumed)", "positive", "plant"),
    ParamSpec("m1", "scalar", "main-rotor mass [kg] (assumed)", "positive", "plant"),
    ParamSpec("m2", "scalar", "tail-rotor mass [kg] (assumed)", "positive", "plant"),
    ParamSpec("m_l", "scalar", "beam mass [kg] (assumed)", "positive", "plant"),
    ParamSpec("g_acc", "scalar", "gravitational acceleration [m/s^2]", "positive", "plant"),
    ParamSpec("sigma0", "subsystem", f"LuGre bristle stiffness {_AXES} [N m/rad]", "positive", "plant"),
    ParamSpec("sigma1", "subsystem", f"LuGre bristle damping {_AXES} [N m s/rad]", "nonnegative", "plant"),
    ParamSpec("sigma2", "subsystem", f"viscous friction {_AXES} [N m s/rad]", "nonnegative", "plant"),
    ParamSpec("T_c", "subsystem", f"Coulomb friction torque {_AXES} [N m]", "positive", "plant"),
    ParamSpec("T_s", "subsystem", f"stiction torque {_AXES} [N m]", "positive", "plant"),
    ParamSpec("omega_s", "subsystem", f"Stribeck velocity {_AXES} [rad/s]", "positive", "plant"),
)


def _data(name: str) -> str:
    return resources.files("ctrljax").joinpath("data", name).read_text()


EXAMPLES: dict[str, Example] = {}


def register_example(example: Example) -> None:
    """Make a plant available to ``simulate``, the CLI and sweeps under ``example.name``."""
    EXAMPLES[example.name] = example


register_example(Example("ex1", EX1_PLANT, (_data("ex1.toml"),), "Example 1 (70), exactly as printed"))
register_example(
    Example(
        "ex1-feasible",
        EX1_PLANT,
        (_data("ex1.toml"), _data("ex1_feasible_overrides.toml")),
        "Example 1 with the reference scaled by 0.5 (trackable, E6)",
    )
)
register_example(
    Example("ex2", EX2_PLANT, (_data("ex2.toml"),), "Example 2: CE 150 helicopter (71) with LuGre friction", EX2_SPECS)
)


def get_example(name: str) -> Example:
    if name not in EXAMPLES:
        from .params import ParameterError

        raise ParameterError(
            f"example={name!r}: unknown example; choose one of {', '.join(sorted(EXAMPLES))}"
        )
    return EXAMPLES[name]
