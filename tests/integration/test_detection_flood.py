"""Ring catching while another local process floods the detection port (``hippo bench flood``).

The figures come from two runs like ``hippo demo`` (stand-in child process, service, real
MAVSDK, loopback): without and with a third process sending 10,000 malformed datagrams/s to
the detection port, bounded in count (rate × the run's time limit) and stopped at the end.
"""

from __future__ import annotations

import argparse

import pytest

from companion.tools.bench import detection_flood

pytestmark = pytest.mark.integration


def test_the_ring_is_caught_under_a_10k_per_second_flood():
    args = argparse.Namespace(rate=10_000.0, scenario="default", no_baseline=False, timeout=30.0)
    f = detection_flood.run(args)
    print(
        "\nflood: "
        + ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in f.items()
            if k.startswith(("baseline_", "flood_"))
        )
    )
    # the run without a flood is the reference of the overruns and the receiver's CPU time;
    # whether it caught is the demo test's business (a real-time run misses now and then)
    assert f["baseline_steps"] > 0
    # the flood really happened, from another process, at the rate asked for
    assert f["flood_flood_rate"] > 9_000 and f["flood_flood_sent"] > 30_000
    assert f["flood_flood_counted"] > 20_000  # and reached the listener (dropped unread)
    assert f["flood_rate_limited"] > 0.9 * f["flood_flood_counted"]
    # the mission is unaffected: caught (the simulator's ground truth: the companion's own
    # belief, f["flood_phase"], can miss a true pass, with or without a flood), no contact,
    # >= 95 % of the good detections accepted
    assert f["flood_caught"] >= 1 and f["flood_contacts"] == 0
    assert f["flood_good_detections"] > 30
    assert f["flood_accepted_share"] >= 0.95
    # no overruns caused by the flood: the share of late steps stays that of the quiet run
    # (both runs are loaded by whatever else runs on the machine, hence the margin). What the
    # flood costs (the receiver thread's CPU time, 6-11 % of one core at 10,000/s depending on
    # the machine) is a figure of `hippo bench flood`, not a test's bound.
    assert f["flood_input_cpu_share"] > f["baseline_input_cpu_share"]  # it was measured
    quiet = f["baseline_overruns"] / f["baseline_steps"]
    loud = f["flood_overruns"] / f["flood_steps"]
    assert loud <= quiet + 0.3, (quiet, loud)
