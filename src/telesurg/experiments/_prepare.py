"""Phase 1 of a sweep, one task per seed: the data, the leave-one-out model, the leakage checks and the tuning.

The protocol and the random streams (keys ``(r, 0)`` and ``(r, 1)`` here): ``docs/experiments.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from telesurg.data import Demonstration, DemoSet
from telesurg.errors import ConfigError, DataError
from telesurg.experiments import _metrics as metrics
from telesurg.experiments._protocol import Protocol, stream_rng
from telesurg.experiments._streams import Stream, demo_fingerprint, streams_from_demo
from telesurg.experiments._tuning import Tuned, tune_baselines
from telesurg.model import ExpertModel, model_from_dict, model_to_dict

__all__ = ["PrepareTask", "Prepared", "prepare_seed"]


@dataclass(frozen=True)
class PrepareTask:
    """Phase 1 of one seed (an executor task).

    Parameters
    ----------
    replicate : int
        The seed's index ``r``.
    demos : DemoSet, optional
        The user's demonstrations (replicate ``r`` holds out demonstration ``r mod N``).
    model : mapping, optional
        A user's fixed model, as ``model_to_dict()``.
    """

    protocol: Protocol
    replicate: int
    demos: DemoSet | None = None
    model: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Prepared:
    """What phase 1 hands to the cell tasks of one seed.

    Attributes
    ----------
    model : dict
        The expert model (``model_to_dict``), rebuilt by every cell task.
    tuned : dict
        ``kind -> mode -> predictor -> {"params": {...}, "rms": score | None}``.
    streams : dict
        ``operator -> kind -> Stream``: the held-out trajectories.
    leakage : dict
        Ids and fingerprints of the training set and of each streamed demo.
    drop_threshold_N : float
        False-drop threshold (half the median training breakthrough drop).
    """

    replicate: int
    model: dict[str, Any]
    tuned: Tuned
    streams: dict[str, dict[str, Stream]]
    leakage: dict[str, Any]
    drop_threshold_N: float


def prepare_seed(task: PrepareTask) -> Prepared:
    """Phase 1 of one seed (a top-level function: spawn- and Dask-safe; BLAS pinned to one thread).

    Raises
    ------
    ConfigError
        With fewer than 3 user demonstrations, or a fixed model fitted on the streamed file.
    DataError
        If a streamed demonstration is in the model's training set (by id or content).
    """
    with threadpool_limits(limits=1):
        return _prepare(task)


def _renamed(demos: DemoSet, prefix: str) -> DemoSet:
    """Ids unique across seeds (``s3-e7``), so leakage checks are meaningful."""
    return DemoSet(tuple(Demonstration(f"{prefix}{d.demo_id}", d.t_s, d.position_mm, d.force_N, d.torque_Nm)
                         for d in demos), source=demos.source, sha256=demos.sha256)


def _split(task: PrepareTask) -> tuple[DemoSet, Demonstration, Demonstration | None]:
    """The seed's training set, its held-out expert demonstration and its novice trajectory (if streamed)."""
    from telesurg.sim import generate_demonstrations

    pr, r = task.protocol, task.replicate
    if task.demos is not None:
        n = len(task.demos)
        if n < 3:
            raise ConfigError(f"--demos needs at least 3 demonstrations (train on 2, stream 1), found {n}")
        held = task.demos[r % n]
        train = task.demos.without(held.demo_id)
    else:
        expert = _renamed(generate_demonstrations(pr.n_demos, stream_rng(pr.base_seed, r, 0)), f"s{r}-e")
        held = expert[len(expert) - 1]
        train = expert.without(held.demo_id)
    novice = None
    if "novice" in pr.operators:
        novice = _renamed(generate_demonstrations(1, stream_rng(pr.base_seed, r, 1), operator="novice"),
                          f"s{r}-n")[0]
    return train, held, novice


def _model(task: PrepareTask, train: DemoSet) -> tuple[dict[str, Any], ExpertModel, list[str] | None]:
    """The seed's model (as a dict and rebuilt from it) and the ids it was trained on (None for a user's model)."""
    if task.model is not None:
        model = model_from_dict(dict(task.model))
        if task.demos is not None and task.demos.sha256 and model.source_.get("sha256") == task.demos.sha256:
            raise ConfigError(
                "the model was fitted on the demonstrations being streamed (same file SHA-256): leave-one-out "
                "is impossible with a fixed model; drop --model to fit one per held-out demonstration"
            )
        return dict(task.model), model, None
    fitted = ExpertModel(kmax=task.protocol.kmax).fit(train)
    trained_on = [a.demo_id for a in fitted.alignment_.demos] if fitted.alignment_ is not None else list(train.ids)
    model_dict = model_to_dict(fitted)
    return model_dict, model_from_dict(model_dict), trained_on


def _prepare(task: PrepareTask) -> Prepared:
    pr = task.protocol
    train, held, novice = _split(task)
    model_dict, model, trained_on = _model(task, train)

    train_prints = {d.demo_id: demo_fingerprint(d) for d in train}
    leakage: dict[str, Any] = {"train_ids": list(train.ids), "model_trained_on": trained_on,
                               "checked": trained_on is not None, "streamed": {}}
    streamed: dict[str, Demonstration] = {"expert": held}
    if novice is not None:
        streamed["novice"] = novice
    streams: dict[str, dict[str, Stream]] = {}
    for op in pr.operators:
        demo = streamed[op]
        s = streams_from_demo(demo)
        fp = s["position"].fingerprint
        if trained_on is not None and (demo.demo_id in trained_on or fp in train_prints.values()):
            raise DataError("leakage: the streamed demonstration is in the model's training set", demo=demo.demo_id)
        leakage["streamed"][op] = {"id": demo.demo_id, "fingerprint": fp}
        streams[op] = {k: s[k] for k in pr.streams}
    leakage["train_fingerprints"] = list(train_prints.values())

    tuned = tune_baselines(pr, task.replicate, train, model)
    drops = model.punctures_[:, 1] - model.punctures_[:, 2] if model.punctures_.size else np.zeros(0)
    return Prepared(task.replicate, model_dict, tuned, streams, leakage, metrics.drop_threshold_N(drops))
