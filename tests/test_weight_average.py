"""The weight average of a training run (hw_core/model/weight_average.py): the decay ramps up
over the first updates, the parameters hold the average only inside `applied()`, and a saved
average goes on from where it was."""

import pytest
import torch

from hw_core.model.weight_average import WeightAverage


def test_the_average_follows_the_weights_with_a_ramped_decay_and_is_applied_only_in_its_block():
    weight = torch.nn.Parameter(torch.zeros(3))
    average = WeightAverage([("w", weight)], decay=0.5)
    with torch.no_grad():
        weight.fill_(1.0)
    average.update()                     # decay min(0.5, 2/11): mostly the new weights
    expected = 1.0 - 2.0 / 11.0
    assert torch.allclose(average.average["w"], torch.full((3,), expected))
    with torch.no_grad():
        weight.fill_(3.0)
    average.update()                     # decay min(0.5, 3/12) = 0.25
    expected = 0.25 * expected + 0.75 * 3.0
    assert torch.allclose(average.average["w"], torch.full((3,), expected))
    with average.applied():
        assert torch.allclose(weight, torch.full((3,), expected))
    assert torch.equal(weight.detach(), torch.full((3,), 3.0))   # its own values back after the block

    again = WeightAverage([("w", weight)], decay=0.5)
    again.load_state_dict(average.state_dict())
    assert again.updates == 2 and torch.equal(again.average["w"], average.average["w"])
    with pytest.raises(ValueError, match="does not fit"):
        WeightAverage([("other", weight)], decay=0.5).load_state_dict(average.state_dict())
    with pytest.raises(ValueError, match="decay"):
        WeightAverage([("w", weight)], decay=1.0)
