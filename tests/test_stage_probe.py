"""The inference benchmark's stage probe: module hooks count work, method and iterator wrappers time code
stages, and removing the probe puts every patched attribute back."""

from __future__ import annotations

import time

import torch

from benchmarks.stage_probe import STAGES, StageProbe


class _Stitch:
    def add(self, x):
        time.sleep(0.01)
        return x + 1


class _Source:
    def chunks(self, n):
        for i in range(3):
            time.sleep(0.005)
            yield torch.full((n,), float(i))


def test_module_hooks_time_and_count_frames():
    dec = torch.nn.Linear(4, 4)
    probe = StageProbe({"decode": [dec]}, torch.device("cpu"))
    dec(torch.zeros(5, 4))
    dec(torch.zeros(2, 4))
    snap = probe.snapshot(wall=10.0)
    assert snap["work"]["decoded_frames"] == 7
    assert snap["seconds"]["decode"] > 0
    assert set(snap["seconds"]) == {*STAGES, "other"}
    assert abs(sum(snap["seconds"].values()) - 10.0) < 1e-3  # other = wall - the timed stages
    probe.remove()
    dec(torch.zeros(1, 4))
    assert probe.snapshot(1.0)["work"]["decoded_frames"] == 7  # no hook after remove()


def test_method_and_iterator_wrappers_time_their_stage_and_are_undone():
    original_add = _Stitch.__dict__["add"]
    probe = StageProbe({}, torch.device("cpu"))
    probe.wrap_method(_Stitch, "add", "stitch")  # a class: every instance
    s = _Stitch()
    assert s.add(1) == 2
    assert probe.seconds["stitch"] >= 0.01

    other = _Stitch()
    probe.wrap_method(other, "add", "prior")  # one instance only
    assert other.add(2) == 3
    assert probe.seconds["prior"] >= 0.01

    src = _Source()
    probe.wrap_iterator(src, "chunks", "io")
    items = list(src.chunks(2))
    assert [float(x[0]) for x in items] == [0.0, 1.0, 2.0]  # items pass through unchanged
    assert probe.seconds["io"] >= 0.015

    probe.remove()
    assert _Stitch.__dict__["add"] is original_add
    assert "add" not in vars(other) and "chunks" not in vars(src)
    before = dict(probe.seconds)
    _Stitch().add(0)
    list(src.chunks(1))
    assert dict(probe.seconds) == before
