"""Does a kettlebell policy push the kettlebell it is told? The physics trials of `eval policy`
(the same seeded starts), with the policy told each trial's own target ("right") or the next
kettlebell round ("wrong": green → blue → red → green), and which kettlebells moved 5 cm.
A policy that ignored its instruction would move the same kettlebells both ways. Run from the
repository root (~1 min a policy):

    python models/policies/kettlebell/told.py models/policies/kettlebell/physics.pt [--trials 20] [--seed 1000]
"""

import argparse

import numpy as np
import torch

from hw_core.policy.evaluate import run_trial, trial_seed
from hw_core.policy.runner import PolicyRunner
from hw_core.sim.follower import SimWorld


class ToldTheNext(PolicyRunner):
    """A runner told the next kettlebell round from the one its trial asks for."""

    def instruct(self, instruction: str) -> None:
        told = self.cfg.instructions
        order = [i for i in ("push the green kettlebell", "push the blue kettlebell", "push the red kettlebell")
                 if i in told]
        super().instruct(order[(order.index(instruction) + 1) % len(order)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| told | trials | the target moved 5 cm | the told one moved 5 cm | another moved 5 cm |")
    print("|---|---|---|---|---|")
    with SimWorld("kettlebell", image_sizes=(64,)) as world:
        for name, runner_class in (("right", PolicyRunner), ("wrong (the next one round)", ToldTheNext)):
            runner = runner_class(args.policy, max_step_rad=0.3)
            runner.lower, runner.upper = world.lower, world.upper
            if not runner.cfg.instructions:
                raise SystemExit(f"{args.policy} is not told which kettlebell (no instructions)")
            target = told = other = 0
            for i in range(args.trials):
                result = run_trial(world, runner, trial_seed(args.seed, i))
                moved = world.task.object_successes(world.model, world.data)
                told_index = ("green", "blue", "red").index(result.instruction.split()[2])
                target += bool(moved[world.task.target_object])
                told += bool(moved[told_index])
                other += bool(np.delete(moved, [world.task.target_object, told_index]).any())
            print(f"| {name} | {args.trials} | {target} | {told} | {other} |", flush=True)


if __name__ == "__main__":
    main()
