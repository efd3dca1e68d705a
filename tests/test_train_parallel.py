"""Synchronous parallel A2C (``num_envs`` > 1): the lockstep rollout, the batched replay and the
update on N episodes, each against a plain one-episode-at-a-time implementation written here."""

import csv

import pytest
import torch

from qnav.cli import main
from qnav.config import TrainConfig
from qnav.envs.pedestrian_crossing import ACCELERATE, DECELERATE
from qnav.factory import make_agent, make_env
from qnav.rollout import collect_episodes


def _reference_rollout(envs, agent, scenes, generator, seeds):
    """The lockstep rollout written plainly: every env keeps its own LSTM state and runs the actor on a
    batch of one; at each step the envs still playing act in scene order, one multinomial draw each."""
    obs = [
        env.reset(seed=s, options={"ped_speed": sc[0], "ped_distance": sc[1]})[0]
        for env, sc, s in zip(envs, scenes, seeds, strict=True)
    ]
    states = [agent.initial_state(1) for _ in scenes]
    out = [{"grids": [], "actions": [], "rewards": [], "done": False} for _ in scenes]
    with torch.no_grad():
        while not all(o["done"] for o in out):
            for i, env in enumerate(envs):
                if out[i]["done"]:
                    continue
                grid = torch.from_numpy(obs[i]["grid"])[None]
                logits, _, states[i] = agent.step(grid, torch.from_numpy(obs[i]["scalars"])[None], states[i])
                action = int(torch.multinomial(torch.softmax(logits[0], -1), 1, generator=generator))
                out[i]["grids"].append(grid)
                out[i]["actions"].append(action)
                obs[i], reward, terminated, truncated, _ = env.step(action)
                out[i]["rewards"].append(reward)
                out[i]["done"] = terminated or truncated
    return out


def test_lockstep_rollout_equals_playing_each_env_on_its_own():
    # three envs whose episodes end at different steps (their own max_steps), so that finished envs
    # drop out of the batch while the others go on
    config = TrainConfig(model="nava2c", seed=7)
    agent = make_agent(config, make_env(config))
    scenes, seeds = [(1.2, 20.0), (0.8, 10.0), (1.6, 30.0)], [11, 12, 13]
    limits = [9, 17, 4]

    def envs():
        return [make_env(TrainConfig(model="nava2c", env={"max_steps": n})) for n in limits]

    episodes = collect_episodes(envs(), agent, scenes, seeds, generator=torch.Generator().manual_seed(3))
    reference = _reference_rollout(envs(), agent, scenes, torch.Generator().manual_seed(3), seeds)
    assert [len(e.actions) for e in episodes] == limits
    for episode, ref in zip(episodes, reference, strict=True):
        assert episode.actions.tolist() == ref["actions"]
        assert torch.equal(episode.rewards, torch.tensor(ref["rewards"], dtype=torch.float32))
        assert torch.equal(episode.grids, torch.cat(ref["grids"]))
    assert len({tuple(e.actions.tolist()) for e in episodes}) == 3  # the draws are not all alike
    with pytest.raises(ValueError, match="one seed and one env per scene"):
        collect_episodes(envs()[:2], agent, scenes, seeds, generator=torch.Generator())


def test_lockstep_rollout_with_a_generator_per_scene_equals_each_scene_played_alone():
    # evaluation's draws: each scene from its own generator, so a scene's episode is the same beside others
    config = TrainConfig(model="nava2c", seed=7)
    agent = make_agent(config, make_env(config))
    scenes, seeds = [(1.2, 20.0), (0.8, 10.0), (1.6, 30.0), (1.2, 20.0)], [11, 12, 13, 14]
    limits = [9, 17, 4, 12]

    def env(n):
        return make_env(TrainConfig(model="nava2c", env={"max_steps": n}))

    generators = [torch.Generator().manual_seed(s) for s in seeds]
    episodes = collect_episodes([env(n) for n in limits], agent, scenes, seeds, generators=generators)
    for episode, scene, seed, n in zip(episodes, scenes, seeds, limits, strict=True):
        (alone,) = _reference_rollout([env(n)], agent, [scene], torch.Generator().manual_seed(seed), [seed])
        assert episode.actions.tolist() == alone["actions"]
        assert torch.equal(episode.rewards, torch.tensor(alone["rewards"], dtype=torch.float32))
    assert episodes[0].actions.tolist()[:9] != episodes[3].actions.tolist()[:9]  # same scene, other generator
    with pytest.raises(ValueError, match="one generator per scene"):
        collect_episodes([env(n) for n in limits], agent, scenes, seeds, generators=generators[:3])
    # which stream is meant is said by the keyword, never guessed from the argument's type
    with pytest.raises(ValueError, match="not both"):
        collect_episodes([env(n) for n in limits], agent, scenes, seeds, generator=generators[0], generators=generators)
    with pytest.raises(TypeError, match="generators= takes one per scene"):
        collect_episodes([env(n) for n in limits], agent, scenes, seeds, generator=generators)
    with pytest.raises(ValueError, match="sampled actions need"):
        collect_episodes([env(n) for n in limits], agent, scenes, seeds)


