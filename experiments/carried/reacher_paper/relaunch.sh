#!/usr/bin/env bash
# Relaunches the reacher_paper campaign where its artefact stores stand, as two streams of one
# core each (niced; each stage resumes from its checkpoint or is skipped when finished):
#   a: seed 0 and its released-protocol evaluation; then seed 1's SAC on f_hat, MVR+RFQI, MVR+FQI
#      and FQI;
#   b: seed 2 and its released-protocol evaluation; then seed 1's SAC on P° and RFQI.
# Seed 1's partial runs go under run names nothing merges. They split its work over the two cores:
# the two SAC runs side by side, then the offline fits in two halves of about 3.7 h and 3.0 h
# (RFQI alone is 40% of the 6.6 h of one core, benchmarks/bench_offline_reacher.py). Both streams
# end with seed 1's whole run and its released evaluation: the first to get there waits on the
# other's stage locks, the second finds every stage finished.
# Usage (from anywhere): relaunch.sh        both streams in the background, logs in outputs/
#                        relaunch.sh a|b    one stream in the foreground
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=.venv/bin/python
seed_1() { $L experiments/launch.py reacher_paper --seeds 1 && $L experiments/launch.py reacher_paper --protocol released --seeds 1; }
stream() {
  case "$1" in
    a) $L experiments/launch.py reacher_paper --seeds 0 && $L experiments/launch.py reacher_paper --protocol released --seeds 0
       $L experiments/launch.py reacher_paper --seeds 1 -- "eval.methods=[MVR+RFQI,MVR+FQI,FQI]" name=reacher_paper_s1_model_fqi
       seed_1 ;;
    b) $L experiments/launch.py reacher_paper --seeds 2 && $L experiments/launch.py reacher_paper --protocol released --seeds 2
       $L experiments/launch.py reacher_paper --seeds 1 -- "eval.methods=[SAC]" name=reacher_paper_s1_true_sac
       $L experiments/launch.py reacher_paper --seeds 1 -- "eval.methods=[RFQI]" name=reacher_paper_s1_true_rfqi
       seed_1 ;;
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
