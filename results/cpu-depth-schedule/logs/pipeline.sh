#!/bin/bash
# issue 29: `darnn-bench run --input depth` with the cpu preset of 60c61c8 into empty folders, precision auto
while ! grep -q "^end" /tmp/cw/time.txt 2>/dev/null; do sleep 10; done
cd /work/run28 && git checkout -q --detach 60c61c8
export PYTHONPATH=/work/run28
echo "start $(date -Is) rev $(git rev-parse HEAD)" > /tmp/cd/time.txt
/usr/bin/time -v /work/main/.venv/bin/darnn-bench run --input depth --data /tmp/cd/data --out /tmp/cd/results --no-progress
echo "rc $? end $(date -Is)" >> /tmp/cd/time.txt