class _ScriptedActions:
    """An agent stand-in for the rollout: row ``i`` of the first batch plays ``scripts[i]``, one action per
    step. Its LSTM state is (scene index, step), which the rollout cuts down as envs finish."""

    def __init__(self, scripts):
        self.scripts = scripts

    def initial_state(self, batch):
        return torch.arange(batch, dtype=torch.float64)[:, None], torch.zeros(batch, 1, dtype=torch.float64)

    def step(self, grid, scalars, state):
        rows, t = state
        actions = [self.scripts[int(i)][int(k)] for i, k in zip(rows[:, 0], t[:, 0], strict=True)]
        logits = torch.nn.functional.one_hot(torch.tensor(actions), 3).float() * 10.0
        return logits, None, (rows, t + 1)


def _brake_for_the_pedestrian(env, scene, brake_at):
    """Drive ``scene`` with the env's state in view: accelerate, decelerate once the pedestrian is within
    ``brake_at`` m ahead and still on or left of the lane centre, accelerate again once it has crossed or
    is passed. The actions and each step's ``near_miss`` flag."""
    env.reset(seed=0, options={"ped_speed": scene[0], "ped_distance": scene[1]})
    actions, flags, done = [], [], False
    while not done:
        ahead = env.pedestrian.position[0] - env.vehicle.position[0]
        clear = env.pedestrian.position[1] > 1.0 or ahead < -3.0
        actions.append(ACCELERATE if ahead > brake_at or clear else DECELERATE)
        *_, terminated, truncated, info = env.step(actions[-1])
        flags.append(info["near_miss"])
        done = terminated or truncated
    return actions, flags, info


def test_an_episode_near_misses_if_any_step_did_in_lockstep_as_in_replay():
    """An episode's ``near_miss`` is whether any of its steps was one, not its last step's flag. Three
    scripted drives, checked step by step: braking late for the pedestrian (a near miss at one step, then
    the goal), not braking (a near miss two steps before the collision, whose step is no near miss), no
    pedestrian (none). ``collect_episodes`` plays them in lockstep; ``replay_actions`` plays each alone."""
    from qnav.rollout import replay_actions

    config = TrainConfig(model="nava2c")
    scenes = [(1.5, 39.0), (1.5, 39.0), (1.0, 0.0)]
    drives = [_brake_for_the_pedestrian(make_env(config), s, b) for s, b in zip(scenes, (40.0, 0.0, 0.0), strict=True)]
    (braked, flags_b, info_b), (hit, flags_h, info_h), (_, flags_n, _) = drives
    assert info_b["goal_reached"] and any(flags_b) and not flags_b[-1]
    assert info_h["collision"] and any(flags_h) and not flags_h[-1]
    assert not any(flags_n)
    scripts = [d[0] for d in drives]
    episodes = collect_episodes(
        [make_env(config) for _ in scenes], _ScriptedActions(scripts), scenes, [0, 0, 0], deterministic=True
    )
    assert [e.actions.tolist() for e in episodes] == scripts  # the scripted drives, played again
    assert [e.near_miss for e in episodes] == [True, True, False]
    for episode, scene, actions in zip(episodes, scenes, scripts, strict=True):
        alone = replay_actions(make_env(config), scene, 0, actions)
        assert alone.near_miss == episode.near_miss and torch.equal(alone.rewards, episode.rewards)


