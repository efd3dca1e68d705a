"""Study scripts: smoke presets end to end, AUC, plots, resume, and the Ray executor."""

import csv
import dataclasses
import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

from qnav.rundir import RunDir
from qnav.study import Preset, Variant, auc, plot_curves, run_dir_for, run_study, smooth

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, STUDIES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_smoothing_and_auc_by_hand():
    returns = [0.0, 1.0, 2.0, 3.0]
    # trailing window 2: [0, (0+1)/2, (1+2)/2, (2+3)/2]
    assert smooth(returns, 2).tolist() == [0.0, 0.5, 1.5, 2.5]
    # trapezoids: (0+.5)/2 + (.5+1.5)/2 + (1.5+2.5)/2
    assert auc(returns, 2) == pytest.approx(3.25)
    assert auc(returns, 1) == pytest.approx(0.5 + 1.5 + 2.5)
    with pytest.raises(ValueError, match="window"):
        smooth(returns, 0)


@pytest.mark.slow
@pytest.mark.parametrize(
    "study, figures",
    [
        ("noisy_training", ["return_vs_episodes.png", "entropy_vs_episodes.png", "profiles.png"]),
        (
            "gradient_methods",
            ["return_vs_episodes.png", "entropy_vs_episodes.png", "gradient_variance.png", "profiles.png"],
        ),
        ("noise_sweep", ["noise_sweep.png", "fidelity_sweep.png"]),
        (
            "learning_check",
            ["return_vs_episodes.png", "goal_vs_episodes.png", "collision_vs_episodes.png", "final_agents.png"],
        ),
    ],
)
def test_smoke_preset_end_to_end(tmp_path, study, figures):
    module = _load(study)
    out = tmp_path / study
    # noise_sweep runs in stages (one executor call each): one process, not a new pool per stage
    workers = ["--workers", "1"] if study == "noise_sweep" else []
    assert (
        module.study_main(
            study,
            module.PRESETS,
            getattr(module, study),
            STUDIES / "results",
            ["--preset", "smoke", "--out", str(out), "--no-progress", *workers],
        )
        == 0
    )
    for f in ["runs.csv", "summary.csv", "summary.md", *figures]:
        assert (out / f).stat().st_size > 0, f
    preset = module.PRESETS["smoke"]
    runs = (out / "runs.csv").read_text().splitlines()
    assert len(runs) == 1 + len(module.VARIANTS) * len(preset.seeds)
    summary = (out / "summary.md").read_text()
    for variant in module.VARIANTS:
        assert variant.name in summary


def test_first_divergence_by_hand():
    from qnav.study import StudyResult, divergence_text, first_divergence

    same = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    curves = {
        "a": {"return": same},
        "b": {"return": same + np.array([[0.0, 0.0, 1e-7], [0.0, 0.5, 0.0]])},  # seed 0 within tol
        "c": {"return": same + np.array([[0.0, 0.0, 1e-3], [0.0, 0.0, 0.0]])},
    }
    runs = [{"variant": v, "seed": s} for v in "abc" for s in (3, 7)]
    result = StudyResult(Path("."), [], curves, runs, [])
    assert first_divergence(result, "a", ["b"]) == [(3, None), (7, 1)]
    assert first_divergence(result, "a", ["b", "c"]) == [(3, 2), (7, 1)]
    assert divergence_text(first_divergence(result, "a", ["b"])) == "seed 3: never, seed 7: episode 1"


def test_noise_sweep_ranking_by_hand():
    from scipy import stats

    from qnav.statistics import mean_interval
    from qnav.study import StudyResult

    module = _load("noise_sweep")
    # b and c move together over the seeds (c = b - 0.05 +- 0.002): their intervals overlap, but the paired
    # difference is resolved; a does not move with c, and a vs c is not resolved
    values = {
        "b": [0.20, 0.30, 0.40, 0.25, 0.35],
        "c": [0.151, 0.248, 0.352, 0.199, 0.300],
        "a": [0.10, 0.45, 0.05, 0.40, 0.20],
        "d": [np.nan] * 5,
    }
    runs = [{"variant": v, "seed": s, "value_rmse": x} for v, xs in values.items() for s, x in enumerate(xs)]
    rows = []
    for v, xs in values.items():
        ci = mean_interval(xs) if v != "d" else None
        rows.append(
            {
                "variant": v,
                "seeds": 5,
                "value_rmse_mean": ci.estimate if ci else np.nan,
                "value_rmse_ci_low": ci.low if ci else np.nan,
                "value_rmse_ci_high": ci.high if ci else np.nan,
            }
        )
    result = StudyResult(Path("."), [], {}, runs, rows)

    def paired(x, y):  # scipy's paired t-test interval: the independent truth
        res = stats.ttest_rel(x, y).confidence_interval(0.95)
        return float(np.mean(np.subtract(x, y))), res.low, res.high

    text = module.ranking(result, "value_rmse", largest=True, top=2)
    # b first, then c (d has no value); the intervals overlap, the paired difference does not reach 0
    b_ci, c_ci = mean_interval(values["b"]), mean_interval(values["c"])
    assert b_ci.low < c_ci.high
    est, low, high = paired(values["b"], values["c"])
    assert low > 0
    assert text.startswith(f"b {b_ci.estimate:.3g} [{b_ci.low:.3g}, {b_ci.high:.3g}]; c ")
    assert f"First minus second: {est:+.3g} [{low:+.3g}, {high:+.3g}] over 5 paired seeds" in text
    assert text.endswith("the first is apart from the second.")
    lowest = module.ranking(result, "value_rmse", top=2)  # lowest first: a (0.24), then c (0.25)
    est, low, high = paired(values["a"], values["c"])
    assert lowest.startswith("a 0.24") and low < 0 < high
    assert f"{est:+.3g} [{low:+.3g}, {high:+.3g}]" in lowest and lowest.endswith("not resolved from the second.")
    one = StudyResult(Path("."), [], {}, [r for r in runs if r["seed"] == 0], rows)
    assert "Too few paired seeds (1)" in module.ranking(one, "value_rmse")
    assert module.ranking(StudyResult(Path("."), [], {}, [], rows[3:]), "value_rmse").startswith("no runs")


def test_plot_has_every_series(tmp_path):
    module = _load("noisy_training")
    preset = module.PRESETS["smoke"]
    variants = module.VARIANTS[:2]
    result = run_study(variants, preset, tmp_path, progress=False, workers=1)
    fig = plot_curves(result, "return", preset.window, tmp_path / "r.png", "return", "t")
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")]
    assert labels == [v.name for v in variants]
    # per variant: mean, min and max lines, and one std band
    assert len(ax.get_lines()) == 3 * len(variants) and len(ax.collections) == len(variants)
    mean_line = ax.get_lines()[0]
    expected = np.stack([smooth(c, preset.window) for c in result.curves[variants[0].name]["return"]]).mean(0)
    assert np.allclose(mean_line.get_ydata(), expected)


