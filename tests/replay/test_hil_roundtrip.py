"""Acceptance: a drive recorded from the emulated car replays HIL to the unchanged daemon with the decisions of
the live run.

The live daemon and the replayed one are compared decision by decision, matched on the trigger scan's time in
the drive (its receive time less the start of the log, live; less the start of the replay, replayed). The
replay serves the very scans and CAN frames, so what may differ is only what timing decides: which LD-MRS scan
(12.5 Hz) is the newest when an LMS scan (50 Hz) triggers a cycle, how old each scan is at the cycle (motion
compensation), and which speed frame came last; a near-tie between two hypotheses' scores may then fall the
other way (measured: 1 to 2 of 94 decisions, the steering 0.6 deg apart). Hence the tolerance, and why it is
not zero: over the decisions of the drive but its first and last 0.3 s (where the daemon's own start and the
end of the log decide what is fresh), at least 90 % matched (a trigger scan that arrives during a cycle is
folded into the next one), less the scans the replay skipped (counted: an emulator that wakes after the next
scan is due on a loaded machine sends the newest), at most 5 % of them; the same hypothesis chosen for 85 %;
and for 95 % the same status and free path, the advised road-wheel angle within 1 deg and the clearance
within 0.15 m.
"""

from __future__ import annotations

import pytest
from livedrive import DECISION_KEY, LiveDrive, daemon_on_replay, private_config

from daemon.recording.reader import DriveLog
from daemon.replay.hil import HilOptions
from daemon.runtime import messages as m

pytestmark = pytest.mark.timeout(120)
MATCH_NS = 8_000_000
"""A replayed trigger scan matches the live one within this (the LMS151's period is 20 ms)."""
EDGE_NS = 300_000_000
TOLERANCE = {"same_choice": 0.85, "share": 0.95, "steering_deg": 1.0, "clearance_m": 0.15}


def _matched(live: list[tuple[int, m.Decision]], replayed: list[tuple[int, m.Decision]]
             ) -> list[tuple[m.Decision, m.Decision]]:
    pairs = []
    for offset, decision in replayed:
        nearest = min(live, key=lambda item: abs(item[0] - offset))
        if abs(nearest[0] - offset) <= MATCH_NS:
            pairs.append((nearest[1], decision))
    return pairs


async def test_a_recorded_drive_replays_hil_to_the_decisions_of_the_live_run(recorded_drive: LiveDrive) -> None:
    drive = recorded_drive
    log = DriveLog.open(drive.log_path)
    assert log.start_ns is not None
    # what the log says the live daemon decided (as `run --record` records it) is what it published
    recorded = [r.value() for r in log.messages(topics=[DECISION_KEY])]
    assert [d["seq"] for d in recorded] == [d.seq for d in drive.decisions] and len(recorded) > 50
    config = private_config(drive.config)
    replayed, replay, _ = await daemon_on_replay(drive.log_path, config, HilOptions())
    assert replay.started_ns is not None
    skipped = replay.report.scans_skipped.total()
    assert skipped <= 0.05 * replay.report.scans_sent.total(), replay.report.summary()
    live = [(d.trigger_recv_ns - log.start_ns, d) for d in drive.decisions
            if d.trigger_recv_ns is not None and d.trigger == "lms_left"]
    ours = [(d.trigger_recv_ns - replay.started_ns, d) for d in replayed
            if d.trigger_recv_ns is not None and d.trigger == "lms_left"]
    # every live decision but those of the drive's first and last 0.3 s has its replayed twin
    first, last = live[0][0], live[-1][0]
    inner = [(offset, d) for offset, d in live if first + EDGE_NS < offset < last - EDGE_NS]
    pairs = _matched(inner, ours)
    # a scan the replay skipped (its emulator woke after the next one was due: a loaded machine) has no twin
    wanted = 0.9 * len(inner) - skipped
    assert len(pairs) >= wanted and len(inner) > 50, f"{len(pairs)} of {len(inner)} live decisions replayed"
    n = len(pairs)
    same_choice = sum(a.chosen_index == b.chosen_index for a, b in pairs) / n
    same_status = sum(a.status == b.status and a.free_path == b.free_path for a, b in pairs) / n
    steering = sum(a.steering_road_wheel_deg is not None and b.steering_road_wheel_deg is not None
                   and abs(a.steering_road_wheel_deg - b.steering_road_wheel_deg) <= TOLERANCE["steering_deg"]
                   for a, b in pairs if a.free_path and b.free_path) / max(1, sum(a.free_path for a, _ in pairs))
    clearance = sum(abs(a.min_dist_to_obstacles_m - b.min_dist_to_obstacles_m) <= TOLERANCE["clearance_m"]
                    for a, b in pairs) / n
    print(f"HIL round trip: {n} of {len(inner)} decisions matched; same hypothesis {same_choice:.3f}, same status "
          f"{same_status:.3f}, steering within {TOLERANCE['steering_deg']} deg {steering:.3f}, clearance within "
          f"{TOLERANCE['clearance_m']} m {clearance:.3f}")
    assert same_choice >= TOLERANCE["same_choice"]
    assert same_status >= TOLERANCE["share"] and steering >= TOLERANCE["share"] and clearance >= TOLERANCE["share"]
