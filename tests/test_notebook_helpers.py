"""The helpers behind the notebooks: sweep sensitivities, gain sliders, tune's callback."""

import numpy as np
import pytest
import xarray as xr

import ctrljax
from ctrljax import analysis
from ctrljax.notebook import Explorer, LiveObjective, smoke_mode
from ctrljax.params import ParameterError
from tests.helpers import counted_compiles


def _dataset(n=400, seed=0):
    """A synthetic sweep dataset: metric_a rises with input p, ignores q; one failed run."""
    rng = np.random.default_rng(seed)
    p, q = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    status = np.zeros(n, dtype=np.int8)
    status[0] = 1
    a = np.exp(3 * p)[:, None] * np.ones((1, 2))
    a[0] = 1e9                      # a failed run's value must not count
    b = np.stack([-p, q], axis=1)
    return xr.Dataset(
        {
            "p": ("run", p, {"role": "input", "parameter": "p"}),
            "q": ("run", q, {"role": "input", "parameter": "q[1,2]"}),
            "status": ("run", status),
            "failure_time": ("run", np.where(status == 0, np.nan, 0.5)),
            "ISE_normalised": (("run", "output"), a, {"role": "metric"}),
            "IAE": (("run", "output"), b, {"role": "metric"}),
        },
        coords={"run": np.arange(n), "output": ["y1", "y2"]},
        attrs={"t1": 1.0},
    )


def test_sensitivity_is_the_rank_correlation_over_ok_runs():
    ds = _dataset()
    s = analysis.sensitivity(ds, metrics=("ISE_normalised", "IAE"))
    assert s.dims == ("metric", "output", "input")
    assert list(s["input"].values) == ["p", "q[1,2]"]
    # monotone in p: exactly 1 (ranks are identical), also with the failed outlier excluded
    np.testing.assert_allclose(s.sel(metric="ISE_normalised", input="p").values, 1.0, atol=1e-12)
    np.testing.assert_allclose(s.sel(metric="IAE", output="y1", input="p").values, -1.0, atol=1e-12)
    np.testing.assert_allclose(s.sel(metric="IAE", output="y2", input="q[1,2]").values, 1.0, atol=1e-12)
    # independent inputs: |rho| within 4 standard errors 1/sqrt(n - 1) of zero
    bound = 4 / np.sqrt(len(ds.run) - 2)
    assert abs(float(s.sel(metric="ISE_normalised", output="y1", input="q[1,2]"))) < bound
    assert s.attrs["n"][0][0][0] == len(ds.run) - 1


def test_sensitivity_nan_for_constant_input_and_unknown_metric_named():
    ds = _dataset(20)
    ds["p"].values[:] = 0.3
    s = analysis.sensitivity(ds, metrics=("ISE_normalised",))
    assert np.isnan(s.sel(input="p")).all()
    with pytest.raises(KeyError, match="'nope'"):
        analysis.sensitivity(ds, metrics=("nope",))


def test_analysis_figures_build_without_pyplot():
    import sys

    ds = _dataset(30)
    figs = [analysis.failure_map_figure(ds), analysis.failure_map_figure(ds, "q"), analysis.sensitivity_figure(ds, ("ISE_normalised", "IAE"))]
    assert all(f.axes for f in figs)
    with pytest.raises(KeyError, match="x='zz'"):
        analysis.failure_map_figure(ds, "zz")
    with pytest.raises(ValueError, match="trajectories = true"):
        analysis.envelope_figure(ds)
    # the library builds Figures directly: it never selects a backend or registers figures with pyplot
    if "matplotlib.pyplot" in sys.modules:
        import matplotlib.pyplot as plt

        assert plt.get_fignums() == []


def test_smoke_mode_reads_the_environment(monkeypatch):
    monkeypatch.setenv("CTRLJAX_SMOKE", "1")
    assert smoke_mode()
    monkeypatch.setenv("CTRLJAX_SMOKE", "0")
    assert not smoke_mode()
    monkeypatch.delenv("CTRLJAX_SMOKE")
    assert not smoke_mode()


def test_explorer_reruns_without_recompiling():
    with counted_compiles() as compiles:
        ex = Explorer("ex1-feasible", sliders={"o": (2.0, 50.0), "gamma[1,1]": (0.5, 5.0)}, t1=0.05, n_save=11)
        assert ex.values == {"o": 10.0, "gamma[1,1]": 1.5}   # the config's values
        ex.update()
        first = len(compiles)
        fig = ex.update(o=20.0)
        ex.update({"gamma[1,1]": 3.0})
        assert len(compiles) == first, "a slider change recompiled the solve"
    assert ex.runs == 3 and ex.values == {"o": 20.0, "gamma[1,1]": 3.0}
    assert ex.result.status == "ok"
    # the slider values reached the simulation
    assert float(ex.result.params["o"]) == 20.0 and float(ex.result.params["gamma"][0, 0]) == 3.0
    assert len(fig.axes) == 4
    box = ex.widget()   # builds without a front end
    assert len(box.children[0].children) == 2


@pytest.mark.parametrize(
    "sliders, match",
    [({"nope": (0, 1)}, "'nope' is not a parameter"), ({"o": (5.0, 2.0)}, "low must be below high"), ({"o": 3}, "pair of numbers"), ({}, "at least one")],
)
def test_explorer_bad_sliders(sliders, match):
    with pytest.raises(ParameterError, match=match):
        Explorer("ex1-feasible", sliders=sliders)


def test_live_objective_collects_both_stages():
    live = LiveObjective()
    # the records tune() passes: iteration it, its gradient's train_sims (it + 1) B, search_sims = it B (+ exploration)
    live("gradient", {"iteration": 0, "train_sims": 2, "search_sims": 0, "objective": 1.0, "val_objective": 1.1})
    live("gradient", {"iteration": 1, "train_sims": 4, "search_sims": 2, "objective": 0.8})
    live("cma", {"n_sims": 4, "best_objective": 0.9})
    assert [len(live.records[k]) for k in ("gradient", "cma")] == [2, 1]
    lines = live.figure().axes[0].lines
    assert len(lines) == 3
    # a train objective is plotted once its gradient is spent, a validation at its iterate's search cost
    np.testing.assert_array_equal(lines[0].get_xdata(), [2, 4])
    np.testing.assert_array_equal(lines[1].get_xdata(), [0])
