"""The compiled peer of issue 12 (benchmarks/numba_peer.py) against ctrljax.

1. The njit RHS equals ``ClosedLoop.vector_field`` leaf by leaf, by name, at y0, at states of a
   short ctrljax solve and at perturbed states (errors on both sides of each funnel, c_hat above its
   ceiling / below its floor / exactly at it, a surface inside the linear part of the gain).
   Tolerance: max |a - b| / max(|b|, 1) per leaf <= 1e-12, or, where the expression itself is that
   ill-conditioned in float64, <= 4x the spread of ctrljax's *own* answer when every input component
   moves by one ulp (``compare_rhs``'s ``ulp_rel``: the rounding scale of the expression at that
   state; e.g. dc_j/dt = (alpha_{j-1} - c_j)/varpi with c_j = alpha_{j-1} at y0 is a one-ulp
   difference over varpi = 5e-4, and along the run dv/dt amplifies one ulp of the state by ~1e8 in
   du/dt). Leaves the peer does not integrate must have exactly zero derivative in ctrljax.
2. The mapping helpers round-trip by leaf name.
3. The compiled RK loop takes about ctrljax's number of steps on the same workload (the step
   sequence of this stiff loop is sensitive to rounding, so "about" is the spread the loop itself
   shows when rtol moves by one or two ulps, widened by 2x), and its trajectory agrees with the
   DOP853 reference by the benchmarks' criterion.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `benchmarks` lives at the repo root

pytest.importorskip("numba", reason="numba is not installed: the compiled peer of issue 12 is not built")

from benchmarks import numba_peer as NP  # noqa: E402
from benchmarks.common import make_workload, normalised_error  # noqa: E402

HORIZON = 0.05  # the smoke horizon: the flat vector field and ctrljax's single run are shared with test_benchmarks
TOL = 1e-12


@pytest.fixture(scope="module")
def ex1():
    w = make_workload("ex1-feasible", HORIZON)
    return w, NP.NumbaPeer(w)


def _check_rhs(w, peer, solve_times):
    report = {}
    for label, t, zc in NP.check_states(w, peer, solve_times=solve_times):
        res = NP.compare_rhs(peer, t, zc)
        assert set(res) <= set(peer.cidx), "every compared leaf is a ctrljax State leaf"
        for name, r in res.items():
            if not r["integrated"]:
                assert r["max_abs"] == 0.0, f"{label}: ctrljax moves leaf {name}, which the peer holds constant"
            allowed = max(TOL, 4.0 * r["ulp_rel"])
            assert r["rel"] <= allowed, (f"{label}: leaf {name} differs by {r['rel']:.2e} (relative), allowed {allowed:.2e} "
                                         f"(ctrljax's own one-ulp spread {r['ulp_rel']:.2e})")
        report[label] = {k: (r["rel"], r["ulp_rel"]) for k, r in res.items()}
    return report


def test_rhs_matches_ctrljax_ex1(ex1):
    w, peer = ex1
    report = _check_rhs(w, peer, solve_times=(0.05, 0.3))
    # away from the run's cancellations 1e-12 holds outright: on every perturbed state and on y0, for
    # every leaf whose own one-ulp spread in ctrljax is below 1e-12 (not y0's c_filter rate
    # (alpha - c_j)/varpi with c_j = alpha at t = 0, see the docstring; not du/dt of the rate form
    # where dv/dt carries c_hat's rate, gamma_c c_hat E / c_hat^2 with gamma_c = 300, and ctrljax's
    # own spread is ~1e-11)
    for label, leaves in report.items():
        if label.startswith("ctrljax solve"):
            continue
        for name, (rel, ulp) in leaves.items():
            if (label == "y0" and name == "c_filter") or ulp > TOL:
                continue
            assert rel <= TOL, (label, name, rel, ulp)
    print("\nmax relative difference per leaf (rel, ctrljax's one-ulp spread):")
    for label, leaves in report.items():
        print(f"  {label}: " + ", ".join(f"{k} {a:.1e}/{b:.1e}" for k, (a, b) in leaves.items() if a or b))


def test_rhs_matches_ctrljax_ex2():
    w = make_workload("ex2", HORIZON)
    peer = NP.NumbaPeer(w)
    assert any(n == "z" for n, _, _ in peer.layout) and peer.n > 0  # the LuGre bristle states are integrated
    _check_rhs(w, peer, solve_times=None)  # y0 and the perturbed states (no second ctrljax compile in CI)


def test_mapping_by_leaf_name(ex1):
    w, peer = ex1
    y0 = w.loop.initial_state(w.params)
    z = peer.to_numba(y0)
    np.testing.assert_array_equal(z, peer.z0)
    np.testing.assert_array_equal(peer.to_ctrljax_flat(z)[0], np.asarray(w.z0))
    d = peer.derivative_by_name(np.arange(peer.n, dtype=float) + 1.0)
    assert set(d) == set(peer.cidx)
    for name, idx in peer.cidx.items():
        assert d[name].shape == idx.shape
    # the leaves constant under these options are off ctrljax's flat layout, and so off the peer's
    assert not {"d_hat", "c_hat_P", "v_mem", "xi", "zeta"} & set(peer.cidx)
    assert not {"d_hat", "c_hat_P", "v_mem", "xi", "zeta"} & {name for name, _, _ in peer.layout}
    assert np.all(d["c_filter"][:, 0] == 0)  # column 1 of the DSC filters is unused
    # leaves are filled in the peer's order, each exactly once
    got = np.concatenate([d[name].ravel()[sel] for name, sel, _ in peer.layout if name in d])
    np.testing.assert_array_equal(got, np.arange(peer.n, dtype=float) + 1.0)


def test_rk_loop_steps_and_accuracy(ex1):
    from benchmarks.contenders import CtrljaxSingle
    from benchmarks.sections import agreement_threshold, reference_solution

    w, peer = ex1
    ys, st = peer.solve_rk()
    assert st["status"] == "ok"
    assert st["nfev"] == 1 + 13 * st["steps"]  # Dopri8: 14 stages, first same as last
    ctrl = CtrljaxSingle(w)
    _, sc = ctrl.run()
    spread = [peer.solve_rk(rtol=w.rtol + k * np.spacing(w.rtol))[1]["steps"] for k in (-2, -1, 1, 2)] + [st["steps"]]
    width = max(spread) - min(spread)
    assert abs(st["steps"] - sc["steps"]) <= max(2 * width, 0.01 * sc["steps"]), (st["steps"], sc["steps"], spread)
    ref, _ = reference_solution(w)
    Y = peer.to_ctrljax_flat(ys)
    err = normalised_error(Y, ref, w.rtol, w.atol)
    assert err <= agreement_threshold(max(st["steps"], sc["steps"])), err


def test_tableaus_from_diffrax():
    for name in ("dopri8", "dopri5", "tsit5"):
        tab = NP.tableau_from_diffrax(name)  # reproduces diffrax's dense output to 1e-13 or raises
        A, B, C = tab["A"], tab["B"], tab["C"]
        np.testing.assert_allclose(A.sum(axis=1), C, atol=1e-14)  # row sums = nodes
        assert abs(B.sum() - 1.0) < 1e-14 and abs(tab["BE"].sum()) < 1e-14


def test_rhs_matches_ctrljax_hf_energy_law():
    w = make_workload("ex1-feasible", HORIZON, c_hat_law="hf-energy")
    _check_rhs(w, NP.NumbaPeer(w), solve_times=None)


def test_rhs_matches_ctrljax_funnel_floor_law():
    w = make_workload("ex1-feasible", HORIZON, c_hat_law="funnel-floor")
    peer = NP.NumbaPeer(w)
    assert "c_hat_floor" in [n for n, _, _ in peer.layout]
    _check_rhs(w, peer, solve_times=None)


def test_rhs_matches_ctrljax_fixed_law():
    w = make_workload("ex1-feasible", HORIZON, c_hat_law="fixed")
    peer = NP.NumbaPeer(w)
    assert "v_lp" not in [n for n, _, _ in peer.layout]  # held constant under the fixed law
    _check_rhs(w, peer, solve_times=None)


@pytest.mark.parametrize("name", ["dopri8", "tsit5"])
def test_rk_loop_is_diffrax_step_control(name, monkeypatch):
    """On a well-conditioned ODE (forced Van der Pol) the loop takes exactly diffrax's steps
    (accepted and rejected) with diffrax's solver and PIDController, and saves the same values.
    The loop's Python body is run with the closed loop's RHS swapped for this ODE."""
    import diffrax
    import jax.numpy as jnp

    def vdp(t, y, out, *params):
        out[0] = y[1]
        out[1] = 5.0 * (1.0 - y[0] ** 2) * y[1] - y[0] + 0.1 * np.sin(t)

    monkeypatch.setattr(NP, "rhs_impl", vdp)  # _rk_core.py_func looks rhs_impl up as a module global
    tab = NP.tableau_from_diffrax(name)
    ts = np.linspace(0.0, 3.0, 31)
    y0 = np.array([2.0, 0.0])
    ys, steps, rejected, nfev, status = NP._rk_core.py_func(
        y0, ts, 0.0, 3.0, NP._prevbefore(3.0), 1e-4, 1e-9, 1e-11, 2.0, 100000, tab["A"], tab["B"], tab["BE"], tab["C"],
        tab["fsal"], tab["ssal"], tab["inv_order"], tab["DP"], None, None, None, None, None, None, None)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, a: jnp.stack([y[1], 5.0 * (1.0 - y[0] ** 2) * y[1] - y[0] + 0.1 * jnp.sin(t)])),
        {"dopri8": diffrax.Dopri8, "tsit5": diffrax.Tsit5}[name](), 0.0, 3.0, 1e-4, jnp.asarray(y0),
        saveat=diffrax.SaveAt(ts=jnp.asarray(ts)), stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-11),
        max_steps=100000)
    assert status == 0
    assert (steps, rejected) == (int(sol.stats["num_steps"]), int(sol.stats["num_rejected_steps"]))
    # the first steps' error estimates are rounding noise, so the step sizes differ at rounding level
    # there and the saved values agree to well within the tolerance, not to the last bit
    np.testing.assert_allclose(ys, np.asarray(sol.ys), rtol=0, atol=1e-9)
