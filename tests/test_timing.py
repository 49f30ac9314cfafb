"""The benchmarks' timing helpers on cases with a known answer (benchmark.speed.timing)."""
import time

import pytest

from benchmark.speed.timing import interleaved, round_ratios


def test_round_ratios_of_hand_made_rounds():
    r = round_ratios([2.0, 4.0, 6.0], [1.0, 2.0, 2.0])  # per round: 2, 2, 3
    assert r == {"median": 2.0, "range": [2.0, 3.0], "rounds": 3}
    with pytest.raises(ValueError, match="as many rounds"):
        round_ratios([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="as many rounds"):
        round_ratios([], [])


def test_a_deliberately_slowed_side_shows_as_a_ratio_above_one():
    # sleeps, not work: the ratio holds on a loaded machine (a sleep only overshoots, by about as much on both)
    times = interleaved({"slow": lambda: time.sleep(0.012), "fast": lambda: time.sleep(0.002)}, 6)
    r = round_ratios(times["slow"], times["fast"])
    assert r["rounds"] == 6 and r["range"][0] > 1.5 and r["median"] > 2.0
    same = round_ratios(*interleaved({"a": lambda: time.sleep(0.005), "b": lambda: time.sleep(0.005)}, 6).values())
    assert 0.5 < same["median"] < 2.0


def test_the_calls_alternate_order_round_by_round():
    calls = []
    interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 3)
    assert calls == ["a", "b"] + ["a", "b", "b", "a", "a", "b"]  # the warm-up, then the order flips every round
