"""A start from demonstrations (qnav.demonstrations): the recorded episodes are the driver's, pretraining
makes the actor act as the driver and the critic predict its returns, and a run starts RL from there."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnav.a2c import clamped_returns
from qnav.config import TrainConfig
from qnav.demonstrations import demonstrations, driver_episode, pretrain, value_targets
from qnav.envs import yielding
from qnav.factory import make_env
from qnav.rollout import replay_actions
from qnav.rundir import RunDir
from qnav.trainer import TrainState, train

# the learning check's env with a 2 x 3 training grid (speeds 1.0, 1.9; distances 0, 17, 34 m; the cruise
# collides at 1.9 m/s, 34 m: a yield)
GRID = {"ped_speed": [1.0, 1.9, 0.9], "ped_distance": [0.0, 34.0, 17.0]}  # (start, stop, step): 2 x 3 scenes
ENV = {"policy_frequency": 2, "max_steps": 50, "speed_step_kmh": 10.0, "ped_speed_channel": True, "train_grid": GRID}


@pytest.fixture(scope="module")
def demos():
    config = TrainConfig(model="nava2c", env=ENV, init_from="yielding", gamma=0.904).validate()
    env = make_env(config)
    yield config, env, demonstrations(config, batch=4)  # two chunks of scenes
    env.close()


def test_demonstrations_are_the_drivers_episodes_on_every_training_scene(demos):
    """Played on the batched simulation; the highway-env scene gives the same episodes, step by step."""
    config, env, episodes = demos
    assert len(episodes) == 6 and all(e.info["goal_reached"] for e in episodes)  # the driver passes them all
    scenes = [(float(e.info["ped_speed"]), float(e.info["ped_distance"])) for e in episodes]
    assert scenes == env.train_scenes()
    slow = [len(e.actions) for e in episodes]
    assert slow[5] > min(slow) + 2  # it yields at 1.9 m/s, 34 m (a longer episode)
    driver = yielding(env.config)  # one driver plays the scenes one after the other: it resets itself
    for k, (episode, scene) in enumerate(zip(episodes, scenes, strict=True)):
        reference = driver_episode(env, driver, scene, k)
        assert reference.actions.tolist() == episode.actions.tolist(), scene
        assert torch.equal(reference.grids, episode.grids) and torch.equal(reference.scalars, episode.scalars)
        assert torch.equal(reference.rewards, episode.rewards) and np.array_equal(reference.states, episode.states)
        assert reference.info["goal_reached"] == episode.info["goal_reached"]
    # and the env replayed with the demonstration's actions gives it again
    again = replay_actions(env, scenes[5], 0, episodes[5].actions.tolist())
    assert torch.equal(again.grids, episodes[5].grids) and torch.equal(again.rewards, episodes[5].rewards)


def test_pretraining_clones_the_driver_and_fits_its_returns(demos):
    config, env, episodes = demos
    config = TrainConfig(**{**config.to_dict(), "bc_epochs": 250}).validate()
    state = TrainState.start(config, env)
    actions = torch.cat([e.actions for e in episodes])
    with torch.no_grad():
        before = agree(state.agent, episodes, actions)
    report = pretrain(state, episodes)
    assert state.moments.count == sum(len(e.actions) for e in episodes)  # the returns joined the moments
    with torch.no_grad():
        after = agree(state.agent, episodes, actions)
        _, h = state.agent.unroll_episodes([e.grids for e in episodes], [e.scalars for e in episodes])
        values = state.agent.critic(h).squeeze(1).double()
    targets = torch.cat([value_targets(e.rewards, config, state.moments) for e in episodes])
    explained = 1 - float((targets - values).var() / targets.var())
    assert report["accuracy"] == pytest.approx(after)
    assert after >= 0.97 and after > before  # the greedy actor takes the driver's action at almost every step
    assert explained > 0.9, explained  # the critic predicts the driver's (normalised) returns
    # Monte Carlo targets are the normalised clamped returns, as RL's value targets
    r = clamped_returns(episodes[0].rewards, config).double()
    expected = (r - state.moments.mean) / (state.moments.std + 1e-8)
    assert torch.allclose(value_targets(episodes[0].rewards, config, state.moments), expected)


def agree(agent, episodes, actions) -> float:
    logits, _ = agent.unroll_episodes([e.grids for e in episodes], [e.scalars for e in episodes])
    return float((logits.argmax(-1) == actions).double().mean())


def test_a_run_from_demonstrations_keeps_the_pretrained_agent_and_resumes_after_it(tmp_path):
    settings = dict(model="nava2c", env=ENV, init_from="yielding", bc_epochs=2, gamma=0.904, checkpoint_every=2)
    config = TrainConfig(**settings, episodes=2, snapshot_every=100).validate()
    train(config, tmp_path / "run", progress=False)
    run = RunDir(tmp_path / "run")
    pretrained = run.read_checkpoint(run.snapshot_path(0))
    assert pretrained["episode"] == 0 and pretrained["return_moments"]["count"] > 0  # after pretraining
    # a fresh run of the same config starts from the same pretrained state (deterministic)
    twin = TrainConfig(**settings, episodes=2, snapshot_every=100).validate()
    train(twin, tmp_path / "twin", progress=False)
    other = RunDir(tmp_path / "twin").read_checkpoint(RunDir(tmp_path / "twin").snapshot_path(0))
    assert all(torch.equal(other["agent"][k], v) for k, v in pretrained["agent"].items())
    # resuming does not pretrain again: the extended run continues from its checkpoint
    longer = TrainConfig(**settings, episodes=3, snapshot_every=100).validate()
    train(longer, tmp_path / "run", resume=True, progress=False)
    assert [int(r["episode"]) for r in run.read_metrics()] == [0, 1, 2]
    assert all(
        torch.equal(run.read_checkpoint(run.snapshot_path(0))["agent"][k], v) for k, v in pretrained["agent"].items()
    )
