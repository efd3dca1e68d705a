"""The hardware-noise settings (issue: separable noise parts) through TrainConfig and qnav train."""

import pytest
import torch

import qnav
from qnav.cli import main
from qnav.config import TrainConfig
from qnav.factory import make_critic

NOISE = dict(t1=1e-4, t2=1.5e-4, amplitude_damping=0.01, phase_damping=0.02)


def test_config_builds_the_same_backend_as_make_backend():
    config = TrainConfig(backend="depolarizing", readout_error="0.02,0.05", **NOISE)
    critic = make_critic(config)
    direct = qnav.make_backend("depolarizing", readout_error=(0.02, 0.05), seed=config.seed, **NOISE)
    assert critic.backend.config() == direct.config()
    x = torch.randn(5, config.latent_dim, dtype=torch.float64)
    w = critic.weights.detach().double()
    got = critic.backend.expvals(critic.circuit, x, w, "backprop")
    torch.testing.assert_close(got, direct.expvals(critic.circuit, x, w, "backprop"), atol=1e-12, rtol=0)
    # and the noise is really applied: the values differ from the exact backend's
    exact = qnav.make_backend("exact").expvals(critic.circuit, x, w, "backprop")
    assert (got - exact).abs().max() > 1e-3


def test_symmetric_readout_error_and_device_noise_parts():
    sym = make_critic(TrainConfig(readout_error="0.03"))
    assert sym.backend.config() == qnav.make_backend("exact", readout_error=0.03, seed=0).config()
    part = make_critic(TrainConfig(backend="device", diff_method="parameter-shift", device_noise="readout"))
    assert part.backend.config() == qnav.make_backend("device", device_noise=("readout",), seed=0).config()


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--t1", "1e-4", "--t2", "3e-4"], ["t2", "2 t1"]),
        (["--readout-error", "abc"], ["readout_error"]),
        (["--readout-error", "0.1,0.2,0.3"], ["readout_error", "1 or 2"]),
        (["--readout-error", "1.5"], ["1.5"]),
        (["--amplitude-damping", "-0.1"], ["amplitude"]),
        (["--backend", "device", "--diff-method", "parameter-shift", "--device-noise", "gate,cosmic"], ["cosmic"]),
        (["--device-noise", "gate"], ["device_noise", "device"]),
        (["--model", "nava2c", "--readout-error", "0.01"], ["readout_error", "navq"]),
    ],
)
def test_bad_noise_flags_are_one_line_exit_2(tmp_path, capsys, flags, words):
    code = main(["train", *flags, "--episodes", "1", "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and all(w in err for w in words), err
    assert not (tmp_path / "r").exists()
