"""The ``telesurg`` command: JSON contracts and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .conftest import run


@pytest.fixture(scope="module")
def demos_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import numpy as np

    from telesurg.data import write_csv
    from telesurg.sim import generate_demonstrations

    p = tmp_path_factory.mktemp("cli") / "demos.csv"
    write_csv(generate_demonstrations(5, np.random.default_rng(3)), p)
    return p


@pytest.fixture(scope="module")
def model_json(demos_csv: Path) -> Path:
    from telesurg.data import read_csv
    from telesurg.model import ExpertModel

    p = demos_csv.parent / "model.json"
    ExpertModel(kmax=6).fit(read_csv(demos_csv)).save(str(p))
    return p


def test_generate_and_fit_commands(tmp_path: Path, capsys, monkeypatch) -> None:
    csv = tmp_path / "demos.csv"
    code, out, _ = run(["generate", str(csv), "-n", "3", "--seed", "3", "--json"], capsys, monkeypatch)
    assert code == 0
    info = json.loads(out)
    assert info["n_demos"] == 3 and info["path"] == str(csv) and info["n_rows"] > 3 * 5000
    model = tmp_path / "model.json"
    code, out, _ = run(["fit", str(csv), "-o", str(model), "--kmax", "6", "--json"], capsys, monkeypatch)
    assert code == 0
    info = json.loads(out)
    assert info["n_demos"] == 3
    for s in ("force", "torque", "deviation"):
        k, bic = info["signals"][s]["k"], info["signals"][s]["bic"]
        # the sweep tries K = 1..6 unless it stopped after 3 rises past its lowest BIC (the model's patience)
        assert 1 <= k <= len(bic) <= 6 and (len(bic) == 6 or len(bic) - k >= 3)
        assert k == 1 + min(range(len(bic)), key=bic.__getitem__)  # the reported K is the reported curve's argmin
    assert model.exists()


def test_predict_json_contract(model_json: Path, capsys, monkeypatch) -> None:
    code, out, _ = run(["predict", str(model_json), "--depth", "5", "15.5", "30", "--json"], capsys, monkeypatch)
    assert code == 0
    res = json.loads(out)
    assert res["depth_mm"] == [5.0, 15.5, 30.0]
    for key, d in (("force_N", 3), ("torque_Nm", 3), ("deviation_mm", 2)):
        assert len(res[key]["mean"]) == 3 and all(len(r) == d for r in res[key]["mean"])
        assert all(v >= 0 for r in res[key]["std"] for v in r)
    # deeper into the wall the expert pushes harder than at the skin
    assert res["force_N"]["mean"][1][2] > res["force_N"]["mean"][0][2]


def test_predict_human_output(model_json: Path, capsys, monkeypatch) -> None:
    code, out, _ = run(["predict", str(model_json), "--depth", "10"], capsys, monkeypatch)
    assert code == 0 and "depth" in out


def test_plot_writes_figures(model_json: Path, demos_csv: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    out_dir = tmp_path / "figs"
    code, out, _ = run(["plot", str(model_json), "--demos", str(demos_csv), "--out", str(out_dir), "--json"],
                       capsys, monkeypatch)
    assert code == 0
    figs = json.loads(out)["figures"]
    assert {"gmm_force", "gmr_force", "gmr_deviation", "bic"} <= set(figs)
    for p in figs.values():
        assert Path(p).stat().st_size > 1000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fit", "missing.csv", "-o", "m.json"], "missing.csv"),
        (["predict", "missing.json", "--depth", "3"], "cannot read model file"),
        (["generate", "x.csv", "--operator", "robot"], "--operator must be"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = run(argv, capsys, monkeypatch)
    assert code == 2
    assert out == ""
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "x.csv").exists()


def test_predict_needs_a_depth(model_json: Path, capsys, monkeypatch) -> None:
    code, _, err = run(["predict", str(model_json)], capsys, monkeypatch)
    assert code == 2 and "at least one depth" in err


def test_fit_on_bad_csv_writes_nothing(demos_csv: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    lines = demos_csv.read_text().splitlines()
    assert lines[0].split(",")[7] == "fz_N"
    lines[40] = lines[40].replace(lines[40].split(",")[7], "abc", 1)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out_model = tmp_path / "m.json"
    code, _, err = run(["fit", str(bad), "-o", str(out_model)], capsys, monkeypatch)
    assert code == 2 and "row 41" in err and "fz_N" in err
    assert not out_model.exists()


def test_tampered_model_is_refused(model_json: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    tampered = tmp_path / "tampered.json"
    tampered.write_text(model_json.read_text().replace('"k": ', '"k": 1', 1))
    code, _, err = run(["predict", str(tampered), "--depth", "3"], capsys, monkeypatch)
    assert code == 2 and "checksum mismatch" in err


@pytest.mark.slow
def test_demo_end_to_end(tmp_path: Path, capsys, monkeypatch) -> None:
    """The real demo at smoke size; Experiment 1 is watched on its way through (the real ``run_transmission``
    runs), so the reported average case can be checked against that run's raw per-seed scores."""
    import numpy as np

    import telesurg.experiments as ex

    runs: list[tuple[object, int, object]] = []
    real = ex.run_transmission

    def watched(cfg, seed, executor=None):
        res = real(cfg, seed, executor=executor)
        runs.append((cfg, seed, res))
        return res

    monkeypatch.setattr(ex, "run_transmission", watched)
    out_dir = tmp_path / "out"
    code, out, _ = run(["demo", "--out", str(out_dir), "-n", "6", "--seed", "5", "--experiments", "smoke", "--json"],
                       capsys, monkeypatch)
    assert code == 0
    res = json.loads(out)
    report = Path(res["report"])
    html = report.read_text()
    assert "BIC" in html and "fig3_gmr_force.png" in html
    assert "Experiment 1" in html and "Experiment 2" in html
    assert set(res["assistance_means"]) == {"NA", "HA", "PEDA"}
    assert (out_dir / "model.json").exists() and (out_dir / "demonstrations.csv").exists()
    for s in ("force", "torque", "deviation", "velocity"):
        assert res["fit"]["signals"][s]["k"] >= 1
    # Experiment 1 ran once, at smoke size, on the demo's seed, and the demo reports its average case
    [(cfg, seed, tres)] = runs
    assert cfg == ex.TransmissionConfig.smoke() and seed == 5
    ac = res["average_case"]
    [(c, _)] = tres.find("expert", error=cfg.average_error, loss=cfg.average_loss, mode=cfg.headline_mode,
                         loss_model="bernoulli")
    j_ped = tres.predictors.index("ped")
    for kind in ("position", "force"):
        r = tres.raw["expert"][kind].rms[:, c, :]
        for other in ("ekf", ex.REFERENCE):
            want = 1.0 - np.mean(r[:, j_ped]) / np.mean(r[:, tres.predictors.index(other)])
            assert ac[f"{kind}_improvement_vs_{other}"] == pytest.approx(want, rel=1e-12)


def test_demo_full_runs_the_paper_size_experiments_on_workers(tmp_path: Path, monkeypatch) -> None:
    """``--experiments full``: the default (paper-size) configurations, on the requested worker processes.

    Argument plumbing only (the paper-size run takes hours, so a stand-in stops it at once); the real
    ``run_transmission`` is exercised end to end by :func:`test_demo_end_to_end`."""
    import telesurg.experiments as ex
    from telesurg.cli import _app

    seen: dict[str, object] = {}

    class Stop(Exception):
        pass

    def fake_transmission(cfg, seed, executor=None):
        seen.update(transmission=cfg, seed=seed, executor=executor)
        raise Stop

    monkeypatch.setattr(ex, "run_transmission", fake_transmission)
    with pytest.raises(Stop):
        _app._demo_experiments("full", tmp_path, 7, lambda s: None, {}, {}, workers=2)
    assert seen["transmission"] == ex.TransmissionConfig() and seen["seed"] == 7
    assert isinstance(seen["executor"], ex.ProcessExecutor)
    with pytest.raises(Stop):
        _app._demo_experiments("quick", tmp_path, 7, lambda s: None, {}, {})
    assert seen["transmission"] == ex.TransmissionConfig.quick() and seen["executor"] is None
