"""Probes (hw_core/sim/probes.py, hw_core/model/probe.py, `hapticworld eval probe`): the probe
episodes' commands are identical in every variant and in the free-motion episode; the physics's
resistance is ordered as each probe says (the probe is meaningful); the pass/fail rule on
synthetic predictions (a predictor that sees the scene passes, the commands-only stand-in
fails because its prediction cannot differ); the CLI's errors name what to fix."""

import json

import numpy as np
import pytest

from hw_core.data import read_episode
from hw_core.model.probe import MIN_FRACTION, Predictor, baseline_predictor, judge, probe_report
from hw_core.sim.probes import LEAD_IN_STEPS, PROBES, generate_probe
from tools.cli import build_parser, main

pytestmark = pytest.mark.timeout(300)

ALL = [(task, probe) for task, probes in PROBES.items() for probe in probes]
RENDERED = ("box_pivot", "presence")   # the one made with frames, for the predictor-level tests


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("probe_cache")


@pytest.fixture(scope="module")
def generated(cache):
    made = {}

    def get(task, probe):
        if (task, probe.name) not in made:
            render = (task, probe.name) == RENDERED
            made[(task, probe.name)] = generate_probe(probe, cache / task / probe.name, render=render)
        return made[(task, probe.name)]

    return get


def recorded_commands(path):
    return np.array([body["q"] for _, body in read_episode(path).messages("/follower/cmd")])


@pytest.mark.parametrize("task,probe", ALL, ids=[f"{t}-{p.name}" for t, p in ALL])
def test_probe_commands_are_identical_and_the_physics_is_ordered(generated, task, probe):
    episodes = generated(task, probe)
    reference = recorded_commands(episodes.free_motion)
    assert np.array_equal(reference, episodes.commands)
    for name, path in episodes.paths.items():
        assert np.array_equal(recorded_commands(path), reference), name
    # the window lies after the lead-in, where a model's rollout has started
    assert len(episodes.window) >= 5 and episodes.window[0] >= LEAD_IN_STEPS
    values = [episodes.physics[v.name]["resistance_n"] for v in probe.variants]
    assert all(b > a for a, b in zip(values[:-1], values[1:])), dict(zip([v.name for v in probe.variants], values))
    for v, value in zip(probe.variants, values):
        if not v.contact:      # nothing touched: the same as free motion
            assert value < 0.5, (v.name, value)
    assert values[-1] > 2.0


def test_kettlebell_resistance_follows_the_masses(generated):
    (probe,) = PROBES["kettlebell"]
    physics = generated("kettlebell", probe).physics
    light, middle, heavy = (physics[v.name]["resistance_n"] for v in probe.variants)
    assert 1.5 < heavy / light < 5.0 and middle / light > 1.3   # masses: 1 : 1.96 : 2.96


def test_the_door_pulls_back_harder_the_more_open_it_is(generated):
    probe = next(p for p in PROBES["microwave"] if p.name == "door_angle")
    physics = generated("microwave", probe).physics
    less, more = (physics[v.name]["resistance_n"] for v in probe.variants)
    assert more - less > 1.0   # N: the spring, wound 22° further (1.5 N·m/rad at ~0.2 m)


def test_a_cached_probe_is_reused(generated, cache):
    probe = next(p for t, p in ALL if (t, p.name) == RENDERED)
    first = generated(*RENDERED[:1], probe)
    again = generate_probe(probe, cache / RENDERED[0] / RENDERED[1], render=True)
    assert again.from_cache and np.array_equal(again.commands, first.commands)
    assert again.physics == first.physics


# ----------------------------------------------------------------------------- the rule
def test_the_rule_passes_ordered_predictions_with_large_enough_differences():
    physics = {"a": 1.0, "b": 5.0, "c": 9.0}
    verdict = judge(["a", "b", "c"], physics, {"a": 3.0, "b": 5.5, "c": 8.0})
    assert verdict["passed"], verdict
    assert [p["fraction"] for p in verdict["pairs"]] == pytest.approx([2.5 / 4, 2.5 / 4])


@pytest.mark.parametrize("predicted,why", [
    ({"a": 3.0, "b": 4.0, "c": 8.0}, "25%"),                  # ordered, one step too small
    ({"a": 5.0, "b": 3.0, "c": 9.0}, "b not above a"),        # out of order
    ({"a": 4.0, "b": 4.0, "c": 4.0}, "not above"),            # flat
    ({"a": 1.0, "b": float("nan"), "c": 9.0}, "no prediction"),
])
def test_the_rule_fails_disordered_flat_or_timid_predictions(predicted, why):
    verdict = judge(["a", "b", "c"], {"a": 1.0, "b": 5.0, "c": 9.0}, predicted)
    assert not verdict["passed"] and why in verdict["reason"]
    assert MIN_FRACTION == 0.5


class CommandsOnly:
    """A stand-in for the saved commands-only baseline: predict(actions) → torques."""

    def predict(self, actions):
        a = np.asarray(actions, float)
        return np.concatenate([np.sin(a[:, :4]) * 3.0, np.cos(a[:, 4:])], axis=1)


