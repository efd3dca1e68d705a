"""Scene sampling: uniform keeps the old stream; ``failures`` replays failed scenes at the stated rate."""

import csv

import numpy as np
import pytest

from qnav.cli import main
from qnav.config import ConfigError, TrainConfig
from qnav.scene_sampling import SceneSampler


def test_uniform_is_the_generators_own_stream():
    sampler = SceneSampler(615, np.random.default_rng(3))
    sampler.record(5, goal=False)  # outcomes do not change a uniform draw
    reference = np.random.default_rng(3)
    assert [sampler.draw() for _ in range(200)] == [int(reference.integers(615)) for _ in range(200)]


def test_failures_replay_at_the_stated_rate():
    n, failed, fraction, draws = 50, (3, 7, 11), 0.3, 20_000
    sampler = SceneSampler(n, np.random.default_rng(0), "failures", fraction)
    for index in range(n):
        sampler.record(index, goal=index not in failed)
    picks = np.array([sampler.draw() for _ in range(draws)])
    # P(failed scene) = f + (1 - f) |F| / n; the tolerance is 5 binomial standard errors
    p = fraction + (1 - fraction) * len(failed) / n
    observed = np.isin(picks, failed).mean()
    assert abs(observed - p) < 5 * np.sqrt(p * (1 - p) / draws)
    # within the failed set the replay is uniform, and every scene stays reachable
    counts = np.bincount(picks, minlength=n)
    assert counts.min() > 0
    assert max(counts[list(failed)]) - min(counts[list(failed)]) < 6 * np.sqrt(draws * p / len(failed))


def test_failures_without_a_failed_scene_draw_uniformly_and_a_goal_clears_a_scene():
    sampler = SceneSampler(4, np.random.default_rng(1), "failures", 1.0)
    assert len({sampler.draw() for _ in range(200)}) == 4
    sampler.record(2, goal=False)
    assert {sampler.draw() for _ in range(50)} == {2}
    sampler.record(2, goal=True)
    assert len({sampler.draw() for _ in range(200)}) == 4


def test_state_round_trip_and_old_checkpoints():
    sampler = SceneSampler(10, np.random.default_rng(2), "failures", 0.5)
    sampler.record(4, goal=False)
    twin = SceneSampler(10, np.random.default_rng(99), "failures", 0.5)
    twin.load_state_dict(sampler.state_dict())
    assert [sampler.draw() for _ in range(30)] == [twin.draw() for _ in range(30)]
    old = SceneSampler(10, np.random.default_rng(99))
    old.load_state_dict(np.random.default_rng(2).bit_generator.state)  # a pre-sampler checkpoint: the bare rng
    assert old.draw() == int(np.random.default_rng(2).integers(10))


@pytest.mark.parametrize("bad", [dict(mode="prioritised"), dict(failure_fraction=1.5)])
def test_bad_sampler_settings(bad):
    with pytest.raises(ValueError, match="prioritised|failure_fraction"):
        SceneSampler(10, np.random.default_rng(0), **bad)


def test_failure_fraction_needs_failures_mode(capsys, tmp_path):
    with pytest.raises(ConfigError, match="failure_fraction applies to scene_sampling 'failures'"):
        TrainConfig(failure_fraction=0.2).validate()
    TrainConfig(scene_sampling="failures", failure_fraction=0.2).validate()
    assert main(["train", "--failure-fraction", "0.2", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def _scenes(run):
    with open(run / "metrics.csv") as f:
        return [((float(r["ped_speed"]), float(r["ped_distance"])), int(r["goal"])) for r in csv.DictReader(f)]


def test_trainer_draws_through_the_sampler_and_resumes_it(tmp_path):
    """The scenes in metrics.csv are what a sampler fed the logged outcomes draws, and a run stopped
    and resumed (the sampler's memory in the checkpoint) plays the same scenes as an unbroken one."""
    from qnav.factory import make_env
    from qnav.trainer import scene_list

    flags = ["--model", "nava2c", "--seed", "2", "--no-progress", "--env", "max_steps=10", "--checkpoint-every", "2"]
    flags += ["--scene-sampling", "failures", "--failure-fraction", "0.7", "--entropy-coef-final", "0.001"]
    assert main(["train", *flags, "--episodes", "12", "--out", str(tmp_path / "unbroken")]) == 0
    assert main(["train", *flags, "--episodes", "6", "--out", str(tmp_path / "broken")]) == 0
    assert main(["train", *flags, "--episodes", "12", "--out", str(tmp_path / "broken"), "--resume"]) == 0
    played = _scenes(tmp_path / "unbroken")
    assert _scenes(tmp_path / "broken") == played

    config = TrainConfig(model="nava2c", seed=2, env={"max_steps": 10}, scene_sampling="failures", failure_fraction=0.7)
    scenes = scene_list(make_env(config))
    seed = np.random.SeedSequence([2, 1]).generate_state(2)[1]  # the trainer's scene stream
    sampler = SceneSampler(len(scenes), np.random.default_rng(int(seed)), "failures", 0.7)
    for scene, goal in played:
        index = sampler.draw()
        assert scenes[index] == pytest.approx(scene)
        sampler.record(index, bool(goal))
    # 10 decisions never reach the goal, so replays of earlier scenes must show up
    assert len({s for s, _ in played}) < len(played)
