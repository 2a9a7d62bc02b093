# Exploratory (benchmarks README, smoothing probe): how much does smoothing |dv/dt| with eps change the
# model? Dopri8 rtol 1e-10 on ex1-feasible, 2 s, eps = 1 and 0.1 vs eps = 0. Run: PYTHONPATH=. .venv/bin/python benchmarks/results/smoothing_model_change.py
import jax, jax.numpy as jnp, numpy as np, equinox as eqx, diffrax
from benchmarks.common import make_workload
w = make_workload("ex1-feasible", 2.0); loop, ts, params = w.loop, w.ts, w.params
def vf(t, y, p, eps):
    terms, v_dot, dy = loop.control_rate(t, y, p)  # exact dv/dt, as in the vector field
    du = p["rho"] * jnp.sqrt(v_dot**2 + eps**2) * (p["c"] * terms.v - y.u) + p["D"] * v_dot
    return eqx.tree_at(lambda s: s.u, dy, du)
@jax.jit
def solve(eps):
    sol = diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: vf(t, y, a, eps)), diffrax.Dopri8(), 0.0, ts[-1], 1e-4, loop.initial_state(params), args=params, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12), max_steps=400000, throw=False)
    return sol.ys, sol.stats["num_steps"]
y0, n0 = solve(0.0); y1, n1 = solve(1.0); y2, n2 = solve(0.1)
for lab, y, n in [("eps=1", y1, n1), ("eps=0.1", y2, n2)]:
    f = lambda s: np.asarray(s)
    print(lab, "dopri8 steps", int(n), "vs eps=0", int(n0), "y diff rel", float(np.max(np.abs(f(y.x)[:,:,0]-f(y0.x)[:,:,0])/np.max(np.abs(f(y0.x)[:,:,0]),axis=0))), "u diff rel", float(np.max(np.abs(f(y.u)-f(y0.u)))/np.max(np.abs(f(y0.u)))), "cost end rel", (f(y.cost)[-1]/f(y0.cost)[-1]-1).round(4).tolist())
