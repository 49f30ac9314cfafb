#!/bin/bash
# issue 29.1, for after the run of record: the class-weight powers of RGB, Normal (0.5) and RGB-D (1.0)
# re-derived on the val split, against the run's own cells (the other power trained the same way)
cd /work/run28 && git checkout -q --detach 7ba7dab
export PYTHONPATH=/work/run28
B=/work/main/.venv/bin/darnn-bench
D=/work/rec/data; R=/work/rec/results; O=/work/rec/valcw
C="--data $D --width 1.0 --checkpoint-every 125 --seed 0 --backbone-weights hed --val-every 250 --val-scenes 12 --no-progress"
echo "start $(date -Is) rev $(git rev-parse HEAD)" > $O/time.txt
for cell in fcn-rgb fcn-normal fcn-rgbd darnn-rgbd; do  # the run's cells on val
  $B evaluate --checkpoint $R/train/$cell/seed0/checkpoint.pt --data $D --split val --out $O/val/run-$cell --precision fp32 > $O/eval-run-$cell.log 2>&1
done
for spec in "fcn rgb 3000 2250 3 1.0" "fcn normal 3000 2250 3 1.0" "fcn rgbd 3000 2250 3 0.5" "darnn rgbd 2250 1687 2 0.5"; do
  set -- $spec
  n=$1-$2-cwp$6
  /usr/bin/time -f "$n %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model $1 --input $2 --iterations $3 --lr-step $4 --clip-length $5 --class-weight-power $6 --out $O/train/$n > $O/train-$n.log 2>&1
  $B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
  echo "$n done $(date -Is)" >> $O/time.txt
done
echo "end $(date -Is)" >> $O/time.txt
# then FCN-8s's lr and GRU-RNN's update-gate bias against the run's cells (lr 1e-4; b = 0)
for cell in fcn8s-rgb gru-rgb; do
  $B evaluate --checkpoint $R/train/$cell/seed0/checkpoint.pt --data $D --split val --out $O/val/run-$cell --precision fp32 > $O/eval-run-$cell.log 2>&1
done
n=fcn8s-rgb-lr1e-3
/usr/bin/time -f "$n %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model fcn8s --input rgb --iterations 3000 --lr-step 2250 --class-weight-power 0.5 --out $O/train/$n > $O/train-$n.log 2>&1
$B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
n=gru-rgb-b3
/usr/bin/time -f "$n %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model gru --input rgb --iterations 2250 --lr-step 1687 --clip-length 2 --class-weight-power 0.5 --gru-scale 20 --gru-start identity --gru-update-bias 3 --out $O/train/$n > $O/train-$n.log 2>&1
$B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
echo "end2 $(date -Is)" >> $O/time.txt
