#!/bin/bash
# issue 29: the run of record, `darnn-bench run --input all --experiment all --seeds depth=3`, cpu preset,
# into empty folders; called again after a kill, the same command resumes (finished cells kept)
REV=${1:?revision}
cd /work/run31 && git checkout -q --detach "$REV"
export PYTHONPATH=/work/run31
echo "call $(date -Is) rev $(git rev-parse HEAD) dirty $(git status --porcelain | wc -l)" >> /work/rec6/time.txt
/usr/bin/time -v /work/main/.venv/bin/darnn-bench run --input all --experiment all --seeds depth=3 --data /work/rec6/data --out /work/rec6/results --no-progress >> /work/rec6/RUN.log 2>&1
echo "rc $? end $(date -Is)" >> /work/rec6/time.txt
