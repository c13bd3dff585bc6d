"""Feed an impaired stream to a predictor tick by tick, and score the result."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from telesurg.channel import ImpairedStream
from telesurg.errors import ConfigError

from ._base import Predictor, usable

__all__ = ["rms", "rms_per_field", "run_arrays", "run_batch", "run_stream", "start_value"]

def start_value(impaired: ImpairedStream) -> np.ndarray:
    """Default start value of :func:`run_stream`: the first usable value of each field.

    What a receiver without a handshake has (ticks before a field's first
    packet render it too); zero for a field that never receives a usable value.
    In a session pass the value both ends agree on at the handshake instead.  A
    corrupted first packet is accepted by the model-free predictors like any
    other and re-acquired by :class:`GatedKalmanPredictor`'s jump recovery.

    Returns
    -------
    ndarray, shape (d,)
    """
    rec = np.asarray(impaired.received, dtype=np.float64)
    ok = usable(rec) & np.asarray(impaired.arrived, dtype=bool)[:, None]
    first = np.argmax(ok, axis=0)
    cols = np.arange(rec.shape[1])
    return np.where(ok[first, cols], rec[first, cols], 0.0)


def run_stream(
    predictor: Predictor,
    impaired: ImpairedStream,
    t_s: ArrayLike,
    aux: ArrayLike | None = None,
    y0: ArrayLike | None = None,
) -> np.ndarray:
    """Reconstruct an impaired stream with ``predictor``, one tick at a time.

    Resets the predictor to ``y0`` at ``t_s[0]``, then calls
    ``predictor.step(t_s[i], row, aux[i])`` for every receive tick ``i``, with
    ``row = impaired.received[i]`` where a packet arrived and ``None`` where not.

    Parameters
    ----------
    predictor : Predictor
    impaired : ImpairedStream
        From :func:`telesurg.channel.impair`; ``received`` has shape (n, d).
    t_s : array_like, shape (n,)
        Receive tick times, seconds, finite and non-decreasing (e.g.
        ``np.arange(n) * config.period_s``).
    aux : array_like, shape (n, k) or (n,), optional
        Per-tick receiver-side side information passed to ``step`` (PED's depth).
    y0 : array_like, shape (d,), optional
        Start value; default :func:`start_value`.

    Returns
    -------
    ndarray, shape (n, d)
        The rendered value at each tick.

    Raises
    ------
    ConfigError
        If the shapes disagree, ``t_s`` is not finite and non-decreasing, or
        the predictor's parameters are invalid.
    """
    if not isinstance(predictor, Predictor):
        raise ConfigError(f"run_stream: predictor must be a Predictor, got {type(predictor).__name__}")
    if not isinstance(impaired, ImpairedStream):
        raise ConfigError(f"run_stream: impaired must be an ImpairedStream, got {type(impaired).__name__}")
    received = np.asarray(impaired.received, dtype=np.float64)
    arrived = np.asarray(impaired.arrived, dtype=bool)
    n, d = received.shape
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape != (n,):
        raise ConfigError(f"run_stream: t_s must have shape ({n},) like the stream, got {t.shape}")
    if n and not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0.0)):
        raise ConfigError("run_stream: t_s must be finite and non-decreasing")
    aux_rows = None if aux is None else _check_aux(np.asarray(aux, dtype=np.float64), n, "run_stream")
    if aux_rows is not None and aux_rows.ndim == 1:
        aux_rows = aux_rows[:, None]  # one value per tick: step gets a (1,) array
    out = np.empty((n, d))
    if n == 0:
        return out
    start = start_value(impaired) if y0 is None else np.asarray(y0, dtype=np.float64)
    if start.shape != (d,):
        raise ConfigError(f"run_stream: y0 must have shape ({d},), got {start.shape}")
    predictor.reset(start, float(t[0]))
    step = predictor.step
    times = t.tolist()
    rows = list(received)
    flags = arrived.tolist()
    if aux_rows is None:
        for i in range(n):
            out[i] = step(times[i], rows[i] if flags[i] else None)
    else:
        aux_list = list(aux_rows)
        for i in range(n):
            out[i] = step(times[i], rows[i] if flags[i] else None, aux_list[i])
    return out


def _check_aux(aux: np.ndarray, n: int, owner: str) -> np.ndarray:
    if aux.ndim not in (1, 2) or aux.shape[0] != n:
        raise ConfigError(f"{owner}: aux must have shape ({n},) or ({n}, k), got {aux.shape}")
    return aux


#: Default number of lanes (one field of one stream with one parameter setting) per kernel call.
MAX_LANES = 1024


def run_batch(
    predictor: Predictor,
    streams: Sequence[ImpairedStream],
    t_s: ArrayLike,
    y0: Sequence[ArrayLike] | None = None,
    *,
    max_lanes: int = MAX_LANES,
    aux: Sequence[ArrayLike | None] | None = None,
) -> list[np.ndarray]:
    """:func:`run_stream` on many streams at once, through the compiled kernels.

    The result equals ``[run_stream(predictor, s, t_s[:len(s)], aux=aux[i], y0=y0[i]) ...]``
    exactly (the kernels repeat the per-step arithmetic operation for
    operation): the baselines run as lanes (one field of one stream each),
    PED's predictors stream by stream (:meth:`Predictor._run_compiled`); a
    predictor or configuration without a kernel is run with
    :func:`run_stream`.  Leaves ``predictor`` reset for the last stream.

    Parameters
    ----------
    predictor : Predictor
    streams : sequence of ImpairedStream
        Streams of any lengths (and field counts the predictor accepts).
    t_s : array_like, shape (n_max,)
        Tick times for the longest stream; shorter streams use its beginning.
    y0 : sequence of array_like, optional
        Start value per stream; default :func:`start_value` of each.
    max_lanes : int, default 1024
        Lanes per kernel call (memory is about ``24 * n_max * max_lanes`` bytes).
    aux : sequence of array_like or None, optional
        Side information per stream (``aux`` of :func:`run_stream`); the
        baselines ignore it.

    Returns
    -------
    list of ndarray, shape (n_i, d_i) each
    """
    return _run_lanes([predictor], streams, t_s, y0, max_lanes, aux=aux)[0]


def _run_lanes(
    predictors: Sequence[Predictor],
    streams: Sequence[ImpairedStream],
    t_s: ArrayLike,
    y0: Sequence[ArrayLike] | None,
    max_lanes: int,
    aux: Sequence[ArrayLike | None] | None = None,
) -> list[list[np.ndarray]]:
    """Every predictor on every stream; result ``[p][s]`` of shape (n_s, d_s).

    ``aux[s]`` goes to the predictors without lanes (those that use side
    information, e.g. PED).
    """
    for p in predictors:
        if not isinstance(p, Predictor):
            raise ConfigError(f"run_batch: predictor must be a Predictor, got {type(p).__name__}")
    if isinstance(streams, ImpairedStream) or not all(isinstance(s, ImpairedStream) for s in streams):
        raise ConfigError("run_batch: streams must be a sequence of ImpairedStream")
    if isinstance(max_lanes, bool) or not isinstance(max_lanes, int) or max_lanes < 1:
        raise ConfigError(f"run_batch: max_lanes must be a positive integer, got {max_lanes!r}")
    recs = [np.asarray(s.received, dtype=np.float64) for s in streams]
    n_max = max((r.shape[0] for r in recs), default=0)
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape != (n_max,):
        raise ConfigError(f"run_batch: t_s must have shape ({n_max},) (the longest stream), got {t.shape}")
    if n_max and not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0.0)):
        raise ConfigError("run_batch: t_s must be finite and non-decreasing")
    if y0 is not None and len(y0) != len(streams):
        raise ConfigError(f"run_batch: y0 must give one start value per stream ({len(streams)}), got {len(y0)}")
    if aux is not None and len(aux) != len(streams):
        raise ConfigError(f"run_batch: aux must give one array (or None) per stream ({len(streams)}), got {len(aux)}")
    starts = []
    for i, (s, rec) in enumerate(zip(streams, recs, strict=True)):
        start = start_value(s) if y0 is None else np.asarray(y0[i], dtype=np.float64)
        if start.shape != (rec.shape[1],):
            raise ConfigError(f"run_batch: y0[{i}] must have shape ({rec.shape[1]},), got {start.shape}")
        starts.append(start)
    results: list[list[np.ndarray]] = [[np.empty(r.shape) for r in recs] for _ in predictors]
    # lanes grouped by kernel: (class, key) -> [(predictor, stream, field, spec)]
    Lanes = list[tuple[int, int, int, tuple[float, ...]]]
    groups: dict[tuple[type[Predictor], tuple[object, ...]], Lanes] = defaultdict(list)
    for pi, p in enumerate(predictors):
        for si, (s, rec) in enumerate(zip(streams, recs, strict=True)):
            n = rec.shape[0]
            if n == 0:
                continue
            p.reset(starts[si], float(t[0]))
            key = p._batch_key()
            if key is None:
                a = None if aux is None else aux[si]
                a = None if a is None else _check_aux(np.asarray(a, dtype=np.float64), n, "run_batch")
                whole = p._run_compiled(recs[si], np.asarray(s.arrived, dtype=bool), t[:n], a)
                results[pi][si] = whole if whole is not None else run_stream(p, s, t[:n], aux=a, y0=starts[si])
                continue
            for f in range(rec.shape[1]):
                groups[(type(p), key)].append((pi, si, f, p._lane_spec(f)))
    arrived = [np.asarray(s.arrived, dtype=bool) for s in streams]
    for (cls, key), lanes in groups.items():
        for c0 in range(0, len(lanes), max_lanes):
            chunk = lanes[c0 : c0 + max_lanes]
            n = max(recs[si].shape[0] for _, si, _, _ in chunk)
            values = np.full((n, len(chunk)), np.nan)
            got = np.zeros((n, len(chunk)), bool)
            for j, (_, si, f, _) in enumerate(chunk):
                ns = recs[si].shape[0]
                values[:ns, j] = recs[si][:, f]
                got[:ns, j] = arrived[si]
            specs = np.array([spec for _, _, _, spec in chunk], dtype=np.float64)
            out = cls._batch_run(key, specs, values, got, t[:n])
            for j, (pi, si, f, _) in enumerate(chunk):
                results[pi][si][:, f] = out[: recs[si].shape[0], j]
    return results


def run_arrays(predictor: Predictor, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
               aux: np.ndarray | None = None) -> np.ndarray:
    """A reset predictor over one stream's arrays, from its current state, which it leaves as it was.

    Through its compiled path (its lanes, or :meth:`Predictor._run_compiled`);
    a predictor without one steps through a copy of itself.  For predictors
    that run others (:class:`~telesurg.predict.GapAdaptivePredictor`).

    Parameters
    ----------
    received : ndarray, shape (n, d)
    arrived : ndarray of bool, shape (n,)
    t : ndarray, shape (n,)
    aux : ndarray, shape (n,) or (n, k), optional

    Returns
    -------
    ndarray, shape (n, d)
    """
    import copy

    rec = np.ascontiguousarray(received, dtype=np.float64)
    got = np.ascontiguousarray(arrived, dtype=bool)
    key = predictor._batch_key()
    if key is not None:
        d = rec.shape[1]
        specs = np.array([predictor._lane_spec(f) for f in range(d)], dtype=np.float64)
        return type(predictor)._batch_run(key, specs, rec, np.repeat(got[:, None], d, axis=1), t)
    out = predictor._run_compiled(rec, got, t, aux)
    if out is not None:
        return out
    twin = copy.deepcopy(predictor)
    rows = None if aux is None else np.asarray(aux, dtype=np.float64).reshape(len(t), -1)
    return np.array([twin.step(float(t[i]), rec[i] if got[i] else None, None if rows is None else rows[i])
                     for i in range(len(t))]).reshape(rec.shape)


def _pair(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ConfigError(f"rms: shapes differ: {x.shape} and {y.shape}")
    if x.size == 0:
        raise ConfigError("rms: empty arrays")
    return x, y


def rms(reconstruction: ArrayLike, truth: ArrayLike) -> float:
    """Root-mean-square error over every sample and field of one stream.

    Parameters
    ----------
    reconstruction, truth : array_like, same shape, e.g. (n, d)

    Returns
    -------
    float
        ``sqrt(mean((reconstruction - truth)**2))`` (inf if a value is not finite).
    """
    x, y = _pair(reconstruction, truth)
    with np.errstate(over="ignore", invalid="ignore"):
        value = float(np.sqrt(np.mean(np.square(x - y))))
    return value if np.isfinite(value) else float("inf")


def rms_per_field(reconstruction: ArrayLike, truth: ArrayLike) -> np.ndarray:
    """Root-mean-square error of each field (column) of one ``(n, d)`` stream.

    Returns
    -------
    ndarray, shape (d,)
    """
    x, y = _pair(reconstruction, truth)
    if x.ndim != 2:
        raise ConfigError(f"rms_per_field: expected (n, d) arrays, got shape {x.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        value = np.sqrt(np.mean(np.square(x - y), axis=0))
    return np.where(np.isfinite(value), value, np.inf)
