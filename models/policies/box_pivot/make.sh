#!/bin/bash
# Remakes this card's policies and figures, stage by stage, from the repository root:
#   models/policies/box_pivot/make.sh collect|vision|train|cells|tables   (see ../make_task.sh)
# (session 11 ran `train`'s four trainings three and four at a time at nice 10, the first
# three beside `collect`'s physics collection.)
exec "$(dirname "$0")/../make_task.sh" box_pivot "$@"
