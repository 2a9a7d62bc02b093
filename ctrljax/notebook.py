"""Jupyter helpers: smoke mode, interactive gain sliders, a live plot for ``tune``.

Nothing here is needed outside notebooks; ``ipywidgets`` and ``IPython`` are imported only
when used, and every helper still works (static figures, printed lines) without them.
"""

from __future__ import annotations

import os
from typing import Iterable, Mapping, Optional

import numpy as np

from .config import load_config
from .params import ParameterError, parse_assignment
from .plots import CONTROLLER_STYLES, new_figure

__all__ = ["SMOKE_ENV", "smoke_mode", "Explorer", "LiveObjective"]

#: environment variable that puts the notebooks in smoke mode (short horizons, small batches; CI)
SMOKE_ENV = "CTRLJAX_SMOKE"


def smoke_mode() -> bool:
    """True when ``CTRLJAX_SMOKE`` is set to 1/true/yes (the notebooks then run in seconds)."""
    return os.environ.get(SMOKE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def _display(obj, **kw):
    try:
        from IPython.display import display
    except ImportError:  # pragma: no cover - plain Python
        return None
    return display(obj, **kw)


class Explorer:
    """Re-run one closed loop for a few parameter values and redraw.

    ``sliders`` maps a ``--set`` name (``"o"``, ``"gamma[1,2]"``) to its ``(low, high)`` range;
    the start values come from the example's config. Only parameter *values* change between
    runs, so the jitted solve compiles once (on the first run) and every later run reuses it.

    ``update(...)`` runs and returns the figure (works anywhere); ``show()`` displays ipywidgets
    sliders that call it, or, without ipywidgets, the figure at the start values.
    """

    def __init__(
        self,
        example: str = "ex1-feasible",
        sliders: Mapping[str, tuple] = None,
        t1: float = 2.0,
        n_save: int = 401,
        controller: Optional[str] = None,
        overrides: Iterable[str] = (),
    ):
        if not sliders:
            raise ParameterError("sliders: give at least one parameter, e.g. sliders={'o': (1.0, 50.0)}")
        self.cfg = load_config(example, overrides=list(overrides), controller=controller)
        self.t1, self.n_save = float(t1), int(n_save)
        self.ranges, self.values = {}, {}
        for name, rng in sliders.items():
            base, index, _ = parse_assignment(f"{name}=0")
            if base not in self.cfg.params:
                raise ParameterError(f"sliders: {name!r} is not a parameter of {example}; see `ctrljax params --example {example}`")
            try:
                low, high = (float(r) for r in rng)
            except (TypeError, ValueError):
                raise ParameterError(f"sliders[{name!r}]={rng!r}: give a (low, high) pair of numbers") from None
            if not low < high:
                raise ParameterError(f"sliders[{name!r}]=({low}, {high}): low must be below high")
            arr = self.cfg.params[base]
            start = arr[tuple(i - 1 for i in index)] if index else arr
            self.values[name] = float(np.ravel(start)[0])
            self.ranges[name] = (low, high)
        self.result = None
        self.runs = 0

    def run(self, values: Optional[Mapping[str, float]] = None, **kw):
        """Simulate with the given slider values (others keep their last value)."""
        from .simulate import simulate

        new = {**(values or {}), **kw}
        for name, v in new.items():
            if name not in self.ranges:
                raise ParameterError(f"{name!r}: not one of this explorer's sliders {list(self.ranges)}")
            self.values[name] = float(v)
        sets = [f"{k}={v!r}" for k, v in self.values.items()]
        self.result = simulate(self.cfg, overrides=sets, t1=self.t1, n_save=self.n_save)
        self.runs += 1
        return self.result

    def figure(self, result=None):
        """Tracking errors in the funnel (left) and v, u (right), one row per output."""
        res = result if result is not None else self.result
        N = res.y.shape[1]
        fig, axes = new_figure(N, 2, figsize=(10, 2.4 * N), sharex=True, squeeze=False)
        style = CONTROLLER_STYLES.get(res.options.controller, "-")
        for m in range(N):
            axes[m, 0].plot(res.t, res.bound_upper[:, m], "r", lw=0.8)
            axes[m, 0].plot(res.t, res.bound_lower[:, m], "r", lw=0.8)
            axes[m, 0].plot(res.t, res.e[:, m], style, color="C0")
            axes[m, 0].set_ylabel(f"$e_{m + 1}$")
            axes[m, 1].plot(res.t, res.v[:, m], color="C0", lw=0.8, label="v")
            axes[m, 1].plot(res.t, res.u[:, m], color="C3", lw=0.8, label="u")
            axes[m, 1].legend(fontsize=8, loc="upper right")
        axes[-1, 0].set_xlabel("t [s]")
        axes[-1, 1].set_xlabel("t [s]")
        vals = ", ".join(f"{k}={v:.4g}" for k, v in self.values.items())
        fig.suptitle(f"{res.example}: {vals} -> {res.status}, {res.metrics['num_steps']} steps", fontsize=10)
        return fig

    def update(self, values: Optional[Mapping[str, float]] = None, **kw):
        self.run(values, **kw)
        return self.figure()

    def widget(self):
        """An ipywidgets box: one slider per parameter, the figure redrawn on release."""
        import ipywidgets as w

        out = w.Output()
        sliders = {}
        for name, (low, high) in self.ranges.items():
            sliders[name] = w.FloatSlider(value=min(max(self.values[name], low), high), min=low, max=high,
                                          step=(high - low) / 100, description=name, continuous_update=False,
                                          readout_format=".3g")

        def redraw(change=None):
            fig = self.update({k: s.value for k, s in sliders.items()})
            with out:
                out.clear_output(wait=True)
                _display(fig)

        for s in sliders.values():
            s.observe(redraw, names="value")
        redraw()
        return w.VBox([w.HBox(list(sliders.values()), layout=w.Layout(flex_flow="row wrap")), out])

    def show(self, widgets: Optional[bool] = None):
        """Display the sliders (ipywidgets) or, without them, the figure at the current values.

        ``widgets=None`` uses sliders except in smoke mode: headless execution (nbclient, CI)
        has no widget front end, and nbclient can block on a cell's widget messages
        (jupyter/nbclient#312), so smoke mode draws the static figure instead.
        """
        if widgets is None:
            widgets = not smoke_mode()
        if widgets:
            try:
                return _display(self.widget())
            except ImportError:
                print("ipywidgets is not installed: showing the start values; call .update(name=value) to re-run")
        return _display(self.update())


class LiveObjective:
    """``tune(..., callback=LiveObjective())``: redraws the objective against simulations.

    In Jupyter the figure updates in place (one display handle); elsewhere each call prints a
    line. ``every`` redraws on every n-th call only; ``log`` (default: when the values span more
    than a decade) draws the objective on a log scale.
    """

    def __init__(self, every: int = 1, log: Optional[bool] = None):
        self.every, self.log = max(1, int(every)), log
        self.records = {"gradient": [], "cma": []}
        self._handle = None
        self._calls = 0

    def __call__(self, stage: str, rec: dict) -> None:
        self.records.setdefault(stage, []).append(dict(rec))
        self._calls += 1
        if self._calls % self.every:
            return
        try:
            import IPython  # noqa: F401
        except ImportError:  # pragma: no cover
            key = "objective" if stage == "gradient" else "best_objective"
            print(f"{stage}: {rec.get(key)}")
            return
        fig = self.figure()
        if self._handle is None:
            self._handle = _display(fig, display_id=True)
        else:
            self._handle.update(fig)

    def figure(self):
        fig, ax = new_figure(figsize=(7, 3.5))
        g = self.records["gradient"]
        c = self.records["cma"]
        if g:
            from .tuning.report import gradient_curves

            gt, gv = gradient_curves(g)
            ax.plot(*zip(*gt), "-o", ms=3, label="gradient: train")
            if gv:
                ax.plot(*zip(*gv), "s--", label="gradient: validation")
        if c:
            ax.plot([r["n_sims"] for r in c], [r["best_objective"] for r in c], "-", label="CMA-ES: best train")
        ax.set_xlabel("simulations (training-scenario solves)")
        ax.set_ylabel("objective (terms normalised at the paper's gains)")
        vals = np.array([y for line in ax.get_lines() for y in line.get_ydata()], dtype=float)
        vals = vals[np.isfinite(vals) & (vals > 0)]
        log = self.log if self.log is not None else bool(len(vals) and vals.max() > 10 * vals.min())
        if log:
            ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        return fig
