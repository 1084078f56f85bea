"""Probes of a world model: does its predicted torque follow what only the frames show?

    hapticworld eval probe TASK [--model M] [--baseline B] [--json] [--out DIR] [--cache DIR] [--regenerate]

Each probe of TASK (hw_core/sim/probes.py: kettlebell `masses`, microwave `grasp` and
`door_angle`, box_pivot `presence`, wipe `board`) is a set of simulated episodes whose commands
are identical and whose scenes differ in one thing. The world model runs over every variant's
episode as the rig runs it (rollout.WorldModelRunner): `set_context` on the first W−1 recorded
frames and their commands, then `step(command)` for every later step, never re-anchored on a
recorded frame. The commands-only baseline (`hapticworld baseline --save FILE`,
`CommandBaseline.predict`) runs over the same commands.

**Resistance** (as for the physics, probes.py): the predicted torque beyond the free-motion
torque of the same commands (the physics's, from the probe's free-motion episode), as the
mean force |F| [N] at the tool over the probe's window.

**Pass/fail rule.** Order the variants as physics ranks them (least → most resistance: the
lighter kettlebell before the heavier, the handle missed before grasped, the door less open
before more, the box or board away before there). A predictor passes a probe when, for every
consecutive pair (a, b) of that order,

    R_pred(b) − R_pred(a)  ≥  MIN_FRACTION · (R_phys(b) − R_phys(a)),    MIN_FRACTION = 0.5

that is: ordered like the physics, and every difference between neighbours at least half the
physical one. It passes TASK when it passes all of TASK's probes. A predictor whose predictions
are the same in every variant (the commands-only baseline: the commands are identical) can
never pass; the report says so. A probe whose physics is not ordered as expected is reported
invalid (tests/test_probes.py checks that none is).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hw_core.model.evaluate import EvaluationError
from hw_core.sim.probes import PROBES, ProbeEpisodes, ProbeError, default_cache_dir, generate_probe, probes_for

MIN_FRACTION = 0.5
IDENTICAL_NM = 1e-9
RULE = (f"ordered like the physics, and every difference between neighbouring variants at least "
        f"{MIN_FRACTION:.0%} of the physical one")


# ----------------------------------------------------------------------------- the rule
def judge(order: list[str], physics: dict[str, float], predicted: dict[str, float],
          min_fraction: float = MIN_FRACTION) -> dict:
    """The rule on one probe: `order` the variants least → most resistance (physics's
    expectation); physics and predicted resistance per variant. {"passed", "reason", "pairs"}."""
    pairs, failures = [], []
    for a, b in zip(order[:-1], order[1:]):
        physical, got = physics[b] - physics[a], predicted[b] - predicted[a]
        fraction = got / physical if physical > 0 else float("nan")
        ok = bool(np.isfinite(got) and physical > 0 and got >= min_fraction * physical)
        pairs.append({"from": a, "to": b, "physics_difference_n": physical, "predicted_difference_n": got,
                      "fraction": fraction, "passed": ok})
        if not ok:
            if not np.isfinite(got):
                failures.append(f"no prediction for {a} or {b} over the window")
            elif got <= 0:
                failures.append(f"{b} not above {a} ({predicted[b]:.2f} vs {predicted[a]:.2f} N)")
            else:
                failures.append(f"{b} − {a} is {got:.2f} N, {fraction:.0%} of physics's {physical:.2f} N "
                                f"(needs {min_fraction:.0%})")
    return {"passed": not failures, "reason": "; ".join(failures) or "ordered, differences large enough",
            "pairs": pairs}


def physics_order(episodes: ProbeEpisodes) -> tuple[list[str], bool]:
    """The variants in the probe's expected order, and whether physics's resistance follows it
    (strictly increasing)."""
    order = [v.name for v in episodes.probe.variants]
    values = [episodes.physics[n]["resistance_n"] for n in order]
    return order, bool(all(b > a for a, b in zip(values[:-1], values[1:])))


# ----------------------------------------------------------------------------- predictors
@dataclass
class Predictor:
    """A named torque predictor over a whole probe episode: (episode arrays) → (n, 8) N·m, NaN
    where it makes no prediction."""

    role: str                   # "model" or "baseline"
    name: str                   # what it is (a file)
    predict: Callable[[dict], np.ndarray]
    image_size: int = 64
    data_cfg: object = None


def world_model_predictor(path: Path | str, device: str | None = "cpu", bf16: bool = False) -> Predictor:
    """The world model of a model file, rolled out from the first W−1 frames, never re-anchored."""
    from hw_core.model.device import DeviceError, resolve_device
    from hw_core.model.rollout import WorldModelRunner
    from hw_core.model.world_model import load_world_model

    try:
        where = resolve_device(device)
    except DeviceError as exc:
        raise EvaluationError(f"--device: {exc}") from None
    model = load_world_model(path).to(where)
    if not model.has_torque_head:
        raise EvaluationError(f"{path} is a vision-only model (no torque head): it predicts no torque to probe")
    runner = WorldModelRunner(model, bf16=bf16)
    context = model.cfg.window - 1

    def predict(episode: dict) -> np.ndarray:
        frames, actions = episode["frames"], episode["actions"]
        tau_hat = np.full((len(frames), 8), np.nan)
        runner.set_context(frames[:context], actions[:context])
        for k in range(context, len(frames)):
            _, tau = runner.step(actions[k])
            tau_hat[k] = tau
        return tau_hat

    return Predictor("model", str(path), predict, model.cfg.image_size, model.cfg.data)


def baseline_predictor(path_or_baseline) -> Predictor:
    """The commands-only baseline: a saved file (hw_core.model.baseline.load_baseline) or any
    object with `predict(actions (n, 8) rad) -> (n, 8) N·m`."""
    if isinstance(path_or_baseline, (str, Path)):
        from hw_core.model.baseline import load_baseline

        baseline, name = load_baseline(path_or_baseline), str(path_or_baseline)
    else:
        baseline, name = path_or_baseline, type(path_or_baseline).__name__
    if getattr(baseline, "frames", 0):
        raise EvaluationError(f"{name} reads the recorded frames before every step (hapticworld baseline --frames): "
                              f"the probes roll a predictor out from its first frames; give a commands-only "
                              f"baseline (made without --frames)")
    if getattr(baseline, "scene_steps", 0):
        raise EvaluationError(f"{name} reads the simulator's recorded scene state before every step (hapticworld "
                              f"baseline --scene-state): a probe asks what a predictor makes of the scene itself; "
                              f"give a commands-only baseline (made without --scene-state)")
    return Predictor("baseline", name, lambda episode: np.asarray(baseline.predict(episode["actions"]), float))


# ----------------------------------------------------------------------------- running
def probe_report(episodes: ProbeEpisodes, predictors: list[Predictor], min_fraction: float = MIN_FRACTION) -> dict:
    """One probe's figures: physics and each predictor's resistance per variant, the verdicts."""
    from hw_core.model.config import DataConfig
    from hw_core.model.dataset import load_episode

    probe = episodes.probe
    order, physics_ok = physics_order(episodes)
    if not len(episodes.window):
        raise EvaluationError(f"{episodes.folder}: the probe's window is empty (no step of its measuring phase "
                              f"is in contact in every contact variant); regenerate it (--regenerate)")
    physics = {n: episodes.physics[n]["resistance_n"] for n in order}
    loaded, commands = {}, {}
    for predictor in predictors:
        size = predictor.image_size
        for name in order:
            if (name, size) not in loaded:
                loaded[(name, size)] = load_episode(episodes.paths[name], predictor.data_cfg or DataConfig(), size)
                commands[name] = loaded[(name, size)]["actions"]
    identical_commands = all(np.array_equal(commands[order[0]], c) for c in commands.values())
    variants = [{"name": v.name, "label": v.label, "contact": v.contact, "physics": episodes.physics[v.name]}
                for v in probe.variants]
    verdicts = {}
    for predictor in predictors:
        predicted, series = {}, {}
        for name, entry in zip(order, variants):
            episode = loaded[(name, predictor.image_size)]
            tau_hat = predictor.predict(episode)
            if len(tau_hat) != len(episodes.commands):
                raise EvaluationError(f"{episodes.paths[name]}: {len(tau_hat)} grid steps, the probe has "
                                      f"{len(episodes.commands)}; regenerate it (--regenerate)")
            series[name] = tau_hat
            entry[predictor.role] = episodes.resistance(tau_hat)
            predicted[name] = entry[predictor.role]["resistance_n"]
        verdict = judge(order, physics, predicted, min_fraction)
        window = episodes.window
        spread = max(float(np.nanmax(np.abs(series[n][window] - series[order[0]][window]))) for n in order)
        verdict["identical_predictions"] = bool(spread <= IDENTICAL_NM)
        if verdict["identical_predictions"]:
            verdict["passed"] = False
            verdict["reason"] = ("its prediction is the same in every variant: it sees only the commands, "
                                 "which are identical, so it cannot tell the scenes apart")
        verdict["name"] = predictor.name
        verdicts[predictor.role] = verdict
    # ratios against the least resistant variant, where every variant meets the object (the kettlebells)
    reference = physics[order[0]] if all(v.contact for v in probe.variants) and physics[order[0]] > 0 else None
    result = {"probe": probe.name, "question": probe.question, "steps": len(episodes.commands),
              "window_steps": [int(k) for k in episodes.window], "commands_identical": identical_commands,
              "physics_ordered": physics_ok, "order": order, "variants": variants, "verdicts": verdicts,
              "episodes": str(episodes.folder), "from_cache": episodes.from_cache}
    if reference:
        result["physics_ratios"] = [physics[n] / reference for n in order]
        for predictor in predictors:
            base = next(e for e in variants if e["name"] == order[0])[predictor.role]["resistance_n"]
            result[f"{predictor.role}_ratios"] = [e[predictor.role]["resistance_n"] / base if base > 0 else None
                                                  for e in variants]
    if probe.task == "kettlebell":
        from hw_core.sim.tasks.kettlebell import MASSES_KG

        result["mass_ratios"] = [m / MASSES_KG[0] for m in MASSES_KG]
    return result


def run_probes(task: str, model: Path | str | None = None, baseline=None, *, cache_dir: Path | str | None = None,
               out_dir: Path | str | None = None, regenerate: bool = False, log=None,
               min_fraction: float = MIN_FRACTION, plot: bool = True, device: str | None = "cpu",
               bf16: bool = False) -> dict:
    """Every probe of `task`: generate (or reuse) its episodes, run the predictors, judge.
    `model`: a model file, None for the task's shipped model, "none" for the physics alone."""
    if task not in PROBES:
        raise EvaluationError(f"no probes for task {task!r}; choose one of {', '.join(PROBES)}")
    import torch

    model_choice = "given"
    if model is None:
        model, model_choice = shipped_model_of(task)
    elif str(model) == "none":
        model, model_choice = None, "none: the physics alone"
    predictors = []
    if model is not None:
        predictors.append(world_model_predictor(model, device, bf16))
    if baseline is not None:
        predictors.append(baseline_predictor(baseline))
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir(task)
    reports = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a batch-1 step, as the rig runs it (more threads only contend)
    try:
        for probe in probes_for(task):
            try:
                episodes = generate_probe(probe, cache / probe.name, log=log, regenerate=regenerate)
            except ProbeError as exc:
                raise EvaluationError(str(exc)) from None
            if log:
                log(f"{task}/{probe.name}: {'cached' if episodes.from_cache else 'made'} in {episodes.wall_s:.1f} s; "
                    f"running {', '.join(p.role for p in predictors) or 'no predictor'}")
            reports.append(probe_report(episodes, predictors, min_fraction))
    finally:
        torch.set_num_threads(threads)
    result = {"task": task, "rule": RULE, "min_fraction": min_fraction,
              "model": None if model is None else str(model), "model_choice": model_choice,
              "baseline": next((p.name for p in predictors if p.role == "baseline"), None),
              "probes": reports,
              "passed": {p.role: all(r["verdicts"][p.role]["passed"] for r in reports) for p in predictors},
              "physics_valid": all(r["physics_ordered"] and r["commands_identical"] for r in reports)}
    if plot:
        out = Path(out_dir) if out_dir is not None else cache
        result["plot"] = str(plot_probes(result, out / f"probe_{task}.png"))
    return result


