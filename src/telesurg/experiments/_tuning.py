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

from telesurg.experiments._cell import MODES, Cell, impair_with_handshake, parse_loss_model
from telesurg.experiments._grids import (
    COORDINATE,
    DAMPING_LOSS_MODEL,
    DAMPING_TOLERANCE,
    GRIDS,
    Grid,
    fixed_setting,
)
from telesurg.experiments._predictors import (
    ADAPTIVE_LOSS_MODELS,
    TUNED,
    ped_force_factory,
    ped_position_factory,
    tuning_factory,
    uses_aux,
)
from telesurg.experiments._protocol import Protocol, stream_rng
from telesurg.experiments._streams import STREAM_KINDS, streams_from_demo
from telesurg.predict import fit_depth_regression, tune

if TYPE_CHECKING:
    from telesurg.data import DemoSet
    from telesurg.model import ExpertModel

__all__ = ["Tuned", "bank_bursts", "bank_owners", "depth_regression", "tune_baselines", "tune_damping",
           "tune_force_bank"]

#: ``kind -> mode -> predictor -> {"params": {...}, "rms": score or None}`` (None: nothing was searched).
Tuned = dict[str, dict[str, dict[str, dict[str, Any]]]]

#: Draws of a bursty (Gilbert-Elliott) training channel per training stream in the damping stage and the banks.
BURST_REPEATS = 3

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
    banks = bank_owners(pr.predictors)
    wanted = set(pr.predictors) | banks
    needed = [p for p in TUNED if p in wanted]
    if "ped" in wanted and "ekf_gated" not in needed:
        needed.append("ekf_gated")  # PED's position predictor wraps the tuned gated filter
    needed += [p for p in ("ped", "ped_nodepth") if p in wanted]
    train_streams = [streams_from_demo(d) for d in train[: pr.tune_streams]]
    data = {"depth_gated": depth_regression(train)} if "depth_gated" in needed else {}
    out: Tuned = {}
    for kind in pr.streams:
        ki = STREAM_KINDS.index(kind)  # the random streams are the kind's whatever else is tuned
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
                bank: dict[str, Any] | None = {} if name in banks else None
                if damping is not None:
                    params = tune_damping(pr, r, ki, mi, name, params, damping, truths, cell, kind, period,
                                          model=model, train_aux=aux if uses_aux(name) else None, bank=bank)
                tuned[name] = {"params": params, "rms": res.score}
                if bank is not None and (damping is not None or kind == "force"):
                    if damping is None:  # PED's force constants per loss model
                        bank = tune_force_bank(pr, r, ki, mi, factory, params, truths, aux, cell, period)
                    tuned[name]["members"] = bank  # PED's position members wrap the gated filter's
                tuned[name]["bursts_s"] = bank_bursts(period, pr.tune_loss)
                tuned[name]["period_s"] = period
    return out


def bank_owners(predictors: Sequence[str]) -> set[str]:
    """The tuned predictors whose adaptive bank the scored ``predictors`` need (``ekf_gated`` and/or ``ped``)."""
    out = set()
    for p in predictors:
        base = p.split("@")[0].removesuffix("_adaptive")
        if base != p:
            out.add(base)
            if base == "ped":
                out.add("ekf_gated")  # PED's position members wrap the gated filter's
    return out


def bank_bursts(period_s: float, loss: float) -> dict[str, float]:
    """Each bank member's mean gap between arrivals, seconds: what :class:`GapAdaptivePredictor` compares.

    Bernoulli loss at rate ``loss``: a gap of ``1 + 1/(1 - loss)`` periods (a
    run of losses is ``1/(1 - loss)`` long on average); Gilbert-Elliott bursts
    of mean ``B`` ms: ``B`` ms and one period.
    """
    out = {}
    for lm in ADAPTIVE_LOSS_MODELS:
        family, ms = parse_loss_model(lm)
        out[lm] = period_s * (1.0 + 1.0 / (1.0 - loss)) if family == "bernoulli" else ms / 1e3 + period_s
    return out


