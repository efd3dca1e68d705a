"""PPO (qnav.ppo): the loss against a hand computation, the one-epoch update against A2C's gradient, the
epoch and minibatch schedule, and what a PPO update costs the quantum backend against A2C's."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from qnav import a2c, ppo
from qnav.config import TrainConfig
from qnav.factory import make_env
from qnav.rollout import Batch, Episode
from qnav.trainer import TrainState


def test_ppo_loss_against_a_hand_computation():
    logits = torch.tensor([[0.2, -0.1, 0.0], [1.0, 0.5, -0.5], [0.0, 0.0, 0.3], [-0.4, 0.2, 0.1]], dtype=torch.float64)
    actions = torch.tensor([0, 1, 2, 0])
    ratios = torch.tensor([1.0, 1.5, 0.5, 1.1], dtype=torch.float64)
    log_probs = torch.log_softmax(logits, -1)[torch.arange(4), actions]
    old_log_probs = log_probs - ratios.log()
    advantages = torch.tensor([0.5, 1.0, -2.0, -0.3], dtype=torch.float64)
    values = torch.tensor([0.1, -0.2, 0.4, 1.5], dtype=torch.float64)
    targets = torch.tensor([0.0, 0.5, -1.0, 0.2], dtype=torch.float64)
    old_values = torch.zeros(4, dtype=torch.float64)
    loss, parts = ppo.ppo_loss(
        logits, values, actions, old_log_probs, advantages, targets, old_values,
        clip_range=0.2, clip_range_vf=0.3, value_coef=0.5, entropy_coef=0.01,
    )  # fmt: skip
    # surrogate min(r A, clip(r, 0.8, 1.2) A): 0.5; min(1.5, 1.2) = 1.2; min(-1.0, -1.6) = -1.6; -0.33
    policy = -(0.5 + 1.2 - 1.6 - 0.33) / 4
    # smooth L1 (Huber, delta 1) of v - R: 0.1 -> 0.005, -0.7 -> 0.245, 1.4 -> 0.9, 1.3 -> 0.8; of the clipped
    # values 0 + clip(v, -0.3, 0.3) - R = 0.1, -0.7, 1.3, 0.1 -> 0.005, 0.245, 0.8, 0.005; the larger of each
    value = (0.005 + 0.245 + 0.9 + 0.8) / 4
    p = np.exp(logits.numpy()) / np.exp(logits.numpy()).sum(1, keepdims=True)
    entropy = float(-(p * np.log(p)).sum(1).mean())
    assert parts["policy_loss"] == pytest.approx(policy, abs=1e-12)
    assert parts["value_loss"] == pytest.approx(value, abs=1e-12)
    assert parts["entropy"] == pytest.approx(entropy, abs=1e-12)
    assert float(loss) == pytest.approx(policy + 0.5 * value - 0.01 * entropy, abs=1e-12)
    kl = [0.0, 0.5 - math.log(1.5), -0.5 - math.log(0.5), 0.1 - math.log(1.1)]
    assert parts["approx_kl"] == pytest.approx(sum(kl) / 4, abs=1e-12)
    assert parts["clip_fraction"] == 0.5  # steps 1 and 2 lie outside 1 +- 0.2
    # without value clipping the value loss is A2C's (the plain smooth-L1 mean)
    _, plain = ppo.ppo_loss(
        logits, values, actions, old_log_probs, advantages, targets, old_values,
        clip_range=0.2, clip_range_vf=None, value_coef=0.5, entropy_coef=0.01,
    )  # fmt: skip
    assert plain["value_loss"] == pytest.approx((0.005 + 0.245 + 0.9 + 0.8) / 4, abs=1e-12)
    # the clipped steps pass no policy gradient: only the entropy bonus moves their logits
    logits.requires_grad_(True)
    ppo.ppo_loss(
        logits, values, actions, old_log_probs, advantages, targets, old_values,
        clip_range=0.2, clip_range_vf=None, value_coef=0.5, entropy_coef=0.0,
    )[0].backward()  # fmt: skip
    assert logits.grad[1].abs().max() == 0 and logits.grad[2].abs().max() == 0
    assert logits.grad[0].abs().max() > 0 and logits.grad[3].abs().max() > 0


def _batch(env, episodes: int, steps: int, seed: int = 0, dtype=torch.float64) -> Batch:
    """``episodes`` episodes of ``steps`` random observations, actions and rewards (equal lengths)."""
    g = torch.Generator().manual_seed(seed)
    grid, scalars = env.observation_space["grid"].shape, env.observation_space["scalars"].shape[0]
    rollouts = [
        Episode(
            torch.rand((steps, *grid), generator=g, dtype=dtype),
            torch.rand((steps, scalars), generator=g, dtype=dtype) * 2 - 1,
            torch.randint(0, 3, (steps,), generator=g),
            (torch.rand(steps, generator=g) - 0.5) * 0.2,
            {"goal_reached": False, "collision": False},
            False,
        )
        for _ in range(episodes)
    ]
    return Batch(0, rollouts, [0] * episodes, [(1.0, 10.0)] * episodes, list(range(episodes)))


class GradientRecorder(torch.optim.SGD):
    """An optimizer that records the gradient of every step and leaves the weights alone."""

    def __init__(self, params):
        self.params_list = list(params)
        super().__init__(self.params_list, lr=0.0)
        self.grads = []

    def step(self, closure=None):
        self.grads.append([p.grad.detach().clone() for p in self.params_list])


def _state(config: TrainConfig, dtype=torch.float64):
    env = make_env(config)
    state = TrainState.start(config, env)
    state.agent.to(dtype)
    state.optimizer = GradientRecorder(state.agent.parameters())
    return state, env


@pytest.mark.parametrize("model", ["nava2c", "navq"])
@pytest.mark.parametrize("gae_lambda", [None, 0.95])
def test_one_epoch_one_minibatch_is_an_a2c_step_with_normalised_advantages(model, gae_lambda):
    """K = 1 and one minibatch: the ratio is exactly 1, so the clipped surrogate's gradient is the policy
    gradient; the update's gradient must be A2C's (the mean of the episodes' a2c_loss, as qnav.a2c.update
    forms it; equal lengths make that the mean over steps) with the advantages normalised over the batch."""
    config = TrainConfig(
        model=model, algo="ppo", ppo_epochs=1, ppo_minibatches=1, num_envs=3, gae_lambda=gae_lambda,
        entropy_coef=0.01, entropy_coef_final=0.01, env={"max_steps": 10},
    ).validate()  # fmt: skip
    state, env = _state(config)
    batch = _batch(env, 3, 7)
    moments = copy.deepcopy(state.moments)
    ppo.update(batch, state)
    (got,) = state.optimizer.grads

    agent = state.agent  # unchanged by the recorder
    agent.zero_grad()
    logits, h = agent.unroll_episodes([e.grids for e in batch.episodes], [e.scalars for e in batch.episodes])
    values = agent.critic(h).squeeze(1)
    pieces = [
        a2c.advantages_and_targets(e.rewards, v.detach(), config, moments)
        for e, v in zip(batch.episodes, values.split(batch.lengths), strict=True)
    ]
    advantages = torch.cat([p[0] for p in pieces])
    normalised = (advantages - advantages.mean()) / (advantages.std(unbiased=True) + 1e-8)
    losses = [
        a2c.a2c_loss(lg, v, e.actions, a, t[1], value_coef=config.value_coef, entropy_coef=0.01)[0]
        for lg, v, e, a, t in zip(
            logits.split(7), values.split(7), batch.episodes, normalised.split(7), pieces, strict=True
        )
    ]
    torch.stack(losses).mean().backward()
    want = [p.grad for p in agent.parameters()]
    assert len(got) == len(want)
    assert sum(float(g.norm()) for g in want) > 1e-3  # a real gradient, not zeros
    for g, w in zip(got, want, strict=True):
        assert float((g - w).abs().max()) <= 1e-10
    env.close()


def test_epochs_minibatches_and_the_kl_stop():
    config = TrainConfig(
        model="nava2c", algo="ppo", ppo_epochs=3, ppo_minibatches=2, num_envs=5, lr=1e-3, env={"max_steps": 10}
    ).validate()
    env = make_env(config)
    batch = _batch(env, 5, 6, dtype=torch.float32)
    state = TrainState.start(config, env)
    before = copy.deepcopy(state.agent.state_dict())
    losses = ppo.update(batch, state)
    assert losses.columns["ppo_steps"] == 6  # 3 epochs x 2 minibatches
    assert all(set(p) == {"policy_loss", "value_loss", "entropy"} for p in losses.episodes)
    assert losses.columns["approx_kl"] > 0  # the last steps ran with a moved policy
    # the minibatches of an epoch partition the episodes, and a resumed run draws the same ones
    rng = np.random.default_rng([0, 4, 0])
    parts = ppo.minibatches(5, 2, rng)
    assert sorted(np.concatenate(parts).tolist()) == [0, 1, 2, 3, 4] and [len(p) for p in parts] == [3, 2]
    again = ppo.minibatches(5, 2, np.random.default_rng([0, 4, 0]))
    assert all((a == b).all() for a, b in zip(parts, again, strict=True))
    # a tiny target KL: the first epoch runs whole, then no other
    stopped = TrainState.start(TrainConfig(**{**config.to_dict(), "target_kl": 1e-12}).validate(), env)
    stopped.agent.load_state_dict(before)
    assert ppo.update(batch, stopped).columns["ppo_steps"] == 2
    env.close()


def test_a_ppo_update_runs_k_times_a2cs_circuits_plus_the_old_policy_pass():
    """Parameter-shift on the exact backend counts its circuits: each PPO epoch runs the forward and the
    gradient circuits of every step (in minibatch calls), as A2C's one update does, and the old-policy
    replay runs one forward circuit per step."""
    common = dict(model="navq", diff_method="parameter-shift", num_envs=4, env={"max_steps": 10})
    a2c_config = TrainConfig(**common).validate()
    ppo_config = TrainConfig(**common, algo="ppo", ppo_epochs=3, ppo_minibatches=2).validate()
    env = make_env(a2c_config)
    batch = _batch(env, 4, 5, dtype=torch.float32)
    counts = {}
    for name, config, step in (("a2c", a2c_config, a2c.update), ("ppo", ppo_config, ppo.update)):
        state = TrainState.start(config, env)
        calls = state.backend.stats.calls
        step(batch, state)
        counts[name] = (state.backend.stats.circuits, state.backend.stats.calls - calls)
    steps = sum(batch.lengths)
    assert counts["ppo"][0] == 3 * counts["a2c"][0] + steps
    assert counts["a2c"][0] > steps  # the gradient's circuits are in both
    env.close()
