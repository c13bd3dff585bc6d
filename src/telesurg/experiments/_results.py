"""Per-seed scores of a sweep, and their summaries (tables of mean, 95 % CI, paired differences).

The raw scores are kept (and saved in the JSON) so tables and figures can be
rebuilt from a saved result without rerunning anything.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from telesurg.errors import ConfigError
from telesurg.experiments._cell import Cell
from telesurg.experiments._predictors import REFERENCE
from telesurg.experiments._run_cells import CellsOutput
from telesurg.experiments._stats import mean_ci, paired_difference
from telesurg.experiments._streams import STREAM_UNITS

__all__ = ["RawScores", "SweepResultMixin", "collect", "run_record", "run_record_from_dict",
           "summarise_cell", "tuned_from_summary", "tuned_summary"]


@dataclass(frozen=True, eq=False)
class RawScores:
    """Every per-seed score of one (operator, stream kind) over a grid of cells.

    Attributes
    ----------
    rms, puncture_rms, false_drops : ndarray, shape (n_seeds, n_cells, n_predictors)
        ``false_drops`` is NaN for the position stream.
    gap_rms : ndarray, shape (n_seeds, n_cells, n_predictors)
        RMS over the ticks without a usable sample (lost or corrupted); NaN
        in results saved before it was scored.
    delay_samples : list of ndarray, each (n_cells, n_predictors, n_breakthroughs of that seed)
        Breakthrough rendering delay in samples (``inf`` = not shown within the cap).
    realised_loss, realised_error : ndarray, shape (n_seeds, n_cells)
    n_samples : list of int
        Stream length per seed.
    """

    rms: np.ndarray
    puncture_rms: np.ndarray
    false_drops: np.ndarray
    delay_samples: list[np.ndarray]
    realised_loss: np.ndarray
    realised_error: np.ndarray
    n_samples: list[int]
    period_s: float
    gap_rms: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        """The attributes as JSON-ready nested lists, non-finite numbers as ``None`` (a ``None`` delay: never shown)."""
        return {
            "rms": _nested(self.rms), "puncture_rms": _nested(self.puncture_rms),
            "false_drops": _nested(self.false_drops), "delay_samples": [_nested(d) for d in self.delay_samples],
            "realised_loss": _nested(self.realised_loss), "realised_error": _nested(self.realised_error),
            "n_samples": list(self.n_samples), "period_s": self.period_s,
            **({} if self.gap_rms is None else {"gap_rms": _nested(self.gap_rms)}),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RawScores:
        """Scores saved with :meth:`to_dict` (``None`` back to ``inf`` or NaN as each score means it).

        Raises
        ------
        ConfigError
            On a missing key or a malformed value.
        """
        try:
            return cls(
                rms=_array(d["rms"], math.inf), puncture_rms=_array(d["puncture_rms"], math.nan),
                false_drops=_array(d["false_drops"], math.nan),
                delay_samples=[_array(x, math.inf) for x in d["delay_samples"]],
                realised_loss=_array(d["realised_loss"], math.nan),
                realised_error=_array(d["realised_error"], math.nan),
                n_samples=[int(n) for n in d["n_samples"]], period_s=float(d["period_s"]),
                gap_rms=_array(d["gap_rms"], math.nan) if "gap_rms" in d else None,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"saved result: malformed raw scores ({exc})") from None


def _nested(a: np.ndarray) -> Any:
    """Nested lists with non-finite entries as ``None``."""
    obj = np.asarray(a, dtype=object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


def _array(x: Any, missing: float) -> np.ndarray:
    def fill(v: Any) -> Any:
        if isinstance(v, list):
            return [fill(i) for i in v]
        return missing if v is None else float(v)

    return np.asarray(fill(x), dtype=np.float64)


def collect(outputs: Sequence[CellsOutput], n_seeds: int, period_s: float) -> RawScores:
    """Stack the cell outputs of one (operator, kind), one per seed, in seed order.

    Raises
    ------
    ConfigError
        Unless there is exactly one output per seed ``0..n_seeds-1``.
    """
    outs = sorted(outputs, key=lambda o: o.replicate)
    if [o.replicate for o in outs] != list(range(n_seeds)):
        raise ConfigError(f"expected one output per seed 0..{n_seeds - 1}, got {[o.replicate for o in outs]}")
    return RawScores(
        rms=np.stack([o.rms for o in outs]), puncture_rms=np.stack([o.puncture_rms for o in outs]),
        false_drops=np.stack([o.false_drops for o in outs]), delay_samples=[o.delay_samples for o in outs],
        realised_loss=np.stack([o.realised_loss for o in outs]),
        realised_error=np.stack([o.realised_error for o in outs]),
        n_samples=[o.n_samples for o in outs], period_s=period_s,
        gap_rms=np.stack([o.gap_rms for o in outs]),
    )


def _finite_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seeds where both values exist (NaN = no breakthrough in that seed's stream)."""
    keep = ~(np.isnan(a) | np.isnan(b))
    return a[keep], b[keep]