def shipped_model_of(task: str) -> tuple[Path | None, str]:
    """The shipped model whose card names `task`, or (None, why not)."""
    from hw_core.model.shipped import NoShippedModel, shipped_model_for
    from hw_core.paths import MODELS

    try:
        shipped = shipped_model_for({task}, MODELS)
    except NoShippedModel:
        return None, (f"no shipped model is trained on {task}: the physics alone is shown; pass --model M "
                      f"(e.g. models/tiny/model.pt, trained on wipe only) to probe one")
    return shipped.path, f"the shipped model of task {task!r} (models/{shipped.name})"


# ----------------------------------------------------------------------------- output
def plot_probes(result: dict, path: Path) -> Path:
    """Grouped bars per probe: physics's and each predictor's resistance per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probes = result["probes"]
    fig, axes = plt.subplots(1, len(probes), figsize=(4.2 * len(probes), 3.6), dpi=100, squeeze=False)
    roles = [("physics", "black", "physics")] + [(r, c, f"{r}: {'pass' if result['passed'][r] else 'fail'}")
                                                 for r, c in (("model", "tab:red"), ("baseline", "tab:gray"))
                                                 if r in result["passed"]]
    for ax, probe in zip(axes[0], probes):
        x = np.arange(len(probe["variants"]))
        width = 0.8 / len(roles)
        for i, (role, colour, label) in enumerate(roles):
            values = [v[role]["resistance_n"] for v in probe["variants"]]
            ax.bar(x + (i - (len(roles) - 1) / 2) * width, values, width, color=colour, label=label)
        ax.set_xticks(x, [v["label"] for v in probe["variants"]], fontsize=8)
        ax.set_ylabel("resistance |F| at the tool [N]")
        ax.set_title(f"{result['task']}/{probe['probe']}", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    # One line where the panels are wide enough for it, two on a single panel's figure.
    title = "predicted vs physical resistance (torque beyond free motion, as force at the tool)"
    fig.suptitle(title if len(probes) > 1 else title.replace(" (", "\n("), fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _fmt(value) -> str:
    return "    n/a" if value is None or not np.isfinite(value) else f"{value:7.2f}"


def format_probes(result: dict) -> str:
    """The readable table `hapticworld eval probe` prints."""
    roles = [r for r in ("model", "baseline") if r in result["passed"]]
    lines = [f"probes of task {result['task']}"]
    lines.append(f"  model     {result['model'] or 'none'}" + ("" if result["model_choice"] == "given"
                                                               else f"  ({result['model_choice']})"))
    lines.append(f"  baseline  {result['baseline'] or 'none (pass --baseline FILE, from hapticworld baseline --save FILE)'}")
    lines.append("  resistance: torque beyond the free-motion torque of the same commands, as the mean force |F| "
                 "at the tool over the window [N]")
    lines.append(f"  rule: {result['rule']}")
    for probe in result["probes"]:
        lines.append("")
        lines.append(f"  {result['task']}/{probe['probe']}: {probe['question']}")
        lines.append(f"    {probe['steps']} steps, window {len(probe['window_steps'])} steps "
                     f"({probe['window_steps'][0] if probe['window_steps'] else '-'}–"
                     f"{probe['window_steps'][-1] if probe['window_steps'] else '-'}); commands identical in every "
                     f"variant: {'yes' if probe['commands_identical'] else 'NO'}; physics ordered as expected: "
                     f"{'yes' if probe['physics_ordered'] else 'NO (the probe is invalid)'}")
        lines.append("    variant               physics" + "".join(f" {r:>9}" for r in roles) + "   [N]")
        for v in probe["variants"]:
            lines.append(f"    {v['label']:<20} {_fmt(v['physics']['resistance_n'])}"
                         + "".join(f"   {_fmt(v[r]['resistance_n'])}" for r in roles))
        if "physics_ratios" in probe:
            series = [("physics", probe["physics_ratios"])] + [(r, probe[f"{r}_ratios"]) for r in roles]
            if "mass_ratios" in probe:
                series.append(("masses", probe["mass_ratios"]))
            lines.append(f"    ratios to the {probe['variants'][0]['label']}: " + "; ".join(
                f"{name} " + " : ".join("n/a" if x is None else f"{x:.2f}" for x in values) for name, values in series))
        for r in roles:
            verdict = probe["verdicts"][r]
            lines.append(f"    {r:<9} {'PASS' if verdict['passed'] else 'FAIL'}: {verdict['reason']}")
    lines.append("")
    for r in roles:
        lines.append(f"  {r}: {'passes' if result['passed'][r] else 'fails'} the {result['task']} probes")
    if not roles:
        lines.append("  no predictor run: the physics figures only")
    if "plot" in result:
        lines.append(f"  plot      {result['plot']}")
    return "\n".join(lines)


__all__ = ["MIN_FRACTION", "RULE", "Predictor", "baseline_predictor", "format_probes", "judge", "plot_probes",
           "probe_report", "run_probes", "world_model_predictor"]
