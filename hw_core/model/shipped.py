"""The shipped world models: models/<name>/model.pt, each with its model card
models/<name>/README.md. The card's `tasks` row names, in backticks, the tasks whose episodes
the model was trained on (the "task" of the episodes' metadata), e.g.

    | tasks | `wipe`, `wipe_sim_teleop` |

`hapticworld eval DIR` without --model picks the model whose card names the task of DIR's
episodes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from hw_core.paths import MODELS

_TASKS_ROW = re.compile(r"^\|\s*tasks\s*\|(?P<cell>[^|]*)\|", re.MULTILINE)


class NoShippedModel(LookupError):
    pass


@dataclass(frozen=True)
class ShippedModel:
    name: str              # the folder under models/
    path: Path             # its model.pt
    tasks: tuple[str, ...]


def card_tasks(card_text: str) -> tuple[str, ...]:
    """The task names of a model card's `tasks` row (none when it has no such row)."""
    row = _TASKS_ROW.search(card_text)
    return tuple(re.findall(r"`([^`]+)`", row.group("cell"))) if row else ()


def shipped_models(models_dir: Path = MODELS) -> list[ShippedModel]:
    """Every models/<name>/ that holds both a model.pt and a card."""
    found = []
    for folder in sorted(p for p in Path(models_dir).glob("*") if p.is_dir()):
        card, model = folder / "README.md", folder / "model.pt"
        if card.is_file() and model.is_file():
            found.append(ShippedModel(folder.name, model, card_tasks(card.read_text())))
    return found


def shipped_model_for(tasks: set[str], models_dir: Path = MODELS) -> ShippedModel:
    """The shipped model trained on the task of these episodes; NoShippedModel (saying what to
    pass instead) when the episodes name no task, several, or one no card lists."""
    if not tasks:
        raise NoShippedModel("the episodes' metadata names no task, so no shipped model can be "
                             "picked; pass --model M (a model.pt)")
    if len(tasks) > 1:
        raise NoShippedModel(f"the episodes come from several tasks ({', '.join(sorted(tasks))}); "
                             f"pass --model M, or evaluate one task's episodes at a time")
    (task,) = tasks
    models = shipped_models(models_dir)
    for model in models:
        if task in model.tasks:
            return model
    offered = "; ".join(f"{m.path} ({', '.join(m.tasks) or 'no tasks on its card'})" for m in models) or "none"
    raise NoShippedModel(f"no shipped model is trained on task {task!r} (shipped: {offered}); pass "
                         f"--model M with a model trained on it (hapticworld train …, then "
                         f"runs/model/<config>/model.pt)")
