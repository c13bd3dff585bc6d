"""The baselines' tuning grids, per grid size, stream kind and predictor.

Units: cv ``q`` is the white-noise acceleration density (units²/s³), ca
``q`` the white-noise jerk density (units²/s⁵), ``r`` the measurement
variance (units²), ``gate`` the innovation gate in standard deviations,
``tau_s`` the velocity's correlation time in seconds (``None``: undamped),
``horizon_s`` the linear extrapolation's horizon (``None``: unlimited),
``n_confirm`` the samples that confirm a jump; PED's constants as documented
in :class:`~telesurg.predict.PEDForcePredictor` and
:class:`~telesurg.predict.PEDPositionPredictor` (searched coordinate-wise,
:data:`COORDINATE`, within the gated filter's budget of runs).

``<name>_damping`` is a filter's second tuning stage
(:func:`~telesurg.experiments._tuning.tune_damping`); ``smoke`` has one value
where the full grid's choice is stable, two for the gated filter.  Why the gate
stops at 20 σ: ``docs/experiments.md``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["COORDINATE", "DAMPING_LOSS_MODEL", "DAMPING_TOLERANCE", "GRIDS", "Grid", "fixed_setting"]

#: ``parameter -> values`` of one predictor's grid.
Grid = dict[str, list[Any]]

#: The force stream's gated-filter grids (stage 1 and the damping stage), shared by the filters that
#: wrap it (the ablations ``ekf_gated_bt`` and ``depth_gated``): the same search for all three.
_GATED_FORCE: dict[str, Grid] = {
    "full": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-3, 1e-2, 1e-1], "gate": [3.0, 5.0, 10.0, 20.0],
             "n_confirm": [2, 3]},
    "smoke": {"q": [1e5, 1e6], "r": [1e-1], "gate": [3.0, 10.0]},
}
_DAMPING: dict[str, Grid] = {
    "full": {"tau_s": [None, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3],
             "q": [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]},
    "smoke": {"tau_s": [None, 0.05]},
}
#: PED force's free constants, searched coordinate-wise (:data:`COORDINATE`) from the middle values:
#: at most 3 sweeps of 28 values, fewer runs than the gated filter's 96 + 2 x 80.
_PED_FORCE: dict[str, Grid] = {
    "full": {"gate_sigma": [2.0, 3.0, 4.0, 6.0, 10.0], "noise_N": [0.03, 0.1, 0.3, 1.0], "n_confirm": [2, 3, 4],
             "drop_min_N": [2.5, 5.0, 10.0], "box_coverage": [0.9, 0.99, 0.999],
             "corruption_range_N": [50.0, 150.0, 500.0], "revert_window_s": [0.0, 0.01, 0.02, 0.05],
             "puncture_margin_mm": [1.5, 3.0, 6.0]},
    "smoke": {"gate_sigma": [3.0, 4.0, 6.0], "noise_N": [0.1, 0.3]},
}

#: ``GRIDS[size][kind][predictor]``: the values :func:`telesurg.predict.tune` searches.
GRIDS: dict[str, dict[str, dict[str, Grid]]] = {
    "full": {
        "position": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_gated": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-4, 1e-3, 1e-2], "gate": [3.0, 5.0, 10.0, 20.0]},
            "ekf_gated_damping": _DAMPING["full"],
            "ped": {"expert_weight": [0.25, 0.5, 1.0, 2.0, 4.0], "plunge_s": [0.1, 0.25, 0.5, 1.0],
                    "consistency_sd": [0.5, 1.0, 2.0, 4.0], "consistency_window_s": [0.05, 0.2, 0.5]},
        },
        "force": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-3, 1e-1, 1e1, 1e3]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-3, 1e-1, 1e1, 1e3]},
            **{name: _GATED_FORCE["full"] for name in ("ekf_gated", "ekf_gated_bt", "depth_gated")},
            **{f"{name}_damping": _DAMPING["full"] for name in ("ekf_gated", "ekf_gated_bt", "depth_gated")},
            "ped": _PED_FORCE["full"],
            "ped_nodepth": _PED_FORCE["full"],
            "ped_bank": {"gate_sigma": [3.0, 4.0, 6.0, 10.0]},
        },
    },
    "smoke": {
        "position": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-2]},
            "ekf_ca": {"q": [1e7], "r": [1e-2]},
            "ekf_gated": {"q": [1e5, 1e6], "r": [1e-3], "gate": [3.0, 10.0]},
            "ekf_gated_damping": _DAMPING["smoke"],
            "ped": {"expert_weight": [1.0]},
        },
        "force": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-1]},
            "ekf_ca": {"q": [1e7], "r": [1e-1]},
            **{name: _GATED_FORCE["smoke"] for name in ("ekf_gated", "ekf_gated_bt", "depth_gated")},
            **{f"{name}_damping": _DAMPING["smoke"] for name in ("ekf_gated", "ekf_gated_bt", "depth_gated")},
            "ped": _PED_FORCE["smoke"],
            "ped_nodepth": _PED_FORCE["smoke"],
            "ped_bank": {"gate_sigma": [4.0, 6.0]},
        },
    },
}

#: Predictors whose grid is searched coordinate-wise (:func:`telesurg.predict.tune`, ``method="coordinate"``).
COORDINATE: frozenset[str] = frozenset({"ped", "ped_nodepth"})

#: The bursty training channel of the damping stage: mean bursts of 50 ms at the tuning loss rate.
DAMPING_LOSS_MODEL = "ge50"
#: Largest increase of the average-case training RMS the damping stage accepts (relative).
DAMPING_TOLERANCE = 0.02


def fixed_setting(grid: Grid) -> dict[str, Any] | None:
    """``parameter -> value`` when every parameter of ``grid`` has one value (nothing to tune), else ``None``."""
    if all(len(v) == 1 for v in grid.values()):
        return {k: v[0] for k, v in grid.items()}
    return None
