#!/usr/bin/env bash
# Issue 13 measured study (Pendulum, paper settings: MVR budget 60, SAC 2*10^4 model steps /
# 10^4 true steps, 10^6-transition datasets, epsilon 0.5, 16 lengths x 20 episodes), one seed,
# one job at a time on one thread. Shared stages (MVR model, SAC behaviour policy, datasets) are
# computed once in a shared artefact_dir outside git.
# Usage: bash results/ablations/issue13/run_study.sh <seed> <group> [group...]
#   groups: schedule (MVR+FQI 2000x100 under 5 target schedules), fqi (FQI 5000x100 and 5000x500),
#           rfqi (MVR+RFQI 5000x100 at rho 0.02 / 0.05 / 0.1 with the repaired target; RFQI 2000x100),
#           or single runs: mvr_rfqi_rho<rho>, fqi_5000x100, fqi_5000x500, rfqi_sim
#   env: CODE (a copy of the repo to import, so edits during a study do not change it), RUNS (default /work/wt/chain13_runs), SCHED (the schedule of the fqi / rfqi groups,
#        e.g. "algo.target_update=hard algo.target_update_period=50").
set -e
SEED=$1; shift
REPO=${CODE:-$(cd "$(dirname "$0")/../../.." && pwd)}  # CODE: a snapshot of the repo to run
RUNS=${RUNS:-/work/wt/chain13_runs}
SCHED=${SCHED:-"algo.target_update=soft algo.tau=0.005"}
mkdir -p "$RUNS" && cd "$RUNS"
run() {  # run <name> <overrides...>
  local name=$1; shift
  echo "=== $(date -u +%H:%M:%S) $name seed $SEED: $*"
  PYTHONPATH=$REPO OMP_NUM_THREADS=1 /work/main/.venv/bin/python -m torchrl_dr.run experiment=pendulum \
    name=i13_$name seed=$SEED num_threads=1 progress=false eval.plot=false artefact_dir=$RUNS/artefacts "$@"
}
for group in "$@"; do
  case $group in
    schedule)
      for tau in 0.005 0.02 0.05; do
        run mvr_fqi_soft$tau 'eval.methods=[MVR+FQI]' algo.target_update=soft algo.tau=$tau
      done
      for m in 50 200; do
        run mvr_fqi_hard$m 'eval.methods=[MVR+FQI]' algo.target_update=hard algo.target_update_period=$m
      done ;;
    fqi)
      run fqi_5000x100_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[FQI]' algo.fqi.batch_size=100 $SCHED
      run fqi_5000x500_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[FQI]' $SCHED ;;
    rfqi)
      for rho in 0.02 0.05 0.1; do
        run mvr_rfqi_rho${rho}_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[MVR+RFQI]' algo.mvr_rfqi.rho=$rho $SCHED
      done
      run rfqi_rho0.9_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[RFQI]' $SCHED ;;
    mvr_rfqi_rho*)
      rho=${group#mvr_rfqi_rho}
      run mvr_rfqi_rho${rho}_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[MVR+RFQI]' algo.mvr_rfqi.rho=$rho $SCHED ;;
    fqi_5000x100) run fqi_5000x100_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[FQI]' algo.fqi.batch_size=100 $SCHED ;;
    fqi_5000x500) run fqi_5000x500_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[FQI]' $SCHED ;;
    rfqi_sim) run rfqi_rho0.9_$(echo $SCHED | tr ' =' '_-') 'eval.methods=[RFQI]' $SCHED ;;
    *) echo "unknown group $group"; exit 2 ;;
  esac
done