@pytest.mark.slow
def test_iqm_table_and_performance_profiles_by_hand(tmp_path):
    from qnav import statistics
    from qnav.study import StudyResult, iqm_table, plot_profiles

    # 8 runs of "a": the IQM is the mean of the middle four (3, 4, 5, 6), whatever the outliers do
    runs = [{"variant": "a", "seed": k, "final_return": v} for k, v in enumerate([-100.0, 3, 4, 5, 6, 2, 7, 100.0])]
    runs += [{"variant": "b", "seed": 0, "final_return": 1.0}]
    # "c": two seeds, one without a final return (say, its evaluation is missing)
    runs += [{"variant": "c", "seed": 0, "final_return": 2.0}, {"variant": "c", "seed": 1, "final_return": np.nan}]
    result = StudyResult(tmp_path, [Variant("a", {}), Variant("b", {}), Variant("c", {})], {}, runs, [])
    lines = iqm_table(result, keys=(("final_return", "final return", 2),)).splitlines()
    ci = statistics.aggregate_interval([-100.0, 3, 4, 5, 6, 2, 7, 100.0], "iqm")
    assert lines[2] == f"| a | 8 | 4.50 [{ci.low:.2f}, {ci.high:.2f}] |" and ci.low < 4.5 < ci.high
    assert lines[3] == "| b | 1 | 1.00 |"  # one run: no interval
    assert lines[4] == "| c | 2 | 2.00 (1 seed) |"  # the cell says over how many of the seeds it is
    fig = plot_profiles(result, [("final_return", "final return")], tmp_path / "p.png", "t")
    ax = fig.axes[0]
    a, b, c = ax.get_lines()
    assert a.get_label() == "a (8 runs)" and b.get_label() == "b (1 run)" and (tmp_path / "p.png").exists()
    # a variant keeps its colour in a panel where a variant before it has no scores
    del runs[:8]
    fig = plot_profiles(result, [("final_return", "final return")], tmp_path / "q.png", "t")
    assert [line.get_color() for line in fig.axes[0].get_lines()] == [b.get_color(), c.get_color()]
    taus = a.get_xdata()
    assert taus[0] == -100.0 and taus[-1] == 100.0
    # the profile is the fraction of runs above each threshold
    expected = [np.mean(np.array([-100.0, 3, 4, 5, 6, 2, 7, 100.0]) > t) for t in taus]
    assert np.allclose(a.get_ydata(), expected)


def test_stopped_runs_by_hand():
    from qnav.study import StudyResult, stopped_runs

    runs = [{"variant": "a", "seed": k, "late_goal_pct": g} for k, g in enumerate([93.0, 0.0, 0.4, 0.0])]
    runs += [{"variant": "b", "seed": 0, "late_goal_pct": 90.0}]
    result = StudyResult(Path("."), [Variant("a", {}), Variant("b", {})], {}, runs, [])
    # 0.4 % still reaches the goal now and then: only exact zeros count
    assert stopped_runs(result) == (
        "Runs that no longer reach the goal at the end (late goal rate 0 %): a 2 of 4 (seeds [1, 3]); b 0 of 1."
    )


def test_interrupted_study_resumes_without_rerunning(tmp_path):
    from qnav.config import TrainConfig
    from qnav.trainer import train

    preset = Preset(episodes=4, seeds=(0, 1), window=2, eval_limit=1, env={"max_steps": 20}, checkpoint_every=2)
    # A constant entropy bonus: the interruption is simulated by a shorter run, and a schedule over
    # the run's length would differ between a 2- and a 4-episode run.
    variant = Variant("NavA2C", {"model": "nava2c", "entropy_coef_final": None})
    first = Preset(**{**preset.__dict__, "seeds": (0,)})
    run_study([variant], first, tmp_path, progress=False, workers=1)
    done = run_dir_for(tmp_path, variant, 0)
    stamp = RunDir(done).final_path.stat().st_mtime_ns
    # seed 1 was interrupted after its episode-2 checkpoint: two CSV rows, no final checkpoint
    cut = run_dir_for(tmp_path, variant, 1)
    config = dict(model="nava2c", seed=1, checkpoint_every=2, entropy_coef_final=None, env={"max_steps": 20})
    train(TrainConfig(episodes=2, **config), cut, progress=False)
    RunDir(cut).final_path.unlink()

    result = run_study([variant], preset, tmp_path, progress=False, workers=1)
    assert RunDir(done).final_path.stat().st_mtime_ns == stamp  # the finished run was not rerun
    assert [r["episodes"] for r in result.runs] == [4, 4]
    resumed = RunDir(cut).read_metrics()
    assert [int(r["episode"]) for r in resumed] == [0, 1, 2, 3]
    unbroken = tmp_path / "unbroken"
    train(TrainConfig(episodes=4, **config), unbroken, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]  # noqa: E731
    assert strip(resumed) == strip(RunDir(unbroken).read_metrics())


def test_a_finished_run_with_the_same_settings_is_copied_from_another_study(tmp_path, monkeypatch):
    import qnav.trainer
    from qnav.study import COPIED_FROM

    preset = Preset(episodes=2, seeds=(0, 1), window=1, eval_limit=1, env={"max_steps": 15}, checkpoint_every=1)
    first = tmp_path / "first"
    run_study([Variant("NavA2C", {"model": "nava2c"})], preset, first, progress=False, workers=1)
    source = run_dir_for(first, Variant("NavA2C", {}), 0)
    # a run saved before a setting existed: the setting takes its default, which reproduces the old run
    saved = json.loads((source / "config.json").read_text())
    del saved["replay_window"]
    (source / "config.json").write_text(json.dumps(saved))
    unfinished = run_dir_for(first, Variant("NavA2C", {}), 1)
    RunDir(unfinished).final_path.unlink()  # seed 1 is not finished there: trained, not copied

    trained, train = [], qnav.trainer.train
    monkeypatch.setattr(
        qnav.trainer, "train", lambda config, run_dir, **kw: trained.append(run_dir) or train(config, run_dir, **kw)
    )
    same, other = Variant("same settings", {"model": "nava2c"}), Variant("other lr", {"model": "nava2c", "lr": 1e-3})
    second = tmp_path / "second"
    result = run_study([same, other], preset, second, progress=False, workers=1, reuse=[first])
    copied = run_dir_for(second, same, 0)
    assert sorted(map(str, trained)) == sorted(
        str(run_dir_for(second, v, s)) for v, s in [(same, 1), (other, 0), (other, 1)]
    )
    assert (copied / "metrics.csv").read_bytes() == (source / "metrics.csv").read_bytes()
    assert (copied / COPIED_FROM).read_text().strip() == str(source.resolve())
    # a copy of that copy still names the run that was trained
    third = tmp_path / "third"
    run_study([same], Preset(**{**preset.__dict__, "seeds": (0,)}), third, progress=False, workers=1, reuse=[second])
    assert (run_dir_for(third, same, 0) / COPIED_FROM).read_text().strip() == str(source.resolve())
    assert RunDir(copied).eval_path("test", limit=1).exists() and not (copied / RunDir.LOCK).exists()
    assert [r["episodes"] for r in result.runs] == [2, 2, 2, 2]
    # what makes the copy valid: the same settings train the same run in another study (wall time aside)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]  # noqa: E731
    retrained = run_dir_for(second, same, 1)
    assert strip(RunDir(retrained).read_metrics()) == strip(RunDir(unfinished).read_metrics())
    assert not (retrained / COPIED_FROM).exists()


