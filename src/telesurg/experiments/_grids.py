"""The baselines' tuning grids, per grid size, stream kind and predictor.

Units: cv ``q`` is the white-noise acceleration density (units²/s³), ca
``q`` the white-noise jerk density (units²/s⁵), ``r`` the measurement
variance (units²), ``gate`` the innovation gate in standard deviations,
``tau_s`` the velocity's correlation time in seconds (``None``: undamped),
``horizon_s`` the linear extrapolation's horizon (``None``: unlimited),
``n_confirm`` the samples that confirm a jump, ``expert_weight`` the weight
of the expert's velocity in PED's position predictor.

``<name>_damping`` is a filter's second tuning stage
(:func:`~telesurg.experiments._tuning.tune_damping`); ``smoke`` has one value
where the full grid's choice is stable, two for the gated filter.  Why the gate
stops at 20 σ and PED's ``expert_weight`` is fixed at 1: ``docs/experiments.md``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DAMPING_LOSS_MODEL", "DAMPING_TOLERANCE", "GRIDS", "Grid", "fixed_setting"]

#: ``parameter -> values`` of one predictor's grid.
Grid = dict[str, list[Any]]

#: ``GRIDS[size][kind][predictor]``: the values :func:`telesurg.predict.tune` searches.
GRIDS: dict[str, dict[str, dict[str, Grid]]] = {
    "full": {
        "position": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_gated": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-4, 1e-3, 1e-2], "gate": [3.0, 5.0, 10.0, 20.0]},
            "ekf_gated_damping": {"tau_s": [None, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3],
                                  "q": [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]},
            "ped": {"expert_weight": [1.0]},
        },
        "force": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-3, 1e-1, 1e1, 1e3]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-3, 1e-1, 1e1, 1e3]},
            "ekf_gated": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-3, 1e-2, 1e-1], "gate": [3.0, 5.0, 10.0, 20.0],
                          "n_confirm": [2, 3]},
            "ekf_gated_damping": {"tau_s": [None, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3],
                                  "q": [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]},
        },
    },
    "smoke": {
        "position": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-2]},
            "ekf_ca": {"q": [1e7], "r": [1e-2]},
            "ekf_gated": {"q": [1e5, 1e6], "r": [1e-3], "gate": [3.0, 10.0]},
            "ekf_gated_damping": {"tau_s": [None, 0.05]},
            "ped": {"expert_weight": [1.0]},
        },
        "force": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-1]},
            "ekf_ca": {"q": [1e7], "r": [1e-1]},
            "ekf_gated": {"q": [1e5, 1e6], "r": [1e-1], "gate": [3.0, 10.0]},
            "ekf_gated_damping": {"tau_s": [None, 0.05]},
        },
    },
}

#: The bursty training channel of the damping stage: mean bursts of 50 ms at the tuning loss rate.
DAMPING_LOSS_MODEL = "ge50"
#: Largest increase of the average-case training RMS the damping stage accepts (relative).
DAMPING_TOLERANCE = 0.02


def fixed_setting(grid: Grid) -> dict[str, Any] | None:
    """``parameter -> value`` when every parameter of ``grid`` has one value (nothing to tune), else ``None``."""
    if all(len(v) == 1 for v in grid.values()):
        return {k: v[0] for k, v in grid.items()}
    return None
