"""Speed, memory and scale benchmarks (``darnn-bench bench NAME``): each measures against a baseline in the
same run, as ratios, because these machines are shared and noisy. The experiments (the paper's tables) are
the modules one level up."""
