"""One way to print benchmark figures: a readable table, or one JSON object."""

from __future__ import annotations

import json


def print_report(title: str, rows: list[tuple[str, object, str]], as_json: bool) -> None:
    """rows: (name, value, unit). JSON keys are the names."""
    if as_json:
        print(json.dumps({"benchmark": title, **{name: value for name, value, _ in rows}}))
        return
    print(title)
    width = max(len(name) for name, _, _ in rows)
    for name, value, unit in rows:
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"  {name:<{width}}  {shown:>12} {unit}")
