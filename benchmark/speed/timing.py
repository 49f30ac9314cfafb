"""Timing on a shared, noisy machine: calls interleaved round by round, and ratios taken within a round."""
from __future__ import annotations

import statistics
import time
from typing import Callable


def interleaved(fns: dict[str, Callable[[], object]], steps: int) -> dict[str, list[float]]:
    """Seconds per call of each function over ``steps`` rounds, the calls interleaved (one warm-up each; the
    order reversed every other round) so that the machine's slow spells fall on all of them alike."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for i in range(steps):
        for k, fn in (list(fns.items()) if i % 2 == 0 else list(fns.items())[::-1]):
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return times


def round_ratios(numerator: list[float], denominator: list[float]) -> dict:
    """The ratio of each round's two adjacent calls, then their median and range: robust to the machine's
    speed drifting between rounds, which a ratio of medians is not. {"median", "range": [min, max],
    "rounds"}."""
    if not numerator or len(numerator) != len(denominator):
        raise ValueError(f"need as many rounds on both sides, got {len(numerator)} and {len(denominator)}")
    ratios = [a / b for a, b in zip(numerator, denominator)]
    return {"median": statistics.median(ratios), "range": [min(ratios), max(ratios)], "rounds": len(ratios)}