def _reference_unroll(agent, grids, scalars, actor_input="hidden"):
    """One episode through the encoder, the LSTM step by step and the actor, on its own; with
    ``hidden+features`` the actor reads [h_t, CNN features_t, scalars_t]."""
    features = torch.cat([agent.encoder(grids), scalars], dim=1)
    state = agent.initial_state(1)
    hs = []
    for t in range(len(features)):
        state = agent.lstm(features[t : t + 1], state)
        hs.append(state[0])
    h = torch.cat(hs)
    actor_in = torch.cat([h, features], dim=1) if actor_input == "hidden+features" else h
    return agent.actor(actor_in), h


@pytest.mark.parametrize("actor_input", ["hidden", "hidden+features"])
def test_batched_replay_equals_replaying_each_episode_alone(actor_input):
    config = TrainConfig(model="nava2c", seed=2, actor_input=actor_input)
    env = make_env(config)
    agent = make_agent(config, env)
    gen = torch.Generator().manual_seed(0)
    shape, n_scalars = env.observation_space["grid"].shape, env.observation_space["scalars"].shape[0]
    lengths = [5, 11, 1, 8]
    grids = [torch.rand((n, *shape), generator=gen) for n in lengths]
    scalars = [torch.randn((n, n_scalars), generator=gen) for n in lengths]
    logits, h = agent.unroll_episodes(grids, scalars)
    (logits.sum() + h.square().sum()).backward()
    batched = {n: p.grad.clone() for n, p in agent.named_parameters() if not n.startswith("critic.")}
    agent.zero_grad()
    ref = [_reference_unroll(agent, g, s, actor_input) for g, s in zip(grids, scalars, strict=True)]
    ref_logits, ref_h = torch.cat([r[0] for r in ref]), torch.cat([r[1] for r in ref])
    (ref_logits.sum() + ref_h.square().sum()).backward()
    assert logits.shape == (sum(lengths), 3) and h.shape == (sum(lengths), config.latent_dim)
    assert torch.allclose(logits, ref_logits, atol=1e-6) and torch.allclose(h, ref_h, atol=1e-6)
    for name, grad in batched.items():
        assert torch.allclose(grad, dict(agent.named_parameters())[name].grad, atol=1e-5, rtol=1e-5), name
    # the rollout's step-by-step logits are the replay's (the policy loss's log-probs rely on it)
    with torch.no_grad():
        state, stepped = agent.initial_state(1), []
        for t in range(lengths[1]):
            step_logits, _, state = agent.step(grids[1][t : t + 1], scalars[1][t : t + 1], state)
            stepped.append(step_logits)
    assert torch.allclose(torch.cat(stepped), logits[lengths[0] : lengths[0] + lengths[1]], atol=1e-6)
    width = config.latent_dim + (config.feature_dim + n_scalars if actor_input == "hidden+features" else 0)
    assert agent.actor.net[0].in_features == width


