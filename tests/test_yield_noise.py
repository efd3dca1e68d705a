"""The yield-noise study (studies/yield_noise.py): its smoke preset end to end, the summary rebuilt from the
records alone, a second call that trains nothing, and its pieces by hand."""

import importlib.util
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def _load():
    spec = importlib.util.spec_from_file_location("yield_noise", STUDIES / "yield_noise.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["yield_noise"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


yn = _load()
FILES = [
    "summary.md",
    "runs.csv",
    "summary.csv",
    "branching.csv",
    "success_rates.png",
    "learning_speed.png",
    "steps.png",
]
FILES += ["critic_fidelity.png", "branching.png", "answer.png"]


def _main(out, *extra):
    return yn.main(["--preset", "smoke", "--out", str(out), "--no-progress", "--workers", "1", *extra])


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("yield_noise")
    assert _main(out) == 0
    return out


@pytest.mark.slow
def test_smoke_preset_end_to_end(smoke):
    for name in FILES:
        assert (smoke / name).stat().st_size > 0, name
    preset = yn.PRESETS["smoke"]
    runs = (smoke / "runs.csv").read_text().splitlines()
    assert len(runs) == 1 + len(yn.VARIANTS) * len(preset.main.seeds)
    # one branch point, continued under Nav-Q exact and every noisy variant; and (init_from="yielding") every
    # variant fine-tuned from demonstrations
    branching = (smoke / "branching.csv").read_text().splitlines()
    finetune = len(yn.VARIANTS) * len(preset.finetune_seeds) if yn.yielding_available() else 0
    assert len(branching) == 1 + len(yn.NAVQ_VARIANTS) * len(preset.continuation_seeds) + finetune
    assert (smoke / "branches" / "from-exact-seed0.pt").exists()
    summary = (smoke / "summary.md").read_text()
    assert "rests on 7 of the 7 main runs" in summary
    for variant in yn.VARIANTS:
        assert variant.name in summary
    # one seed per variant: no paired interval, so the claims table reads none, at 95 % and family-wise
    none = "higher entropy: no interval; deteriorated training: no interval"
    assert f"| {none} | {none} |" in summary and "| the paper's claims | family-wise |" in summary
    assert f"| {yn.STEPS[-1][0]} | {yn.STEPS[-1][1]} | {yn.STEPS[-1][2]} |" in summary


def test_the_summary_rebuilds_from_the_records_and_nothing_is_trained_again(smoke, tmp_path, monkeypatch):
    copy = tmp_path / "copy"
    shutil.copytree(smoke, copy, ignore=shutil.ignore_patterns("runs"))  # records and branch points only
    import qnav.trainer

    def no_training(*args, **kwargs):
        raise AssertionError("a recorded run was trained again")

    monkeypatch.setattr(qnav.trainer, "train", no_training)
    assert _main(copy) == 0
    for name in ("summary.md", "runs.csv", "summary.csv", "branching.csv"):
        assert (copy / name).read_text() == (smoke / name).read_text(), name
    # the records name no machine path: the branch start is relative to the study folder
    from qnav.study import records

    record = records.read(next((copy / "records" / "branching").glob("*/*/seed0.json.gz")))
    assert record["config"]["init_from"] == "branches/from-exact-seed0.pt"


def test_status_counts_what_the_folder_holds_and_writes_nothing(smoke, tmp_path, capsys):
    """--status on the smoke study: every stage recorded; on a folder holding one main run stopped after 2
    of its episodes (no record): that run in progress, the others not started, no branch point yet."""
    import shutil

    assert _main(smoke, "--status") == 0
    text = capsys.readouterr().out
    n = len(yn.VARIANTS)
    assert f"main (4 episodes per run): {n} of {n} recorded" in text
    assert "branching (2 episodes per run): 6 of 6 recorded; 1 of 1 branch points" in text
    if yn.yielding_available():
        assert f"fine-tuning (2 episodes per run): {n} of {n} recorded; 2 of 2 demonstration starts built" in text
    out = tmp_path / "study"
    exact = next(v for v in yn.VARIANTS if v.name == yn.EXACT)
    run = yn.Cell("main", None, exact, 0).run_dir(out)
    shutil.copytree(yn.Cell("main", None, exact, 0).run_dir(smoke), run)
    metrics = (run / "metrics.csv").read_text().splitlines(keepends=True)
    (run / "metrics.csv").write_text("".join(metrics[:3]))  # the header and 2 episodes
    (run / "final.pt").unlink()
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert _main(out, "--status") == 0
    text = capsys.readouterr().out
    assert f"main (4 episodes per run): 0 of {n} recorded" in text
    assert "Nav-Q exact" in text and "0 of 1 recorded; in progress or stopped: seed 0 at episode 2" in text
    assert "NavA2C" in text and "0 of 1 recorded; not started: seeds 0" in text
    assert "branching (2 episodes per run): 0 of 0 recorded; 0 of 1 branch points" in text
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing written
    assert yn._seeds_text([7, 0, 1, 2, 5, 8]) == "0-2, 5, 7-8"


def test_bad_stages_exit_2_with_one_line(tmp_path, capsys):
    assert _main(tmp_path / "x", "--stages", "main,everything", "--no-train") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--stages takes main, branching, finetune" in err[0]


@pytest.fixture
def default_recipe():
    """Put the module's recipe back after a test that switched it (the study body switches it per call)."""
    yield
    yn.use_recipe(yn.RECIPE_NAME)


@pytest.mark.parametrize("name", list(yn.RECIPES))
def test_every_variant_trains_on_the_one_recipe(name, default_recipe):
    yn.use_recipe(name)
    recipe = yn.recipe(name)
    settings = yn.RECIPES[name][1]
    assert recipe["settings"] == settings
    for variant in yn.VARIANTS:
        for key, value in settings.items():
            assert variant.config[key] == value, (variant.name, key)
    exact = next(v for v in yn.VARIANTS if v.name == yn.EXACT).config
    assert exact == recipe["navq"]
    assert yn.VARIANTS[0].config == recipe["nava2c"]
    for variant in yn.NOISY:  # a noisy variant is the exact Nav-Q plus its noise
        assert {k: v for k, v in variant.config.items() if k in exact and k not in dict(yn.NOISES)[variant.name]} == {
            k: v for k, v in exact.items() if k not in dict(yn.NOISES)[variant.name]
        }
    assert yn.PRESETS["paper"].main.episodes == recipe["episodes"] and len(yn.PRESETS["paper"].main.seeds) >= 20
    assert yn.PRESETS["paper"].branch_points >= 5 and len(yn.PRESETS["paper"].continuation_seeds) >= 3


def test_the_recipes_are_the_learning_checks():
    """The study's recipes are the learning check's: its own models (whose settings the committed quick
    records were trained on) and its candidates (issue 31), NavA2C and Nav-Q alike."""
    lc = yn.LC
    by_name = {v.name: v.config for v in lc.VARIANTS}
    assert yn.RECIPE_NAME in yn.RECIPES
    assert yn.recipe("learning-check")["nava2c"] == by_name["NavA2C"]
    assert yn.recipe("learning-check")["navq"] == by_name["Nav-Q"]
    candidates = {v.name: v.config for v in lc.CANDIDATE_VARIANTS}
    for name, candidate in (("ppo", "PPO"), ("ppo-shaping", "PPO + shaping"), ("a2c-shaping", "A2C + shaping")):
        assert yn.recipe(name)["nava2c"] == candidates[f"NavA2C {candidate}"], name
        assert yn.recipe(name)["navq"] == {**lc.NAVQ, **lc.CANDIDATES[candidate]}, name
    assert yn.recipe("ppo-shaping")["navq"]["algo"] == "ppo" and yn.recipe("ppo-shaping")["navq"]["shaping"] == "ttc"
    assert yn.recipe("a2c-shaping")["nava2c"].get("algo", "a2c") == "a2c"
    annealed = {v.name: v.config for v in lc.ANNEALED_VARIANTS}["NavA2C PPO annealed"]
    assert yn.recipe("ppo-annealed")["nava2c"] == annealed and yn.recipe("ppo-annealed")["navq"]["lr_final"] == 0.0
    with pytest.raises(ValueError, match="recipe must be one of learning-check, ppo, ppo-shaping, a2c-shaping, ppo-an"):
        yn.recipe("ppo+shaping")


@pytest.mark.slow
def test_a_folder_trains_on_the_recipe_asked_and_keeps_it(tmp_path, capsys, default_recipe):
    """--recipe ppo-shaping: every main run of the folder is recorded with PPO and the shaping; the folder
    remembers its recipe, so a summary without --recipe rebuilds it, and another recipe is refused."""
    from qnav.study import records

    assert _main(tmp_path, "--recipe", "ppo-shaping", "--stages", "main") == 0
    assert json.loads((tmp_path / yn.RECIPE_FILE).read_text())["recipe"] == "ppo-shaping"
    paths = sorted((tmp_path / "records" / "main").glob("*/seed0.json.gz"))
    assert len(paths) == len(yn.VARIANTS)
    for path in paths:
        config = records.read(path)["config"]
        assert (config["algo"], config["shaping"], config["ppo_epochs"]) == ("ppo", "ttc", 4), path
    yn.use_recipe(yn.RECIPE_NAME)
    capsys.readouterr()
    assert _main(tmp_path, "--no-train") == 0  # the folder's recipe, not RECIPE_NAME
    summary = (tmp_path / "summary.md").read_text()
    assert "rests on 7 of the 7 main runs" in summary and "`--recipe ppo-shaping`" in summary
    capsys.readouterr()
    assert _main(tmp_path, "--recipe", "learning-check", "--no-train") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds runs on recipe 'ppo-shaping', not 'learning-check'" in err[0]


def test_an_unknown_recipe_exits_2_with_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        _main(tmp_path, "--recipe", "sac", "--no-train")
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--recipe" in err[0] and "ppo-shaping" in err[0]


def test_critic_phases_by_hand():
    split = {
        "episode": [0, 16, 32, 48],
        "value_rmse": [1.0, 2.0, 3.0, 4.0],
        "value_rmse_selected": [0.1, float("nan"), 0.3, 0.4],
        "value_rmse_other": [1.0, 2.0, 3.0, 4.0],
    }
    out = yn.critic_phases(split, reach=30)  # updates from episode 32 on are "after"
    assert out["value_rmse_selected_before"] == pytest.approx(0.1)  # NaN updates (no such rows) left out
    assert out["value_rmse_selected_after"] == pytest.approx(0.35)
    assert out["value_rmse_other_before"] == pytest.approx(1.5)
    assert out["value_rmse_run"] == pytest.approx(2.5)
    assert out["value_rmse_all_before"] == pytest.approx(1.5) and out["value_rmse_all_after"] == pytest.approx(3.5)
    never = yn.critic_phases(split, reach=None)
    assert never["value_rmse_other_before"] == pytest.approx(2.5) and math.isnan(never["value_rmse_other_after"])


def test_a_mean_interval_is_cut_to_the_range_its_quantity_can_take():
    """Three runs' goal rates of 90, 100 and 100 %: the mean 96.7 % has a Student-t interval of
    96.7 +- 4.303 * 5.774 / sqrt(3) = [82.3, 111.0], shown as [82.3, 100.0]; unbounded, as computed."""
    assert yn._mean([90.0, 100.0, 100.0], 1, yn.PERCENT) == "96.7 [82.3, 100.0]"
    assert yn._mean([90.0, 100.0, 100.0], 1) == "96.7 [82.3, 111.0]"
    assert yn._mean([0.01, 0.02], 3, yn.CRITIC_RANGE["value_rmse"]).endswith("[0.000, 0.079]")


def test_the_answer_reads_a_cost_only_where_its_interval_is_on_the_worse_side():
    """A noisy variant that yields on none of 10 seeds where Nav-Q exact yields on all, reaches the level
    100 episodes later on every seed and crashes as often: Newcombe's interval of -100 points lies below 0
    (a cost), the shift gives the median difference +100 on every resample (a cost), and the equal crash
    rates give 0 [0, 0] (nothing). Without branching rows there is no retention."""
    base = {"yields": True, "criterion": True, "reach": 1000, "test_crash": 5.0}
    exact = {s: {**base, "reach": 1000 + 10 * s} for s in range(10)}
    noisy = {s: {**exact[s], "yields": False, "reach": exact[s]["reach"] + 100} for s in range(10)}
    name = yn.NOISY[0].name
    cells = yn.answer_intervals({yn.EXACT: exact, name: noisy}, [])[name]
    assert cells["yields"][0] == -100 and cells["yields"][2] < 0
    assert cells["criterion"][0] == 0 and cells["criterion"][1] < 0 < cells["criterion"][2]
    assert cells["reach"] == (100.0, 100.0, 100.0, 10)
    assert cells["test_crash"][:3] == (0.0, 0.0, 0.0) and "retention" not in cells
    assert yn._reading(cells) == "cost resolved: runs that yield, median episodes to the yield level"
    assert (
        yn._reading({"reach": (-100.0, -150.0, -50.0, 8)})
        == "no cost resolved; gain resolved: median episodes to the yield level"
    )
    assert yn._reading({"reach": (100.0, math.nan, math.nan, 8)}) == "no cost resolved"  # no interval
    table = "\n".join(yn.answer_lines({name: cells}))
    assert f"| {name} | -100.0 [" in table and "+100 [+100, +100] (10 seeds)" in table and "| n/a |" in table


def test_the_family_wise_reading_uses_the_bonferroni_level_of_the_whole_table():
    """Five noisy variants x five outcomes: 25 comparisons, so the family-wise level is 1 - 0.05 / 25.
    Yielding on 5 of 10 seeds where Nav-Q exact yields on all 10 resolves a cost at 95 % but not at that
    level, and 0 of 10 resolves it at both. The rate bounds are Newcombe's, computed here by hand from
    Wilson's score intervals (Newcombe 1998, method 10); the crash rate (paired by seed) and retention
    (paired by start) bounds are Student t intervals of the paired differences, by hand."""
    from scipy.stats import norm, t

    exact = {s: {"yields": True, "criterion": True, "test_crash": 5.0, "reach": 1000 + 10 * s} for s in range(10)}
    crash_shift = [0.4 * (s % 3) for s in range(10)]
    main, branching = {yn.EXACT: exact}, []
    for start, goal in (("a", 80.0), ("b", 70.0), ("c", 75.0)):
        branching += [{"start": start, "variant": yn.EXACT, "yield_goal": goal + j} for j in (-1.0, 1.0)]
    goal_shift = {"a": -10.0, "b": -4.0, "c": -1.0}
    for i, variant in enumerate(yn.NOISY):
        kept = {0: 5, 1: 0}.get(i, 10)  # seeds that still yield
        main[variant.name] = {
            s: {**exact[s], "yields": s < kept, "test_crash": 5.0 + crash_shift[s]} for s in range(10)
        }
        branching += [
            {"start": r["start"], "variant": variant.name, "yield_goal": r["yield_goal"] + goal_shift[r["start"]]}
            for r in branching
            if r["variant"] == yn.EXACT
        ]
    answers = yn.answer_intervals(main, branching)
    level = yn.familywise_level(answers)
    assert len(answers) == 5 and level == pytest.approx(1 - 0.05 / 25)
    familywise = yn.answer_intervals(main, branching, level=level)

    def wilson(k, n, z):
        p, centre = k / n, (k + z * z / 2) / (n + z * z)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        return p, centre - half, centre + half

    def newcombe_high(k1, k2, n, lvl):  # the upper bound of k1/n - k2/n, in points
        z = norm.ppf(0.5 + lvl / 2)
        (p1, _, u1), (p2, l2, _) = wilson(k1, n, z), wilson(k2, n, z)
        return 100 * (p1 - p2 + math.hypot(u1 - p1, p2 - l2))

    def t_bounds(d, lvl):
        d = np.asarray(d, dtype=float)
        half = t.ppf(0.5 + lvl / 2, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size)
        return [d.mean() - half, d.mean() + half]

    half, none = yn.NOISY[0].name, yn.NOISY[1].name
    highs = answers[half]["yields"][2], familywise[half]["yields"][2], familywise[none]["yields"][2]
    assert highs == pytest.approx(
        [newcombe_high(5, 10, 10, 0.95), newcombe_high(5, 10, 10, level), newcombe_high(0, 10, 10, level)]
    )
    assert highs[0] < 0 < highs[1] and highs[2] < 0
    for cells, lvl in ((answers[half], 0.95), (familywise[half], level)):
        assert list(cells["test_crash"][1:3]) == pytest.approx(t_bounds(crash_shift, lvl))
        assert list(cells["retention"][1:3]) == pytest.approx(t_bounds(list(goal_shift.values()), lvl))
    assert yn._reading(answers[half]) == "cost resolved: runs that yield, test-grid crash rate"
    assert yn._reading(familywise[half]) == "no cost resolved"
    assert yn._reading(familywise[none]) == "cost resolved: runs that yield"
    table = "\n".join(yn.answer_lines(answers, familywise))
    assert "1 - 0.05 / 25 = 99.80 %" in table
    row = next(line for line in table.splitlines() if line.startswith(f"| {half} |"))
    assert row.endswith("| cost resolved: runs that yield, test-grid crash rate | no cost resolved |")


def test_the_speed_interval_is_the_exact_bootstraps_quantile_at_each_level():
    """The answer table's speed cell, at 95 % and at the family-wise level, against the exact paired
    bootstrap distribution of the median difference: with 10 seeds every resample is one of the
    C(19, 10) = 92378 multisets of seeds (c_i draws of seed i), with multinomial probability
    10! / prod(c_i!) / 10^10, so the bootstrap distribution is enumerable. Each Monte Carlo bound must
    lie between the exact distribution's quantiles at its tail probability plus and minus 4 binomial
    standard errors of that many draws; the fixture's 2.5 % and 0.1 % bands do not overlap, so an interval
    left at 95 % fails."""
    from itertools import combinations_with_replacement

    rng = np.random.default_rng(7)
    a, b = rng.integers(500, 3000, 10), rng.integers(500, 3000, 10)
    exact = {s: {"yields": True, "criterion": True, "test_crash": 5.0, "reach": int(b[s])} for s in range(10)}
    main = {yn.EXACT: exact}
    for variant in yn.NOISY:
        main[variant.name] = {s: {**exact[s], "reach": int(a[s])} for s in range(10)}
    idx = np.array(list(combinations_with_replacement(range(10), 10)))
    counts = (idx[:, :, None] == np.arange(10)).sum(axis=1)
    weight = math.factorial(10) / np.prod([[math.factorial(c) for c in row] for row in counts], axis=1) / 10**10
    assert weight.sum() == pytest.approx(1)
    k = 4  # the median of 10 is the 5th smallest (median_reach)
    diffs = np.sort(a[idx], axis=1)[:, k] - np.sort(b[idx], axis=1)[:, k]
    order = np.argsort(diffs, kind="stable")
    values, cdf = diffs[order], np.cumsum(weight[order])

    def quantile(p):  # the exact distribution's inverted-cdf quantile
        return values[np.searchsorted(cdf, p - 1e-12)]

    answers = yn.answer_intervals(main, [])
    level = yn.familywise_level(answers)
    familywise = yn.answer_intervals(main, [], level=level)
    bands = {}
    for cells, lvl in ((answers, 0.95), (familywise, level)):
        alpha = (1 - lvl) / 2
        reps = max(5000, math.ceil(25 / alpha))  # the study's draws at this level
        slack = 4 * math.sqrt(alpha * (1 - alpha) / reps)
        low, high = cells[yn.NOISY[0].name]["reach"][1:3]
        bands[lvl] = (quantile(alpha - slack), quantile(alpha + slack))
        assert quantile(alpha - slack) <= low <= quantile(alpha + slack)
        assert quantile(1 - alpha - slack) <= high <= quantile(1 - alpha + slack)
    assert bands[level][1] < bands[0.95][0]  # the two levels' lower bounds cannot be confused


def test_each_step_of_the_cost_table_changes_one_thing():
    """Each STEPS pair's two configs differ only in the settings of the change it names, so its row can lay
    a cost at that change; and the table shows each pair against its own reference, not Nav-Q exact."""
    configs = {v.name: v.config for v in yn.VARIANTS}
    changed = {
        (name, reference): {
            k
            for k in configs[name].keys() | configs[reference].keys()
            if configs[name].get(k) != configs[reference].get(k)
        }
        for name, reference, _ in yn.STEPS
    }
    assert list(changed.values()) == [
        {"diff_method", "shots"},
        {"backend", "p1", "p2", "gate_error"},
        {"backend", "p1", "p2"},
        {"backend", "engine", "device"},
        {"diff_method", "spsa_directions"},
    ]
    # the SPSA variant yields on 2 seeds fewer than FakeManilaV2, which yields as Nav-Q exact does
    exact = {s: {"yields": True, "criterion": True, "test_crash": 5.0, "reach": 1000 + 10 * s} for s in range(10)}
    main = {name: {s: dict(row) for s, row in exact.items()} for name in configs}
    spsa = yn.STEPS[-1][0]
    for s in (0, 1):
        main[spsa][s]["yields"] = False
    pairs = [(name, reference) for name, reference, _ in yn.STEPS]
    steps = yn.answer_intervals(main, [], pairs=pairs)
    assert list(steps) == pairs and steps[pairs[-1]]["yields"][0] == pytest.approx(-20.0)
    assert steps[pairs[0]]["yields"][0] == 0 and yn.answer_intervals(main, [])[spsa]["yields"][0] == pytest.approx(-20)
    table = "\n".join(yn.steps_lines(steps, yn.answer_intervals(main, [], pairs=pairs, level=0.99)))
    row = next(line for line in table.splitlines() if line.startswith(f"| {spsa} | {yn.STEPS[-1][1]} |"))
    assert "| SPSA K=1 in place of parameter-shift | -20.0 [" in row and "1 - 0.05 / 20 = 99.75 %" in table


def test_the_papers_claims_hold_only_where_the_interval_is_on_their_side():
    from qnav.statistics import Interval

    above, below, across = (
        Interval(0.1, 0.02, 0.18, 20),
        Interval(-30.0, -50.0, -10.0, 20),
        Interval(0.0, -1.0, 1.0, 20),
    )
    assert yn.claims_reading(above, below) == "higher entropy: holds; deteriorated training: holds"
    assert yn.claims_reading(across, across) == "higher entropy: not resolved; deteriorated training: not resolved"
    flipped = Interval(-0.1, -0.18, -0.02, 20), Interval(30.0, 10.0, 50.0, 20)
    assert yn.claims_reading(*flipped) == (
        "higher entropy: the opposite is resolved; deteriorated training: the opposite is resolved"
    )
    assert yn.claims_reading(None, Interval(1.0, math.nan, math.nan, 1)).count("no interval") == 2
    rows = {s: {"late_entropy": 0.1 * s, "auc": float(s)} for s in range(4)}
    exact = {s: {"late_entropy": 0.1 * s - 0.05, "auc": float(s) + 3} for s in range(4)}
    d = yn._paired_interval(rows, exact, "late_entropy")
    assert d.n == 4 and d.estimate == pytest.approx(0.05) and d.low == pytest.approx(0.05)


def test_the_claims_table_reads_family_wise_at_the_bonferroni_level_of_its_comparisons():
    """Five noisy variants x two claims: 10 comparisons, so 1 - 0.05 / 10 = 99.5 %. One variant's AUC is
    30 lower on average, with per-seed differences -30 +- 30 (standard error 10, so t = 3 on 9 degrees of
    freedom): below 0 at 95 % (t 2.26) but not at 99.5 % (t 3.69). The bounds are Student t's by hand. A
    variant with one seed forms no comparison, so the level counts the rest."""
    from scipy.stats import t

    exact = {s: {"late_entropy": 0.1, "auc": 1000.0 + s} for s in range(10)}
    shift = [-30 + 30 * (-1) ** s for s in range(10)]
    main = {yn.EXACT: exact}
    for i, variant in enumerate(yn.NOISY):
        main[variant.name] = {s: {**exact[s], "auc": exact[s]["auc"] + (shift[s] if i == 0 else 0)} for s in range(10)}
    level, readings = yn.claims_readings(main)
    assert level == pytest.approx(0.995) and set(readings) == {v.name for v in yn.NOISY}
    first = yn.NOISY[0].name
    assert readings[first] == (
        "higher entropy: not resolved; deteriorated training: holds",
        "higher entropy: not resolved; deteriorated training: not resolved",
    )
    d = np.asarray(shift, dtype=float)
    for lvl in (0.95, level):
        half = t.ppf(0.5 + lvl / 2, 9) * d.std(ddof=1) / math.sqrt(10)
        got = yn._paired_interval(main[first], exact, "auc", lvl)
        assert (got.low, got.high) == pytest.approx((d.mean() - half, d.mean() + half))
    main[yn.NOISY[1].name] = {0: main[yn.NOISY[1].name][0]}
    assert yn.claims_readings(main)[0] == pytest.approx(1 - 0.05 / 8)


def test_retention_is_paired_by_start():
    # two starts x two seeds; the noisy continuation keeps 10 points less at start a and 30 less at start b
    rows = []
    for start, base in (("a", 90.0), ("b", 70.0)):
        for seed, jitter in ((0, -1.0), (1, 1.0)):
            exact = {"yield_goal": base + jitter, "criterion": True, "late_entropy": 0.5}
            rows.append({"start": start, "variant": "exact", "seed": seed, **exact})
            loss = 10.0 if start == "a" else 30.0
            met = start == "a" or seed == 0
            noisy = {"yield_goal": base - loss, "criterion": met, "late_entropy": 0.5 + loss / 100}
            rows.append({"start": start, "variant": "noisy", "seed": seed, **noisy})
    lines = yn.continuation_lines(rows, "exact", "starts")
    noisy = next(line for line in lines if line.startswith("| noisy"))
    from qnav.statistics import paired_difference

    d = paired_difference([80.0, 40.0], [90.0, 70.0])
    assert f"{d.estimate:+.1f} [{d.low:+.1f}, {d.high:+.1f}] (2 starts)" in noisy
    assert "3 of 4" in noisy
    c = paired_difference([100.0, 50.0], [100.0, 100.0])  # noisy seeds meeting it: 2 of 2 at a, 1 of 2 at b
    assert f"| {c.estimate:+.0f} [{c.low:+.0f}, {c.high:+.0f}] (2 starts) |" in noisy
    e = paired_difference([0.6, 0.8], [0.5, 0.5])
    assert noisy.rstrip(" |").endswith(f"{e.estimate:+.3f} [{e.low:+.3f}, {e.high:+.3f}] (2 starts)")
    # one shared start (the fine-tuning): its continuations are paired by seed, and each variant counts its own
    one = [r for r in rows if r["start"] == "b"] + [{**rows[0], "variant": "other model"}]
    lines = yn.continuation_lines(one, "exact", "starts")
    noisy = next(line for line in lines if line.startswith("| noisy"))
    g = paired_difference([40.0, 40.0], [69.0, 71.0])
    assert noisy.startswith("| noisy | 1 | 2 |")
    assert f"{g.estimate:+.1f} [{g.low:+.1f}, {g.high:+.1f}] (2 seeds of 1 start)" in noisy
    other = next(line for line in lines if line.startswith("| other model"))
    assert other.startswith("| other model | 1 | 1 |") and "n/a" in other  # its start is not the exact one's


def test_portable_makes_a_start_inside_the_study_relative(tmp_path):
    inside = str((tmp_path / "branches" / "x.pt").resolve())
    assert yn.portable({"init_from": inside}, tmp_path)["init_from"] == "branches/x.pt"
    assert yn.portable({"init_from": "/elsewhere/x.pt"}, tmp_path)["init_from"] == "/elsewhere/x.pt"
    assert yn.portable({"init_from": "none"}, tmp_path)["init_from"] == "none"
    assert np.isfinite(yn._nan_smooth(np.array([np.nan, 1.0, 3.0]), 2)[2])


def test_fine_tuning_starts_every_variant_from_the_same_demonstration_agent(tmp_path, monkeypatch):
    """With a start from demonstrations (here a stand-in for init_from="yielding" that sets every weight to
    0.25, so that the test needs no behaviour cloning), the demonstration agent is built once per model and
    every variant continues from that same file."""
    import torch

    import qnav.config
    import qnav.trainer
    from qnav.study import records

    monkeypatch.setattr(qnav.config, "INIT_FROM", ("none", "yielding"))
    real = qnav.trainer.initialise

    def stand_in(state):
        if state.config.init_from == "yielding":
            with torch.no_grad():
                for p in state.agent.parameters():
                    p.fill_(0.25)
            return
        real(state)

    monkeypatch.setattr(qnav.trainer, "initialise", stand_in)
    assert _main(tmp_path, "--stages", "finetune") == 0
    for name in ("from-demonstrations-navq", "from-demonstrations-nava2c"):
        start = torch.load(tmp_path / "branches" / f"{name}.pt", weights_only=True)
        assert start["episode"] == 0 and all(
            bool((v == 0.25).all()) for k, v in start["agent"].items() if "norm" not in k
        )
    paths = sorted((tmp_path / "records" / "finetune").glob("*/*/seed0.json.gz"))
    assert len(paths) == len(yn.VARIANTS)
    for path in paths:
        config = records.read(path)["config"]
        assert config["init_from"] == f"branches/{path.parent.parent.name}.pt"
    summary = (tmp_path / "summary.md").read_text()
    assert "## Fine-tuning from demonstrations" in summary and "Nav-Q paper noise" in summary.split("Fine-tuning")[1]
    # each start's own greedy outcomes, against the same agent played on highway-env (the other engine),
    # a fresh policy (LSTM state) per scene
    from qnav.evaluation import agent_policy, driving_metrics, run_policy_episodes, spread
    from qnav.factory import checkpoint_config, make_agent, make_env

    preset = yn.PRESETS["smoke"]
    for name in ("from-demonstrations-navq", "from-demonstrations-nava2c"):
        path = tmp_path / "branches" / f"{name}.pt"
        saved = yn.read_start_record(tmp_path, name, path, preset)
        state = torch.load(path, weights_only=True)
        config = checkpoint_config(state, path)
        env = make_env(config)
        agent = make_agent(config, env, critic=False)
        agent.load_state_dict({k: v for k, v in state["agent"].items() if not k.startswith("critic.")})
        agent.eval()
        scenes = spread(env.train_scenes(), preset.train_limit)
        played = [run_policy_episodes(agent_policy(agent), env, [scene], env_impl="highway")[0] for scene in scenes]
        expected = driving_metrics(played, 1.0 / env.config["policy_frequency"])
        for key in ("goal_rate_pct", "crash_rate_pct", "near_miss_rate_pct", "mean_return"):
            assert saved["greedy_train"][key] == pytest.approx(expected[key]), (name, key)
        assert f"| {name} | " in summary
    # another preset's grids: the saved evaluation does not count for it
    assert yn.read_start_record(tmp_path, name, path, yn.PRESETS["quick"]) is None
    path.write_bytes(path.read_bytes() + b"x")  # another start file: its saved evaluation no longer counts
    assert yn.read_start_record(tmp_path, name, path, preset) is None


def _assert_same(a, b, where: str) -> None:
    """``a`` and ``b`` equal to the bit, through dicts, lists and arrays (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple, np.ndarray)) and not isinstance(a, str):
        # element by element: an object array's NaN equals another NaN only if it is the same object
        assert isinstance(b, (list, tuple, np.ndarray)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


def _count_training(monkeypatch) -> list[str]:
    """The names of the run folders qnav.trainer.train is called on from now on (it still trains)."""
    import qnav.trainer

    trained, real_train = [], qnav.trainer.train

    def counting_train(config, out_dir, **kwargs):
        trained.append(Path(out_dir).name)
        return real_train(config, out_dir, **kwargs)

    monkeypatch.setattr(qnav.trainer, "train", counting_train)
    return trained


def _as_another_study(smoke, folder, keep_snapshots=True):
    """The smoke study's main runs laid out as another study keeps its runs (``runs/<slug>/seed<k>``), as
    trained without the yield-noise study's callbacks: no critic_split.csv, no level snapshot."""
    for variant in yn.VARIANTS:
        source, target = smoke / "runs" / "main" / variant.slug / "seed0", folder / "runs" / variant.slug / "seed0"
        # without the evaluations too, so that the study evaluates the copy itself
        skip = shutil.ignore_patterns("critic_split.csv", "yield_level.pt", "*.lock", "eval_*.json")
        shutil.copytree(source, target, ignore=skip)
        if not keep_snapshots:
            shutil.rmtree(target / "checkpoints", ignore_errors=True)


@pytest.mark.slow
def test_reuse_copies_equal_runs_whose_records_equal_the_trained_ones(smoke, tmp_path, monkeypatch):
    import torch

    from qnav.study import records

    other = tmp_path / "learning_check-x"
    _as_another_study(smoke, other)
    trained = _count_training(monkeypatch)
    out = tmp_path / "study"
    assert _main(out, "--stages", "main", "--reuse", str(other)) == 0
    # only the exact run trains again, and only in the scratch replay of its branch point
    assert [name.rsplit("-", 1)[0] for name in trained] == [".seed0.replay"]
    for variant in yn.VARIANTS:
        mine = records.read(out / "records" / "main" / variant.slug / "seed0.json.gz")
        theirs = records.read(smoke / "records" / "main" / variant.slug / "seed0.json.gz")
        for part in ("curves", "evaluation", "totals"):
            _assert_same(mine[part], theirs[part], part)
        _assert_same(mine["extra"]["greedy_train"], theirs["extra"]["greedy_train"], "greedy_train")
        assert mine["extra"]["copied_from"] == f"learning_check-x/runs/{variant.slug}/seed0"
        # the whole updates' critic columns are those CriticSplit wrote; the scene groups' are unknown
        split, trained_split = mine["extra"]["critic_split"], theirs["extra"]["critic_split"]
        for key in ("episode", "episodes", "selected_episodes", "value_rmse", "grad_cos_hidden"):
            np.testing.assert_array_equal(split[key], trained_split[key], err_msg=key)
        assert np.isnan(split["value_rmse_selected"]).all() and np.isnan(split["rows_other"]).all()
        assert mine["extra"]["branch_episode"] == theirs["extra"]["branch_episode"]
    # the branch point recovered by the replay is the one the trained run kept
    mine, theirs = (torch.load(d / "branches" / "from-exact-seed0.pt", weights_only=True) for d in (out, smoke))
    assert mine["episode"] == theirs["episode"] and mine["level_reached"] == theirs["level_reached"]
    for key, value in theirs["agent"].items():
        assert torch.equal(mine["agent"][key], value), key
    exact = next(v.slug for v in yn.VARIANTS if v.name == yn.EXACT)
    assert not list((out / "runs" / "main" / exact).glob(".*replay*"))  # the scratch is gone
    assert "| Nav-Q exact |" in (out / "summary.md").read_text()
    assert "Copied runs (NavA2C 1, Nav-Q exact 1," in (out / "summary.md").read_text()
    assert f"({', '.join(f'{v.name} 1' for v in yn.VARIANTS)}) did not split" in (out / "summary.md").read_text()
    assert f"learning_check-x/runs/{exact}/seed0" in (out / "runs.csv").read_text()


@pytest.mark.slow
def test_reusing_a_yield_noise_folder_keeps_its_critic_split_and_branch_points(smoke, tmp_path, monkeypatch):
    """Another folder reusing this study's own (runs/<stage>/.../seed<k>, with critic_split.csv and the level
    snapshot): no run or continuation trains, not even a replay (only the demonstration starts are built,
    to the same bytes), and every record is the trained one, the critic's scene groups included."""
    from qnav.study import records

    trained = _count_training(monkeypatch)
    out = tmp_path / "study"
    assert _main(out, "--reuse", str(smoke)) == 0
    assert set(trained) <= {"start"}  # the demonstration starts' scratch build, which trains no update
    for start in sorted((smoke / "branches").glob("*.pt")):
        assert (out / "branches" / start.name).read_bytes() == start.read_bytes(), start.name
    paths = sorted(p.relative_to(smoke) for p in (smoke / "records").glob("*/**/seed*.json.gz"))
    assert paths == sorted(p.relative_to(out) for p in (out / "records").glob("*/**/seed*.json.gz"))
    assert any(p.parts[1] == "branching" for p in paths)
    for path in paths:
        mine, theirs = records.read(out / path), records.read(smoke / path)
        for part in ("config", "curves", "evaluation", "totals"):
            _assert_same(mine[part], theirs[part], f"{path}: {part}")
        for key in ("critic_split", "greedy_train", "branch_episode"):
            _assert_same(mine["extra"][key], theirs["extra"][key], f"{path}: {key}")
    split = records.read(out / paths[-1])["extra"]["critic_split"]
    assert np.isfinite(split["value_explained_variance_other"]).any()
    summary = (out / "summary.md").read_text()
    assert "Copied runs (NavA2C 1," in summary and "did not split" not in summary
    assert f"Copied continuations ({len(yn.NAVQ_VARIANTS)} of the {len(yn.NAVQ_VARIANTS)} branching" in summary


def test_a_replay_that_parts_from_the_copied_run_is_refused(smoke, tmp_path):
    from qnav.callbacks import LevelSnapshot
    from qnav.rundir import RunDir, RunDirError

    other = tmp_path / "other"
    _as_another_study(smoke, other, keep_snapshots=False)  # the replay starts from episode 0
    exact = next(v for v in yn.VARIANTS if v.name == yn.EXACT)
    run_dir = other / "runs" / exact.slug / "seed0"
    lines = (run_dir / "metrics.csv").read_text().splitlines(keepends=True)
    header, first = lines[0].strip().split(","), lines[1].split(",")
    first[header.index("return")] = "123.0"  # as if that run had played another first episode
    (run_dir / "metrics.csv").write_text("".join([lines[0], ",".join(first), *lines[2:]]))
    preset = yn.PRESETS["smoke"]
    _, selected = yn.scenes_of(preset)
    snapshot = LevelSnapshot(run_dir, selected, preset.level, "yield_level")
    with pytest.raises(RunDirError, match="gives another episode 0 \\(return"):
        yn.replay_level_snapshot(run_dir, snapshot)
    assert not snapshot.path.exists() and not RunDir(run_dir).snapshots.exists()


def test_reuse_must_name_a_study_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _main(tmp_path / "out", "--reuse", str(tmp_path / "nothing"))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--reuse must name a study folder" in err


def test_the_replay_forks_the_last_kept_snapshot_and_recovers_the_level_snapshot(tmp_path, monkeypatch):
    import torch

    from qnav.callbacks import LevelSnapshot
    from qnav.config import TrainConfig
    from qnav.learning_speed import Level
    from qnav.rundir import RunDir
    from qnav.trainer import train

    preset = yn.PRESETS["smoke"]
    nava2c = next(v for v in yn.VARIANTS if v.name == "NavA2C")
    settings = {"episodes": 12, "num_envs": 2, "snapshot_every": 4, "checkpoint_every": 2}
    config = TrainConfig.from_dict({**yn.config_for(nava2c, preset.main, 0), **settings})
    _, selected = yn.scenes_of(preset)  # the smoke preset's level counts every scene
    level = Level(6, 0.0)  # reached at episode 6: the update of episodes 4-5, after the snapshot of episode 4
    watched, plain = tmp_path / "watched", tmp_path / "plain"
    train(config, watched, progress=False, callbacks=[LevelSnapshot(watched, selected, level, "yield_level")])
    train(config, plain, progress=False)
    assert RunDir(plain).snapshot_episodes() == [4, 8, 12]
    forked, real_fork = [], RunDir.fork

    def recording_fork(self, source, episode):
        forked.append(episode)
        return real_fork(self, source, episode)

    monkeypatch.setattr(RunDir, "fork", recording_fork)
    stale = tmp_path / ".plain.replay-999999999"  # a scratch left by a process that is gone
    stale.mkdir()
    snapshot = LevelSnapshot(plain, selected, level, "yield_level")
    yn.replay_level_snapshot(plain, snapshot)
    assert forked == [4] and not stale.exists()
    mine = torch.load(snapshot.path, weights_only=True)
    theirs = torch.load(watched / "checkpoints" / "yield_level.pt", weights_only=True)
    assert mine["episode"] == theirs["episode"] == 6 and mine["level_reached"] == theirs["level_reached"] == 6
    for key, value in theirs["agent"].items():
        assert torch.equal(mine["agent"][key], value), key
    # reached in the update that ends on the snapshot of episode 4: that snapshot's state, nothing trained
    level, watched = Level(4, 0.0), tmp_path / "watched4"
    train(config, watched, progress=False, callbacks=[LevelSnapshot(watched, selected, level, "at4")])
    snapshot, forked[:] = LevelSnapshot(plain, selected, level, "at4"), []
    yn.replay_level_snapshot(plain, snapshot)
    mine = torch.load(snapshot.path, weights_only=True)
    theirs = torch.load(watched / "checkpoints" / "at4.pt", weights_only=True)
    assert forked == [4] and mine["episode"] == theirs["episode"] == 4 and mine["level_reached"] == 4
    for key, value in theirs["agent"].items():
        assert torch.equal(mine["agent"][key], value), key


def test_variant_plans_only_the_named_variants_runs(tmp_path, capsys):
    preset = yn.PRESETS["smoke"]
    everything = yn.plan(tmp_path, preset, ("main",))
    chosen = yn.plan(tmp_path, preset, ("main",), variants=["NavA2C", yn.EXACT])
    assert len(everything) == len(yn.VARIANTS) * len(preset.main.seeds)
    slugs = {Path(job["run_dir"]).parent.name for job in chosen}
    assert slugs == {v.slug for v in yn.VARIANTS if v.name in ("NavA2C", yn.EXACT)} and len(chosen) == 2
    assert _main(tmp_path / "out", "--variant", "Nav-Q exactly") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--variant 'Nav-Q exactly' is not a variant" in err


@pytest.mark.parametrize("name", ["NavA2C", "Nav-Q exact", "Nav-Q paper noise"])
def test_three_variants_are_the_learning_checks_rate_runs(name):
    """What --reuse relies on (docs/yield-noise.md#variants-recipe-and-pairing): on the default recipe, these
    variants' paper-preset runs have the resolved configs of the learning check's rate / rate-noisy runs of the
    same seed."""
    from qnav.study import same_config, study_config

    lc = yn.LC
    twin = {
        "NavA2C": ("rate", "NavA2C"),
        "Nav-Q exact": ("rate", "Nav-Q"),
        "Nav-Q paper noise": ("rate-noisy", "Nav-Q noisy"),
    }
    preset_name, twin_name = twin[name]
    variant = next(v for v in yn.VARIANTS if v.name == name)
    theirs = next(v for v in lc.variants_for(preset_name) if v.name == twin_name)
    preset = yn.PRESETS["paper"]
    assert preset.main.seeds == lc.PRESETS[preset_name].seeds
    for seed in (0, 19):
        config = yn.config_for(variant, preset.main, seed)
        assert same_config(study_config(theirs, lc.PRESETS[preset_name], seed), config)
