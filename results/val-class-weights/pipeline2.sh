#!/bin/bash
# pipeline.sh's remainder after the session end killed it: DA-RNN RGB-D at 0.5 resumed from its checkpoint
# (same command, same --out), then FCN-8s lr 1e-3 and GRU-RNN update-gate bias 3, and their val scores
cd /work/run28 && git checkout -q --detach 7ba7dab
export PYTHONPATH=/work/run28
B=/work/main/.venv/bin/darnn-bench
D=/work/rec/data; R=/work/rec/results; O=/work/rec/valcw
C="--data $D --width 1.0 --checkpoint-every 125 --seed 0 --backbone-weights hed --val-every 250 --val-scenes 12 --no-progress"
echo "resume $(date -Is) rev $(git rev-parse HEAD)" >> $O/time.txt
n=darnn-rgbd-cwp0.5
/usr/bin/time -f "$n (resumed) %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model darnn --input rgbd --iterations 2250 --lr-step 1687 --clip-length 2 --class-weight-power 0.5 --out $O/train/$n >> $O/train-$n.log 2>&1
$B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
echo "$n done $(date -Is)" >> $O/time.txt
for cell in fcn8s-rgb gru-rgb; do
  $B evaluate --checkpoint $R/train/$cell/seed0/checkpoint.pt --data $D --split val --out $O/val/run-$cell --precision fp32 > $O/eval-run-$cell.log 2>&1
done
n=fcn8s-rgb-lr1e-3
/usr/bin/time -f "$n %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model fcn8s --input rgb --iterations 3000 --lr-step 2250 --class-weight-power 0.5 --out $O/train/$n > $O/train-$n.log 2>&1
$B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
echo "$n done $(date -Is)" >> $O/time.txt
n=gru-rgb-b3
/usr/bin/time -f "$n %e s %M KB" -a -o $O/time.txt $B train $C --lr 0.001 --model gru --input rgb --iterations 2250 --lr-step 1687 --clip-length 2 --class-weight-power 0.5 --gru-scale 20 --gru-start identity --gru-update-bias 3 --out $O/train/$n > $O/train-$n.log 2>&1
$B evaluate --checkpoint $O/train/$n/checkpoint.pt --data $D --split val --out $O/val/$n --precision fp32 > $O/eval-$n.log 2>&1
echo "end2 $(date -Is)" >> $O/time.txt
