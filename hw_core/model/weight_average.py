"""An exponential moving average of a model's trained weights (`train dynamics --ema-decay`).

A small model trained with a constant-ish learning rate wanders from one checkpoint to the
next: `tiny4r`'s probe verdicts changed at every checkpoint (models/tiny4r/README.md). The
average of the recent weights moves slowly and is what a run's `model.pt` files hold when the
run keeps one; its `dynamics.pt` keeps both (the raw weights to go on training from, and the
average) so a resumed run goes on averaging where it stopped.

    average = WeightAverage(named_parameters, decay=0.999)
    ... optimizer.step(); average.update()
    with average.applied():  # the parameters hold the average inside the block
        save(model)

The decay is ramped up over the first updates, min(decay, (1 + n) / (10 + n)), so an average
started from fresh weights is not held back by them for thousands of steps. The ramp is slow: at
n updates it is about 1 − 9/n, an average over roughly the last n/9 steps (~110 at 1 000, ~670
at 6 000), and a decay of 0.999 is reached only after ~9 000.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch


class WeightAverage:
    def __init__(self, named_parameters, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"an average's decay lies in (0, 1), got {decay}")
        self.decay = float(decay)
        self.parameters = dict(named_parameters)            # name → the trained nn.Parameter
        self.average = {name: p.detach().clone() for name, p in self.parameters.items()}
        self.updates = 0

    @torch.no_grad()
    def update(self) -> None:
        self.updates += 1
        decay = min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))
        for name, p in self.parameters.items():
            self.average[name].lerp_(p.detach(), 1.0 - decay)

    @torch.no_grad()
    def copy_to_parameters(self) -> None:
        """The parameters take the average for good (the end of a run: the model is its model.pt)."""
        for name, p in self.parameters.items():
            p.copy_(self.average[name])

    @contextmanager
    def applied(self):
        """The parameters hold the average inside the block, their own values after it."""
        own = {name: p.detach().clone() for name, p in self.parameters.items()}
        try:
            self.copy_to_parameters()
            yield
        finally:
            with torch.no_grad():
                for name, p in self.parameters.items():
                    p.copy_(own[name])

    def state_dict(self) -> dict:
        return {"decay": self.decay, "updates": self.updates,
                "average": {name: t.detach().cpu().clone() for name, t in self.average.items()}}

    def load_state_dict(self, state: dict) -> None:
        """Go on from a saved average (its decay stays this one's: a run may be resumed with another)."""
        saved = state["average"]
        if set(saved) != set(self.parameters):
            missing = sorted(set(self.parameters) - set(saved))[:3]
            raise ValueError(f"the saved average does not fit the model's trained parameters (e.g. {missing})")
        for name, t in saved.items():
            self.average[name] = t.to(self.parameters[name].device, self.parameters[name].dtype).clone()
        self.updates = int(state["updates"])


__all__ = ["WeightAverage"]