def test_one_update_on_n_episodes_is_the_mean_of_their_a2c_losses(tmp_path, short_config):
    # One train() update on 3 episodes against the losses written out by hand from the same rollouts:
    # running normalisation over the returns seen so far (episode by episode), policy loss
    # -mean(log pi(a) A), smooth-L1 value loss, entropy bonus; the update's gradient is the mean of the
    # three episodes' gradients, read back from Adam's first moment (after one step: (1 - beta1) g).
    import torch.nn.functional as F

    from qnav.trainer import TrainState, scene_list, train

    config = short_config(20, model="nava2c", episodes=3, num_envs=3, seed=5, entropy_coef_final=None)
    train(config, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    checkpoint = torch.load(tmp_path / "run" / "final.pt", weights_only=False)

    env = make_env(config)
    state = TrainState.start(config, env)
    scenes = scene_list(env)
    picks = [scenes[state.scenes.draw()] for _ in range(3)]
    episodes = collect_episodes(
        [make_env(config) for _ in range(3)],
        state.agent,
        picks,
        [config.seed * 1_000_003 + k for k in range(3)],
        generator=state.actions_rng,
    )
    seen, losses = [], []
    for row, episode, scene in zip(rows, episodes, picks, strict=True):
        rewards = episode.rewards.double().tolist()
        returns = [max(sum(0.99**k * r for k, r in enumerate(rewards[t:])), -1.0) for t in range(len(rewards))]
        seen += returns
        mean = sum(seen) / len(seen)
        std = (sum((g - mean) ** 2 for g in seen) / len(seen)) ** 0.5
        logits, h = _reference_unroll(state.agent, episode.grids, episode.scalars)
        values = state.agent.critic(h).squeeze(1)
        targets = torch.tensor([(g - mean) / (std + 1e-8) for g in returns], dtype=values.dtype)
        advantages = targets - values.detach()
        log_probs = torch.log_softmax(logits, -1)
        chosen = log_probs.gather(1, episode.actions[:, None]).squeeze(1)
        policy_loss = -(chosen * advantages).mean()
        value_loss = F.smooth_l1_loss(values, targets)
        entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
        losses.append(policy_loss + value_loss - config.entropy_coef * entropy)
        policy_loss, value_loss, entropy = policy_loss.detach(), value_loss.detach(), entropy.detach()
        assert (float(row["ped_speed"]), float(row["ped_distance"])) == scene
        assert float(row["policy_loss"]) == pytest.approx(float(policy_loss), rel=1e-4, abs=1e-6)
        assert float(row["value_loss"]) == pytest.approx(float(value_loss), rel=1e-4, abs=1e-6)
        assert float(row["entropy"]) == pytest.approx(float(entropy), rel=1e-5)
    (sum(losses) / 3).backward()
    moments = checkpoint["optimizer"]["state"]
    assert checkpoint["episode"] == 3 and len(moments) == len(list(state.agent.parameters()))
    for i, p in enumerate(state.agent.parameters()):
        grad = moments[i]["exp_avg"] / 0.1  # Adam's defaults: beta1 = 0.9
        assert torch.allclose(grad, p.grad, rtol=1e-3, atol=1e-7), i


def test_parallel_run_writes_one_row_per_episode_and_one_critic_call_per_update(tmp_path):
    out = tmp_path / "run"
    flags = ["--model", "navq", "--diff-method", "parameter-shift", "--num-envs", "2", "--episodes", "3"]
    assert main(["train", *flags, "--seed", "1", "--out", str(out), "--no-progress", "--env", "max_steps=15"]) == 0
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]  # updates [0, 1] and [2]
    # an update's circuits split over its episodes by their steps: 1 + 2 x 10 circuits per input
    assert all(int(r["circuits"]) == 21 * int(r["steps"]) for r in rows)
    assert rows[0]["wall_seconds"] == rows[1]["wall_seconds"] != rows[2]["wall_seconds"]  # one update, one time
    final = torch.load(out / "final.pt", weights_only=False)
    assert final["episode"] == 3 and final["backend"]["stats"]["calls"] == 2  # one critic call per update
    assert final["config"]["num_envs"] == 2
    # another num_envs is another action stream and batch: refused on resume
    assert main(["train", "--out", str(out), "--resume", "--num-envs", "3", "--episodes", "4"]) == 2
    assert main(["train", "--num-envs", "0", "--out", str(tmp_path / "bad")]) == 2


@pytest.mark.parametrize(
    "start, stop, every, expected",
    [(0, 1, 1, True), (3, 4, 2, True), (0, 3, 4, False), (3, 6, 5, True), (6, 9, 5, False), (12, 14, 5, False)],
)
def test_an_update_checkpoints_when_it_finishes_a_multiple_of_every(start, stop, every, expected):
    from qnav.callbacks import crosses

    assert crosses(start, stop, every) == expected
    assert expected == any(k % every == 0 for k in range(start + 1, stop + 1))  # by enumeration


@pytest.mark.parametrize("total, lengths", [(0, [3, 4]), (21 * 7, [3, 4]), (10, [1, 1, 1]), (7, [5])])
def test_circuit_counts_split_over_an_updates_episodes_add_up(total, lengths):
    from qnav.callbacks import split_counts

    parts = split_counts(total, lengths)
    assert sum(parts) == total and len(parts) == len(lengths)
    assert max(abs(p - total * n / sum(lengths)) for p, n in zip(parts, lengths, strict=True)) < 1
