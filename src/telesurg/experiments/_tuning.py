"""Two-stage tuning of the baselines on a seed's training streams (never on the streams they are scored on).

Stage 1 tunes every baseline per stream kind and corruption mode at the average-case channel; stage 2
(:func:`tune_damping`) the gated filter's velocity damping in bursts (``docs/experiments.md``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from telesurg.experiments._cell import MODES, Cell, impair_with_handshake
from telesurg.experiments._grids import (
    COORDINATE,
    DAMPING_LOSS_MODEL,
    DAMPING_TOLERANCE,
    GRIDS,
    Grid,
    fixed_setting,
)
from telesurg.experiments._predictors import (
    TUNED,
    ped_force_factory,
    ped_position_factory,
    tuning_factory,
    uses_aux,
)
from telesurg.experiments._protocol import Protocol, stream_rng
from telesurg.experiments._streams import streams_from_demo
from telesurg.predict import fit_depth_regression, tune

if TYPE_CHECKING:
    from telesurg.data import DemoSet
    from telesurg.model import ExpertModel

__all__ = ["Tuned", "depth_regression", "tune_baselines", "tune_damping"]

#: ``kind -> mode -> predictor -> {"params": {...}, "rms": score or None}`` (None: nothing was searched).
Tuned = dict[str, dict[str, dict[str, dict[str, Any]]]]

#: Lanes of one batched tuning run (memory against speed; results do not depend on it).
_MAX_LANES = 2048


def tune_baselines(pr: Protocol, r: int, train: DemoSet, model: ExpertModel) -> Tuned:
    """Tune every baseline of ``pr`` on seed ``r``'s training streams, per stream kind and corruption mode.

    Parameters
    ----------
    r : int
        The seed (replicate) index: the tuning channels' random streams are
        ``(r, 2, kind, mode)``, ``(r, 5, kind, mode)`` and ``(r, 6, kind, mode, c)``.
    train : DemoSet
        The seed's training demonstrations (the first ``pr.tune_streams`` are
        tuned on; ``depth_gated``'s regression is fitted on all of them, as
        the expert model is).
    model : ExpertModel
        The seed's expert model (inside PED's predictors and ``ekf_gated_bt``).

    Returns
    -------
    Tuned
        ``kind -> mode -> predictor -> {"params", "rms"}``, for the modes of
        ``pr`` and the tuned predictors among its predictors (plus the gated
        filter when PED is scored: PED's position predictor wraps it).
    """
    needed = [p for p in TUNED if p in pr.predictors]
    if "ped" in pr.predictors and "ekf_gated" not in needed:
        needed.append("ekf_gated")  # PED's position predictor wraps the tuned gated filter
    needed += [p for p in ("ped", "ped_nodepth") if p in pr.predictors]
    train_streams = [streams_from_demo(d) for d in train[: pr.tune_streams]]
    data = {"depth_gated": depth_regression(train)} if "depth_gated" in needed else {}
    out: Tuned = {}
    for ki, kind in enumerate(pr.streams):
        truths = [s[kind].truth for s in train_streams]
        aux = [s[kind].aux for s in train_streams]
        period = train_streams[0][kind].period_s
        grids = GRIDS[pr.tuning][kind]
        out[kind] = {}
        for mi, mode in enumerate(MODES):
            if mode not in pr.modes:
                continue
            cell = Cell(0.0 if mode == "none" else pr.tune_error, pr.tune_loss, mode, "bernoulli")
            impair_fn = impair_with_handshake(cell.channel(kind, 0.0, period))
            tuned = out[kind][mode] = {}
            for name in needed:
                if name.startswith("ped"):
                    if kind == "force":
                        factory = ped_force_factory(model, name)
                    elif name == "ped":
                        factory = ped_position_factory(model, tuned["ekf_gated"]["params"])
                    else:
                        continue
                    key: tuple[int, ...] = (r, 5, ki, mi) if name == "ped" else (r, 5, ki, mi, 1)
                else:
                    factory = functools.partial(tuning_factory(name, model), **data.get(name, {}))
                    key = (r, 2, ki, mi)
                grid = grids.get(name)
                if grid is None:  # nothing to tune (e.g. the position stream's PED in an old grid)
                    tuned[name] = {"params": {}, "rms": None}
                    continue
                fixed = fixed_setting(grid)
                if fixed is not None:
                    tuned[name] = {"params": {**data.get(name, {}), **fixed}, "rms": None}
                    continue
                res = tune(factory, truths, impair_fn, grid, stream_rng(pr.base_seed, *key), period_s=period,
                           max_lanes=_MAX_LANES, train_aux=aux if uses_aux(name) else None,
                           method="coordinate" if name in COORDINATE else "grid")
                params = {**data.get(name, {}), **res.params}
                damping = grids.get(f"{name}_damping")
                if damping is not None:
                    params = tune_damping(pr, r, ki, mi, name, params, damping, truths, cell, kind, period,
                                          model=model, train_aux=aux if uses_aux(name) else None)
                tuned[name] = {"params": params, "rms": res.score}
    return out


def depth_regression(train: DemoSet) -> dict[str, Any]:
    """``depth_gated``'s fixed arguments: the regression of force on depth over the training demonstrations."""
    force = [streams_from_demo(d)["force"] for d in train]
    grid_mm, table = fit_depth_regression([s.aux[:, 0] for s in force], [s.truth for s in force])
    return {"depth_grid_mm": grid_mm, "table": table}


def tune_damping(pr: Protocol, r: int, ki: int, mi: int, name: str, params: dict[str, Any],
                 grid: Mapping[str, Sequence[Any]], truths: list[np.ndarray], cell: Cell, kind: str,
                 period: float, *, model: ExpertModel | None = None,
                 train_aux: list[np.ndarray] | None = None) -> dict[str, Any]:
    """Stage 2 of a filter's tuning: its damping time (and ``q``) with the other stage-1 values held.

    The lowest RMS in Gilbert-Elliott bursts among the settings within
    :data:`~telesurg.experiments._grids.DAMPING_TOLERANCE` of the stage-1
    setting's average-case RMS (the rule: ``docs/experiments.md``).

    Parameters
    ----------
    r, ki, mi : int
        Seed, stream-kind index and mode index (the random streams ``(r, 6, ki, mi, c)``).
    name : str
        The filter (a tuned baseline).
    params : dict
        Its stage-1 values.
    grid : mapping
        The damping grid (``tau_s`` and ``q``).
    truths : list of ndarray, each (n, d)
        The training streams.
    cell : Cell
        The average-case tuning cell (Bernoulli loss).
    period : float
        Sample period, seconds.
    model : ExpertModel, optional
        The seed's model (for the filters that read it, ``ekf_gated_bt``).
    train_aux : list of ndarray, optional
        The training streams' side information (for the filters that read the depth).

    Returns
    -------
    dict
        The stage-1 values with the chosen ``tau_s`` and ``q``.
    """
    fixed = {k: v for k, v in params.items() if k not in grid}
    ref = {k: params.get(k) for k in grid}  # the stage-1 setting: tau_s None, its q
    full: Grid = {k: list(v) if ref[k] in v else [*v, ref[k]] for k, v in grid.items()}
    factory = functools.partial(tuning_factory(name, model), **fixed)
    scores = []
    for c, channel in enumerate((cell, replace(cell, loss_model=DAMPING_LOSS_MODEL))):
        res = tune(factory, truths, impair_with_handshake(channel.channel(kind, 0.0, period)), full,
                   stream_rng(pr.base_seed, r, 6, ki, mi, c), period_s=period, max_lanes=_MAX_LANES,
                   train_aux=train_aux)
        scores.append({tuple(row[k] for k in full): float(row["rms"]) for row in res.table})  # type: ignore[arg-type]
    average, bursty = scores
    ref_key = tuple(ref[k] for k in full)
    ok = [p for p in average if average[p] <= (1.0 + DAMPING_TOLERANCE) * average[ref_key]]
    best = min(ok, key=lambda p: bursty[p])  # ref_key is always in ok; min keeps the first of ties
    return {**fixed, **dict(zip(full, best, strict=True))}
