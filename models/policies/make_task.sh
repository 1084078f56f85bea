#!/bin/bash
# Remakes a task's policy card (models/policies/TASK/), stage by stage, from the repository root;
# each card's make.sh calls it with its task:
#   models/policies/TASK/make.sh collect   # 150 demonstrations: inside models/tiny4 on/off, then physics (~70 min)
#   models/policies/TASK/make.sh vision    # 50 more inside the vision-only models/tiny4v (nothing to feel), and
#                                          # the image-only policy on them (Q3's third row; ~50 min)
#   models/policies/TASK/make.sh train     # the four policies, two at a time (~50 min on 2 cores)
#   models/policies/TASK/make.sh cells     # ship them there, score each row's two cells on test seed 1000 (~3 min a row)
#   models/policies/TASK/make.sh tables    # Q3 / Q4 and the plot from the saved cells
# Demonstrations and training runs go under runs/ (not in git). Each stage logs to runs/logs/.
set -euo pipefail
cd "$(dirname "$0")/../.."
task="${1:?usage: $0 TASK collect|vision|train|cells|tables}"
shift
hw="${HW:-hapticworld}"
here=models/policies/$task
judge=models/judges/$task/judge.pt
data=runs/q2_$task
runs=runs/q3_$task
mkdir -p runs/logs

case "${1:-}" in
collect)
  for s in $(seq 100 149); do            # on then off seed by seed, so that load drifts alike over both
    for fb in on off; do
      "$hw" demos collect --task $task --feedback $fb --episodes 1 --seed "$s" --out $data/$fb \
          --judge $judge >> runs/logs/q2_${task}_inmodel.log 2>&1
    done
  done
  "$hw" demos collect --task $task --world physics --feedback on --episodes 50 --seed 100 \
      --out $data/physics --judge $judge > runs/logs/q2_${task}_physics.log 2>&1
  "$hw" demos summary $data/on $data/off $data/physics ;;
vision)
  # Resumable: a seed already in collect.jsonl is not collected again. Trained on every
  # demonstration (--label any): the judge cannot read tiny4v's frames (it passed 4 of the
  # microwave's 50, whose commands all open the door in physics; docs/policies.md, "The
  # vision-only row").
  for s in $(seq 100 149); do
    grep -qs "\"seed\": $s," $data/vision_only/collect.jsonl && continue
    "$hw" demos collect --task $task --model models/tiny4v/model.pt --feedback off --episodes 1 --seed "$s" \
        --out $data/vision_only --judge $judge >> runs/logs/q2_${task}_vision_only.log 2>&1
  done
  "$hw" demos summary $data/vision_only
  "$hw" train policy --steps 8000 --threads 1 --label any --image-only --data $data/vision_only/rigs \
      --out $runs/image_only > runs/logs/train_${task}_image_only_vision.log 2>&1 ;;
train)
  t() { "$hw" train policy --steps 8000 --threads 1 --label success "$@"; }
  t --data $data/on/rigs  --out $runs/fb_on  > runs/logs/train_${task}_fb_on.log 2>&1 &
  t --data $data/off/rigs --out $runs/fb_off > runs/logs/train_${task}_fb_off.log 2>&1 &
  wait
  t --data $data/off/rigs --out $runs/image_only_fb_off --image-only > runs/logs/train_${task}_image_only.log 2>&1 &
  t --data $data/physics/rigs --out $runs/physics > runs/logs/train_${task}_physics.log 2>&1 &
  wait ;;
cells)
  mkdir -p $here/cells
  skipped=""
  # run in $runs : file here : configuration (the cells' names) : the learned world's model where
  # not the task's shipped one (the image-only policy of the vision stage: inside the
  # vision-only model its demonstrations were made in). CELLS="image_only" (names) scores only those;
  # WORLDS="learned" scores only the in-model cells of the shipped policies (after a new judge:
  # the physics cells do not read it).
  worlds=" ${WORLDS:-physics learned} "
  for w in $worlds; do
    [[ $w == physics || $w == learned ]] || { echo "WORLDS: '$w' is not physics or learned" >&2; exit 2; }
  done
  for row in fb_on:policy:fb_on fb_off:fb_off:fb_off image_only_fb_off:image_only_fb_off:image_only_fb_off \
             physics:physics:physics image_only:image_only:image_only:models/tiny4v/model.pt; do
    IFS=: read -r run name conf model <<< "$row"
    [ -n "${CELLS:-}" ] && [[ " $CELLS " != *" $conf "* ]] && continue
    if [[ $worlds == *" physics "* ]]; then
      [ -f "$runs/$run/policy.pt" ] || { echo "skipping $conf: no $runs/$run/policy.pt"; skipped="$skipped $conf"; continue; }
      python -c "from hw_core.policy.checkpoint import ship_policy; print(ship_policy('$runs/$run/policy.pt', '$here/$name.pt'))"
      "$hw" eval policy --policy $here/$name.pt --world physics --task $task --trials 20 --seed 1000 --json \
          > $here/cells/$conf.physics.jsonl 2> runs/logs/cell_${task}_$conf.physics.err &
    fi
    if [[ $worlds == *" learned "* ]]; then
      [ -f "$here/$name.pt" ] || { echo "skipping $conf: no $here/$name.pt"; skipped="$skipped $conf"; continue; }
      "$hw" eval policy --policy $here/$name.pt --world learned --task $task --trials 20 --seed 1000 \
          ${model:+--model $model} --full-rollouts --json > $here/cells/$conf.learned.jsonl \
          2> runs/logs/cell_${task}_$conf.learned.err
    fi
    wait
  done
  if [ -n "$skipped" ] && [ -z "${CELLS:-}" ]; then echo "not scored (no policy):$skipped" >&2; exit 1; fi ;;
tables)
  "$hw" eval policy-tables $here/cells --plots $runs/plots
  echo "the plot is $runs/plots/policies_$task.png (this card's policies_$task.png)" ;;
*)
  echo "usage: $0 TASK collect|vision|train|cells|tables" >&2
  exit 2 ;;
esac
