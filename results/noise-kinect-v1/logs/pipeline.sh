#!/bin/bash
cd /work/run28
export PYTHONPATH=/work/run28
echo "start $(date -Is) rev $(git rev-parse HEAD)" > /tmp/n28/time.txt
/usr/bin/time -v /work/main/.venv/bin/darnn-bench run --experiment noise --data /tmp/n28/data --out /tmp/n28/results --precision fp32 --no-progress
echo "rc $? end $(date -Is)" >> /tmp/n28/time.txt
