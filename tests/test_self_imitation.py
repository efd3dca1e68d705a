"""Self-imitation (qnav.self_imitation): the loss against the paper's formula written out by hand, the
buffer's keeping and prioritised drawing, the replay of a kept episode from its seed and actions, and
the trainer: the buffer acts from the second update on, checkpoints and refuses bad settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnav.cli import main
from qnav.config import ConfigError, TrainConfig
from qnav.self_imitation import (
    ADVANTAGE_CLIP,
    NLOGP_CLIP,
    PRIORITY_EXPONENT,
    VALUE_WEIGHT,
    SelfImitationBuffer,
    StoredEpisode,
    sil_loss,
)


def test_loss_is_the_papers_formula_and_only_pulls_values_up():
    """L = mean_t[min(-log pi, 5) * min((R - V)_+, 1) + 0.01 / 2 * (R - V)_+^2], by hand in numpy; its
    gradient moves V only where the return beat it, and the priority is the largest clipped advantage."""
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.0, 0.0, 0.0], [-9.0, 1.0, 3.0], [0.5, -0.5, 0.0]])
    actions = torch.tensor([1, 2, 0, 0])
    targets = torch.tensor([1.5, -0.2, 3.0, 0.1])
    values = torch.tensor([0.4, 0.3, 0.2, 0.05], requires_grad=True)
    loss, priority = sil_loss(logits, values, actions, targets)

    lg = logits.numpy().astype(float)
    log_pi = lg[np.arange(4), actions.numpy()] - np.log(np.exp(lg).sum(axis=1))
    gap = targets.numpy() - values.detach().numpy()
    plus = np.maximum(gap, 0.0)
    expected = np.mean(np.minimum(-log_pi, NLOGP_CLIP) * np.minimum(plus, ADVANTAGE_CLIP) + VALUE_WEIGHT / 2 * plus**2)
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-6)
    assert -log_pi[2] > NLOGP_CLIP  # the third step exercises the -log pi clip, the first the advantage clip
    assert priority == pytest.approx(min(plus.max(), ADVANTAGE_CLIP)) and plus.max() > ADVANTAGE_CLIP
    _, unclipped = sil_loss(logits, values, actions, targets, priority_clip=None)
    assert unclipped == pytest.approx(plus.max())  # the gap of the third step, 2.8

    loss.backward()
    grad = values.grad.numpy()
    assert grad[1] == 0.0  # R < V: the critic is not pulled down
    np.testing.assert_allclose(grad, -VALUE_WEIGHT * plus / 4, rtol=1e-6)  # the policy term is detached from V


def _episode(priority, scene=0):
    return StoredEpisode(scene, 7, [0, 1], [0.1, 0.05], priority)


def test_buffer_keeps_the_highest_priorities_and_skips_zero():
    buf = SelfImitationBuffer(3)
    for i, p in enumerate([0.5, 0.0, 0.2, 0.9]):
        buf.add(_episode(p, scene=i))
    assert [e.scene for e in buf.episodes] == [0, 2, 3]  # priority 0 never enters
    buf.add(_episode(0.3, scene=4))  # full: replaces the lowest (0.2)
    buf.add(_episode(0.1, scene=5))  # lower than every kept one: not kept
    assert sorted(e.scene for e in buf.episodes) == [0, 3, 4]

    buf.set_priority(0, 0.0)  # an episode whose priority fell to zero is not drawn
    rng = np.random.default_rng(0)
    assert all(0 not in buf.sample(2, rng) for _ in range(50))
    assert len(buf.sample(5, rng)) == 2 and sorted(buf.sample(5, rng)) == [1, 2]

    again = SelfImitationBuffer(1)
    again.load_state_dict(buf.state_dict())
    assert again.capacity == 3 and again.state_dict() == buf.state_dict()
    with pytest.raises(ValueError, match="capacity 0 must be an integer >= 1"):
        SelfImitationBuffer(0)


def test_a_full_buffer_keeps_its_episodes_when_a_newcomer_only_ties_the_lowest():
    """By hand: a newcomer enters a full buffer only by beating the lowest priority strictly. At the clip
    of 1 most episodes tie, and a tie must not churn the buffer (the kept episode stays)."""
    buf = SelfImitationBuffer(2)
    buf.add(_episode(ADVANTAGE_CLIP, scene=0))
    buf.add(_episode(0.4, scene=1))
    buf.add(_episode(0.4, scene=2))  # ties the lowest (scene 1): not kept
    assert [e.scene for e in buf.episodes] == [0, 1]
    buf.add(_episode(0.4 + 1e-9, scene=3))  # beats it: replaces it in its place
    assert [e.scene for e in buf.episodes] == [0, 3]
    full = SelfImitationBuffer(3)
    for scene in range(6):  # every episode at the clip
        full.add(_episode(ADVANTAGE_CLIP, scene=scene))
    assert [e.scene for e in full.episodes] == [0, 1, 2]


def test_draws_follow_priority_to_the_power_alpha():
    """Single draws land on each episode with probability p**0.6 / sum(p**0.6): each frequency within
    4 binomial standard errors."""
    priorities = [1.0, 0.5, 0.1, 0.02]
    buf = SelfImitationBuffer(8)
    for p in priorities:
        buf.add(_episode(p))
    rng = np.random.default_rng(3)
    n = 20_000
    counts = np.bincount([buf.sample(1, rng)[0] for _ in range(n)], minlength=4)
    w = np.array(priorities) ** PRIORITY_EXPONENT
    expected = w / w.sum()
    se = np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(counts / n - expected) < 4 * se), (counts / n, expected)
    # against drawing proportional to p itself, the first episode's share would differ by > 30 standard errors
    assert abs(priorities[0] / sum(priorities) - expected[0]) > 30 * se[0]


def test_a_kept_episode_plays_again_exactly_from_its_seed_and_actions(short_config):
    from qnav.factory import make_agent, make_env
    from qnav.rollout import collect_episode, replay_actions

    config = short_config(30, model="nava2c")
    env = make_env(config)
    agent = make_agent(config, env)
    scene = (1.5, 20.0)
    played = collect_episode(env, agent, scene, torch.Generator().manual_seed(5), seed=11)
    env.reset(seed=99)  # the env's state before the replay must not matter
    again = replay_actions(make_env(config), scene, 11, played.actions.tolist())
    assert torch.equal(again.grids, played.grids) and torch.equal(again.scalars, played.scalars)
    assert torch.equal(again.rewards, played.rewards) and again.info["goal_reached"] == played.info["goal_reached"]
    n = len(played.actions)
    with pytest.raises(ValueError, match=rf"ended at step {n - 1} of {n - 1}$"):  # goes on after its last action
        replay_actions(env, scene, 11, played.actions.tolist()[:-1])
    with pytest.raises(ValueError, match=rf"ended at step {n} of {n + 1}$"):  # ends before its last action
        replay_actions(env, scene, 11, played.actions.tolist() + [0])


# What the rollout decides: equal bit for bit when two runs play with the same weights.
EPISODE_COLUMNS = ("episode", "return", "steps", "goal", "collision", "near_miss", "ped_speed", "ped_distance")
# Columns computed by the update's forward pass. In the second update of a self-imitation run that pass
# also holds the replayed episodes: the CNN and LSTM then run on a larger batch, and oneDNN's float32
# kernels may sum in another order for another batch size (seen: entropy and policy_loss 1e-7 relative
# apart on some machines). The code promises the same episodes, and these losses to float32 rounding.
LOSS_COLUMNS = ("entropy", "policy_loss", "value_loss", "value_explained_variance")


def _assert_same_episodes(rows, expected):
    """The same episodes (every column the rollout decides, exactly) and the same losses to 1e-5 relative."""
    assert len(rows) == len(expected)
    for row, want in zip(rows, expected, strict=True):
        assert [row[k] for k in EPISODE_COLUMNS] == [want[k] for k in EPISODE_COLUMNS]
        for key in LOSS_COLUMNS:
            assert float(row[key]) == pytest.approx(float(want[key]), rel=1e-5, nan_ok=True), key


def test_self_imitation_acts_through_the_buffer_from_the_second_update(tmp_path, read_metrics, short_config):
    """The first update has an empty buffer, so it equals plain A2C; the second replays the first
    update's episodes, so it changes the weights and the third update's episodes differ. The buffer is
    in the checkpoint, with each kept episode's stored returns."""
    flags = ["train", "--model", "nava2c", "--seed", "1", "--episodes", "9", "--num-envs", "3", "--no-progress"]
    flags += ["--env", "max_steps=20", "--checkpoint-every", "3"]
    assert main([*flags, "--out", str(tmp_path / "a2c")]) == 0
    assert main([*flags, "--sil-coef", "1", "--sil-batch", "3", "--out", str(tmp_path / "sil")]) == 0
    a2c, sil = (
        read_metrics(tmp_path / "a2c", drop=["wall_seconds"]),
        read_metrics(tmp_path / "sil", drop=["wall_seconds"]),
    )
    assert sil[:3] == a2c[:3]  # the first update: the same computation, bit for bit
    _assert_same_episodes(sil[3:6], a2c[3:6])  # the second update's episodes, played with the same weights
    assert sil[6:] != a2c[6:]

    from qnav.factory import make_env
    from qnav.rollout import replay_actions
    from qnav.trainer import scene_list

    # each kept episode is one of the run's: its seed names the episode, whose metrics row has its scene,
    # steps and return; its stored returns are the discounted returns-to-go of its replayed rewards
    state = torch.load(tmp_path / "sil" / "checkpoint.pt", weights_only=True)
    kept = state["self_imitation"]["episodes"]
    assert 0 < len(kept) <= 9 and state["self_imitation"]["capacity"] == 512
    config = short_config(20, model="nava2c", seed=1)
    env = make_env(config)
    scenes = scene_list(env)
    for scene, seed, actions, returns, priority in kept:
        row = sil[seed - config.seed * 1_000_003]
        assert (float(row["ped_speed"]), float(row["ped_distance"])) == pytest.approx(scenes[scene])
        assert int(row["steps"]) == len(actions) == len(returns) and 0 < priority <= ADVANTAGE_CLIP
        rewards = replay_actions(env, scenes[scene], seed, actions).rewards.double().numpy()
        assert float(row["return"]) == pytest.approx(rewards.sum(), rel=1e-6)
        by_hand = [sum(config.gamma**k * r for k, r in enumerate(rewards[t:])) for t in range(len(rewards))]
        np.testing.assert_allclose(returns, np.maximum(by_hand, config.return_floor), rtol=1e-5, atol=1e-7)

    # unclipped priorities (--sil-priority-clip none): the same first update, and gaps above the clip kept
    assert (
        main(
            [*flags, "--sil-coef", "1", "--sil-batch", "3", "--sil-priority-clip", "none", "--out", str(tmp_path / "u")]
        )
        == 0
    )
    unclipped_rows = read_metrics(tmp_path / "u", drop=["wall_seconds"])
    assert unclipped_rows[:3] == a2c[:3]
    _assert_same_episodes(unclipped_rows[3:6], a2c[3:6])
    unclipped = torch.load(tmp_path / "u" / "checkpoint.pt", weights_only=True)["self_imitation"]["episodes"]
    assert max(e[4] for e in unclipped) > ADVANTAGE_CLIP


