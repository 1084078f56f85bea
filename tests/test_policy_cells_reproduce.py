"""`hapticworld eval policy` reproduces the shipped tables' cells (models/policies/<task>/cells):
the first trials of each task's upper-bound cell in physics and of its feedback-on policy's cell
inside the task's shipped model, trial for trial. A trial's seed depends on its index only
(`trial_seed`), so the first trials of a 20-trial cell are those of a shorter run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.test_model_data import one_torch_thread  # noqa: F401 (fixture)
from tools.cli import main

POLICIES = Path(__file__).resolve().parents[1] / "models" / "policies"
# What a trial's line says that does not depend on the machine's speed.
OUTCOME = ("trial", "seed", "task", "world", "success", "steps", "success_step", "replay_success", "policy",
           "max_steps", "full_rollout", "instruction")


def shipped_trials(task: str, cell: str, count: int) -> list[dict]:
    lines = (POLICIES / task / "cells" / f"{cell}.jsonl").read_text().splitlines()
    return [t for t in map(json.loads, lines) if "trial" in t][:count]


def rerun(capsys, argv: list[str]) -> list[dict]:
    assert main(argv) == 0
    return [t for t in map(json.loads, capsys.readouterr().out.splitlines()) if "trial" in t]


def assert_same_trials(ran: list[dict], shipped: list[dict]):
    assert len(ran) == len(shipped)
    for new, old in zip(ran, shipped):
        assert {k: new.get(k) for k in OUTCOME if k in old} == {k: old[k] for k in OUTCOME if k in old}
        if old.get("judge_p") is not None:   # the judge's verdict on every frame, as saved (rounded)
            assert new["judge_p"] == pytest.approx(old["judge_p"], abs=1.5e-3)


@pytest.mark.parametrize("task", ["wipe", "microwave", "box_pivot", "kettlebell"])
def test_the_upper_bounds_physics_cell_reproduces(task, capsys, one_torch_thread):
    shipped = shipped_trials(task, "physics.physics", 2)
    ran = rerun(capsys, ["eval", "policy", "--policy", str(POLICIES / task / "physics.pt"), "--world", "physics",
                         "--task", task, "--trials", "2", "--seed", "1000", "--json"])
    assert_same_trials(ran, shipped)


@pytest.mark.parametrize("task", ["wipe", "microwave", "box_pivot", "kettlebell"])
def test_the_feedback_on_policys_cell_inside_the_model_reproduces(task, capsys, one_torch_thread):
    shipped = shipped_trials(task, "fb_on.learned", 1)
    ran = rerun(capsys, ["eval", "policy", "--policy", str(POLICIES / task / "policy.pt"), "--world", "learned",
                         "--task", task, "--trials", "1", "--seed", "1000", "--full-rollouts", "--json"])
    assert_same_trials(ran, shipped)
