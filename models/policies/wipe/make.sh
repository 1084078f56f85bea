#!/bin/bash
# Remakes this card's policies and figures (session 8), stage by stage, from the repository root:
#   models/policies/wipe/make.sh collect   # 150 demonstrations: physics, then inside models/tiny on/off (~75 min)
#   models/policies/wipe/make.sh train     # the four policies, two at a time (~50 min on 2 cores)
#   models/policies/wipe/make.sh cells     # ship them here, score the eight cells on test seed 1000 (~12 min)
#   models/policies/wipe/make.sh tables    # Q3 / Q4 and the plot from the saved cells
# Demonstrations and training runs go under runs/ (not in git). Each stage logs to runs/logs/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
hw="${HW:-hapticworld}"
here=models/policies/wipe
judge=models/judges/wipe/judge.pt
mkdir -p runs/logs

case "${1:-}" in
collect)
  "$hw" demos collect --task wipe --world physics --feedback on --episodes 50 --seed 100 \
      --out runs/q2/physics --judge $judge > runs/logs/q2_physics.log 2>&1
  for s in $(seq 100 149); do            # on then off seed by seed, so that load drifts alike over both
    for fb in on off; do
      "$hw" demos collect --task wipe --feedback $fb --episodes 1 --seed "$s" --out runs/q2/$fb \
          --judge $judge >> runs/logs/q2_inmodel.log 2>&1
    done
  done
  "$hw" demos summary runs/q2/on runs/q2/off runs/q2/physics ;;
train)
  t() { "$hw" train policy --steps 8000 --threads 1 --label success "$@"; }
  t --data runs/q2/on/rigs  --out runs/q3b/fb_on  > runs/logs/train_fb_on.log 2>&1 &
  t --data runs/q2/off/rigs --out runs/q3b/fb_off > runs/logs/train_fb_off.log 2>&1 &
  wait
  t --data runs/q2/off/rigs --out runs/q3b/image_only_fb_off --image-only > runs/logs/train_image_only.log 2>&1 &
  t --data runs/q2/physics/rigs --out runs/q3b/physics_f > runs/logs/train_physics_f.log 2>&1 &
  wait ;;
cells)
  mkdir -p $here/cells
  # run in runs/q3b : file here : configuration (the cells' names)
  for row in fb_on:policy:fb_on fb_off:fb_off:fb_off image_only_fb_off:image_only_fb_off:image_only_fb_off \
             physics_f:physics:physics; do
    IFS=: read -r run name conf <<< "$row"
    python -c "from hw_core.policy.checkpoint import ship_policy; print(ship_policy('runs/q3b/$run/policy.pt', '$here/$name.pt'))"
    "$hw" eval policy --policy $here/$name.pt --world physics --task wipe --trials 20 --seed 1000 --json \
        > $here/cells/$conf.physics.jsonl 2> runs/logs/cell_$conf.physics.err &
    "$hw" eval policy --policy $here/$name.pt --world learned --task wipe --trials 20 --seed 1000 --full-rollouts \
        --json > $here/cells/$conf.learned.jsonl 2> runs/logs/cell_$conf.learned.err
    wait
  done ;;
tables)
  "$hw" eval policy-tables $here/cells --plots runs/q3b/plots
  echo "the plot is runs/q3b/plots/policies_wipe.png (this card's policies_wipe.png)" ;;
*)
  echo "usage: $0 collect|train|cells|tables" >&2
  exit 2 ;;
esac
