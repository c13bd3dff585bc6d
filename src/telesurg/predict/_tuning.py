"""Tune a predictor's parameters on training streams only.

The score of a parameter setting is the pooled RMS reconstruction error over
all training streams (every tick and field of every stream), each stream sent
through the impaired channel once -- the same impairment for every setting
(common random numbers), so settings are compared on identical conditions.
Settings are run together through the vectorised kernels (:func:`run_batch`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from telesurg._validation import check_rng, choice, integer, positive
from telesurg.channel import ChannelConfig, ImpairedStream, impair
from telesurg.errors import ConfigError, TelesurgError

from ._base import Predictor
from ._run import MAX_LANES, _run_lanes

__all__ = ["TunedResult", "tune"]

METHODS = ("grid", "coordinate")


@dataclass(frozen=True)
class TunedResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    params : dict
        The best setting (grid values only; fixed parameters stay in the factory).
    score : float
        Its pooled RMS reconstruction error over the training streams (stream units).
    table : tuple of dict
        Every evaluated setting in evaluation order, each ``{**params, "rms": score}``.
    """

    params: dict[str, object]
    score: float
    table: tuple[dict[str, object], ...]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form: ``{"params": …, "rms": …, "table": […]}``."""
        return {"params": dict(self.params), "rms": self.score, "table": [dict(row) for row in self.table]}


def tune(
    predictor_factory: Callable[..., Predictor],
    train_streams: Sequence[np.ndarray],
    impair_fn: Callable[[np.ndarray, np.random.Generator], ImpairedStream] | ChannelConfig,
    grid: Mapping[str, Sequence[object]],
    rng: np.random.Generator,
    *,
    method: str = "grid",
    period_s: float | None = None,
    max_sweeps: int = 3,
    max_lanes: int = MAX_LANES,
    train_aux: Sequence[np.ndarray] | None = None,
) -> TunedResult:
    """Choose predictor parameters minimising RMS error on impaired training streams.

    Parameters
    ----------
    predictor_factory : callable
        ``predictor_factory(**params) -> Predictor``; e.g. the class, or
        ``functools.partial(GatedKalmanPredictor, model="ca")`` to fix parameters.
    train_streams : sequence of ndarray, shape (n_i, d)
        Clean training streams (never the evaluation streams), sampled at the
        channel period.
    impair_fn : callable or ChannelConfig
        ``impair_fn(stream, rng) -> ImpairedStream``, e.g.
        ``lambda s, g: impair(s, config, g)``; a ChannelConfig means exactly that.
    grid : mapping of str to sequence
        Candidate values per parameter name.
    rng : numpy.random.Generator
        Draws the impairment of each training stream, once, in order.
    method : {"grid", "coordinate"}, default "grid"
        ``"grid"`` evaluates the full Cartesian product.  ``"coordinate"``
        starts from the middle value of every list and, parameter by parameter
        in the order of ``grid``, moves to the best value with the others held,
        repeating until a sweep changes nothing or ``max_sweeps`` is reached.
    period_s : float or None
        Tick period, seconds; default the ChannelConfig's, else 1e-3.
    max_sweeps : int, default 3
        For ``"coordinate"``.
    max_lanes : int, default 1024
        Lanes per vectorised pass (see :func:`run_batch`).
    train_aux : sequence of ndarray, optional
        Side information of each training stream (``aux`` of
        :func:`run_stream`, e.g. the depth known at the receiver for PED).

    Returns
    -------
    TunedResult
        Ties go to the setting evaluated first.

    Raises
    ------
    ConfigError
        On an empty or malformed grid or stream list, a bad method, or a grid
        value the predictor rejects (the message names the setting).
    """
    if not callable(predictor_factory):
        raise ConfigError(f"tune: predictor_factory must be callable, got {predictor_factory!r}")
    if isinstance(impair_fn, ChannelConfig):
        config = impair_fn
        impair_fn = lambda s, g: impair(s, config, g)  # noqa: E731 - the documented meaning
        period = config.period_s if period_s is None else period_s
    else:
        if not callable(impair_fn):
            raise ConfigError(f"tune: impair_fn must be callable or a ChannelConfig, got {impair_fn!r}")
        period = 1e-3 if period_s is None else period_s
    period = positive("tune", "period_s", period)
    check_rng("tune", rng)
    choice("tune", "method", method, METHODS)
    integer("tune", "max_sweeps", max_sweeps, 1)
    names, values = _check_grid(grid)
    truths = _check_streams(train_streams)
    impaired = []
    for i, s in enumerate(truths):
        imp = impair_fn(s, rng)
        if not isinstance(imp, ImpairedStream) or np.shape(imp.received) != s.shape:
            raise ConfigError(f"tune: impair_fn must return an ImpairedStream of the stream's shape (stream {i})")
        impaired.append(imp)
    t = np.arange(max(s.shape[0] for s in truths)) * float(period)
    if train_aux is not None and len(train_aux) != len(truths):
        raise ConfigError(
            f"tune: train_aux must give one array per training stream ({len(truths)}), got {len(train_aux)}"
        )

    table: list[dict[str, object]] = []
    scores: dict[tuple[object, ...], float] = {}

    def evaluate(points: list[tuple[object, ...]]) -> None:
        todo = [p for p in dict.fromkeys(points) if p not in scores]
        if not todo:
            return
        predictors = []
        for point in todo:
            params = dict(zip(names, point, strict=True))
            try:
                predictor = predictor_factory(**params)
            except TypeError as exc:
                raise ConfigError(f"tune: predictor_factory does not accept {params}: {exc}") from exc
            if not isinstance(predictor, Predictor):
                raise ConfigError(f"tune: predictor_factory must return a Predictor, got {type(predictor).__name__}")
            try:
                predictor.reset(truths[0][0], 0.0)  # validates the setting
            except TelesurgError as exc:
                raise ConfigError(f"tune: grid setting {params} is invalid: {exc}") from exc
            predictors.append(predictor)
        recs = _run_lanes(predictors, impaired, t, None, max_lanes, aux=train_aux)
        for point, rec in zip(todo, recs, strict=True):
            score = _pooled_rms(rec, truths)
            scores[point] = score
            table.append({**dict(zip(names, point, strict=True)), "rms": score})

    if method == "grid":
        points = list(itertools.product(*values))
        evaluate(points)
        best = min(points, key=lambda p: scores[p])  # min keeps the first of ties
    else:
        best = tuple(v[(len(v) - 1) // 2] for v in values)
        for _ in range(max_sweeps):
            before = best
            for i in range(len(names)):
                line = [best[:i] + (v,) + best[i + 1 :] for v in values[i]]
                evaluate(line)
                best = min(line, key=lambda p: (scores[p], p != best))
            if best == before:
                break
    return TunedResult(params=dict(zip(names, best, strict=True)), score=scores[best], table=tuple(table))


def _check_grid(grid: object) -> tuple[list[str], list[list[object]]]:
    if not isinstance(grid, Mapping) or not grid:
        raise ConfigError(f"tune: grid must be a non-empty mapping of parameter name to candidate values, got {grid!r}")
    names, values = [], []
    for name, vals in grid.items():
        if not isinstance(name, str):
            raise ConfigError(f"tune: grid keys must be parameter names, got {name!r}")
        if isinstance(vals, str) or not isinstance(vals, Sequence | np.ndarray) or len(vals) == 0:
            raise ConfigError(f"tune: grid[{name!r}] must be a non-empty list of candidate values, got {vals!r}")
        names.append(name)
        values.append([_hashable(v) for v in vals])
    return names, values


def _hashable(value: object) -> object:
    """Grid values as dictionary keys: numpy scalars to Python, lists and arrays to tuples."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | np.ndarray):
        return tuple(_hashable(v) for v in value)
    return value


def _check_streams(streams: object) -> list[np.ndarray]:
    if isinstance(streams, np.ndarray) or not isinstance(streams, Sequence) or len(streams) == 0:
        raise ConfigError("tune: train_streams must be a non-empty list of (n, d) arrays")
    out = []
    for i, s in enumerate(streams):
        try:
            a = np.asarray(s, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"tune: train_streams[{i}] is not numeric: {exc}") from exc
        if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] < 1:
            raise ConfigError(f"tune: train_streams[{i}] must be an (n >= 2, d >= 1) array, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"tune: train_streams[{i}] contains NaN or Inf (training truth must be clean)")
        out.append(a)
    return out


def _pooled_rms(recs: list[np.ndarray], truths: list[np.ndarray]) -> float:
    total = 0.0
    count = 0
    with np.errstate(over="ignore", invalid="ignore"):
        for rec, truth in zip(recs, truths, strict=True):
            total += float(np.sum(np.square(rec - truth)))
            count += truth.size
    value = math.sqrt(total / count)
    return value if math.isfinite(value) else math.inf
