#!/usr/bin/env bash
# Relaunches the reacher_paper campaign where its artefact stores stand, as two streams of one
# core each (niced; each stage resumes from its checkpoint or is skipped when finished):
#   a: seed 0, its released-protocol evaluation, then seed 1 whole and its released evaluation;
#   b: seed 2 and its released evaluation, then seed 1's stages on the true simulator (SAC on P°,
#      the simulator dataset, RFQI / FQI) under run names nothing merges, so that seed 1's two
#      SAC runs share the cores; stream a's seed-1 run then finds them finished.
# Usage (from anywhere): relaunch.sh        both streams in the background, logs in outputs/
#                        relaunch.sh a|b    one stream in the foreground
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=.venv/bin/python
stream() {
  case "$1" in
    a) $L experiments/launch.py reacher_paper --seeds 0 && $L experiments/launch.py reacher_paper --protocol released --seeds 0
       $L experiments/launch.py reacher_paper --seeds 1 && $L experiments/launch.py reacher_paper --protocol released --seeds 1 ;;
    b) $L experiments/launch.py reacher_paper --seeds 2 && $L experiments/launch.py reacher_paper --protocol released --seeds 2
       $L experiments/launch.py reacher_paper --seeds 1 -- eval.methods=[SAC] name=reacher_paper_s1_true_sac
       $L experiments/launch.py reacher_paper --seeds 1 -- eval.methods=[RFQI,FQI] name=reacher_paper_s1_true_offline ;;
    *) echo "expected stream a or b, got '$1'" >&2; exit 2 ;;
  esac
}
if [ $# -gt 0 ]; then
  stream "$1"
else
  mkdir -p outputs
  for s in a b; do
    nohup nice -n 15 bash "$0" "$s" >> "outputs/reacher_paper_stream_$s.log" 2>&1 &
  done
  echo "started streams a and b; logs: outputs/reacher_paper_stream_{a,b}.log"
fi
