"""Training loop, run directory, resume, evaluation and the command line."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from qnav.a2c import a2c_loss, discounted_returns, normalize_returns
from qnav.cli import main
from qnav.config import TrainConfig
from qnav.envs import ACCELERATE
from qnav.evaluation import driving_metrics, evaluate_run
from qnav.factory import make_agent, make_env
from qnav.rollout import collect_episode
from qnav.rundir import METRICS, RunDir

# Short episodes keep the suite fast (conftest.py); the loop is the same at 125 decisions.
SMALL_ENV = ["--env", "max_steps=40"]


@pytest.mark.parametrize(
    "name, flags, per_step",
    [
        ("nava2c", ["--model", "nava2c"], 0),
        ("navq-backprop", ["--model", "navq", "--diff-method", "backprop"], 1),
        ("navq-shift", ["--model", "navq", "--diff-method", "parameter-shift"], 1 + 2 * 10),
        (
            "navq-noisy",
            [
                "--model",
                "navq",
                "--backend",
                "depolarizing",
                "--gate-error",
                "0.01",
                "--shots",
                "100",
                "--diff-method",
                "parameter-shift",
            ],
            1 + 2 * 10,
        ),
    ],
)
def test_train_writes_every_artefact(tmp_path, name, flags, per_step, train_cli, read_metrics):
    run = train_cli(tmp_path / name, *flags)
    config = json.loads((run / "config.json").read_text())
    assert set(config) == set(TrainConfig().to_dict()) and config["episodes"] == 3
    rows = read_metrics(run)
    assert [int(r["episode"]) for r in rows] == [0, 1, 2] and list(rows[0]) == list(METRICS)
    for r in rows:
        # the critic sees one batch per episode: T inputs, and 2 x 10 shifted circuits each for parameter-shift
        # (6 input angles + 4 weight angles of the reduced circuit)
        assert int(r["circuits"]) == per_step * int(r["steps"])
        assert int(r["shots"]) == int(r["circuits"]) * (100 if "noisy" in name else 0)
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    for f in ("checkpoint.pt", "final.pt"):
        assert (run / f).exists()
    checkpoint = torch.load(run / "final.pt", weights_only=False)
    assert checkpoint["episode"] == 3
    if name != "nava2c":
        assert checkpoint["backend"]["stats"]["calls"] == 3  # the critic is called once per episode


def _first_update_grads(diff_method):
    config = TrainConfig(model="navq", diff_method=diff_method, seed=3, env={"max_steps": 30})
    env = make_env(config)
    agent = make_agent(config, env)
    episode = collect_episode(env, agent, (1.5, 20.0), torch.Generator().manual_seed(0), seed=0)
    agent.double()  # compare in float64 so that agreement is limited by the methods, not by rounding
    episode.grids, episode.scalars = episode.grids.double(), episode.scalars.double()
    logits, h = agent.unroll(episode.grids, episode.scalars)
    values = agent.critic(h).squeeze(1)
    targets = normalize_returns(discounted_returns(episode.rewards.double(), config.gamma), "episode")
    loss, _ = a2c_loss(
        logits, values, episode.actions, targets - values.detach(), targets, value_coef=1.0, entropy_coef=0.001
    )
    loss.backward()
    return episode.actions, {n: p.grad.clone() for n, p in agent.named_parameters()}


def test_backprop_and_parameter_shift_give_the_same_first_update():
    actions_b, grads_b = _first_update_grads("backprop")
    actions_s, grads_s = _first_update_grads("parameter-shift")
    assert torch.equal(actions_b, actions_s)
    for name in grads_b:
        assert torch.allclose(grads_b[name], grads_s[name], atol=1e-9, rtol=1e-7), name
    assert grads_b["critic.weights"].abs().max() > 0


def test_critic_gradient_reaches_encoder_and_lstm(short_config):
    # The LSTM also gets gradient through the actor, so compare with the critic's share cut off.
    config = short_config(30, model="navq", diff_method="parameter-shift", seed=3)
    env = make_env(config)
    agent = make_agent(config, env)
    episode = collect_episode(env, agent, (1.5, 20.0), torch.Generator().manual_seed(0), seed=0)
    _, h = agent.unroll(episode.grids, episode.scalars)
    agent.critic(h).sum().backward()
    assert agent.lstm.weight_hh.grad.abs().max() > 0 and agent.encoder.head[0].weight.grad.abs().max() > 0
    assert all(p.grad is None for p in agent.actor.parameters())


def test_eval_metrics_from_known_outcomes():
    outcomes = [
        {"goal": True, "collision": False, "near_miss": False, "steps": 200, "return": 0.2},
        {"goal": True, "collision": False, "near_miss": True, "steps": 300, "return": 0.1},
        {"goal": False, "collision": True, "near_miss": True, "steps": 100, "return": -0.1},
        {"goal": False, "collision": False, "near_miss": False, "steps": 500, "return": -0.2},
    ]
    m = driving_metrics(outcomes, dt=0.05)
    assert m["time_to_goal_s"] == pytest.approx((200 + 300) / 2 * 0.05)
    assert m["crash_rate_pct"] == 25 and m["near_miss_rate_pct"] == 50 and m["goal_rate_pct"] == 50
    assert m["safety_index"] == 0 and m["mean_return"] == pytest.approx(0.0)
    safe = [dict(o, scenario="a") for o in outcomes[:1] * 5] + [dict(o, scenario="b") for o in outcomes]
    assert driving_metrics(safe, dt=0.05)["safety_index"] == 1  # a is safe, b is not
    with pytest.raises(ValueError, match="no episodes"):
        driving_metrics([], dt=0.05)


def test_eval_on_a_run_with_known_outcomes(tmp_path, monkeypatch, train_cli):
    # Force the trained actor to always accelerate, then compare qnav eval with a scripted
    # always-accelerate drive through the same scenes.
    run = train_cli(tmp_path / "forced", "--model", "navq", episodes=1)
    checkpoint = torch.load(run / "final.pt", weights_only=False)
    last = "actor.net.3"
    checkpoint["agent"][f"{last}.weight"].zero_()
    checkpoint["agent"][f"{last}.bias"].copy_(torch.tensor([0.0, -1e4, -1e4]))
    checkpoint["agent"][f"{last}.bias"][ACCELERATE] = 1e4
    torch.save(checkpoint, run / "final.pt")

    # driving needs the actor only: evaluation builds no quantum backend and leaves torch's global RNG alone
    def no_backend(*args, **kwargs):
        raise AssertionError("evaluation built a quantum backend")

    monkeypatch.setattr("qnav.factory.make_backend", no_backend)
    torch.manual_seed(123)
    expected_draw = torch.rand(3)
    torch.manual_seed(123)
    result = evaluate_run(run, scenes="test", limit=6)
    assert torch.equal(torch.rand(3), expected_draw)
    env = make_env(TrainConfig.from_dict(checkpoint["config"]))
    for outcome in result["episodes"]:
        env.reset(options={"ped_speed": outcome["ped_speed"], "ped_distance": outcome["ped_distance"]})
        steps, done, ret, near = 0, False, 0.0, False
        while not done:
            _, reward, terminated, truncated, info = env.step(ACCELERATE)
            steps, ret, near, done = steps + 1, ret + reward, near or info["near_miss"], terminated or truncated
        assert (outcome["steps"], outcome["goal"], outcome["collision"], outcome["near_miss"]) == (
            steps,
            info["goal_reached"],
            info["collision"],
            near,
        )
        assert outcome["return"] == pytest.approx(ret, abs=1e-6)
    assert result["metrics"]["episodes"] == 6
    assert RunDir(run).eval_path("test", limit=6).exists()  # a partial evaluation has its own file


@pytest.mark.parametrize("deterministic", [False, True])
def test_evaluation_outcomes_do_not_depend_on_how_many_scenes_play_in_lockstep(deterministic, short_config):
    from qnav.envs import paper_test_scenes
    from qnav.evaluation import run_episodes

    config = short_config(30, model="nava2c", seed=3)
    env = make_env(config)
    agent = make_agent(config, env)
    scenes = paper_test_scenes()[::97][:7]
    alone = run_episodes(agent, env, scenes, deterministic=deterministic, seed=5, batch=1)
    assert run_episodes(agent, env, scenes, deterministic=deterministic, seed=5, batch=3) == alone
    assert run_episodes(agent, env, scenes, deterministic=deterministic, seed=5) == alone  # EVAL_BATCH, one chunk
    if not deterministic:  # another seed draws other actions (a random-init actor: near-uniform policy)
        other = run_episodes(agent, env, scenes, deterministic=False, seed=6, batch=3)
        assert [o["return"] for o in other] != [o["return"] for o in alone]
    with pytest.raises(ValueError, match="batch must be a positive integer"):
        run_episodes(agent, env, scenes, deterministic=deterministic, batch=0)


# -- resume --------------------------------------------------------------------------------


def _cli(*args, **kwargs):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy")
    return subprocess.Popen(
        [sys.executable, "-m", "qnav", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kwargs,
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "backend, kill_points",
    [
        ([], (4, 9)),
        # shots and gate error draw from the backend's generator: its state must be restored too
        (["--backend", "gate-error", "--shots", "100"], (4, 9)),
        # 3 envs in lockstep: updates end at 3, 6, 9, 12 and 14 (a short last update); checkpoints only where
        # an update finishes a multiple of 5 (6, 12) and at 14, so a kill may replay a whole update or two;
        # the first kill comes before the first periodic checkpoint (the run resumes from episode 0's)
        (["--backend", "gate-error", "--shots", "100", "--num-envs", "3", "--checkpoint-every", "5"], (2, 11)),
        # the critic's input standardisation keeps running estimates: they must come back from the checkpoint
        (["--critic-input-norm", "batch"], (4, 9)),
        # self-imitation: its buffer (episodes, priorities) must come back from the checkpoint
        (["--num-envs", "2", "--sil-coef", "1", "--sil-batch", "2"], (5, 10)),
        # PPO: its minibatch order is drawn from the seed and the update (no state), the return moments and the
        # optimizer move K x M times per update; with shaping and GAE
        (
            [
                "--algo",
                "ppo",
                "--num-envs",
                "3",
                "--ppo-minibatches",
                "2",
                "--ppo-epochs",
                "2",
                "--gae-lambda",
                "0.95",
                "--shaping",
                "ttc",
                "--checkpoint-every",
                "5",
            ],
            (2, 11),
        ),  # fmt: skip
    ],
    ids=["exact", "gate-error-shots", "3-envs-gate-error-shots", "input-norm", "2-envs-self-imitation", "ppo-shaping"],
)
def test_kill_and_resume_loses_and_duplicates_nothing(tmp_path, backend, kill_points, read_metrics):
    flags = [
        "--model",
        "navq",
        "--diff-method",
        "parameter-shift",
        "--seed",
        "4",
        "--episodes",
        "14",
        "--checkpoint-every",
        "3",
        "--no-progress",
        "--env",
        "max_steps=25",
        *backend,
    ]
    unbroken = tmp_path / "unbroken"
    assert _cli("train", *flags, "--out", str(unbroken)).wait(timeout=300) == 0

    broken = tmp_path / "broken"
    proc = _cli("train", *flags, "--out", str(broken))
    for kill_after in kill_points:  # kill -9 twice, at arbitrary points between checkpoints
        deadline = time.time() + 120
        while len(RunDir(broken).read_metrics()) < kill_after and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc = _cli("train", *flags, "--out", str(broken), "--resume")
    assert proc.wait(timeout=300) == 0
    assert read_metrics(broken, drop=["wall_seconds"]) == read_metrics(unbroken, drop=["wall_seconds"])
    assert _tensorboard_steps(broken) == _tensorboard_steps(unbroken) == list(range(14))


def _tensorboard_steps(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    return sorted(e.step for e in acc.Scalars("train/return"))


def test_resume_drops_a_half_written_row(tmp_path, train_cli, read_metrics):
    # a constant entropy bonus, so that a 2-episode twin has the same schedule as the 4-episode run
    constant = ["--entropy-coef-final", "0.001"]
    run = train_cli(tmp_path / "partial", "--model", "nava2c", "--checkpoint-every", "2", *constant, episodes=4)
    rows = read_metrics(run, drop=["wall_seconds"])
    # Pretend the process died while appending episode 3, with the last checkpoint at episode 2:
    # roll the checkpoint back and cut the last CSV row in half.
    rundir = RunDir(run)
    snapshot = torch.load(run / "checkpoint.pt", weights_only=False)
    assert snapshot["episode"] == 4
    text = (run / "metrics.csv").read_text().splitlines(keepends=True)
    (run / "metrics.csv").write_text("".join(text[:-1]) + text[-1][: len(text[-1]) // 2])
    assert [int(r["episode"]) for r in rundir.read_metrics()] == [0, 1, 2]  # the cut row is not a row
    # a fresh run to episode 2 gives the checkpoint the killed run would have had
    twin = train_cli(tmp_path / "twin", "--model", "nava2c", "--checkpoint-every", "2", *constant, episodes=2)
    (run / "checkpoint.pt").write_bytes((twin / "checkpoint.pt").read_bytes())
    # the rows that checkpoint covers are the twin's (the checkpoint holds their digest: their wall times)
    kept = (twin / "metrics.csv").read_text().splitlines(keepends=True)
    (run / "metrics.csv").write_text("".join(kept + text[3:-1]) + text[-1][: len(text[-1]) // 2])
    (run / "final.pt").unlink()
    assert main(["train", "--out", str(run), "--resume", "--no-progress"]) == 0
    after = read_metrics(run, drop=["wall_seconds"])
    assert [int(r["episode"]) for r in after] == [0, 1, 2, 3]
    assert after == rows
    assert torch.load(run / "final.pt", weights_only=False)["episode"] == 4


# -- command-line errors ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, words",
    [
        (["train", "--model", "quantum", "--out", "X"], ["--model", "navq", "nava2c"]),
        (["train", "--backend", "noisy", "--out", "X"], ["--backend", "exact", "depolarizing"]),
        (
            ["train", "--backend", "depolarizing", "--diff-method", "adjoint", "--out", "X"],
            ["adjoint", "valid: backprop, parameter-shift"],
        ),
        (["train", "--backend", "shots", "--out", "X"], ["shots=N"]),
        (["train", "--shots", "0", "--out", "X"], ["--shots", "in [1, 10000000]"]),
        (["train", "--shots", "many", "--out", "X"], ["--shots", "expected an integer"]),
        (["train", "--model", "nava2c", "--backend", "depolarizing", "--out", "X"], ["--backend", "navq"]),
        (
            ["train", "--model", "nava2c", "--diff-method", "parameter-shift", "--out", "X"],
            ["--diff-method", "navq"],
        ),
        (["train", "--backend", "device", "--device", "FakeNowhere", "--out", "X"], ["unknown device", "FakeManilaV2"]),
        (["train", "--out", "X", "--resume"], ["--resume", "no run"]),
        (["train"], ["--out"]),
        (["eval", "nowhere"], ["not a qnav run directory"]),
        (["train", "--out", "/proc/qnav-cannot-write"], ["cannot use --out"]),
        (["train", "--lr", "nan", "--out", "X"], ["lr", "finite"]),
        (["train", "--env", "max_steps", "--out", "X"], ["--env", "KEY=JSON"]),
        (
            ["train", "--gae-lambda", "0.9", "--return-normalization", "episode", "--out", "X"],
            ["gae_lambda", "running"],
        ),
        (["fly"], ["invalid choice", "train"]),
        # defects found by an adversarial user (issue 11, item 9): each was a traceback or silently accepted
        (["train", "--out", "X" * 300], ["cannot use --out", "too long"]),
        (["train", "--seed", str(2**64), "--out", "X"], ["--seed", "in [0, 18446744073709551615]"]),
        (["train", "--out", ""], ["--out", "empty"]),
        (["eval", "nowhere", "--record-scene", "1.0", "20"], ["--record-scene", "--record"]),
        (["eval", "nowhere", "--seed", str(2**64)], ["--seed", "at most 18446744073709551615"]),
        (["train", "--threads", "0", "--out", "X"], ["--threads", "in [1, "]),
        # PPO, shaping and demonstrations (issue 31)
        (["train", "--algo", "sarsa", "--out", "X"], ["--algo", "a2c", "ppo"]),
        (["train", "--ppo-epochs", "2", "--out", "X"], ["--ppo-epochs", "algo 'ppo' only"]),
        (["train", "--algo", "ppo", "--ppo-epochs", "0", "--out", "X"], ["--ppo-epochs", "in [1, 100]"]),
        (["train", "--algo", "ppo", "--clip-range", "0", "--out", "X"], ["--clip-range", "in (0, 1]"]),
        (["train", "--algo", "ppo", "--target-kl", "-1", "--out", "X"], ["--target-kl", "in (0, 10]"]),
        (["train", "--algo", "ppo", "--sil-coef", "1", "--out", "X"], ["--sil-coef", "algo 'a2c' only"]),
        (["train", "--shaping", "distance", "--out", "X"], ["--shaping", "none", "ttc"]),
        (["train", "--shaping-scale", "0.2", "--out", "X"], ["--shaping-scale", "--shaping ttc"]),
        (["train", "--bc-epochs", "3", "--out", "X"], ["--bc-epochs", "--init-from yielding"]),
        (["train", "--init-from", "cruise", "--out", "X"], ["--init-from", "yielding"]),
    ],
)
def test_invalid_flags_exit_2_with_one_line(tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    args = [str(tmp_path / a) if a in ("X", "nowhere") else a for a in args]
    assert main(args) == 2
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in lines[0], lines[0]
    assert not (tmp_path / "X").exists() and list(tmp_path.iterdir()) == []  # nothing written for a rejected run


def test_entry_point_survives_a_closed_pipe():
    # the one subprocess case: `python -m qnav` stops quietly when the reader of its output goes
    # away (`qnav eval RUN | head -3` was a BrokenPipeError traceback)
    proc = _cli("backends")
    proc.stdout.close()  # closed before qnav writes anything: its first write meets a broken pipe
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141 and err == "", err


def test_existing_run_needs_resume(tmp_path, capsys, train_cli):
    run = train_cli(tmp_path / "twice", "--model", "nava2c", episodes=2)
    assert main(["train", "--model", "nava2c", "--out", str(run)]) == 2
    assert main(["train", "--model", "navq", "--out", str(run), "--resume"]) == 2  # differs from the saved run
    assert "--model" in capsys.readouterr().err
    # --threads changes the results (floating-point reduction order): recorded and checked on resume
    assert json.loads((run / "config.json").read_text())["threads"] == 1
    assert main(["train", "--out", str(run), "--resume", "--threads", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--threads" in err[0] and "threads=1" in err[0], err
    assert main(["train", "--out", str(run), "--resume", "--episodes", "1"]) == 2  # fewer than it has
    assert "fewer than the 2 episodes" in capsys.readouterr().err
    assert main(["train", "--out", str(run), "--resume", "--episodes", "2", "--no-progress"]) == 0  # nothing to add


def test_diverging_run_stops_with_one_line_and_an_intact_checkpoint(tmp_path, capsys):
    # --lr 1e30 made the weights huge after one update and the next rollout's logits NaN (a multinomial
    # traceback, issue 11, defect 9); the learning rate is now bounded (docs/bounds.md#training-settings), and a
    # run that diverges within the bounds is tests/test_hardening.py's divergence test
    out = tmp_path / "diverged"
    flags = ["--model", "nava2c", "--lr", "1e30", "--episodes", "4", "--checkpoint-every", "1", "--no-progress"]
    assert main(["train", *flags, *SMALL_ENV, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--lr" in err[0] and "in (0, 1]" in err[0], err
    assert not out.exists()


def test_help_on_every_command(capsys):
    for cmd in (["--help"], ["train", "--help"], ["eval", "--help"], ["backends", "--help"]):
        with pytest.raises(SystemExit) as exit_:
            main(cmd)
        assert exit_.value.code == 0 and "usage: qnav" in capsys.readouterr().out


def test_train_flags_are_the_config_fields(capsys):
    # one declaration: every TrainConfig field is a flag whose help names its declared default
    import dataclasses

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for f in dataclasses.fields(TrainConfig):
        assert "--" + f.name.replace("_", "-") in text, f.name
    assert "(default 0.003; in (0, 1])" in text and "{navq,nava2c}" in text and "{running,episode,none}" in text


def test_api_and_cli_accept_the_same_settings():
    # the nava2c rule lives in TrainConfig.validate: the API refuses what the CLI refuses
    with pytest.raises(ValueError, match="diff_method='parameter-shift' configures the quantum critic"):
        TrainConfig(model="nava2c", diff_method="parameter-shift").validate()
    TrainConfig(model="nava2c", diff_method="backprop").validate()  # the default: nothing configured
    with pytest.raises(ValueError, match=r"shots must be in \[1, 10000000\] or None"):
        TrainConfig(shots=0).validate()
    with pytest.raises(ValueError, match=r"seed must be in \[0, 18446744073709551615\]"):
        TrainConfig(seed=2**64).validate()
    TrainConfig(seed=2**64 - 1).validate()


def test_training_env_defaults_are_merged_once():
    from qnav.config import TRAINING_ENV

    config = TrainConfig(env={"max_steps": 30})
    assert config.env == {**TRAINING_ENV, "max_steps": 30}
    assert TrainConfig.from_dict(config.to_dict()).env == config.env
    assert make_env(config).config["policy_frequency"] == TRAINING_ENV["policy_frequency"]


def test_backends_table(capsys):
    assert main(["backends"]) == 0
    out = capsys.readouterr().out
    assert "parameter-shift" in out and "depolarizing" in out


def test_eval_records_an_episode(tmp_path, train_cli):
    run = train_cli(tmp_path / "record", "--model", "nava2c", episodes=1)
    gif = tmp_path / "episode.gif"
    assert main(["eval", str(run), "--limit", "1", "--no-progress", "--record", str(gif)]) == 0
    import imageio.v3 as iio

    frames = iio.imread(gif, index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 2 and frames.shape[-1] == 3
    assert main(["eval", str(run), "--limit", "1", "--no-progress", "--record", str(tmp_path / "x.avi")]) == 2


# -- generalised advantage estimation --------------------------------------------------------


def _gae_by_definition(rewards, values, gamma, lam, bootstrap):
    """A_t = sum_l (gamma lam)^l delta_{t+l}, written as the double sum of the definition."""
    v_next = list(values[1:]) + [bootstrap]
    deltas = [r + gamma * vn - v for r, v, vn in zip(rewards, values, v_next, strict=True)]
    return [sum((gamma * lam) ** k * deltas[t + k] for k in range(len(deltas) - t)) for t in range(len(deltas))]


@pytest.mark.parametrize("lam", [0.0, 0.7, 1.0])
def test_gae_matches_its_definition(lam):
    from qnav.a2c import gae

    rewards, values = [0.1, -0.3, 0.0, 0.25, 0.2], [0.5, -0.1, 0.3, 0.05, -0.2]
    adv = gae(torch.tensor(rewards, dtype=torch.float64), torch.tensor(values, dtype=torch.float64), 0.9, lam)
    # the last step bootstraps nothing, also for a timeout (it fails the task)
    expected = _gae_by_definition(rewards, values, 0.9, lam, 0.0)
    assert adv.tolist() == pytest.approx(expected, abs=1e-12)
    if lam == 1.0:  # lambda = 1: advantage + value is the Monte Carlo return
        mc = discounted_returns(torch.tensor(rewards, dtype=torch.float64), 0.9)
        assert (adv + torch.tensor(values, dtype=torch.float64)).tolist() == pytest.approx(mc.tolist(), abs=1e-12)


@pytest.mark.parametrize("gae_lambda", [None, 0.9], ids=["monte-carlo", "gae"])
def test_first_update_of_train_matches_the_a2c_definition(tmp_path, gae_lambda, read_metrics, short_config):
    # One episode of train() against the loss written out by hand from the same rollout: running
    # normalisation over the first episode's returns (its own mean and std), or GAE on rewards
    # divided by that std; policy loss -mean(log pi(a) A), smooth-L1 value loss, entropy bonus.
    import torch.nn.functional as F

    from qnav.envs.scenes import scene_grid
    from qnav.trainer import TrainState, train

    config = short_config(20, model="nava2c", episodes=1, seed=5, gae_lambda=gae_lambda)
    train(config, tmp_path / "run", progress=False)
    [row] = read_metrics(tmp_path / "run")

    env = make_env(config)
    state = TrainState.start(config, env)
    grid = env.config["train_grid"]
    scenes = scene_grid(grid["ped_speed"], grid["ped_distance"])
    scene = scenes[state.scenes.draw()]
    episode = collect_episode(env, state.agent, scene, state.actions_rng, seed=config.seed * 1_000_003)
    with torch.no_grad():
        logits, h = state.agent.unroll(episode.grids, episode.scalars)
        values = state.agent.critic(h).squeeze(1).double()
    rewards = episode.rewards.double().tolist()
    returns = [max(sum(0.99**k * r for k, r in enumerate(rewards[t:])), -1.0) for t in range(len(rewards))]
    mean = sum(returns) / len(returns)
    std = (sum((g - mean) ** 2 for g in returns) / len(returns)) ** 0.5
    if gae_lambda is None:
        targets = torch.tensor([(g - mean) / (std + 1e-8) for g in returns], dtype=torch.float64)
        advantages = targets - values
    else:
        scaled = [r / (std + 1e-8) for r in rewards]
        advantages = torch.tensor(_gae_by_definition(scaled, values.tolist(), 0.99, gae_lambda, 0.0))
        targets = advantages + values
    log_probs = torch.log_softmax(logits.double(), -1)
    chosen = log_probs.gather(1, episode.actions[:, None]).squeeze(1)
    assert int(row["steps"]) == len(rewards) and float(row["ped_speed"]) == scene[0]
    assert float(row["policy_loss"]) == pytest.approx(float(-(chosen * advantages).mean()), rel=1e-4, abs=1e-6)
    assert float(row["value_loss"]) == pytest.approx(float(F.smooth_l1_loss(values, targets)), rel=1e-4, abs=1e-6)
    entropy = float(-(log_probs.exp() * log_probs).sum(-1).mean())
    assert float(row["entropy"]) == pytest.approx(entropy, rel=1e-5)


def test_running_normalisation_uses_every_return_seen_so_far():
    # the default: three episodes of different lengths, normalised with the pooled mean and std
    from qnav.a2c import RunningMoments, normalize_returns

    gen = torch.Generator().manual_seed(3)
    episodes = [
        torch.randn(n, generator=gen, dtype=torch.float64) * s + m
        for n, s, m in ((7, 0.1, 0.2), (1, 1.0, -0.5), (30, 0.02, 0.0))
    ]
    moments = RunningMoments()
    for i, returns in enumerate(episodes):
        moments.update(returns)
        out = normalize_returns(returns, "running", moments)
        pooled = torch.cat(episodes[: i + 1])
        mean, std = float(pooled.mean()), float(pooled.std(unbiased=False))
        assert moments.count == len(pooled)
        assert (moments.mean, moments.std) == pytest.approx((mean, std), rel=1e-12)
        assert out.tolist() == pytest.approx(((returns - mean) / (std + 1e-8)).tolist(), rel=1e-9)
    # unlike per-episode normalisation, a worse episode keeps a lower normalised return
    moments.update(episodes[0] - 1.0)
    assert float(normalize_returns(episodes[0] - 1.0, "running", moments).mean()) < -1.0
    with pytest.raises(ValueError, match="RunningMoments"):  # no silent per-call moments
        normalize_returns(episodes[0], "running")
    assert float(normalize_returns(episodes[0] - 1.0, "episode").mean()) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"gae_lambda": 1.5}, ["gae_lambda", "[0, 1]"]),
        ({"gae_lambda": 0.95, "return_normalization": "episode"}, ["gae_lambda", "running", "none"]),
    ],
)
def test_gae_config_errors(changes, words):
    with pytest.raises(ValueError) as err:
        TrainConfig(**changes).validate()
    for word in words:
        assert word in str(err.value)


def test_cruise_reference_holds_its_speed_and_matches_a_hand_run():
    from qnav.evaluation import cruise_policy, run_policy_episodes

    env = make_env(TrainConfig())
    policy = cruise_policy(30, env.config["max_speed_kmh"])
    obs, _ = env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})  # the pedestrian never starts
    speeds, done, steps = [], False, 0
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        speeds.append(info["speed_kmh"])
        steps, done = steps + 1, terminated or truncated
    assert info["goal_reached"]
    settled = speeds[len(speeds) // 2 :]  # the car starts at rest; judge the second half
    assert 25 <= min(settled) and max(settled) <= 35, (min(settled), max(settled))
    [outcome] = run_policy_episodes(policy, env, [(1.0, 0.0)])
    assert (outcome["steps"], outcome["goal"], outcome["collision"]) == (steps, True, False)
    with pytest.raises(ValueError, match="target_kmh"):
        cruise_policy(80, env.config["max_speed_kmh"])


def test_entropy_schedule_is_linear_from_first_to_last_episode():
    config = TrainConfig(episodes=11, entropy_coef=0.002, entropy_coef_final=0.0)
    assert [config.entropy_coef_at(e) for e in (0, 5, 10)] == pytest.approx([0.002, 0.001, 0.0])
    constant = TrainConfig(episodes=11, entropy_coef=0.002, entropy_coef_final=None)
    assert constant.entropy_coef_at(10) == 0.002
    # a late decay: constant for the first 60 % of the run (episodes 0-6 of 0-10), then linear to 0
    late = TrainConfig(episodes=11, entropy_coef=0.002, entropy_coef_final=0.0, entropy_decay_start=0.6)
    assert [late.entropy_coef_at(e) for e in (0, 6, 8, 10)] == pytest.approx([0.002, 0.002, 0.001, 0.0])
    end = TrainConfig(episodes=11, entropy_coef=0.002, entropy_coef_final=0.0, entropy_decay_start=1.0)
    assert [end.entropy_coef_at(e) for e in (0, 9, 10)] == [0.002, 0.002, 0.0]
    with pytest.raises(ValueError, match="entropy_decay_start"):
        TrainConfig(entropy_decay_start=1.5).validate()
    assert main(["train", "--entropy-decay-start", "-0.1", "--out", "x"]) == 2


def test_learning_rate_schedule_is_linear_and_is_the_rate_each_update_steps_with(tmp_path, short_config):
    config = TrainConfig(episodes=11, lr=0.002, lr_final=0.0)
    assert [config.lr_at(e) for e in (0, 5, 10)] == pytest.approx([0.002, 0.001, 0.0])
    assert TrainConfig(episodes=11, lr=0.002).lr_at(10) == 0.002  # lr_final None: constant (the default)
    late = TrainConfig(episodes=11, lr=0.002, lr_final=0.0, lr_decay_start=0.6)
    assert [late.lr_at(e) for e in (0, 6, 8, 10)] == pytest.approx([0.002, 0.002, 0.001, 0.0])
    with pytest.raises(ValueError, match="lr_decay_start"):
        TrainConfig(lr_decay_start=-0.5).validate()
    assert main(["train", "--lr-final", "-1", "--out", "x"]) == 2

    # 3 episodes at 0.01, 0.005, 0: Adam's step is lr * m / (sqrt(v) + eps), so the last update (rate 0)
    # leaves every weight where the second left it, and the second moves them
    from qnav.trainer import train

    run = dict(model="nava2c", episodes=3, lr=0.01, lr_final=0.0, snapshot_every=1, checkpoint_every=1)
    train(short_config(20, **run), tmp_path / "run", progress=False)
    snaps = [torch.load(RunDir(tmp_path / "run").snapshot_path(e), weights_only=False) for e in (1, 2, 3)]
    assert [s["optimizer"]["param_groups"][0]["lr"] for s in snaps] == pytest.approx([0.01, 0.005, 0.0])
    w1, w2, w3 = (s["agent"] for s in snaps)
    assert any(not torch.equal(w1[k], w2[k]) for k in w1)
    assert all(torch.equal(w2[k], w3[k]) for k in w2)


def test_callbacks_see_every_update_in_order_with_the_losses_the_csv_records(tmp_path, read_metrics, short_config):
    """The loop hands each update's batch and losses to the callbacks: batches tile the episodes in
    order (4 envs over 6 episodes: 0-3, then 4-5), the inspection hook runs once per update before
    the backward pass, and the losses it reports are the ones metrics.csv holds."""
    from qnav.callbacks import Callback
    from qnav.trainer import train

    class Recorder(Callback):
        def __init__(self):
            self.events = []

        def on_training_start(self, state):
            self.events.append(("start", state.episode))

        def on_critic(self, state, critic_pass):
            # inside the update, before the optimizer step: the episode counter is still the batch's first
            self.events.append(("critic", state.episode, critic_pass.rows, len(critic_pass.values)))
            return {"custom": 1.0}

        def on_update_end(self, state, batch, losses):
            self.events.append(("update", batch.first, batch.stop, state.episode, losses))

    recorder = Recorder()
    config = short_config(5, model="nava2c", episodes=6, num_envs=4)
    train(config, tmp_path / "run", progress=False, callbacks=[recorder])
    updates = [e for e in recorder.events if e[0] == "update"]
    assert recorder.events[0] == ("start", 0)
    assert [(first, stop, done) for _, first, stop, done, _ in updates] == [(0, 4, 4), (4, 6, 6)]
    rows = read_metrics(tmp_path / "run")
    steps = [int(r["steps"]) for r in rows]
    critic = [e for e in recorder.events if e[0] == "critic"]
    # one inspection per update, on every step of its episodes (no self-imitation replays here)
    assert critic == [("critic", 0, sum(steps[:4]), sum(steps[:4])), ("critic", 4, sum(steps[4:]), sum(steps[4:]))]
    reported = [parts for *_, losses in updates for parts in losses.episodes]
    assert [float(r["policy_loss"]) for r in rows] == [p["policy_loss"] for p in reported]
    assert all(losses.columns["custom"] == 1.0 for *_, losses in updates)


def test_budget_runs_the_trainers_own_update(monkeypatch):
    """``qnav budget`` counts circuits by calling :func:`qnav.a2c.update` itself, not a copy of it."""
    import qnav.a2c
    from qnav.hardware import episode_calls

    calls = []
    real = qnav.a2c.update

    def spy(batch, state, inspect=None):
        calls.append((len(batch.episodes), batch.lengths))
        return real(batch, state, inspect)

    monkeypatch.setattr(qnav.a2c, "update", spy)
    circuits, _ = episode_calls("parameter-shift", steps=3, shots=10, qubits=2, layers=1, latent_dim=6)
    assert calls == [(1, [3])] and circuits == [3 * (1 + 2 * 10)]
