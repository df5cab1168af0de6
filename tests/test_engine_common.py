"""Pure helpers of the engine layer that need no YADE."""
import pytest

from yade_lab.engine.common import interleaved_ratio


def test_interleaved_ratio_order_steps_and_ratio():
    """A B B A: the bare segments run the lab segment's steps, and the ratio is mean(lab) / mean(bare)."""
    lab_rates = iter([100.0, 140.0])
    bare_rates = iter([200.0, 160.0])
    calls = []

    def lab():
        calls.append("lab")
        return 1234, next(lab_rates)

    def bare(steps):
        calls.append(("bare", steps))
        return next(bare_rates)

    r = interleaved_ratio(lab, bare, repeats=2)
    assert r["order"] == ["lab", "bare", "bare", "lab"]
    assert calls == ["lab", ("bare", 1234), ("bare", 1234), "lab"]
    assert r["lab_particle_steps_per_s"] == pytest.approx(120.0)
    assert r["bare_particle_steps_per_s"] == pytest.approx(180.0)
    assert r["lab_over_bare"] == pytest.approx(120.0 / 180.0)
    assert [s["steps"] for s in r["segments"]] == [1234] * 4
