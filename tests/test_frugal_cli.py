"""The SPSA and mitigation settings through TrainConfig and qnav train (flags generated from the fields)."""

import csv
import json

import pytest

from qnav.cli import main
from qnav.config import TrainConfig
from qnav.factory import make_critic
from qnav.gradients import SPSA


def test_train_flags_reach_the_critic(tmp_path):
    out = tmp_path / "run"
    flags = ["--backend", "depolarizing", "--diff-method", "spsa", "--spsa-directions", "2", "--spsa-epsilon", "0.05"]
    flags += ["--mitigation", "zne", "--zne-scales", "1,3", "--env", "max_steps=6", "--episodes", "1"]
    assert main(["train", *flags, "--out", str(out), "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    config = config.get("config", config)
    assert (config["spsa_directions"], config["spsa_epsilon"]) == (2, 0.05)
    assert (config["mitigation"], config["zne_scales"]) == ("zne", "1,3")
    with open(out / "metrics.csv") as f:
        (row,) = csv.DictReader(f)
    # every critic input: 1 + 2K circuits, each run at 2 noise scales
    assert int(row["circuits"]) % ((1 + 2 * 2) * 2) == 0 and int(row["circuits"]) > 0


def test_config_builds_the_critic():
    critic = make_critic(TrainConfig(backend="depolarizing", diff_method="spsa", spsa_directions=3, mitigation="zne"))
    assert critic.diff_method == SPSA(directions=3) and critic.backend.zne.scales == (1, 3, 5)


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--diff-method", "spsa", "--spsa-directions", "0"], ["spsa"]),
        (["--diff-method", "spsa", "--spsa-epsilon", "0"], ["spsa"]),
        (["--diff-method", "parameter-shift", "--spsa-directions", "4"], ["spsa", "only"]),
        (["--mitigation", "magic"], ["mitigation"]),
        (["--backend", "depolarizing", "--mitigation", "zne", "--zne-scales", "1,2"], ["zne", "odd"]),
        (["--backend", "depolarizing", "--mitigation", "readout", "--zne-scales", "1,3"], ["zne", "only"]),
    ],
)
def test_bad_frugal_flags_are_one_line_exit_2(tmp_path, capsys, flags, words):
    code = main(["train", *flags, "--episodes", "1", "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and all(w in err for w in words), err
    assert not (tmp_path / "r").exists()
