#!/bin/bash
# Remakes this card's policies and figures, stage by stage, from the repository root:
#   models/policies/microwave/make.sh collect|vision|train|cells|tables   (see ../make_task.sh)
# (session 9 ran `collect`'s physics collection beside the first two trainings of `train`.)
exec "$(dirname "$0")/../make_task.sh" microwave "$@"
