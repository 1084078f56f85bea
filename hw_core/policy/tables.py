"""The paper's policy tables (issue 16, Q3 and Q4) from saved `hapticworld eval policy --json` runs.

A cell is one `eval policy` run: its JSON lines saved as `<dir>/<task>/<configuration>.<world>.jsonl`
(one object per trial, then the summary). The configuration is the policy's row in the paper's
tables (e.g. `fb_on`: torque-conditioned, trained on demonstrations collected inside the model
with feedback; `physics`: the same policy trained on demonstrations collected in physics, the
upper bound); the world is `physics` (the task's `success()`) or `learned` (the success judge
on the model's frames).

- Q3: success in physics per configuration.
- Q4: success inside the model against success in physics, per configuration, with the gap;
  beside it, the commands each in-model trial sent replayed in physics (free of the judge's
  error: how far the model's world let the policy act as it would in physics).

A cell's trials must all be of one task and world; a row whose two cells did not start from the
same seeded starts (the trials' scene seeds) is refused.
"""

from __future__ import annotations

import json
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

from hw_core.policy.evaluate import MAX_STEPS

WORLDS = ("physics", "learned")


class PolicyTableError(ValueError):
    pass


@dataclass
class Cell:
    task: str
    configuration: str
    world: str
    seed: int                 # eval policy's --seed (-1 where the summary line is missing)
    trial_seeds: tuple        # each trial's scene seed: the same starts in both worlds
    successes: int
    path: Path
    # Inside the model: how many trials' commands, replayed in physics, succeeded (None: physics,
    # or a trial stopped at the judge's first success: its replay says nothing of the policy)
    replay_successes: int | None = None
    policy: str = ""          # the trials' policy, name@step
    max_steps: int | None = None
    rows: tuple = field(default=(), repr=False, compare=False)   # the trial lines as read

    @property
    def trials(self) -> int:
        return len(self.trial_seeds)

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0


