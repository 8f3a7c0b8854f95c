"""Pieces of the service that need no link: the step-deferred detection sink, the warm-up."""

from __future__ import annotations

import numpy as np

from companion.estimation.detection_format import RingDetection
from companion.planning import fused
from companion.runtime.config import CompanionConfig
from companion.runtime.service import StepDeferredSink, warm_up


def _detection(seq: int) -> RingDetection:
    return RingDetection(float(seq), np.array([1.0, 2.0, 0.7]), np.array([0.0, 1.0, 0.0]), seq=seq)


def test_detections_during_a_step_are_fused_after_it_in_order():
    fused_ones: list[tuple[int, float]] = []
    sink = StepDeferredSink(lambda d, t: fused_ones.append((d.seq, t)))
    sink(_detection(0), 0.5)
    assert fused_ones == [(0, 0.5)]  # no step in flight: at once
    sink.busy = True
    sink(_detection(1), 1.5)
    sink(_detection(2), 2.5)
    assert fused_ones == [(0, 0.5)]  # the step owns the estimator
    sink.busy = False
    sink.flush()
    assert fused_ones == [(0, 0.5), (1, 1.5), (2, 2.5)]  # receive times kept
    sink.flush()
    assert len(fused_ones) == 3  # nothing twice


def test_warm_up_compiles_the_planner_before_arming():
    figures = warm_up(CompanionConfig(), steps=2)
    assert figures["seconds"] >= figures["kernel_seconds"] > 0.0
    assert fused.sample_into.signatures and fused.check_into.signatures
    assert fused.pairs_into.signatures  # the two-segment candidates' kernel too