def test_a_run_is_found_at_any_depth_under_another_studys_runs(tmp_path):
    """The yield-noise study keeps its runs as ``runs/<stage>/<variant>/seed<k>``: a study reusing its folder
    finds them there, and a run of another config or seed beside it is not taken."""
    import shutil

    from qnav.study.reuse import find_equal_run

    preset = Preset(episodes=1, seeds=(0,), window=1, eval_limit=1, env={"max_steps": 10})
    variant = Variant("NavA2C", {"model": "nava2c"})
    run_study([variant], preset, tmp_path / "first", progress=False, workers=1)
    source = run_dir_for(tmp_path / "first", variant, 0)
    config = json.loads((source / "config.json").read_text())
    nested = tmp_path / "yield" / "runs" / "main" / "nava2c" / "seed0"
    nested.parent.mkdir(parents=True)
    shutil.move(source, nested)
    other = nested.parent.parent / "other" / "seed0"  # another config, listed first
    shutil.copytree(nested, other)
    (other / "config.json").write_text(json.dumps({**config, "lr": config["lr"] * 2}))
    assert find_equal_run(config, [tmp_path / "yield"]) == nested
    assert find_equal_run({**config, "seed": 1}, [tmp_path / "yield"]) is None


def test_a_start_file_is_the_same_if_its_content_is(tmp_path):
    """same_config's init_from: two studies' start files of the same bytes are the same start, wherever
    they lie; other bytes, a missing file or a keyword against a file are not."""
    from qnav.config import TrainConfig
    from qnav.study import same_config

    a, b, c = (tmp_path / name / "start.pt" for name in ("a", "b", "c"))
    for path, content in ((a, b"weights"), (b, b"weights"), (c, b"others")):
        path.parent.mkdir()
        path.write_bytes(content)
    config = TrainConfig(model="nava2c", init_from=str(a)).to_dict()
    assert same_config({**config, "init_from": str(b)}, config)
    assert not same_config({**config, "init_from": str(c)}, config)
    assert not same_config({**config, "init_from": str(tmp_path / "gone.pt")}, config)
    assert not same_config({**config, "init_from": "yielding"}, config)
    assert not same_config({**config, "init_from": str(b), "lr": config["lr"] * 2}, config)


def test_a_run_trained_under_older_env_defaults_is_not_copied(tmp_path):
    from qnav.config import TrainConfig
    from qnav.study import same_config

    config = TrainConfig(model="nava2c", episodes=2).validate().to_dict()
    assert same_config(json.loads(json.dumps(config)), config)
    # before the training env defaults existed, a run saved env {} and drove with the env's own defaults;
    # TrainConfig would merge today's defaults into it, so only the env as written tells the two apart
    assert not same_config({**config, "env": {}}, config)
    assert not same_config({**config, "lr": 1e-3}, config)
    assert not same_config({**config, "no_such_setting": 1}, config)


def test_a_failed_or_lost_copy_leaves_no_half_copy(tmp_path, monkeypatch, capsys):
    import shutil

    from qnav.study import copy_equal_run

    preset = Preset(episodes=1, seeds=(0,), window=1, eval_limit=1, env={"max_steps": 10})
    variant = Variant("NavA2C", {"model": "nava2c"})
    run_study([variant], preset, tmp_path / "first", progress=False, workers=1)
    config = json.loads((run_dir_for(tmp_path / "first", variant, 0) / "config.json").read_text())
    target = tmp_path / "second" / "runs" / "nava2c" / "seed0"
    # a partial copy of a process that died is removed; one of a live process is left alone
    target.parent.mkdir(parents=True)
    dead = target.with_name(".seed0.copying-999999999-0000aaaa")
    live = target.with_name(f".seed0.copying-{os.getpid()}-0000bbbb")
    dead.mkdir()
    live.mkdir()
    copytree = shutil.copytree

    def full_disk(src, dst, *args, **kwargs):  # shutil.copytree calls itself for subfolders
        copytree(src, dst, *args, **kwargs)
        if Path(dst).name.startswith(".seed0.copying"):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(shutil, "copytree", full_disk)
    assert copy_equal_run(target, config, [tmp_path / "first"]) is None
    assert "training the run instead" in capsys.readouterr().err
    assert sorted(p.name for p in target.parent.iterdir()) == [live.name]  # no half copy, no run dir

    def another_study_wins(src, dst, *args, **kwargs):
        copytree(src, dst, *args, **kwargs)
        if Path(dst).name.startswith(".seed0.copying"):
            (target / "theirs").mkdir(parents=True)  # its rename landed while this copy was written

    monkeypatch.setattr(shutil, "copytree", another_study_wins)
    assert copy_equal_run(target, config, [tmp_path / "first"]) is None
    assert sorted(p.name for p in target.iterdir()) == ["theirs"]  # theirs is kept, this copy removed
    assert sorted(p.name for p in target.parent.iterdir()) == [live.name, "seed0"]
    assert capsys.readouterr().err == ""  # nothing went wrong: the run is there


@pytest.mark.parametrize("folder", ["missing", "no-runs"])
def test_reuse_that_is_no_study_folder_exits_2_with_one_line(tmp_path, capsys, folder):
    (tmp_path / "no-runs").mkdir()  # a folder, but not a study's (a typo'd path one level too deep, say)
    module = _load("noisy_training")
    argv = ["--preset", "smoke", "--out", str(tmp_path / "out"), "--reuse", str(tmp_path / folder), "--no-progress"]
    with pytest.raises(SystemExit) as exc:
        module.study_main(
            "noisy_training", module.PRESETS, module.noisy_training, tmp_path, argv, variants=module.VARIANTS
        )
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--reuse" in err[0] and folder in err[0], err
    assert not (tmp_path / "out").exists()