def _mean(values: np.ndarray) -> dict[str, Any]:
    v = values[~np.isnan(values)]
    if v.size == 0:
        return {"mean": None, "ci95": [None, None]}
    return mean_ci(v).to_dict()


def _diff(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    x, y = _finite_pairs(a, b)
    if x.size == 0:
        return {"mean": None, "ci95": [None, None], "relative": None, "wins": 0, "n": 0}
    return paired_difference(x, y).to_dict()


def summarise_cell(
    cell: Cell, c: int, raw: Mapping[str, RawScores], predictors: Sequence[str]
) -> dict[str, Any]:
    """One row of the cell table: every metric of every predictor with its confidence interval.

    Parameters
    ----------
    c : int
        The cell's index in the grid.
    raw : mapping
        ``kind -> RawScores`` of one operator.
    predictors : sequence of str
        The predictors' order in the scores (it includes the reference).

    Returns
    -------
    dict
        The cell's fields, then per stream kind ``<kind>_rms_<unit>`` (mean and
        CI per predictor), ``<kind>_diff_vs_<reference>_<unit>`` (paired
        differences), the same two for the puncture windows and for the
        gaps (ticks without a usable sample), and for the
        force stream ``breakthrough_delay_ms`` and ``false_drops_per_stream``;
        last, the realised loss and error rates.
    """
    ref = list(predictors).index(REFERENCE)
    out: dict[str, Any] = cell.to_dict()
    realised: dict[str, Any] = {}
    for kind, scores in raw.items():
        u = STREAM_UNITS[kind]
        r = scores.rms[:, c, :]
        pr = scores.puncture_rms[:, c, :]
        out[f"{kind}_rms_{u}"] = {p: _mean(r[:, j]) for j, p in enumerate(predictors)}
        out[f"{kind}_diff_vs_{REFERENCE}_{u}"] = {
            p: _diff(r[:, j], r[:, ref]) for j, p in enumerate(predictors) if j != ref}
        out[f"{kind}_puncture_rms_{u}"] = {p: _mean(pr[:, j]) for j, p in enumerate(predictors)}
        out[f"{kind}_puncture_diff_vs_{REFERENCE}_{u}"] = {
            p: _diff(pr[:, j], pr[:, ref]) for j, p in enumerate(predictors) if j != ref}
        if scores.gap_rms is not None:
            gr = scores.gap_rms[:, c, :]
            out[f"{kind}_gap_rms_{u}"] = {p: _mean(gr[:, j]) for j, p in enumerate(predictors)}
            out[f"{kind}_gap_diff_vs_{REFERENCE}_{u}"] = {
                p: _diff(gr[:, j], gr[:, ref]) for j, p in enumerate(predictors) if j != ref}
        realised[kind] = {"loss": float(np.nanmean(scores.realised_loss[:, c])),
                          "error": _nan_none(float(np.nanmean(scores.realised_error[:, c])))}
        if kind == "force":
            ms = scores.period_s * 1e3
            delays: dict[str, Any] = {}
            for j, p in enumerate(predictors):
                d = np.concatenate([x[c, j] for x in scores.delay_samples]) if scores.delay_samples else np.zeros(0)
                shown = d[np.isfinite(d)]
                delays[p] = {
                    "median": _nan_none(round(float(np.median(d)) * ms, 6)) if d.size else None,
                    "p90": _nan_none(round(float(np.quantile(d, 0.9, method="higher")) * ms, 6)) if d.size else None,
                    "first_sample": float(np.mean(d == 1.0)) if d.size else None,
                    "n": int(d.size), "missed": int(d.size - shown.size),
                }
            out["breakthrough_delay_ms"] = delays
            fd = scores.false_drops[:, c, :]
            out["false_drops_per_stream"] = {p: {**_mean(fd[:, j]), "total": int(np.nansum(fd[:, j]))}
                                             for j, p in enumerate(predictors)}
    out["realised"] = realised
    return out


def _nan_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def tuned_summary(tuned: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Tuned values per seed (``kind -> mode -> predictor -> {"params", "rms"}``) as one summary.

    Returns
    -------
    dict
        ``kind -> mode -> predictor -> {"per_seed", "rms_per_seed", "most_common", "most_common_seeds"}``,
        plus ``"members_per_seed"`` and ``"members_most_common"`` for an adaptive bank.
    """
    out: dict[str, Any] = {}
    for seed_tuned in tuned:
        for kind, modes in seed_tuned.items():
            for mode, preds in modes.items():
                for name, res in preds.items():
                    slot = out.setdefault(kind, {}).setdefault(mode, {}).setdefault(
                        name, {"per_seed": [], "rms_per_seed": []})
                    slot["per_seed"].append(dict(res["params"]))
                    slot["rms_per_seed"].append(res["rms"])
                    if "members" in res:  # an adaptive bank's members: loss model -> params
                        slot.setdefault("members_per_seed", []).append(res["members"])
    for modes in out.values():
        for preds in modes.values():
            for slot in preds.values():
                counts = Counter(json.dumps(p, sort_keys=True) for p in slot["per_seed"])  # list values too
                best, n = counts.most_common(1)[0]
                slot["most_common"] = json.loads(best)
                if "members_per_seed" in slot:
                    slot["members_most_common"] = {
                        lm: json.loads(Counter(json.dumps(m[lm], sort_keys=True)
                                               for m in slot["members_per_seed"]).most_common(1)[0][0])
                        for lm in slot["members_per_seed"][0]}
                slot["most_common_seeds"] = n
    return out


def tuned_from_summary(summary: Mapping[str, Any], n_seeds: int) -> list[dict[str, Any]]:
    """Inverse of :func:`tuned_summary`: one ``kind -> mode -> predictor -> {"params", "rms"}`` per seed."""
    tuned: list[dict[str, Any]] = [{} for _ in range(n_seeds)]
    for kind, modes in summary.items():
        for mode, preds in modes.items():
            for name, slot in preds.items():
                for s, (params, score) in enumerate(zip(slot["per_seed"], slot["rms_per_seed"], strict=True)):
                    tuned[s].setdefault(kind, {}).setdefault(mode, {})[name] = {"params": params, "rms": score}
    return tuned


def run_record(result: Any, *, raw: bool) -> dict[str, Any]:
    """The part of a sweep result's JSON that every experiment shares.

    Parameters
    ----------
    raw : bool
        Include the raw per-seed scores (needed to rebuild the result).

    Returns
    -------
    dict
        ``tuned`` (:func:`tuned_summary`), ``leakage``, ``drop_threshold_N``
        (when the result has it), ``seconds``, ``source`` and, with ``raw``,
        ``raw``.
    """
    out: dict[str, Any] = {"tuned": tuned_summary(result.tuned), "leakage": result.leakage}
    if hasattr(result, "drop_threshold_N"):
        out["drop_threshold_N"] = result.drop_threshold_N
    out["seconds"] = dict(result.seconds)
    out["source"] = dict(result.source)
    if raw:
        out["raw"] = {op: {k: s.to_dict() for k, s in kinds.items()} for op, kinds in result.raw.items()}
    return out


def run_record_from_dict(d: Mapping[str, Any], experiment: str) -> dict[str, Any]:
    """Keyword arguments shared by the result classes' ``from_dict`` (everything but ``config``).

    Raises
    ------
    ConfigError
        If ``d`` is not a saved result of that experiment with raw scores.
    """
    if d.get("experiment") != experiment or "raw" not in d:
        raise ConfigError(f"not a saved {experiment} result with raw scores ('experiment', 'raw' keys)")
    n_seeds = int(d["n_seeds"])
    return {
        "base_seed": int(d["base_seed"]), "n_seeds": n_seeds,
        "raw": {op: {k: RawScores.from_dict(s) for k, s in kinds.items()} for op, kinds in d["raw"].items()},
        "tuned": tuned_from_summary(d.get("tuned", {}), n_seeds), "leakage": list(d.get("leakage", [])),
        "seconds": dict(d.get("seconds", {})), "source": dict(d.get("source", {})),
    }


class SweepResultMixin:
    """What every sweep result (a dataclass with ``config``, ``base_seed``, ``n_seeds`` and ``raw``) shares."""

    config: Any
    base_seed: int
    n_seeds: int
    raw: dict[str, dict[str, RawScores]]

    @property
    def predictors(self) -> tuple[str, ...]:
        """The predictors scored, in table order."""
        predictors: tuple[str, ...] = self.config.predictors
        return predictors

    def summary(self, operator: str = "expert") -> list[dict[str, Any]]:
        """The cell table of one operator: a :func:`summarise_cell` row per cell (``[]`` if it was not streamed)."""
        if operator not in self.raw:
            return []
        return [summarise_cell(cell, c, self.raw[operator], self.predictors)
                for c, cell in enumerate(self.config.cells(operator))]

    def _json_head(self, experiment: str) -> dict[str, Any]:
        """The first keys of the result's JSON: experiment, config, seeds, predictors and the reference."""
        return {"experiment": experiment, "config": self.config.to_dict(), "base_seed": self.base_seed,
                "n_seeds": self.n_seeds, "predictors": list(self.predictors), "reference": REFERENCE}
