"""The second Q2 table of docs/policies.md from collect.jsonl files: per condition, the
episode's length, the largest felt torque on the arm joints, when the judge first passed a
frame, and the DEGRADED status samples. Run from the repository root:

    python models/policies/q2_details.py runs/q2_box_pivot/on runs/q2_box_pivot/off runs/q2_box_pivot/physics
"""

import json
import statistics
import sys
from pathlib import Path


def spread(values, unit: str, digits: int = 1) -> str:
    if not values:
        return "none"
    return (f"{statistics.median(values):.{digits}f} {unit} "
            f"({min(values):.{digits}f}–{max(values):.{digits}f})")


print("| condition | episode (median, range) | largest felt torque (arm joints, median, range) "
      "| first success judged (median, range) | episodes with DEGRADED samples |")
print("|---|---|---|---|---|")
for directory in sys.argv[1:]:
    rows = [json.loads(line) for log in sorted(Path(directory).rglob("collect.jsonl"))
            for line in log.read_text().splitlines() if line.strip()]
    valid = [r for r in rows if r["valid"]]
    firsts = [r["first_success_s"] for r in valid if r["first_success_s"] is not None]
    degraded = [r["modes"].get("DEGRADED", 0) for r in valid if r["modes"].get("DEGRADED", 0)]
    print(f"| {directory} | {spread([r['episode_s'] for r in valid], 's')} | "
          f"{spread([r['felt_peak_nm'] for r in valid], 'N·m', 2)} | {spread(firsts, 's')} | "
          f"{len(degraded)} ({', '.join(map(str, degraded)) or '-'} samples) |")
