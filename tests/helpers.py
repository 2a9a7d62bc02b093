"""Helpers shared by several test modules (imported as ``tests.helpers``; conftest.py holds fixtures only)."""

import contextlib
import copy

import jax
import jax.numpy as jnp


def edited_config(base: dict, **changes) -> dict:
    """A deep copy of a sectioned config dict with ``section__key=value`` changes (None deletes)."""
    doc = copy.deepcopy(base)
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        if value is None:
            doc[section].pop(key, None)
        else:
            doc[section][key] = value
    return doc


THIRD_ORDER_TOML = """
[options]
controller = "paper"
c_hat_law = "fixed"
[solver]
t1 = 0.5
n_save = 51
[funnel]
mu0 = 0.5
mu_inf = 0.05
a = 2.0
k = 1.0
[gain]
o = 10.0
m_bar = 0.005
joint_width = 0.005  # UNPRINTED: width of the smooth joint under gain_joint = "smooth" (= m_bar); unused by the printed joint
[controller]
gamma = 2.0
delta = 1.0
r = 1.0
tau = 1.0
m = 1.0
varpi = 0.02
[observer]
l = [[6.0, 11.0, 6.0]]
Q_scale = 1.0
[rbf]
rbf_centres = [-1.0, 0.0, 1.0]
rbf_width = 2.0
[c_hat]
c_hat0 = 2.0
c_hat_min = 0.1
c_hat_max = 10.0
eps = 1.0
q = 1.0
a_c = 0.1
gamma_c = 1.0
gamma_d = 1.0
omega_c = 50.0
kappa_c = 0.3
gamma_e = 1.0
gamma_f = 10.0
eps_e = 0.005
sigma_c = 0.0
[hysteresis]
rho = 1.0
c = 2.0
D = 0.5
u0 = 0.0
[initial]
x0 = [[0.1, 0.0, 0.0]]
x_hat0 = 0.0
W0 = 0.0
[reference]
ref_scale = 1.0
[disturbance]
d_amp = 0.0
"""


def _third_order_f(t, xs, z, params):
    (x,) = xs
    return [jnp.stack([0.1 * jnp.sin(x[0]), 0.1 * x[0] * x[1], -0.2 * x[2] + 0.05 * x[0] ** 2])]


def register_third_order_example() -> str:
    """Register the example "test-third-order" (idempotent) and return its name."""
    from ctrljax import Example, NonstrictFeedbackPlant, register_example

    register_example(
        Example(
            "test-third-order",
            NonstrictFeedbackPlant(orders=(3,), f=_third_order_f, reference=lambda t, p: jnp.stack([0.2 * jnp.sin(t)])),
            (THIRD_ORDER_TOML,),
            "a third-order SISO plant defined in the tests",
        )
    )
    return "test-third-order"


@contextlib.contextmanager
def counted_compiles():
    """A list that collects one entry per XLA compile (JAX's backend-compile event) inside the block;
    the listener is removed on exit."""
    compiles = []

    def listener(name, secs, **kw):
        if name == "/jax/core/compile/backend_compile_duration":
            compiles.append(name)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield compiles
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
