#!/bin/bash
# issue 29: publish the run of record into results/cpu (the 7ba7dab run moves to results/cpu-7ba7dab)
set -e
cd /work/main
git mv results/cpu results/cpu-7ba7dab
.venv/bin/darnn-bench tables /work/rec6/results --publish results/cpu --docs
mkdir -p results/cpu/logs
cp /work/rec6/{RUN.log,time.txt,beside.txt,run.sh,net_seconds.py,run-sh.log,call1-reconstructed.md,publish.sh,readme_patch.py} results/cpu/logs/
python3 /work/rec6/readme_patch.py