def tune_force_bank(pr: Protocol, r: int, ki: int, mi: int, factory: Any, params: dict[str, Any],
                    truths: list[np.ndarray], aux: list[np.ndarray], cell: Cell, period: float) -> dict[str, Any]:
    """PED force's bank: the grid ``GRIDS[size]["force"]["ped_bank"]`` searched in each bursty loss model.

    The Bernoulli member is the average-case tuning itself; in the others the other constants keep their
    average-case values (random streams ``(r, 7, ki, mi, c)``, ``c`` the
    loss model's index in :data:`~telesurg.experiments._predictors.ADAPTIVE_LOSS_MODELS`).
    """
    grid = GRIDS[pr.tuning]["force"].get("ped_bank", {})
    out = {}
    for c, lm in enumerate(ADAPTIVE_LOSS_MODELS):
        fixed = {k: v for k, v in params.items() if k not in grid}
        if not grid or lm == "bernoulli":  # the average-case tuning is the Bernoulli member, with its full budget
            out[lm] = dict(params)
            continue
        reps = 1 if lm == "bernoulli" else BURST_REPEATS
        res = tune(functools.partial(factory, **fixed), truths * reps,
                   impair_with_handshake(replace(cell, loss_model=lm).channel("force", 0.0, period)), grid,
                   stream_rng(pr.base_seed, r, 7, ki, mi, c), period_s=period, train_aux=aux * reps)
        out[lm] = {**fixed, **res.params}
    return out


def depth_regression(train: DemoSet) -> dict[str, Any]:
    """``depth_gated``'s fixed arguments: the regression of force on depth over the training demonstrations."""
    force = [streams_from_demo(d)["force"] for d in train]
    grid_mm, table = fit_depth_regression([s.aux[:, 0] for s in force], [s.truth for s in force])
    return {"depth_grid_mm": grid_mm, "table": table}


def tune_damping(pr: Protocol, r: int, ki: int, mi: int, name: str, params: dict[str, Any],
                 grid: Mapping[str, Sequence[Any]], truths: list[np.ndarray], cell: Cell, kind: str,
                 period: float, *, model: ExpertModel | None = None,
                 train_aux: list[np.ndarray] | None = None, bank: dict[str, Any] | None = None) -> dict[str, Any]:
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
    bank : dict, optional
        Filled with the adaptive bank's members: ``loss model -> params``,
        the damping grid's best setting in each of
        :data:`~telesurg.experiments._predictors.ADAPTIVE_LOSS_MODELS`
        (channels ``c = 2, 3, ...`` beyond the two above).

    Returns
    -------
    dict
        The stage-1 values with the chosen ``tau_s`` and ``q``.
    """
    fixed = {k: v for k, v in params.items() if k not in grid}
    ref = {k: params.get(k) for k in grid}  # the stage-1 setting: tau_s None, its q
    full: Grid = {k: list(v) if ref[k] in v else [*v, ref[k]] for k, v in grid.items()}
    factory = functools.partial(tuning_factory(name, model), **fixed)
    # channel c: 0 the average case, 1 the damping stage's bursts, then the bank's other loss models
    models = ["bernoulli", DAMPING_LOSS_MODEL]
    if bank is not None:
        models += [lm for lm in ADAPTIVE_LOSS_MODELS if lm not in models]
    scores: dict[str, dict[tuple[Any, ...], float]] = {}
    for c, lm in enumerate(models):
        channel = replace(cell, loss_model=lm)
        # a few bursts per stream: several draws of a bursty channel, so one burst's placement does not decide
        reps = 1 if lm == "bernoulli" else BURST_REPEATS
        res = tune(factory, truths * reps, impair_with_handshake(channel.channel(kind, 0.0, period)), full,
                   stream_rng(pr.base_seed, r, 6, ki, mi, c), period_s=period, max_lanes=_MAX_LANES,
                   train_aux=None if train_aux is None else train_aux * reps)
        scores[lm] = {tuple(row[k] for k in full): float(row["rms"])  # type: ignore[arg-type]
                      for row in res.table}
    average, bursty = scores["bernoulli"], scores[DAMPING_LOSS_MODEL]
    ref_key = tuple(ref[k] for k in full)
    ok = [p for p in average if average[p] <= (1.0 + DAMPING_TOLERANCE) * average[ref_key]]
    best = min(ok, key=lambda p: bursty[p])  # ref_key is always in ok; min keeps the first of ties
    if bank is not None:  # each member: the best setting in its own loss model
        for lm in ADAPTIVE_LOSS_MODELS:
            table = scores[lm]
            pick: tuple[Any, ...] = min(table, key=lambda p: table[p])  # noqa: B023 - used at once
            bank[lm] = {**fixed, **dict(zip(full, pick, strict=True))}
    return {**fixed, **dict(zip(full, best, strict=True))}
