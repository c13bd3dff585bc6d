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
from telesurg.experiments._grids import DAMPING_LOSS_MODEL, DAMPING_TOLERANCE, GRIDS, Grid, fixed_setting
from telesurg.experiments._predictors import TUNED, ped_position_factory, tuning_factory
from telesurg.experiments._protocol import Protocol, stream_rng
from telesurg.experiments._streams import streams_from_demo
from telesurg.predict import tune

if TYPE_CHECKING:
    from telesurg.data import DemoSet
    from telesurg.model import ExpertModel

__all__ = ["Tuned", "tune_baselines", "tune_damping"]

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
        The seed's training demonstrations (the first ``pr.tune_streams`` are used).
    model : ExpertModel
        The seed's expert model (inside PED's position predictor).

    Returns
    -------
    Tuned
        ``kind -> mode -> predictor -> {"params", "rms"}``, for the modes of
        ``pr`` and the tuned baselines among its predictors (plus the gated
        filter when PED is scored: PED wraps it).
    """
    needed = [p for p in TUNED if p in pr.predictors]
    if "ped" in pr.predictors and "ekf_gated" not in needed:
        needed.append("ekf_gated")  # PED's position predictor wraps the tuned gated filter
    train_streams = [streams_from_demo(d) for d in train[: pr.tune_streams]]
    out: Tuned = {}
    for ki, kind in enumerate(pr.streams):
        truths = [s[kind].truth for s in train_streams]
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
                fixed = fixed_setting(grids[name])
                if fixed is not None:
                    tuned[name] = {"params": fixed, "rms": None}
                    continue
                res = tune(tuning_factory(name), truths, impair_fn, grids[name],
                           stream_rng(pr.base_seed, r, 2, ki, mi), period_s=period, max_lanes=_MAX_LANES)
                params = dict(res.params)
                damping = grids.get(f"{name}_damping")
                if damping is not None:
                    params = tune_damping(pr, r, ki, mi, name, params, damping, truths, cell, kind, period)
                tuned[name] = {"params": params, "rms": res.score}
            ped_grid = grids.get("ped")
            if "ped" in pr.predictors and ped_grid is not None:
                fixed = fixed_setting(ped_grid)
                if fixed is not None:
                    tuned["ped"] = {"params": fixed, "rms": None}
                else:
                    res = tune(ped_position_factory(model, tuned["ekf_gated"]["params"]), truths, impair_fn,
                               ped_grid, stream_rng(pr.base_seed, r, 5, ki, mi), period_s=period,
                               train_aux=[s[kind].aux for s in train_streams])
                    tuned["ped"] = {"params": dict(res.params), "rms": res.score}
    return out


def tune_damping(pr: Protocol, r: int, ki: int, mi: int, name: str, params: dict[str, Any],
                 grid: Mapping[str, Sequence[Any]], truths: list[np.ndarray], cell: Cell, kind: str,
                 period: float) -> dict[str, Any]:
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

    Returns
    -------
    dict
        The stage-1 values with the chosen ``tau_s`` and ``q``.
    """
    fixed = {k: v for k, v in params.items() if k not in grid}
    ref = {k: params.get(k) for k in grid}  # the stage-1 setting: tau_s None, its q
    full: Grid = {k: list(v) if ref[k] in v else [*v, ref[k]] for k, v in grid.items()}
    factory = functools.partial(tuning_factory(name), **fixed)
    scores = []
    for c, channel in enumerate((cell, replace(cell, loss_model=DAMPING_LOSS_MODEL))):
        res = tune(factory, truths, impair_with_handshake(channel.channel(kind, 0.0, period)), full,
                   stream_rng(pr.base_seed, r, 6, ki, mi, c), period_s=period, max_lanes=_MAX_LANES)
        scores.append({tuple(row[k] for k in full): float(row["rms"]) for row in res.table})  # type: ignore[arg-type]
    average, bursty = scores
    ref_key = tuple(ref[k] for k in full)
    ok = [p for p in average if average[p] <= (1.0 + DAMPING_TOLERANCE) * average[ref_key]]
    best = min(ok, key=lambda p: bursty[p])  # ref_key is always in ok; min keeps the first of ties
    return {**fixed, **dict(zip(full, best, strict=True))}
