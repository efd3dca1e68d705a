"""Run records (qnav.study.records): a study summarised from its records alone equals the study summarised
from its run directories, byte for byte; records of other settings are refused; stale ones are redone."""

import gzip
import json
import shutil

import numpy as np
import pytest

from qnav.rundir import RunDir
from qnav.study import (
    Preset,
    Variant,
    record_path_for,
    records,
    run_dir_for,
    run_study,
    study_status,
    write_run_record,
)

PRESET = Preset(episodes=3, seeds=(0, 1), window=2, eval_limit=1, env={"max_steps": 20}, checkpoint_every=2)
VARIANTS = [
    Variant("NavA2C", {"model": "nava2c"}),  # no circuits, NaN diagnostics
    Variant("Nav-Q", {"model": "navq", "qubits": 2, "layers": 1, "latent_dim": 6}),  # circuits, diagnostics
]


def _count_training(monkeypatch):
    """Wrap the trainer so a test sees which runs (variant folder, seed) were trained."""
    import qnav.trainer

    trained, real = [], qnav.trainer.train

    def counting(config, run_dir, **kwargs):
        trained.append((run_dir.parent.name, config.seed))
        return real(config, run_dir, **kwargs)

    monkeypatch.setattr(qnav.trainer, "train", counting)
    return trained


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = run_study(VARIANTS, PRESET, out, progress=False, workers=1)
    return out, result


def test_a_record_holds_the_runs_metrics_values_and_is_written_the_same_twice(study, tmp_path):
    out, _ = study
    variant = VARIANTS[1]
    path = record_path_for(out, variant, 1)
    record = records.read(path)
    run = RunDir(run_dir_for(out, variant, 1))
    rows = run.read_metrics()
    for key in records.CURVES:
        assert record["curves"][key].tolist() == [float(r[key]) for r in rows], key
    assert record["totals"]["circuits"] == sum(int(r["circuits"]) for r in rows) > 0
    finite = [float(r["value_rmse"]) for r in rows if np.isfinite(float(r["value_rmse"]))]
    assert record["totals"]["value_rmse"] == pytest.approx(np.mean(finite), rel=0, abs=1e-15)
    assert record["config"] == run.read_config()
    saved = json.loads(run.eval_path("test", limit=PRESET.eval_limit).read_text())
    assert record["evaluation"]["metrics"] == saved["metrics"]
    # no time stamp in the gzip header: the same run gives the same bytes (a committed record stays unchanged)
    again = write_run_record(run.path, tmp_path / "again.json.gz", PRESET.eval_limit)
    assert again.read_bytes() == path.read_bytes()
    assert path.read_bytes()[4:8] == bytes(4)  # gzip's MTIME field (RFC 1952): 0, no time stamp
    # NaN (NavA2C's fidelities) survives the round trip
    assert np.isnan(records.read(record_path_for(out, VARIANTS[0], 0))["totals"]["value_rmse"])


def test_a_study_summarised_from_its_records_alone_equals_the_one_from_its_runs(study, tmp_path, monkeypatch):
    out, first = study
    copy = tmp_path / "study"
    shutil.copytree(out / "records", copy / "records")  # what a commit carries to another machine
    trained = _count_training(monkeypatch)
    again = run_study(VARIANTS, PRESET, copy, progress=False, workers=1)
    assert trained == []  # nothing trained: every run is held as a record
    assert not (copy / "runs").exists()
    assert (copy / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()
    assert (copy / "summary.csv").read_bytes() == (out / "summary.csv").read_bytes()
    for variant in VARIANTS:
        for key, curves in first.curves[variant.name].items():
            np.testing.assert_array_equal(again.curves[variant.name][key], curves)
    lines = study_status(VARIANTS, PRESET, copy).splitlines()
    assert lines[1].split() == ["NavA2C", "2", "finished", "(2", "held", "only", "as", "records)"]
    assert lines[-1].strip() == "4 of 4 runs finished"


def test_only_the_runs_without_a_record_are_trained(study, tmp_path, monkeypatch):
    out, first = study
    copy = tmp_path / "study"
    shutil.copytree(out / "records", copy / "records")
    record_path_for(copy, VARIANTS[0], 1).unlink()
    trained = _count_training(monkeypatch)
    run_study(VARIANTS, PRESET, copy, progress=False, workers=1)
    assert trained == [("nava2c", 1)]
    # training is deterministic given the settings: the retrained run's record is the lost one (but its wall time)
    redone = records.read(record_path_for(copy, VARIANTS[0], 1))
    kept = records.read(record_path_for(out, VARIANTS[0], 1))
    assert json.dumps([redone["config"], redone["evaluation"]]) == json.dumps([kept["config"], kept["evaluation"]])
    for key in records.CURVES:
        np.testing.assert_array_equal(redone["curves"][key], kept["curves"][key])


def test_a_record_evaluated_otherwise_is_redone_and_one_of_other_settings_is_refused(study, tmp_path, monkeypatch):
    out, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out / "records", copy / "records")
    nava2c = [VARIANTS[0]]
    # another evaluation limit: the record does not say how the run drives on 2 scenes; the run is made again
    trained = _count_training(monkeypatch)
    run_study(nava2c, Preset(**{**PRESET.__dict__, "eval_limit": 2}), copy, progress=False, workers=1)
    assert sorted(trained) == [("nava2c", 0), ("nava2c", 1)]
    assert records.read(record_path_for(copy, nava2c[0], 0))["evaluation"]["limit"] == 2
    # a record of a run with another learning rate under this variant's name is refused, naming the file
    other = [Variant("NavA2C", {"model": "nava2c", "lr": 0.001})]
    shutil.rmtree(copy / "runs")
    with pytest.raises(ValueError, match=r"seed0\.json\.gz records a run with other settings"):
        run_study(other, PRESET, copy, progress=False, workers=1)
    with pytest.raises(ValueError, match="records a run with other settings"):
        study_status(other, PRESET, copy)


