"""How a closed-loop run ended: one enumeration, modelled on ``diffrax.RESULTS``.

``solve_closed_loop`` returns ``RawSolution.result``, an item of :class:`RunStatus` (jittable,
vmappable: ``raw.result == RunStatus.ok`` is a boolean array). Files store the item's integer
code (``RawSolution.status``, the sweep dataset's ``status``) next to its name and message;
``STATUS_NAMES[code]`` and ``STATUS_MESSAGES[code]`` read them back. The names are the ones
``metrics.json`` and the sweep datasets have always used; the codes follow the declaration order.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

__all__ = ["RunStatus", "STATUS_NAMES", "STATUS_MESSAGES", "code", "is_ok"]


class RunStatus(eqx.Enumeration):
    """Each message says what happened and what to change."""

    ok = "reached the horizon"
    funnel_violated = (
        "the tracking error left the prescribed-performance funnel; raise the step gains (gamma, varpi), "
        "widen the funnel (mu_inf, a, k) or start closer to the reference"
    )
    non_finite = (
        "the state became non-finite or exceeded 1e8 (blow-up); lower the gains, or check the plant "
        "functions for NaN"
    )
    max_steps = (
        "the solver hit max_steps before the horizon; raise max_steps (--set max_steps=...) or loosen "
        "rtol/atol (a chattering control needs many steps: see v_variation_rate)"
    )
    infeasible_start = (
        "|e(0)| >= mu0: outside the funnel at t = 0; move x0[m,1] towards y_d(0) or raise mu0"
    )
    solver_failed = (
        "the solver failed (the step size fell below stall_ratio * t, as when the field is too large for any step -- "
        "the plant escaping in finite time -- or an implicit solve diverged); lower the gains or start closer "
        "to the reference, or try another solver (--set solver=dopri8) or looser rtol/atol"
    )
    diverged = (
        "|e| exceeded e_max: the loop ran away; lower the gains, or raise e_max to watch it longer"
    )


#: status name by code (the index stored in files)
STATUS_NAMES: tuple = tuple(RunStatus._name_to_item)
#: status message by code
STATUS_MESSAGES: tuple = tuple(RunStatus._index_to_message)


def code(name: str) -> int:
    """The integer code of status ``name`` (as stored in ``RawSolution.status`` and datasets)."""
    return STATUS_NAMES.index(name)


def is_ok(codes) -> np.ndarray:
    """Elementwise ``codes == code("ok")`` for stored integer codes."""
    return np.asarray(codes) == code("ok")
