"""darnn-bench: benchmarks and the paper's experiments."""