def test_bad_self_imitation_settings_are_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match="sil_batch applies only with sil_coef above 0"):
        TrainConfig(sil_batch=4).validate()
    with pytest.raises(ConfigError, match="sil_coef needs Monte Carlo returns"):
        TrainConfig(sil_coef=1.0, gae_lambda=0.9).validate()
    with pytest.raises(ConfigError, match="sil_priority_clip applies only with sil_coef above 0"):
        TrainConfig(sil_priority_clip=None).validate()
    TrainConfig(sil_coef=0.5, sil_batch=4, sil_capacity=64, sil_priority_clip=None).validate()
    bad = (["--sil-capacity", "8"], ["--sil-coef", "-1"], ["--sil-coef", "1", "--gae-lambda", "0.9"])
    for args in (*bad, ["--sil-coef", "1", "--sil-priority-clip", "0"]):
        assert main(["train", *args, "--out", str(tmp_path / "x"), "--no-progress"]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
        assert not (tmp_path / "x").exists()


def test_the_critic_diagnostics_describe_the_updates_own_episodes(tmp_path, read_metrics):
    """With replays in the same critic call, the diagnostic columns still describe the update's own
    episodes: on the exact backend the values equal the noiseless twin's and the gradients agree
    (cosine 1) in the updates that replay, and the explained variance is the plain A2C run's in the
    first two updates (the second replays, but its own episodes and values are plain A2C's)."""
    flags = ["train", "--seed", "3", "--episodes", "6", "--num-envs", "2", "--no-progress", "--env", "max_steps=12"]
    assert main([*flags, "--out", str(tmp_path / "a2c")]) == 0
    assert main([*flags, "--sil-coef", "1", "--sil-batch", "2", "--out", str(tmp_path / "sil")]) == 0
    a2c, sil = (
        read_metrics(tmp_path / "a2c", drop=["wall_seconds"]),
        read_metrics(tmp_path / "sil", drop=["wall_seconds"]),
    )
    assert [r["value_explained_variance"] for r in sil[:2]] == [r["value_explained_variance"] for r in a2c[:2]]
    _assert_same_episodes(sil[2:4], a2c[2:4])  # the second update replays: its own values to float32 rounding
    for row in sil[2:]:
        assert float(row["value_rmse"]) < 1e-6
        assert float(row["grad_cos_hidden"]) == pytest.approx(1, abs=1e-6)
