"""Run a grid of cells over seeds in two phases on any executor, and the configurations' JSON round trip.

Phase 1 (:func:`~telesurg.experiments._prepare.prepare_seed`) is one task per seed, phase 2
(:func:`~telesurg.experiments._run_cells.run_cells`) one per (seed, stream kind, operator); results are put
back in task order, so the outcome does not depend on the executor.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar, Generic, Self, TypeVar
from typing import Protocol as TypingProtocol

import numpy as np

from telesurg._validation import check_mapping
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.experiments._cell import Cell
from telesurg.experiments._exec import Executor, SerialExecutor
from telesurg.experiments._prepare import Prepared, PrepareTask, prepare_seed
from telesurg.experiments._protocol import Protocol
from telesurg.experiments._results import RawScores, collect
from telesurg.experiments._run_cells import CellsTask, run_cells
from telesurg.model import ExpertModel, model_to_dict

__all__ = [
    "ConfigJSONMixin",
    "SweepConfig",
    "SweepOutput",
    "SweepRun",
    "base_seed_from",
    "code_fingerprint",
    "run_sweep",
    "sweep",
    "tuples_from_lists",
]

#: ``progress(done, total)`` after each finished task.
ProgressFn = Callable[[int, int], None]


class SweepConfig(TypingProtocol):
    """What an experiment's configuration gives a sweep (``TransmissionConfig``, ``DelayConfig``)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]

    @property
    def seeds(self) -> int: ...

    @property
    def operators(self) -> tuple[str, ...]: ...

    def protocol(self, base_seed: int) -> Protocol: ...

    def cells(self, operator: str = "expert") -> tuple[Cell, ...]: ...


C = TypeVar("C", bound=SweepConfig)


def tuples_from_lists(config: Any, names: tuple[str, ...]) -> None:
    """Turn the list-valued fields ``names`` of a frozen dataclass into tuples, in place (for ``__post_init__``)."""
    for name in names:
        v = getattr(config, name)
        if isinstance(v, list):
            object.__setattr__(config, name, tuple(v))


