"""The Q3 / Q4 tables from saved `eval policy --json` runs (hw_core/policy/tables.py)."""

import json

import pytest

from hw_core.policy.evaluate import trial_seed
from hw_core.policy.tables import PolicyTableError, plot_task, q3_table, q4_table, read_cells


def save_cell(directory, task, configuration, world, outcomes, seed=0, extra_lines=(), policy="p.pt@10",
              max_steps=50, full=True):
    """`full`: inside the model, each rollout ran to the cap (--full-rollouts), else a success
    stopped it at the judge's first success (step 40)."""
    path = directory / task / f"{configuration}.{world}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = list(extra_lines)
    stops_early = world == "physics" or not full
    lines += [json.dumps({"trial": i, "seed": trial_seed(seed, i), "task": task, "world": world, "success": ok,
                          "steps": 40 if ok and stops_early else max_steps, "success_step": 40 if ok else None,
                          "sim_s": 5.0, "wall_s": 1.0, "policy": policy, "max_steps": max_steps,
                          "full_rollout": full if world == "learned" else None,
                          "replay_success": (i == 0) if world == "learned" else None})
              for i, ok in enumerate(outcomes)]
    lines.append(json.dumps({"summary": True, "task": task, "world": world, "seed": seed,
                             "trials": len(outcomes), "successes": sum(outcomes)}))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_tables_count_each_cells_successes_and_the_gap_between_the_worlds(tmp_path):
    save_cell(tmp_path, "wipe", "fb_on", "physics", [True, True, False, True])
    save_cell(tmp_path, "wipe", "fb_on", "learned", [True, True, True, True], extra_lines=["loading…"])
    save_cell(tmp_path, "wipe", "physics", "physics", [True, False, False, False])
    cells = read_cells(tmp_path)
    assert cells["wipe"]["fb_on"]["physics"].successes == 3 and cells["wipe"]["fb_on"]["learned"].rate == 1.0
    q3 = q3_table(cells, {"fb_on": "with feedback"})
    assert "| wipe | with feedback | 3/4 |" in q3 and "| wipe | physics | 1/4 |" in q3
    q4 = q4_table(cells)
    assert "| wipe | fb_on | 4/4 | 3/4 | +1 | 1/4 |" in q4     # one in-model trial's commands worked in physics
    assert "| wipe | physics | – | 1/4 | – | – |" in q4   # no in-model cell yet: no gap
    png = plot_task("wipe", cells["wipe"], tmp_path / "plots" / "wipe.png")
    assert png.stat().st_size > 1000


def test_cells_that_did_not_start_from_the_same_starts_are_refused(tmp_path):
    save_cell(tmp_path, "wipe", "fb_on", "physics", [True, False], seed=0)
    save_cell(tmp_path, "wipe", "fb_on", "learned", [True, False], seed=1)
    with pytest.raises(PolicyTableError, match="same seeded starts"):
        q4_table(read_cells(tmp_path))


def test_in_model_rollouts_stopped_at_the_judges_success_give_no_replay_figure(tmp_path):
    save_cell(tmp_path, "wipe", "fb_on", "learned", [True, False, True], full=False)
    cell = read_cells(tmp_path)["wipe"]["fb_on"]["learned"]
    assert cell.replay_successes is None      # two replays were of the start of a rollout only
    assert "| wipe | fb_on | 2/3 | – | – | – |" in q4_table(read_cells(tmp_path))


def test_cells_of_another_policy_or_step_cap_are_not_compared(tmp_path):
    save_cell(tmp_path / "a", "wipe", "fb_on", "physics", [True], policy="policy.pt@8000")
    save_cell(tmp_path / "a", "wipe", "fb_on", "learned", [True], policy="policy.pt@4000")
    with pytest.raises(PolicyTableError, match="another policy \\(policy.pt@4000 against policy.pt@8000"):
        q4_table(read_cells(tmp_path / "a"))
    save_cell(tmp_path / "b", "wipe", "fb_on", "physics", [True], max_steps=100)
    save_cell(tmp_path / "b", "wipe", "fb_on", "learned", [True])
    with pytest.raises(PolicyTableError, match="another step cap \\(50 against 100"):
        q4_table(read_cells(tmp_path / "b"))


def test_a_badly_named_or_empty_cell_says_what_to_do(tmp_path):
    (tmp_path / "wipe").mkdir()
    bad = tmp_path / "wipe" / "fb_on.mars.jsonl"
    bad.write_text("{}\n")
    with pytest.raises(PolicyTableError, match="<configuration>.<world>.jsonl"):
        read_cells(tmp_path)
    bad.unlink()
    (tmp_path / "wipe" / "fb_on.physics.jsonl").write_text("nothing here\n")
    with pytest.raises(PolicyTableError, match="no trials"):
        read_cells(tmp_path)
    (tmp_path / "wipe" / "fb_on.physics.jsonl").write_text('{"trial": 0, "seed": 1}\n')
    with pytest.raises(PolicyTableError, match="without task, world, success"):
        read_cells(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyTableError, match="no saved eval policy runs"):
        read_cells(tmp_path / "empty")


def test_a_cell_whose_trials_ran_in_the_other_world_is_refused(tmp_path):
    path = save_cell(tmp_path, "wipe", "fb_on", "learned", [True])
    path.rename(path.with_name("fb_on.physics.jsonl"))
    with pytest.raises(PolicyTableError, match="named physics but its trials ran in learned"):
        read_cells(tmp_path)


def test_the_command_prints_both_tables_and_writes_a_plot_per_task(tmp_path, capsys):
    from tools.cli import main

    save_cell(tmp_path, "wipe", "fb_on", "physics", [True, False])
    save_cell(tmp_path, "wipe", "fb_on", "learned", [True, True])
    assert main(["eval", "policy-tables", str(tmp_path), "--plots", str(tmp_path / "plots"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["wipe"]["fb_on"]["learned"] == {"successes": 2, "trials": 2, "seed": 0, "replay_successes": 1}
    assert (tmp_path / "plots" / "policies_wipe.png").is_file()
    assert main(["eval", "policy-tables", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err
