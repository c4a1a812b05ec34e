#!/bin/sh
# `handover up` (Exp-1, weighted) once per seed, then the default seed again: the figures of
# README "Two ways to run" (docs/checks/runs/up_seeds.txt). About 25 s a run on 2 cores; run
# nothing else meanwhile, the services run in real time.
#   sh docs/checks/runs/up_seeds.sh [FIRST LAST [REPEATS_OF_SEED_0]]
first=${1:-1}; last=${2:-29}; again=${3:-7}
for s in $(seq "$first" "$last"); do handover up --seed "$s" | grep '^experiment'; done
for _ in $(seq 1 "$again"); do handover up --seed 0 | grep '^experiment'; done
