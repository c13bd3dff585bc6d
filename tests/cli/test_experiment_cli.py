"""``telesurg replay`` and ``telesurg experiment …``: JSON contracts and one-line errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from telesurg.data import Demonstration, DemoSet, write_csv
from telesurg.model import ExpertModel
from telesurg.sim import generate_demonstrations

from .conftest import run

METHODS = {"hold", "linear", "ekf", "ekf_ca", "ekf_gated", "ped", "ekf_gated_adaptive", "ped_adaptive"}




@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("replay")
    train = generate_demonstrations(4, np.random.default_rng(31))
    model = d / "model.json"
    ExpertModel(kmax=4).fit(train).save(str(model))
    stream = d / "stream.csv"
    write_csv(generate_demonstrations(1, np.random.default_rng(32)), stream)
    n = 600
    air = Demonstration("air", np.arange(n) * 1e-3, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
    no_contact = d / "air.csv"
    write_csv(DemoSet((air,)), no_contact)
    tampered = d / "tampered.json"
    tampered.write_text(model.read_text().replace('"k": ', '"k": 1', 1))
    return {"model": model, "stream": stream, "air": no_contact, "tampered": tampered, "dir": d}


def test_replay_json_contract(files, capsys, monkeypatch) -> None:
    argv = ["replay", str(files["model"]), str(files["stream"]), "--loss", "0.1", "--error", "0.12", "--seed", "3",
            "--json"]
    code, out, _ = run(argv, capsys, monkeypatch)
    assert code == 0
    res = json.loads(out)
    assert set(res["position_rms_mm"]) == METHODS and set(res["force_rms_N"]) == METHODS
    assert all(math.isfinite(v) for v in res["position_rms_mm"].values())
    # realised rates within 4 binomial standard errors of the configured ones (two streams of ~9000 packets)
    sent = 2 * res["n_samples"]["position"]
    assert abs(res["realised"]["loss"] - 0.1) < 4 * math.sqrt(0.1 * 0.9 / sent)
    assert abs(res["realised"]["error"] - 0.12) < 4 * math.sqrt(0.12 * 0.88 / (0.9 * sent))
    # the same seed replays the same channel
    code, again, _ = run(argv, capsys, monkeypatch)
    assert json.loads(again) == res


def test_replay_bursts_and_delay(files, capsys, monkeypatch) -> None:
    code, out, _ = run(["replay", str(files["model"]), str(files["stream"]), "--loss", "0.1", "--error", "0",
                        "--burst-ms", "50", "--delay-ms", "20", "--mode", "noise", "--json"], capsys, monkeypatch)
    assert code == 0
    res = json.loads(out)
    assert res["channel"]["force"]["loss"]["model"] == "gilbert_elliott"
    assert res["channel"]["force"]["loss"]["r"] == pytest.approx(1 / 50)
    assert res["channel"]["force"]["delay"]["delay_s"] == pytest.approx(0.02)
    assert res["realised"]["error"] == 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{model}", "missing.csv", "--loss", "0.1", "--error", "0.1"], "missing.csv"),
        (["missing.json", "{stream}", "--loss", "0.1", "--error", "0.1"], "cannot read model file"),
        (["{model}", "{stream}", "--loss", "1.5", "--error", "0.1"], "--loss must be a probability in [0, 1]"),
        (["{model}", "{stream}", "--loss", "0.1", "--error", "-0.1"], "--error must be a probability in [0, 1]"),
        (["{model}", "{stream}", "--loss", "0.1", "--error", "0.1", "--mode", "gamma"], "--mode must be"),
        (["{model}", "{stream}", "--loss", "0.1", "--error", "0.1", "--burst-ms", "-5"], "--burst-ms"),
        (["{tampered}", "{stream}", "--loss", "0.1", "--error", "0.1"], "checksum mismatch"),
        (["{model}", "{air}", "--loss", "0.1", "--error", "0.1"], "never touch"),
    ],
)
def test_replay_bad_input_is_one_line_and_exit_2(files, args, message, capsys, monkeypatch) -> None:
    monkeypatch.chdir(files["dir"])
    argv = ["replay"] + [a.format(**{k: str(v) for k, v in files.items()}) for a in args] + ["--json"]
    code, out, err = run(argv, capsys, monkeypatch)
    assert code == 2 and out == ""
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], lines


def test_experiment_transmission_smoke(tmp_path: Path, capsys, monkeypatch) -> None:
    out_dir = tmp_path / "tx"
    code, out, err = run(["experiment", "transmission", "--smoke", "--workers", "1", "--out", str(out_dir),
                          "--json"], capsys, monkeypatch)
    assert code == 0, err
    res = json.loads(out)
    assert "raw" not in res and res["cells"] and res["average_case"]["paper"]
    saved = json.loads((out_dir / "transmission.json").read_text())
    assert saved["cells"] == res["cells"] and "raw" in saved
    html = Path(res["files"]["report"]).read_text()
    assert "Experiment 1" in html and "fig7_force_bitflip.png" in html
    for fig in res["files"]["figures"]:
        assert Path(fig).stat().st_size > 1000
    assert err == ""  # no progress bar with --json


def test_experiment_delay_smoke(tmp_path: Path, capsys, monkeypatch) -> None:
    code, out, err = run(["experiment", "delay", "--smoke", "--workers", "1", "--out", str(tmp_path), "--json"],
                         capsys, monkeypatch)
    assert code == 0, err
    res = json.loads(out)
    assert [c["delay_ms"] for c in res["cells"]] == [0.0, 50.0]
    assert (tmp_path / "delay.json").exists() and (tmp_path / "delay_sweep.png").exists()


def test_experiment_bad_demos_file(tmp_path: Path, capsys, monkeypatch) -> None:
    code, out, err = run(["experiment", "transmission", "--smoke", "--demos", str(tmp_path / "nope.csv"),
                          "--out", str(tmp_path), "--json"], capsys, monkeypatch)
    assert code == 2 and out == "" and "nope.csv" in err