def scaled(episodes, fraction):
    """A predictor that sees the scene: free motion + `fraction` of the measured contact torque."""
    free = episodes.torques["free_motion"]
    return Predictor("model", f"{fraction:.0%} of physics",
                     lambda ep: free + fraction * (ep["torques"].astype(float) - free))


def test_probe_report_passes_a_predictor_that_sees_and_fails_the_commands_only_one(generated):
    probe = next(p for t, p in ALL if (t, p.name) == RENDERED)
    episodes = generated(*RENDERED[:1], probe)
    report = probe_report(episodes, [scaled(episodes, 0.8), baseline_predictor(CommandsOnly())])
    assert report["commands_identical"] and report["physics_ordered"]
    assert report["verdicts"]["model"]["passed"], report["verdicts"]["model"]
    baseline = report["verdicts"]["baseline"]
    assert not baseline["passed"] and baseline["identical_predictions"]
    assert "same in every variant" in baseline["reason"]
    timid = probe_report(episodes, [scaled(episodes, 0.3)])["verdicts"]["model"]
    assert not timid["passed"] and "30%" in timid["reason"]


# ----------------------------------------------------------------------------- the CLI
def test_eval_probe_parses_beside_eval():
    args = build_parser().parse_args(["eval", "probe", "kettlebell", "--json", "--model", "m.pt"])
    assert args.task == "kettlebell" and args.json and str(args.model) == "m.pt"
    args = build_parser().parse_args(["eval", "some_dir", "--json"])
    assert str(args.data) == "some_dir" and not hasattr(args, "task")


def test_eval_probe_names_the_tasks_for_an_unknown_one_and_missing_files(capsys, tmp_path):
    assert main(["eval", "probe", "juggling"]) == 2
    err = capsys.readouterr().err
    assert "no probes for task 'juggling'" in err and "kettlebell, microwave, box_pivot, wipe" in err
    assert main(["eval", "probe", "kettlebell", "--model", str(tmp_path / "nope.pt")]) == 2
    assert "--model" in capsys.readouterr().err


def test_eval_probe_physics_only_json_and_plot(generated, cache, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("hw_core.paths.MODELS", tmp_path / "no_models")  # no shipped model: physics only
    probe = next(p for t, p in ALL if (t, p.name) == RENDERED)
    generated(*RENDERED[:1], probe)
    assert main(["eval", "probe", "box_pivot", "--cache", str(cache / "box_pivot"), "--out", str(tmp_path),
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["task"] == "box_pivot" and result["model"] is None and result["passed"] == {}
    assert "no shipped model" in result["model_choice"]
    (report,) = result["probes"]
    assert report["from_cache"] and report["physics_ordered"] and report["commands_identical"]
    assert (tmp_path / "probe_box_pivot.png").is_file()
    monkeypatch.undo()                       # shipped models again: `--model none` still asks physics alone
    assert main(["eval", "probe", "box_pivot", "--cache", str(cache / "box_pivot"), "--out", str(tmp_path),
                 "--model", "none", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["model"] is None and result["passed"] == {} and result["model_choice"].startswith("none")


def test_eval_probe_runs_a_saved_commands_only_baseline_and_says_why_it_fails(generated, cache, tmp_path, capsys,
                                                                              monkeypatch):
    from hw_core.model.baseline import CommandBaseline, save_baseline

    monkeypatch.setattr("hw_core.paths.MODELS", tmp_path / "no_models")  # the baseline alone, no shipped model

    stats = {"action_mean": np.zeros(8), "action_std": np.ones(8), "tau_mean": np.zeros(8), "tau_std": np.ones(8)}
    path = save_baseline(CommandBaseline(history=8, hidden=16, rate_hz=10.0, norm_stats=stats), tmp_path / "b.pt")
    probe = next(p for t, p in ALL if (t, p.name) == RENDERED)
    generated(*RENDERED[:1], probe)
    args = ["eval", "probe", "box_pivot", "--cache", str(cache / "box_pivot"), "--out", str(tmp_path),
            "--baseline", str(path)]
    assert main(args + ["--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["passed"] == {"baseline": False}
    verdict = result["probes"][0]["verdicts"]["baseline"]
    assert verdict["identical_predictions"] and "same in every variant" in verdict["reason"]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "baseline  FAIL: its prediction is the same in every variant" in table
    assert "baseline: fails the box_pivot probes" in table


def test_a_cache_folder_holding_other_episodes_is_refused_not_emptied(tmp_path, capsys):
    folder = tmp_path / "kettlebell" / "masses"
    folder.mkdir(parents=True)
    (folder / "mine.mcap").write_bytes(b"not a probe's")
    assert main(["eval", "probe", "kettlebell", "--cache", str(tmp_path / "kettlebell")]) == 2
    assert "not this probe's (mine.mcap" in capsys.readouterr().err
    assert (folder / "mine.mcap").read_bytes() == b"not a probe's"


def test_eval_probe_names_a_bad_device(capsys, tmp_path):
    # wipe has a shipped model, so the device is resolved (before any episode is made)
    assert main(["eval", "probe", "wipe", "--cache", str(tmp_path), "--device", "tpu"]) == 2
    assert "--device: device 'tpu'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
