#!/bin/sh
# Runs the closed-loop tables of BENCHMARKS.md (main table, ablations, sensor corruption, 10 Hz)
# into results/ (gitignored), skipping runs whose summary exists — so it resumes. Subsets are
# chosen so each table fits about an hour on the 2-core dev machine; see BENCHMARKS.md.
#   sh tools/closed_loop_tables.sh [val|main600|main|ablations|corruption|rate|explore|gpu]...
set -u
cd "$(dirname "$0")/.."
bin=./target/release/tinynav
run() { # name, args...
  name=$1; shift
  [ -f "results/$name/summary.md" ] && return 0
  echo "== $name: $*"
  start=$(date +%s)
  $bin eval --out "results/$name" "$@" > "results/$name.log" 2>&1 || echo "   FAILED (results/$name.log)"
  echo "   $(grep -F '**overall**' "results/$name/summary.md" 2>/dev/null) [$(( $(date +%s) - start )) s]"
}
std2="--suite standard --episodes 2"
home="--suite standard --episodes 3 --family home"
std1="--suite standard --episodes 1"
abl=train_work
for t in "${@:-val main600 ablations corruption rate}"; do
for table in $t; do
case $table in
val)
  # Tuning (issue #21): the val suite's training-seed scenes, never the standard suite. The heads
  # were trained on a bf16 feature cache, so tinynav runs with --bf16.
  v="--suite val --episodes 2"
  run val_astar $v --planner astar
  run val_tinynav_clear000 $v --planner tinynav --bf16 --critic-clearance 0
  run val_tinynav_clear030 $v --planner tinynav --bf16 --critic-clearance 0.30 ;;
main600)
  # The main table on the whole standard suite (60 scenes x 10 = 600 episodes), for reporting.
  for p in oracle straight astar dwa; do run "std_$p" --suite standard --planner $p --png 1 --png-failures 3; done
  run std_tinynav --suite standard --planner tinynav --bf16 --png 1 --png-failures 3 ;;
main)
  for p in oracle straight astar dwa tinynav; do run "main_$p" $std2 --planner $p --png 1 --png-failures 3; done ;;
ablations)
  run abl_full $home --planner tinynav
  run abl_sampling $home --planner tinynav --ablation egress-sampling
  run abl_nocollmem $home --planner tinynav --ablation no-collision-memory
  run abl_noegress $home --planner tinynav --ablation no-egress
  run abl_astar $home --planner astar
  for a in gt occ novel; do
    h=$abl/ablate_$a/out/heads.safetensors
    if [ -f "$h" ]; then run "abl_$a" $home --planner tinynav --heads "$h"; else echo "== abl_$a: no $h (train it first)"; fi
  done ;;
corruption)
  for p in tinynav astar; do
    # Clean = the main table's first episode of each scene (episodes are deterministic and
    # independent), so no run of its own: see tools/closed_loop_report.py.
    run "cor_${p}_dn002" $std1 --planner $p --depth-noise 0.02
    run "cor_${p}_dn002_median" $std1 --planner $p --depth-noise 0.02 --depth-median
    run "cor_${p}_dn005" $std1 --planner $p --depth-noise 0.05
    run "cor_${p}_dn005_median" $std1 --planner $p --depth-noise 0.05 --depth-median
    run "cor_${p}_drop010" $std1 --planner $p --dropout 0.1
    run "cor_${p}_drop030" $std1 --planner $p --dropout 0.3
  done
  run cor_tinynav_dark04 $std1 --planner tinynav --darken 0.4
  run cor_tinynav_rgb20 $std1 --planner tinynav --rgb-noise 20 ;;
rate)
  # 10 Hz costs 5x the planner calls: the Cluttered-Hard and Home scenes' first episodes (30).
  # (The same episodes at 2 Hz are in the main table: tools/closed_loop_report.py picks them.)
  for p in astar dwa tinynav; do run "rate10_$p" $std1 --family cluttered-hard,home --planner $p --replan-hz 10; done ;;
explore)
  # No-goal exploration: the egress head retrained without the goal and the generator without
  # velocity (tinynav train ... --train-args "--from-work W --no-goal --no-velocity"), collision
  # memory off, as the paper runs it; frontier exploration on the same costmap.
  ex="--task explore --suite standard --episodes 2 --time-limit 60 --png 2"
  run explore_frontier $ex --planner frontier
  h=$abl/ablate_nogoal/out/heads.safetensors
  if [ -f "$h" ]; then run explore_tinynav $ex --planner tinynav --heads "$h" --ablation no-collision-memory
  else echo "== explore_tinynav: no $h (train it first)"; fi ;;
clearance)
  # A critic that also rejects candidates within 0.15 m of an obstacle (not the paper's; off by
  # default): does it lower the navigator's collisions? Against main_tinynav's first episodes.
  run clear015_tinynav $std1 --planner tinynav --critic-clearance 0.15
  # σ = 0.05·z² with the median is not enough here (see BENCHMARKS.md): median + 3 points per cell.
  run cor_tinynav_dn005_median_mp3 $std1 --planner tinynav --depth-noise 0.05 --depth-median --min-points 3
  run cor_astar_dn005_median_mp3 $std1 --planner astar --depth-noise 0.05 --depth-median --min-points 3 ;;
gpu)
  # The GPU backend (lavapipe here) on the smoke suite, beside the CPU backend.
  run smoke_cpu --suite smoke --planner tinynav --png 4
  run smoke_gpu --suite smoke --planner tinynav --backend gpu --png 4 ;;
esac
done
done