@pytest.mark.parametrize("short", records.CURVES)
def test_a_record_refuses_curves_of_different_lengths(short):
    """Every curve, integer or float, must have the episodes' length: one curve an episode short is refused."""
    curves = {key: [1, 0, 1] if key in records.INTEGER_CURVES else [0.5, -0.25, 1.0] for key in records.CURVES}
    records.encode({}, curves, {}, {})  # all of one length: accepted
    curves[short] = curves[short][:2]
    with pytest.raises(ValueError, match=r"one length, got \[2, 3\]"):
        records.encode({}, curves, {}, {})


@pytest.mark.parametrize(
    "content", [b"not gzip", gzip.compress(b"{}", mtime=0), gzip.compress(b'{"qnav_record": 1}', mtime=0)]
)
def test_a_file_that_is_no_record_is_refused_naming_it(tmp_path, content):
    path = tmp_path / "seed0.json.gz"
    path.write_bytes(content)
    with pytest.raises(records.RecordError, match="seed0.json.gz is not a"):
        records.read(path)


def test_a_study_with_a_bad_record_exits_2_with_one_line(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "noisy_training", Path(__file__).resolve().parent.parent / "studies" / "noisy_training.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "out"
    path = record_path_for(out, module.VARIANTS[0], 0)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"garbage")
    argv = ["--preset", "smoke", "--out", str(out), "--no-progress", "--workers", "1"]
    assert module.study_main("noisy_training", module.PRESETS, module.noisy_training, tmp_path, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed0.json.gz is not a readable qnav record" in err[0], err


def test_a_record_keeps_optional_curves_and_extra_and_reads_old_records_as_before(tmp_path):
    curves = {"return": [0.5, -1.25], "entropy": [1.0, 0.75], "goal": [1, 0], "collision": [0, 1]}
    # a record consistent with itself (qnav.records checks its lengths, totals and evaluation)
    evaluation = {"limit": 1, "seed": 0, "deterministic": True, "draws": None, "metrics": {"episodes": 1}}
    config, totals = {"seed": 0, "episodes": 2}, dict.fromkeys(records.TOTALS, 3.0)
    old = records.write(tmp_path / "old.json.gz", config, curves, totals, evaluation)
    assert records.read(old)["extra"] == {} and set(records.read(old)["curves"]) == set(records.CURVES)
    extra = {"critic_split": {"episode": [0, 16]}, "level_reached": None}
    path = records.write(
        tmp_path / "new.json.gz", config, {**curves, "yield_required": [0, 1]}, totals, evaluation, extra
    )
    back = records.read(path)
    assert back["curves"]["yield_required"].tolist() == [0.0, 1.0] and "near_miss" not in back["curves"]
    assert back["extra"] == extra
    with pytest.raises(ValueError, match="not \\['speed'\\]"):
        records.encode({}, {**curves, "speed": [1, 2]}, {}, evaluation)
    with pytest.raises(ValueError, match="one length"):
        records.encode({}, {**curves, "near_miss": [1]}, {}, evaluation)
