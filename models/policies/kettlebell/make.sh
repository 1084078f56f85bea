#!/bin/bash
# Remakes this card's policies and figures, stage by stage, from the repository root:
#   models/policies/kettlebell/make.sh collect|vision|train|cells|tables   (see ../make_task.sh)
# (session 12 collected the physics condition first and trained its policy beside the in-model
# collection, then the other three at once; each policy is told which kettlebell to push: the
# demonstrations logged it, `train policy` makes it an input.)
exec "$(dirname "$0")/../make_task.sh" kettlebell "$@"