class ConfigJSONMixin:
    """``to_dict`` and ``from_dict`` of an experiment's configuration dataclass (tuples saved as lists)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON-ready values (field name -> value, tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """Settings saved with :meth:`to_dict` (lists become tuples), validated by the class.

        Raises
        ------
        ConfigError
            On an unknown key or an invalid value.
        """
        check_mapping(cls.__name__, d, {f.name for f in fields(cls)})
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kwargs)


@dataclass(frozen=True)
class SweepOutput:
    """Raw outcome of :func:`sweep`."""

    n_seeds: int
    raw: dict[str, dict[str, RawScores]]  # operator -> kind -> scores
    tuned: list[dict[str, Any]]
    leakage: list[dict[str, Any]]
    drop_threshold_N: list[float]
    seconds: dict[str, float]


def code_fingerprint() -> dict[str, str]:
    """The predictor sources a result was computed with: file in :mod:`telesurg.predict` -> SHA-256 (16 digits)."""
    import hashlib
    from pathlib import Path

    import telesurg.predict as predict_pkg

    out = {}
    for path in sorted(Path(predict_pkg.__file__).parent.glob("*.py")):
        out[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return out


def base_seed_from(rng: np.random.Generator | int) -> int:
    """The base seed of the randomness scheme: a non-negative int as is, or one draw of ``integers(0, 2**63 - 1)``.

    Raises
    ------
    ConfigError
        On anything else.
    """
    if isinstance(rng, np.random.Generator):
        return int(rng.integers(0, 2**63 - 1))
    if isinstance(rng, bool) or not isinstance(rng, int | np.integer) or rng < 0:
        raise ConfigError(f"rng must be a numpy Generator or a non-negative integer seed, got {rng!r}")
    return int(rng)


def sweep(
    protocol: Protocol,
    cells: Mapping[str, tuple[Cell, ...]],
    n_seeds: int,
    *,
    demos: DemoSet | None = None,
    model: ExpertModel | None = None,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> SweepOutput:
    """Both phases over ``n_seeds`` seeds on one executor.

    Parameters
    ----------
    cells : mapping
        ``operator -> grid`` (an operator with no cells is not streamed).
    demos : DemoSet, optional
        The user's demonstrations instead of synthetic ones.
    model : ExpertModel, optional
        A fixed model instead of one fitted per seed.
    executor : Executor, optional
        Default: serial.
    progress : callable, optional
        ``progress(done, total)`` after each finished task (both phases count).

    Raises
    ------
    ConfigError
        On an invalid protocol, ``demos`` or ``model``.
    """
    protocol.validate()
    if demos is not None and not isinstance(demos, DemoSet):
        raise ConfigError(f"demos must be a DemoSet, got {type(demos).__name__}")
    if model is not None and not isinstance(model, ExpertModel):
        raise ConfigError(f"model must be a fitted ExpertModel, got {type(model).__name__}")
    ex = executor if executor is not None else SerialExecutor()
    model_dict = model_to_dict(model) if model is not None else None
    ops = [op for op in protocol.operators if cells.get(op)]
    n_tasks = n_seeds + n_seeds * len(ops) * len(protocol.streams)
    done = [0]

    def tick(_i: int, _n: int) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], n_tasks)

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    prepared: list[Prepared] = ex.map(
        prepare_seed, [PrepareTask(protocol, r, demos, model_dict) for r in range(n_seeds)], tick)
    seconds["prepare"] = time.perf_counter() - t0
    tasks = [
        CellsTask(protocol, p.replicate, op, kind, p.streams[op][kind], p.model, p.tuned[kind], cells[op],
                  p.drop_threshold_N)
        for p in prepared for op in ops for kind in protocol.streams
    ]
    t0 = time.perf_counter()
    outputs = ex.map(run_cells, tasks, tick)
    seconds["cells"] = time.perf_counter() - t0
    raw: dict[str, dict[str, RawScores]] = {}
    for op in ops:
        raw[op] = {}
        for kind in protocol.streams:
            outs = [o for o in outputs if o.operator == op and o.kind == kind]
            raw[op][kind] = collect(outs, n_seeds, prepared[0].streams[op][kind].period_s)
    return SweepOutput(
        n_seeds=n_seeds, raw=raw, tuned=[p.tuned for p in prepared], leakage=[p.leakage for p in prepared],
        drop_threshold_N=[p.drop_threshold_N for p in prepared], seconds=seconds,
    )


@dataclass(frozen=True)
class SweepRun(Generic[C]):
    """A configuration's sweep, as :func:`run_sweep` hands it to the experiment's result.

    Attributes
    ----------
    config : TransmissionConfig or DelayConfig
        The configuration run (``seeds`` capped at the number of user demonstrations).
    source : dict
        Where the demonstrations and the model came from, and the predictor sources' fingerprint.
    """

    config: C
    base_seed: int
    output: SweepOutput
    source: dict[str, Any]


def run_sweep(
    config: C,
    rng: np.random.Generator | int,
    *,
    demos: DemoSet | None = None,
    model: ExpertModel | None = None,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> SweepRun[C]:
    """Sweep ``config``'s grid for every operator over its seeds.

    Parameters
    ----------
    rng : numpy.random.Generator or int
        The base seed (:func:`base_seed_from`).
    demos, model, executor, progress
        As for :func:`sweep`.  With ``demos`` there are at most
        ``len(demos)`` seeds (each holds out a different demonstration).
    """
    base = base_seed_from(rng)
    n_seeds = config.seeds if demos is None else min(config.seeds, len(demos))
    cfg = config if n_seeds == config.seeds else replace(config, seeds=n_seeds)
    out = sweep(cfg.protocol(base), {op: cfg.cells(op) for op in cfg.operators}, n_seeds, demos=demos, model=model,
                executor=executor, progress=progress)
    source = {
        "demos": "synthetic" if demos is None else {"path": demos.source, "sha256": demos.sha256, "n": len(demos)},
        "model": "fitted per seed (leave-one-out)" if model is None else dict(model.source_),
        "predict_sources_sha256": code_fingerprint(),
    }
    return SweepRun(cfg, base, out, source)