def test_reuse_for_a_study_without_runs_exits_2_with_one_line(tmp_path, capsys):
    (tmp_path / "other" / "runs").mkdir(parents=True)  # a valid study folder: the study is what is wrong
    from qnav.study import study_main

    def body(preset, out, args):  # a study that trains no runs (learnability, say): passes no variants
        raise AssertionError("the study ran")

    argv = ["--preset", "smoke", "--out", str(tmp_path / "out"), "--reuse", str(tmp_path / "other")]
    with pytest.raises(SystemExit) as exc:
        study_main("learnability", {"smoke": Preset(episodes=1, seeds=(0,), window=1)}, body, tmp_path, argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--reuse" in err[0] and "trains none" in err[0], err
    assert not (tmp_path / "out").exists()


def test_status_reads_where_a_study_stands_without_running_it(tmp_path, capsys):
    from qnav.config import TrainConfig
    from qnav.study import study_status
    from qnav.trainer import train

    module = _load("noisy_training")
    preset = module.PRESETS["smoke"]
    out = tmp_path / "study"
    argv = ["--preset", "smoke", "--out", str(out), "--status"]
    assert (
        module.study_main(
            "noisy_training", module.PRESETS, module.noisy_training, tmp_path, argv, variants=module.VARIANTS
        )
        == 0
    )
    assert not out.exists()  # nothing written
    assert "0 of 8 runs finished" in capsys.readouterr().out
    # NavA2C: seed 0 finished and evaluated, seed 1 interrupted after 2 episodes; the rest not started
    nava2c = module.VARIANTS[0]
    run_study([nava2c], dataclasses.replace(preset, seeds=(0,)), out, progress=False, workers=1)
    config = TrainConfig(**{**nava2c.config, "episodes": 2, "seed": 1, "checkpoint_every": 2, "env": preset.env})
    cut = RunDir(run_dir_for(out, nava2c, 1))
    train(config, cut.path, progress=False)
    # as a run of the preset's 3 episodes killed after its second: its config asks for 3
    cut.final_path.unlink()
    cut.write_config({**cut.read_config(), "episodes": preset.episodes})
    lines = study_status(module.VARIANTS, preset, out).splitlines()
    assert lines[1].split() == ["NavA2C", "1", "finished;", "in", "progress:", "seed", "1", "at", "episode", "2"]
    assert lines[2].endswith("0 finished; not started: seeds [0, 1]")
    assert lines[-1].strip() == "1 of 8 runs finished"
    # a folder that holds a run of another length (another preset's) is neither finished nor in progress
    cut.write_config({**cut.read_config(), "episodes": 500})
    line = study_status(module.VARIANTS, preset, out).splitlines()[1]
    assert line.endswith("1 finished; another run in the folder: seed 1 (500 episodes)"), line


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (pip install 'qnav[ray]')")
def test_ray_executor_runs_a_smoke_study(tmp_path):
    preset = Preset(episodes=2, seeds=(0, 1), window=1, eval_limit=1, env={"max_steps": 15}, checkpoint_every=1)
    variants = [Variant("NavA2C", {"model": "nava2c"})]
    result = run_study(variants, preset, tmp_path, executor="ray", workers=2, progress=False)
    assert [r["seed"] for r in result.runs] == [0, 1]
    assert all(r["episodes"] == 2 for r in result.runs)
    assert all(RunDir(run_dir_for(tmp_path, variants[0], s)).eval_path("test", limit=1).exists() for s in (0, 1))


def test_bad_study_arguments_exit_2(tmp_path, capsys):
    module = _load("noisy_training")
    with pytest.raises(SystemExit) as exc:
        module.study_main("noisy_training", module.PRESETS, module.noisy_training, tmp_path, ["--preset", "huge"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--preset" in err[0] and "quick" in err[0]


@pytest.mark.parametrize("out", ["file", "file/below", ""])
def test_study_out_that_is_no_folder_exits_2_with_one_line(tmp_path, capsys, out):
    # a file as --out was a FileExistsError traceback (issue 11, defect 9)
    (tmp_path / "file").write_text("not a folder")
    module = _load("noisy_training")
    argv = ["--preset", "smoke", "--out", str(tmp_path / out) if out else "", "--no-progress"]
    with pytest.raises(SystemExit) as exc:
        module.study_main("noisy_training", module.PRESETS, module.noisy_training, tmp_path, argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "Traceback" not in err[0], err
    assert (tmp_path / "file").read_text() == "not a folder" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_test_grid_evaluation_is_reused_only_with_the_same_settings(tmp_path, short_config):
    from qnav.study import evaluate_on_test_grid
    from qnav.trainer import train

    run = train(
        short_config(10, model="nava2c", episodes=1),
        tmp_path / "run",
        progress=False,
    )
    sampled = evaluate_on_test_grid(run, 2)
    saved = RunDir(run).eval_path("test", limit=2)
    stamp = saved.stat().st_mtime_ns
    # reused, not recomputed (json.dumps compares NaN time-to-goal as equal)
    assert json.dumps(evaluate_on_test_grid(run, 2)) == json.dumps(sampled) and saved.stat().st_mtime_ns == stamp
    greedy = evaluate_on_test_grid(run, 2, deterministic=True)  # its own file, not the sampled one
    assert RunDir(run).eval_path("test", deterministic=True, limit=2).exists() and saved.stat().st_mtime_ns == stamp
    assert greedy["episodes"] == 2
    assert evaluate_on_test_grid(run, 3)["episodes"] == 3  # another limit: evaluated again, its own file
    assert json.loads(RunDir(run).eval_path("test", limit=3).read_text())["limit"] == 3
    assert saved.stat().st_mtime_ns == stamp
    # a sampled evaluation saved before per-scene draws is evaluated again; a greedy one drew nothing, kept
    for path in (saved, RunDir(run).eval_path("test", deterministic=True, limit=2)):
        data = json.loads(path.read_text())
        del data["draws"]
        path.write_text(json.dumps(data))
    greedy_stamp = RunDir(run).eval_path("test", deterministic=True, limit=2).stat().st_mtime_ns
    evaluate_on_test_grid(run, 2)
    evaluate_on_test_grid(run, 2, deterministic=True)
    assert json.loads(saved.read_text())["draws"] == "per-scene"
    assert RunDir(run).eval_path("test", deterministic=True, limit=2).stat().st_mtime_ns == greedy_stamp


def test_a_saved_evaluation_is_not_reused_once_the_run_is_extended(tmp_path, short_config):
    # an extended run's test and greedy evaluations were reused from its shorter agent (the learning check's
    # 3000 -> 10000 episode candidates reported the 3000-episode metrics)
    from qnav.study import evaluate_on_test_grid, execute_run
    from qnav.trainer import train

    module = _load("learning_check")
    config = short_config(10, model="nava2c", episodes=1, entropy_coef=0.01, entropy_coef_final=0.01)
    run = train(config, tmp_path / "run", progress=False)
    evaluate_on_test_grid(run, 2)
    module.greedy_evaluation(run, "test", 2)
    short = RunDir(run).agent_sha256()
    for deterministic in (False, True):
        assert (
            json.loads(RunDir(run).eval_path("test", deterministic=deterministic, limit=2).read_text())["agent_sha256"]
            == short
        )
    execute_run(str(run), {**config.to_dict(), "episodes": 3}, 2)  # the study's extension
    longer = RunDir(run).agent_sha256()
    assert longer != short and RunDir(run).read_checkpoint(RunDir(run).final_path)["episode"] == 3
    # the sampled evaluation was made again by execute_run, the greedy one when next asked for
    assert RunDir(run).saved_eval("test", limit=2)["agent_sha256"] == longer
    assert RunDir(run).saved_eval("test", deterministic=True, limit=2) is None
    module.greedy_evaluation(run, "test", 2)
    assert RunDir(run).saved_eval("test", deterministic=True, limit=2)["agent_sha256"] == longer
    # an evaluation saved before evaluations named their agent is made again too
    path = RunDir(run).eval_path("test", limit=2)
    data = json.loads(path.read_text())
    del data["agent_sha256"]
    path.write_text(json.dumps(data))
    assert RunDir(run).saved_eval("test", limit=2) is None
    evaluate_on_test_grid(run, 2)
    assert json.loads(path.read_text())["agent_sha256"] == longer


def test_learning_check_rows_and_criterion():
    module = _load("learning_check")

    def metrics(goal, crash, near, ttg, yield_goal, yield_collision):
        split = {"yield_required": {"goal_rate_pct": yield_goal, "collision_rate_pct": yield_collision}}
        return {
            "goal_rate_pct": goal,
            "crash_rate_pct": crash,
            "near_miss_rate_pct": near,
            "time_to_goal_s": ttg,
            "split": split,
        }

    train, test = metrics(97.0, 3.0, 1.0, 12.0, 60.0, 40.0), metrics(80, 10.0, 2, 12.3, 0, 0)
    row = module.row_from("Nav-Q", 1, 500, train, test, "ppo")
    assert [row[c] for c in module.COLUMNS] == ["Nav-Q", "ppo", 1, 500, 97.0, 3.0, 60.0, 40.0, 80, 10.0, 2, 12.3]
    assert module.meets(row)  # every threshold is inclusive
    for key, worse in (("train_goal", 96.9), ("train_collision", 3.1), ("yield_goal", 59.9), ("test_crash", 10.1)):
        assert not module.meets({**row, key: worse}), key


def test_learning_check_late_training_counts_the_last_episodes():
    module = _load("learning_check")
    required = {(1.5, 30.0)}

    def row(speed, distance, goal, entropy, ev=""):
        return {
            "ped_speed": str(speed),
            "ped_distance": str(distance),
            "goal": str(goal),
            "entropy": str(entropy),
            "value_explained_variance": str(ev),
        }

    # 2 early rows outside the window, then 2 yield-required episodes (1 passed) and 3 others (2 passed);
    # the explained variance is the mean of the finite values in the window (a blank and a nan are skipped)
    rows = [row(1.5, 30.0, 1, 9.0, 9.0), row(1.0, 20.0, 0, 9.0, 9.0)]
    rows += [row(1.5, 30.0, 1, 0.2, 0.1), row(1.5, 30.0, 0, 0.4, "nan"), row(1.0, 20.0, 1, 0.6, 0.3)]
    rows += [row(1.0, 20.0, 0, 0.8), row(2.0, 30.0, 1, 1.0, -0.1)]
    late = module.late_training(rows, required, last=5)
    expected = {"yield_episodes": 2, "yield_goals": 1, "other_goal_pct": pytest.approx(200 / 3), "entropy": 0.6}
    assert late == {**expected, "explained_variance": pytest.approx(0.1)}
    assert np.isnan(module.late_training(rows[2:4], required)["other_goal_pct"])  # no other episode


def test_learning_check_best_window_by_hand():
    module = _load("learning_check")
    required = {(1.5, 30.0)}
    row = lambda speed, goal: {"ped_speed": str(speed), "ped_distance": "30.0", "goal": str(goal)}  # noqa: E731
    # windows of 4 ending at 4, 6, 8: yield-required passed 0/2, 1/2, 2/2 (others 2/2, 1/2, 0/2)
    rows = [row(1.5, 0), row(2.0, 1), row(1.5, 0), row(2.0, 1), row(1.5, 1), row(2.0, 0), row(1.5, 1), row(2.0, 0)]
    best = module.best_window(rows, required, window=4, step=2)
    assert best == {"start": 4, "end": 8, "yield_goal_pct": 100.0, "other_goal_pct": 0.0}
    # a tie on the yield-required rate goes to the larger share of the others
    rows += [row(1.5, 1), row(2.0, 1)]  # window 7-10: yield 2/2, others 1/2
    assert module.best_window(rows, required, window=4, step=2) == {
        "start": 6,
        "end": 10,
        "yield_goal_pct": 100.0,
        "other_goal_pct": 50.0,
    }
    short = module.best_window(rows[:3], required, window=4, step=2)  # fewer rows than a window: all of them
    assert short == {"start": 0, "end": 3, "yield_goal_pct": 0.0, "other_goal_pct": 100.0}
    # the stretch that ends at the last episode is compared even off the step grid (ends 4, 6, 8, 9)
    # episodes 5-8: yield-required 1/1, others 1/3, which beats episodes 4-7 (2/2, 0/2) on the tie-break
    last = rows[:8] + [row(2.0, 1)]
    assert module.best_window(last, required, window=4, step=2) == {
        "start": 5,
        "end": 9,
        "yield_goal_pct": 100.0,
        "other_goal_pct": pytest.approx(100 / 3),
    }


def test_learning_check_crashes_by_region_by_hand():
    module = _load("learning_check")
    train = [(0.6, 0.0), (2.0, 40.0), (1.0, 20.0)]  # ranges: speed 0.6-2.0, distance 0-40, both ends inside

    def e(speed, distance, collision):
        return {"ped_speed": speed, "ped_distance": distance, "collision": collision}

    episodes = [e(0.6, 40.0, True), e(2.0, 0.0, False), e(2.1, 20.0, True), e(0.25, 20.0, False)]
    episodes += [e(1.0, 40.75, True), e(1.0, 49.75, True), e(2.85, 49.75, False)]
    regions = module.crashes_by_region(episodes, train)
    assert regions == {"inside": (1, 2), "faster": (1, 2), "later": (2, 2), "both": (0, 1)}
    line = module.region_line("Nav-Q", 3, regions)
    assert line == (
        "| Nav-Q | 3 | 1 of 2 (50.0 %) | 1 of 2 (50.0 %) | 2 of 2 (100.0 %) | 0 of 1 (0.0 %) | 4 of 7 (57.1 %) |"
    )
    assert "| - |" in module.region_line("Nav-Q", 3, {**regions, "both": (0, 0)})  # no scene there


def test_learning_check_affine_explained_variance():
    module = _load("learning_check")
    rng = np.random.default_rng(0)
    features = rng.normal(size=(4000, 3))
    signal = features @ np.array([0.5, -2.0, 1.0]) + 3.0
    assert module.affine_explained_variance(features, signal) == pytest.approx(1.0, abs=1e-12)
    # signal + independent noise of equal variance: EV = Var(signal) / (Var(signal) + Var(noise)) = 1/2,
    # within a few sampling standard errors (about 0.01 at N = 4000)
    noisy = signal + rng.normal(scale=signal.std(), size=len(signal))
    assert module.affine_explained_variance(features, noisy) == pytest.approx(0.5, abs=0.05)
    # unrelated features explain only chance: about k / N
    assert module.affine_explained_variance(rng.normal(size=(4000, 3)), noisy) < 0.01


def test_learning_check_agent_copy_is_small_and_evaluable(tmp_path):
    from qnav.cli import main

    module = _load("learning_check")
    run = tmp_path / "run"
    flags = ["train", "--model", "nava2c", "--episodes", "2", "--env", "max_steps=10", "--no-progress"]
    assert main([*flags, "--out", str(run)]) == 0
    copy = tmp_path / "agents" / "nava2c-seed0"
    module.copy_agent(run, copy)
    assert sorted(p.name for p in copy.iterdir()) == ["config.json", "final.pt"]
    assert (copy / "final.pt").stat().st_size < (run / "final.pt").stat().st_size  # no optimizer state
    assert main(["eval", str(copy), "--limit", "2", "--deterministic"]) == 0
    assert main(["eval", str(run), "--limit", "2", "--deterministic"]) == 0
    ours = json.loads((copy / "eval_test_deterministic_limit2.json").read_text())["episodes"]
    theirs = json.loads((run / "eval_test_deterministic_limit2.json").read_text())["episodes"]
    assert ours == theirs


def test_learning_check_critic_probe_is_reused_only_for_the_same_agent(tmp_path, monkeypatch):
    import qnav.factory
    from qnav.cli import main

    module = _load("learning_check")
    run = tmp_path / "run"
    flags = ["train", "--model", "nava2c", "--episodes", "2", "--env", "max_steps=10", "--no-progress"]
    assert main([*flags, "--out", str(run)]) == 0
    probe = module.critic_probe(run, episodes=2)
    saved = run / "critic_probe_2_seed0.json"
    assert json.loads(saved.read_text())["agent_sha256"] == RunDir(run).agent_sha256()

    def no_agent(*args, **kwargs):
        raise AssertionError("probed again")

    monkeypatch.setattr(qnav.factory, "load_agent", no_agent)
    assert module.critic_probe(run, episodes=2) == probe  # the same agent: the saved probe
    with pytest.raises(AssertionError, match="probed again"):
        module.critic_probe(run, episodes=3)  # other settings: a new probe
    saved.write_text(json.dumps({**json.loads(saved.read_text()), "agent_sha256": "another agent"}))
    with pytest.raises(AssertionError, match="probed again"):
        module.critic_probe(run, episodes=2)
    saved.write_text("{garbled")
    with pytest.raises(AssertionError, match="probed again"):
        module.critic_probe(run, episodes=2)


def test_learning_check_agent_choices_are_the_snapshot_before_the_decay_and_the_mean_of_the_last(
    tmp_path, short_config
):
    import torch

    from qnav.trainer import train

    module = _load("learning_check")
    settings = dict(model="nava2c", episodes=12, num_envs=2, snapshot_every=2, lr_final=0.0, lr_decay_start=0.5)
    run = train(short_config(6, **settings), tmp_path / "run", progress=False)
    assert RunDir(run).snapshot_episodes() == [2, 4, 6, 8, 10, 12]
    folders = module.choice_folders(run)
    assert list(folders) == list(module.CHOICES) and folders["final"] == run
    # the decay starts at 0.5 x 11 = 5.5: the last snapshot at or before it is episode 4's
    assert folders["before decay"].name == "episode_000004"
    snapshot = RunDir(run).read_checkpoint(RunDir(run).snapshot_path(4))["agent"]
    before = torch.load(folders["before decay"] / "final.pt", weights_only=True)["agent"]
    assert all(torch.equal(before[k], snapshot[k]) for k in snapshot)
    # the mean of the last 5 snapshots (episodes 4-12), entry by entry
    states = [RunDir(run).read_checkpoint(RunDir(run).snapshot_path(e))["agent"] for e in (4, 6, 8, 10, 12)]
    mean = torch.load(folders["mean of the last 5 snapshots"] / "final.pt", weights_only=True)["agent"]
    key = next(k for k, v in mean.items() if v.is_floating_point() and v.numel() > 1)
    assert torch.allclose(mean[key], sum(s[key] for s in states) / 5, atol=1e-7)
    assert not torch.equal(mean[key], states[-1][key])
    for folder in folders.values():  # each is an agent the criterion can evaluate
        assert module.greedy_evaluation(folder, "test", 2)["episodes"] == 2
    assert module.choice_folders(run) == folders  # made once
    constant = train(short_config(6, **{**settings, "lr_final": None}), tmp_path / "constant", progress=False)
    with pytest.raises(ValueError, match="learning-rate decay"):
        module.choice_folders(constant)


def test_learning_check_choice_lines_count_and_pair_with_the_final_agent():
    module = _load("learning_check")
    final, before, mean = module.CHOICES
    met = {"Nav-Q": {final: [True, False, False, True], before: [True, True, True, True], mean: [False] * 4}}
    lines = module.choice_lines(met)
    assert lines[2].startswith("| Nav-Q | final | 2 of 4 |") and lines[2].endswith("| - |")
    assert "| 4 of 4 |" in lines[3] and lines[3].endswith("| 2, 0, 0.50 |")  # gained 2, lost 0: binomial p 0.5
    assert "| 0 of 4 |" in lines[4] and lines[4].endswith("| 0, 2, 0.50 |")


def test_learning_check_twin_lines_pair_by_seed_by_hand(tmp_path):
    module = _load("learning_check")
    base = {"train_goal": 99.0, "train_collision": 1.0, "yield_goal": 90.0, "test_near_miss": 2.0}
    # seeds 0-2 in both; seed 3 only in the twin, so it is left out. Criterion: the twin meets it on all three,
    # mine on none (test crashes 11-13 % > 10 %); all six yield. Test crash differences 11-8, 12-10, 13-10.
    mine = {s: {**base, "test_crash": c} for s, c in zip((0, 1, 2), (11.0, 12.0, 13.0), strict=True)}
    twin = {s: {**base, "test_crash": c} for s, c in zip((0, 1, 2, 3), (8.0, 10.0, 10.0, 0.0), strict=True)}
    lines = module.twin_lines(mine, twin, "noisy", "exact")
    assert lines[0].startswith("| outcome (3 paired seeds) |")
    criterion, yields = lines[2].split(" | "), lines[3].split(" | ")
    assert criterion[1:3] == ["0 of 3", "3 of 3"] and criterion[3].startswith("-1.00 [")
    assert criterion[6] == "0 / 3, 0.25 |"  # McNemar: 3 discordant pairs, all the twin's: 2 x 1/8
    assert yields[1:3] == ["3 of 3", "3 of 3"] and yields[3].startswith("+0.00 [") and yields[6] == "0 / 0, 1.00 |"
    crash = next(line for line in lines if line.startswith("| test crash %"))
    # differences 3, 2, 3: mean 8/3, sd 1/sqrt(3), half-width t(0.975, 2) sd / sqrt(3) = 4.3027 / 3
    half = 4.302653 / 3
    assert crash == f"| test crash % | 12.00 | 9.33 | +2.67 [{8 / 3 - half:+.2f}, {8 / 3 + half:+.2f}] |"
    assert module.twin_lines(mine, {7: twin[0]}, "noisy", "exact")[0].startswith("No seed of noisy")
    # the section reads the twin preset's summary.csv beside the preset's own folder
    folder = tmp_path / "learning_check-rate"
    folder.mkdir()
    row = {c: 0 for c in module.COLUMNS} | base | {"model": "Nav-Q", "algo": "ppo", "seed": 0, "test_crash": 8.0}
    with open(folder / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*module.COLUMNS, "criterion"])
        writer.writeheader()
        writer.writerow({**row, "criterion": True})
        writer.writerow({**row, "seed": "-", "model": "scripted", "criterion": "reference"})
    assert module.read_summary_rows(folder / "summary.csv", "Nav-Q")[0]["test_crash"] == 8.0
    rows = [{**mine[0], "model": "Nav-Q noisy", "seed": 0}]
    section = module.twin_section("rate-noisy", rows, tmp_path / "learning_check-rate-noisy")
    assert "| criterion met | 0 of 1 | 1 of 1 |" in "\n".join(section)
    assert module.twin_section("rate", rows, tmp_path / "learning_check-rate") == []


def test_run_summary_averages_the_critic_diagnostics(tmp_path):
    from qnav.rundir import METRICS
    from qnav.study import read_run, summarise_run

    run = RunDir(tmp_path / "run")
    run.write_config({})
    run.start_metrics(keep_episodes=0)
    # one update without diagnostics (an empty cell, as a run with them off writes) is left out of the mean
    for i, (rmse, cos) in enumerate([(0.1, 0.9), (0.3, 0.7), ("", "")]):
        run.append_metrics({**dict.fromkeys(METRICS, 0), "episode": i, "value_rmse": rmse, "grad_cos_hidden": cos})
    summary = summarise_run(read_run(run.path), window=1)
    assert summary["value_rmse"] == pytest.approx(0.2)
    assert summary["grad_cos_hidden"] == pytest.approx(0.8)


@pytest.fixture(scope="module")
def budget_smoke(tmp_path_factory):
    """The hardware-budget study's smoke preset, run once for the tests below."""
    module = _load("hardware_budget")
    out = tmp_path_factory.mktemp("hardware_budget")
    argv = ["--preset", "smoke", "--out", str(out), "--no-progress", "--workers", "1"]
    assert module.study_main("hardware_budget", module.PRESETS, module.hardware_budget, STUDIES / "results", argv) == 0
    return module, out


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_hardware_budget_smoke_writes_every_variant(budget_smoke):
    module, out = budget_smoke
    for f in ["runs.csv", "summary.csv", "summary.md", "budget_runs.csv", "budget_summary.csv"]:
        assert (out / f).stat().st_size > 0, f
    for f in ["pareto_qpu_hours.png", "return_vs_qpu_hours.png", "return_vs_episodes.png"]:
        assert (out / f).stat().st_size > 0, f
    preset = module.PRESETS["smoke"]
    assert len(module.VARIANTS) == 12  # 3 gradient estimators x 4 mitigations
    runs = _csv(out / "budget_runs.csv")
    assert [r["variant"] for r in runs] == [v.name for v in module.VARIANTS for _ in preset.seeds]
    summary = (out / "summary.md").read_text()
    assert "## Finding" in summary and "Most learning per QPU hour" in summary
    for variant in module.VARIANTS:
        assert variant.name in summary
    for r in runs:  # the gain is final minus initial return, here the last and the first episode's
        returns = [float(m["return"]) for m in RunDir(run_dir_for(out, _variant(module, r), 0)).read_metrics()]
        assert float(r["gain"]) == pytest.approx(returns[-1] - returns[0])
        assert float(r["gain_per_qpu_hour"]) == pytest.approx(float(r["gain"]) / float(r["qpu_hours"]))


def _variant(module, row):
    return next(v for v in module.VARIANTS if v.name == row["variant"])


@pytest.mark.slow
def test_hardware_budget_qpu_hours_match_the_cost_model(budget_smoke):
    """A run's QPU hours from its recorded shots equal qnav.hardware.budget's estimate for episodes of
    the same lengths (circuits counted there by a counting engine on the trainer's update) and the
    trainer's own est_qpu_seconds; ZNE's three folded batches in one job per update by hand from the
    circuit report."""
    from qnav import QIDEP
    from qnav.backends.qpu_time import JOB_OVERHEAD_SECONDS, circuit_report
    from qnav.hardware import budget

    module, out = budget_smoke
    runs = {r["variant"]: r for r in _csv(out / "budget_runs.csv")}
    report = circuit_report(QIDEP(2, 1, 6), "FakeManilaV2")
    for name, method in (("parameter-shift, none", "parameter-shift"), ("SPSA K=1, none", "spsa")):
        metrics = RunDir(run_dir_for(out, _variant(module, runs[name]), 0)).read_metrics()
        expected = sum(
            budget("FakeManilaV2", shots=1000, episodes=1, steps=int(m["steps"]), diff_methods=(method,))["rows"][0][
                "qpu_seconds"
            ]
            for m in metrics
        )
        assert float(runs[name]["qpu_hours"]) == pytest.approx(expected / 3600, rel=1e-12)
    metrics = RunDir(run_dir_for(out, _variant(module, runs["parameter-shift, zne"]), 0)).read_metrics()
    expected = 0.0
    for m in metrics:
        circuits = 21 * int(m["steps"])  # 1 + 2 S per input, S = 10 angles; one batch per scale factor
        assert int(m["circuits"]) == 3 * circuits
        expected += JOB_OVERHEAD_SECONDS  # the three batches are one engine call, one job
        for scale in (1, 3, 5):
            t_exec = report.rep_delay_seconds + scale * report.gate_seconds + report.measure_seconds
            expected += circuits * 1000 * t_exec
    assert float(runs["parameter-shift, zne"]["qpu_hours"]) == pytest.approx(expected / 3600, rel=1e-12)
    trainer = sum(float(m["est_qpu_seconds"]) for m in metrics)  # what the run itself logged
    assert float(runs["parameter-shift, zne"]["qpu_hours"]) == pytest.approx(trainer / 3600, rel=1e-12)
    # readout mitigation from the snapshot's model costs nothing extra
    assert runs["parameter-shift, readout"]["qpu_hours"] == runs["parameter-shift, none"]["qpu_hours"]
    with pytest.raises(ValueError, match="equal batches"):
        module.qpu_seconds_per_episode(RunDir(run_dir_for(out, module.VARIANTS[2], 0)).read_config(), [1000])


@pytest.mark.slow
def test_hardware_budget_return_at_equal_qpu_time(budget_smoke):
    module, out = budget_smoke
    runs = {r["variant"]: r for r in _csv(out / "budget_runs.csv")}
    cheapest = min(runs.values(), key=lambda r: float(r["qpu_hours"]))
    returns = [float(m["return"]) for m in RunDir(run_dir_for(out, _variant(module, cheapest), 0)).read_metrics()]
    assert float(cheapest["return_at_budget"]) == pytest.approx(returns[-1])  # window 1: the last return
    assert np.isnan(float(runs["parameter-shift, zne"]["return_at_budget"]))  # its first episode costs more
    hours = np.array([1.0, 2.0, 3.0])
    assert module.return_at_budget(hours, [0.0, 1.0, 2.0], 1, 2.5) == 1.0
    assert module.return_at_budget(hours, [0.0, 1.0, 2.0], 2, 3.0) == 1.5
    assert np.isnan(module.return_at_budget(hours, [0.0, 1.0, 2.0], 1, 0.5))


def test_pareto_front_by_hand():
    module = _load("hardware_budget")
    points = [(1.0, 1.0, "a"), (2.0, 2.0, "b"), (3.0, 1.5, "c"), (0.5, 0.0, "d"), (2.0, 2.0, "e"), (1.0, 0.5, "f")]
    # c is dominated by b (cheaper and better), f by a (as cheap, worse); b and e tie and both stay
    assert module.pareto_front(points) == ["d", "a", "b", "e"]


def test_learning_check_rates_come_with_wilson_intervals():
    module = _load("learning_check")
    met = {"train_goal": 98.0, "train_collision": 2.0, "yield_goal": 90.0, "test_crash": 5.0}
    rows = [{"model": "A", **met}] * 18 + [{"model": "A", **met, "yield_goal": 0.0}] * 2
    lines = module.rate_lines(rows, {"A": 20, "B": 10})
    # 18 of 20: Wilson 95 % (z = 1.96): centre (18 + 1.92) / 23.84, half 1.96 / 23.84 sqrt(18 * 2 / 20 + 0.96)
    assert lines[2] == "| A | 20 of 20 | 18 | 0.90 | 0.70-0.97 |"
    assert lines[3] == "| B | 0 of 10 | - | - | - |"


def test_learning_check_presets_name_their_variants():
    module = _load("learning_check")
    assert [v.name for v in module.variants_for("quick")] == ["NavA2C", "Nav-Q", "Nav-Q noisy"]
    names = [v.name for v in module.variants_for("candidates")]
    assert names == ["NavA2C PPO", "NavA2C PPO + shaping", "NavA2C A2C + shaping"]
    assert module.variants_for("screen") == module.variants_for("candidates")
    assert module.PRESETS["candidates"].seeds == tuple(range(10)) and module.PRESETS["rate"].seeds == tuple(range(20))
    for name in module.PRESETS:  # every variant of every preset is a valid configuration
        for variant in module.variants_for(name):
            module.study_config(variant, module.PRESETS[name], 0)


def test_learning_check_variant_trains_only_the_named_variants(tmp_path, monkeypatch, capsys):
    module = _load("learning_check")
    trained = []
    monkeypatch.setattr(module, "train_runs", lambda variants, *args: trained.append([v.name for v in variants]))
    argv = ["--preset", "candidates", "--out", str(tmp_path), "--no-progress"]
    # nothing trained (train_runs is a stand-in), so the summary step answers that no run has finished
    assert module.main([*argv, "--variant", "NavA2C PPO", "--variant", "NavA2C A2C + shaping"]) == 2
    assert trained == [["NavA2C PPO", "NavA2C A2C + shaping"]]
    capsys.readouterr()
    assert module.main([*argv, "--variant", "NavA2C"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'NavA2C'" in err and "NavA2C PPO + shaping" in err, err
    assert trained == [["NavA2C PPO", "NavA2C A2C + shaping"]]


def test_learning_check_screen_writes_its_results_beside_the_candidates(tmp_path, monkeypatch):
    # the screen trains the candidates' first 3000 episodes in their run folders; its summary must not
    # overwrite the candidates' (10,000 episodes) at the folder's root
    module = _load("learning_check")
    seen = []
    monkeypatch.setattr(module, "train_runs", lambda *args: None)

    def finished(variants, preset, out, results):
        seen.append((out, results))
        return module.StudyResult(out, [], {}, [], []), {}

    monkeypatch.setattr(module, "finished_result", finished)
    for preset in ("screen", "candidates"):
        assert module.main(["--preset", preset, "--out", str(tmp_path), "--no-progress"]) == 2  # nothing finished
    assert seen == [(tmp_path, tmp_path / "screen"), (tmp_path, tmp_path)]


def test_the_annealed_preset_forks_where_its_schedule_leaves_the_ppo_candidates():
    # its forks continue the PPO candidates' runs from their episode-8008 snapshots (RunDir.fork): the annealed
    # learning rate must equal the constant one at every episode before, and differ soon after
    from qnav.config import ConfigError, TrainConfig
    from qnav.study import study_config

    module = _load("learning_check")
    folder, name, episode = module.FORKS["annealed"]
    preset = module.PRESETS["annealed"]
    source = next(v for v in module.variants_for(folder) if v.name == name)
    (annealed,) = module.variants_for("annealed")
    old = TrainConfig.from_dict(study_config(source, module.PRESETS[folder], 3))
    new = TrainConfig.from_dict(study_config(annealed, preset, 3))
    new.check_resume(old, episode)  # accepted
    with pytest.raises(ConfigError, match="the learning rate of episode 8010, which the run has already played"):
        new.check_resume(old, episode + 16)
    assert new.lr_at(episode + 16) < old.lr_at(episode + 16) and new.lr_at(preset.episodes - 1) == 0.0