def read_cell(path: Path | str) -> Cell:
    """One saved `eval policy --json` run (see the module's docstring for its name)."""
    path = Path(path)
    configuration, _, world = path.name.removesuffix(".jsonl").rpartition(".")
    if world not in WORLDS or not configuration:
        raise PolicyTableError(f"{path}: name it <configuration>.<world>.jsonl, world one of {', '.join(WORLDS)}")
    trials, summary = [], {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip().startswith("{"):
            continue  # a progress or warning line saved with the output
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise PolicyTableError(f"{path}:{number}: not JSON ({exc})") from None
        if row.get("summary"):
            summary = row
            continue
        missing = [key for key in ("task", "world", "seed", "success") if key not in row]
        if missing:
            raise PolicyTableError(f"{path}:{number}: a trial line without {', '.join(missing)} "
                                   f"(not an `eval policy --json` line)")
        trials.append(row)
    if not trials:
        raise PolicyTableError(f"{path}: no trials (save `hapticworld eval policy --json` to it)")
    for key in ("task", "world"):
        values = {t[key] for t in trials}
        if len(values) != 1:
            raise PolicyTableError(f"{path}: trials of several {key}s: {sorted(values)}")
    if trials[0]["world"] != world:
        raise PolicyTableError(f"{path}: named {world} but its trials ran in {trials[0]['world']}")
    policies = {str(t.get("policy", "")) for t in trials}
    if len(policies) != 1:
        raise PolicyTableError(f"{path}: trials of several policies: {sorted(policies)}")
    max_steps = trials[0].get("max_steps", summary.get("max_steps", MAX_STEPS))
    # A trial run to its cap (to the judge's first success only, it may have stopped at step 0).
    whole = all(t.get("full_rollout") or t["steps"] >= t.get("max_steps", max_steps) for t in trials)
    replayed = world == "learned" and whole and all(t.get("replay_success") is not None for t in trials)
    return Cell(task=trials[0]["task"], configuration=configuration, world=world,
                seed=int(summary.get("seed", -1)), trial_seeds=tuple(int(t["seed"]) for t in trials),
                successes=sum(bool(t["success"]) for t in trials), path=path,
                replay_successes=sum(bool(t["replay_success"]) for t in trials) if replayed else None,
                policy=policies.pop(), max_steps=max_steps, rows=tuple(trials))


def read_cells(directory: Path | str) -> dict[str, dict[str, dict[str, Cell]]]:
    """{task: {configuration: {world: Cell}}} of every cell under `directory`."""
    if not Path(directory).is_dir():
        raise PolicyTableError(f"{directory}: no such directory")
    cells: dict = {}
    for path in sorted(Path(directory).rglob("*.jsonl")):
        cell = read_cell(path)
        row = cells.setdefault(cell.task, {}).setdefault(cell.configuration, {})
        if cell.world in row:
            raise PolicyTableError(f"two {cell.world} cells for {cell.task} / {cell.configuration}: "
                                   f"{row[cell.world].path} and {path}")
        row[cell.world] = cell
    if not cells:
        raise PolicyTableError(f"{directory}: no saved eval policy runs (*.jsonl)")
    return cells


def _fraction(cell: Cell | None) -> str:
    return f"{cell.successes}/{cell.trials}" if cell else "–"


def q3_table(cells: dict, labels: dict[str, str] | None = None) -> str:
    """Success in physics, one row per task and configuration."""
    labels = labels or {}
    rows = ["| task | policy | success in physics |", "|---|---|---|"]
    for task, configurations in cells.items():
        for configuration, worlds in configurations.items():
            rows.append(f"| {task} | {labels.get(configuration, configuration)} | {_fraction(worlds.get('physics'))} |")
    return "\n".join(rows)


def q4_table(cells: dict, labels: dict[str, str] | None = None) -> str:
    """Success inside the model against success in physics, and the gap in trials."""
    labels = labels or {}
    rows = ["| task | policy | inside the model (judge) | in physics | gap (trials) | the in-model commands in physics |",
            "|---|---|---|---|---|---|"]
    for task, configurations in cells.items():
        for configuration, worlds in configurations.items():
            learned, physics = worlds.get("learned"), worlds.get("physics")
            gap = "–"
            if learned and physics:
                if learned.trial_seeds != physics.trial_seeds:
                    raise PolicyTableError(f"{task} / {configuration}: the trials inside the model ({learned.trials}, "
                                           f"--seed {learned.seed}) and in physics ({physics.trials}, --seed "
                                           f"{physics.seed}) did not start from the same seeded starts")
                for what, a, b in (("policy", learned.policy, physics.policy),
                                   ("step cap", learned.max_steps, physics.max_steps)):
                    if a != b:
                        raise PolicyTableError(f"{task} / {configuration}: the trials inside the model and in physics "
                                               f"ran with another {what} ({a} against {b}: {learned.path}, {physics.path})")
                gap = f"{learned.successes - physics.successes:+d}"
            replay = (f"{learned.replay_successes}/{learned.trials}"
                      if learned and learned.replay_successes is not None else "–")
            rows.append(f"| {task} | {labels.get(configuration, configuration)} | {_fraction(learned)} | "
                        f"{_fraction(physics)} | {gap} | {replay} |")
    return "\n".join(rows)


def plot_task(task: str, configurations: dict, path: Path | str, labels: dict[str, str] | None = None) -> Path:
    """One bar pair per configuration: success rate inside the model and in physics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or {}
    names = list(configurations)
    fig, ax = plt.subplots(figsize=(1.8 + 1.8 * len(names), 4.2))
    width = 0.38
    for offset, world, colour in ((-width / 2, "learned", "#4c78a8"), (width / 2, "physics", "#f58518")):
        rates = [configurations[n][world].rate if world in configurations[n] else 0.0 for n in names]
        bars = ax.bar([i + offset for i in range(len(names))], rates, width,
                      label="inside the model (judge)" if world == "learned" else "in physics (success())",
                      color=colour)
        for bar, name in zip(bars, names):
            cell = configurations[name].get(world)
            ax.annotate(_fraction(cell), (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(names)), [textwrap.fill(labels.get(n, n), 24) for n in names], fontsize=8)
    ax.set_ylim(0, 1.3)
    ax.set_yticks([0, 0.25, 0.5, 0.75, 1.0])
    ax.set_ylabel("success rate")
    ax.set_title(f"{task}: policies inside the model and in physics")
    ax.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
