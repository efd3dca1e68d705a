"""Scene sampling: uniform keeps the old stream; ``failures`` replays failed scenes at the stated rate;
``plr`` replays by the recent failure rate and staleness, as prioritized level replay does."""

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


def test_plr_draws_from_the_score_and_staleness_mixture():
    """Empirical draw frequencies against the mixture computed by hand from the recorded outcomes."""
    n, fraction, rho, draws = 6, 0.6, 0.2, 40_000
    sampler = SceneSampler(n, np.random.default_rng(4), "plr", fraction, replay_window=3, replay_staleness=rho)
    # scene: outcomes in play order (True = goal); scene 5 is never played
    history = [(0, False), (1, True), (2, False), (0, True), (3, True), (2, False), (4, False), (0, False)]
    for index, goal in history:
        sampler.record(index, goal)
    # failure rates over the last 3 attempts: s0 = 2/3, s1 = 0, s2 = 1, s3 = 0, s4 = 1
    score = np.array([2 / 3, 0, 1, 0, 1, 0])
    # records since the latest attempt (8 records in all): scene 0 at 8, 1 at 2, 2 at 6, 3 at 5, 4 at 7
    staleness = np.array([0, 6, 2, 3, 1, 0])
    replay = (1 - rho) * score / score.sum() + rho * staleness / staleness.sum()
    np.testing.assert_allclose(sampler.replay_probabilities(), replay, rtol=1e-12)
    expected = fraction * replay + (1 - fraction) / n
    picks = np.bincount([sampler.draw() for _ in range(draws)], minlength=n) / draws
    # each frequency within 5 binomial standard errors
    assert np.all(np.abs(picks - expected) < 5 * np.sqrt(expected * (1 - expected) / draws))


def test_plr_keeps_a_scene_until_its_recent_attempts_are_passed():
    """Unlike ``failures``, one goal does not drop a scene: its score is the failure rate over the window."""
    sampler = SceneSampler(5, np.random.default_rng(6), "plr", 1.0, replay_window=3, replay_staleness=0.0)
    assert sampler.replay_probabilities() is None  # nothing failed yet: uniform draws
    assert len({sampler.draw() for _ in range(200)}) == 5
    sampler.record(3, goal=False)
    sampler.record(3, goal=True)
    assert {sampler.draw() for _ in range(50)} == {3}  # the failures mode would replay nothing now
    sampler.record(1, goal=False)
    np.testing.assert_allclose(sampler.scores()[[1, 3]], [1.0, 0.5])
    np.testing.assert_allclose(sampler.replay_probabilities(), [0, 2 / 3, 0, 1 / 3, 0])
    sampler.record(3, goal=True)
    sampler.record(3, goal=True)  # the window now holds goal, goal, goal: the failure has left it
    assert sampler.scores()[3] == 0
    assert {sampler.draw() for _ in range(50)} == {1}


def test_plr_state_round_trip():
    sampler = SceneSampler(10, np.random.default_rng(2), "plr", 0.5, replay_window=2)
    for index, goal in [(4, False), (4, True), (7, False), (1, True)]:
        sampler.record(index, goal)
    twin = SceneSampler(10, np.random.default_rng(99), "plr", 0.5, replay_window=2)
    twin.load_state_dict(sampler.state_dict())
    assert [sampler.draw() for _ in range(30)] == [twin.draw() for _ in range(30)]
    np.testing.assert_array_equal(twin.replay_probabilities(), sampler.replay_probabilities())


@pytest.mark.parametrize(
    "bad",
    [
        dict(mode="prioritised"),
        dict(failure_fraction=1.5),
        dict(replay_window=0),
        dict(replay_window=2.5),
        dict(replay_staleness=-0.1),
    ],
)
def test_bad_sampler_settings(bad):
    with pytest.raises(ValueError, match="prioritised|failure_fraction|replay_window|replay_staleness"):
        SceneSampler(10, np.random.default_rng(0), **bad)


def test_failure_fraction_needs_failures_mode(capsys, tmp_path):
    with pytest.raises(ConfigError, match="failure_fraction applies to scene_sampling 'failures'"):
        TrainConfig(failure_fraction=0.2).validate()
    TrainConfig(scene_sampling="failures", failure_fraction=0.2).validate()
    TrainConfig(scene_sampling="plr", failure_fraction=0.2, replay_window=8, replay_staleness=0.3).validate()
    for name, value in [("replay_window", 8), ("replay_staleness", 0.3)]:
        with pytest.raises(ConfigError, match=f"{name} applies to scene_sampling 'plr' only, not 'failures'"):
            TrainConfig(scene_sampling="failures", **{name: value}).validate()
    assert main(["train", "--failure-fraction", "0.2", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def _scenes(run):
    with open(run / "metrics.csv") as f:
        return [((float(r["ped_speed"]), float(r["ped_distance"])), int(r["goal"])) for r in csv.DictReader(f)]


@pytest.mark.parametrize("mode", ["failures", "plr"])
def test_trainer_draws_through_the_sampler_and_resumes_it(tmp_path, mode):
    """The scenes in metrics.csv are what a sampler fed the logged outcomes draws, and a run stopped
    and resumed (the sampler's memory in the checkpoint) plays the same scenes as an unbroken one."""
    from qnav.factory import make_env
    from qnav.trainer import scene_list

    flags = ["--model", "nava2c", "--seed", "2", "--no-progress", "--env", "max_steps=10", "--checkpoint-every", "2"]
    flags += ["--scene-sampling", mode, "--failure-fraction", "0.7", "--entropy-coef-final", "0.001"]
    assert main(["train", *flags, "--episodes", "12", "--out", str(tmp_path / "unbroken")]) == 0
    assert main(["train", *flags, "--episodes", "6", "--out", str(tmp_path / "broken")]) == 0
    assert main(["train", *flags, "--episodes", "12", "--out", str(tmp_path / "broken"), "--resume"]) == 0
    played = _scenes(tmp_path / "unbroken")
    assert _scenes(tmp_path / "broken") == played

    config = TrainConfig(model="nava2c", seed=2, env={"max_steps": 10}, scene_sampling=mode, failure_fraction=0.7)
    scenes = scene_list(make_env(config))
    seed = np.random.SeedSequence([2, 1]).generate_state(2)[1]  # the trainer's scene stream
    sampler = SceneSampler(len(scenes), np.random.default_rng(int(seed)), mode, 0.7)
    for scene, goal in played:
        index = sampler.draw()
        assert scenes[index] == pytest.approx(scene)
        sampler.record(index, bool(goal))
    # 10 decisions never reach the goal, so replays of earlier scenes must show up
    assert len({s for s, _ in played}) < len(played)
