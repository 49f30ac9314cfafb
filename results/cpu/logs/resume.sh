#!/bin/bash
# issue 29: resume the run of record (the same command, the same revision, the same folders) if its first
# call was killed; finished cells are kept, the training in flight resumes from its checkpoint
cd /work/run28 && git checkout -q --detach 7ba7dab
export PYTHONPATH=/work/run28
echo "resume $(date -Is) rev $(git rev-parse HEAD)" >> /work/rec/time.txt
/usr/bin/time -v /work/main/.venv/bin/darnn-bench run --input all --experiment all --seeds depth=3 --data /work/rec/data --out /work/rec/results --no-progress
echo "rc $? end $(date -Is)" >> /work/rec/time.txt
