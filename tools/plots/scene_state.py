"""The scene-state floor's table and plot (docs/world_model.md, session 19), from the JSON of the
`hapticworld baseline … --json` runs that section lists:

    python tools/plots/scene_floor.py RUN_DIR dev|test OUT.png    (prints the Markdown table)
"""
import json, os, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
run_dir, split, out_png = sys.argv[1], sys.argv[2], os.path.abspath(sys.argv[3])
os.chdir(run_dir)
tasks = ["wipe", "box_pivot", "kettlebell", "microwave"]
runs = [(n, l) for n, l in [("commands_h900_18k", "commands (width 900, 18k steps)"), ("frames", "recorded frames + commands (6k steps)"),
                            ("objects2_h900_18k", "scene: objects"), ("arm2_h900_18k", "scene: arm"),
                            ("scene2_h900_18k", "scene: objects + arm"), ("scene2_h900_54k", "objects + arm, 54k steps"),
                            ("scene2_h2048_18k", "objects + arm, width 2048")]]
# the frames baseline of session 18 (its runs' folder beside this one)
FRAMES = {"dev": "../frames17/dev_{t}_frames_on_tiny4.json", "test": "../frames17/test_{t}_frames_baseline.json"}
def load(n, t):
    path = FRAMES[split].format(t=t) if n == "frames" else f"{split}_{t}_{n}.json"
    try:
        return json.load(open(path))
    except (FileNotFoundError, json.JSONDecodeError):
        return None
arm = lambda d: d["torque_nrmse_arm_mean_pct"]
con = lambda d: d["contact"]["torque_nrmse_arm_mean_pct"]
have = [(n, l) for n, l in runs if all(load(n, t) for t in tasks)]
print("| task | " + " | ".join(l for _, l in have) + " |")
print("|---" * (len(have) + 1) + "|")
for t in tasks:
    print(f"| {t} | " + " | ".join(f"{arm(load(n, t)):.1f} ({con(load(n, t)):.1f})" for n, _ in have) + " |")
# the world model tiny4 (shipped head (b)), 50-step rollouts: models/tiny4/README.md's tables
TINY4 = {"dev": [14.8, 21.9, 20.5, 13.6], "test": [20.7, 25.8, 23.4, 15.6]}
fig, ax = plt.subplots(figsize=(9.5, 4.4))
w = 0.8 / (len(have) + 1)
ax.bar(np.arange(4), TINY4[split], w, color="0.55", label="world model tiny4 (its own rollouts, 50 steps)")
for i, (n, l) in enumerate(have, start=1):
    ax.bar(np.arange(4) + i * w, [arm(load(n, t)) for t in tasks], w, label=l)
ax.axhline(5, color="k", ls="--", lw=1, label="issue 14's target (5 %)")
ax.set_xticks(np.arange(4) + w * len(have) / 2, tasks)
ax.set_ylabel("arm-joint RMSE/peak [%]")
ax.set_title("Torque read at each step from exact records, and the world model: "
             + ("development (seed 900, 5 per task)" if split == "dev" else "test (seed 1000, 10 per task)"), fontsize=10)
ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
fig.tight_layout()
fig.savefig(out_png, dpi=110)
