"""DeviceClockMapper: offset and drift from the lower envelope of (device time, receive time) samples."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.core.clock import NS_PER_S
from drivers.sick.timesync import DeviceClockMapper


def feed(mapper: DeviceClockMapper, device_s: np.ndarray, host_ns: np.ndarray) -> None:
    for d, h in zip(device_s, host_ns):
        mapper.observe(float(d), int(h))


def synthetic(rng: np.random.Generator, *, n: int, period_s: float, offset_s: float, drift_ppm: float,
              base_latency_s: float, jitter_s: float, start_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A device clock sampled every `period_s`, received after base + exponential jitter."""
    device = start_s + period_s * np.arange(n)
    true_host = offset_s + (1 + drift_ppm * 1e-6) * device
    latency = base_latency_s + rng.exponential(jitter_s, n)
    return device, np.round((true_host + latency) * NS_PER_S).astype(np.int64)


@pytest.mark.parametrize("drift_ppm", [-80.0, 0.0, 35.0, 150.0])
def test_recovers_offset_and_drift_under_jitter(drift_ppm: float) -> None:
    rng = np.random.default_rng(7)
    offset_s, base = 5000.25, 0.0004
    device, host = synthetic(rng, n=1000, period_s=0.08, offset_s=offset_s, drift_ppm=drift_ppm,
                             base_latency_s=base, jitter_s=0.003)
    mapper = DeviceClockMapper()
    feed(mapper, device, host)
    assert mapper.has_drift
    assert mapper.drift_ppm == pytest.approx(drift_ppm, abs=3.0)
    # The constant latency floor is part of the offset (unobservable); the rest must be recovered.
    for d in (device[-1], device[-1] + 1.0, device[-300]):
        truth_ns = (offset_s + base + (1 + drift_ppm * 1e-6) * d) * NS_PER_S
        assert abs(mapper.to_host_ns(float(d)) - truth_ns) < 150_000  # 150 us against 3 ms mean jitter
    # The naive estimate (latest offset) is off by the jitter; the mapper must do much better on average.
    naive_err = np.abs(host - (offset_s + base + (1 + drift_ppm * 1e-6) * device) * NS_PER_S)[-200:].mean()
    assert naive_err > 1_000_000


@pytest.mark.parametrize("start_s", [10.0, 3.9e9])  # since power-on, or NTP seconds since 1900
def test_exact_clock_without_latency_is_reproduced(start_s: float) -> None:
    device = start_s + 0.02 * np.arange(400)
    host = np.round((77.0 + (1 + 20e-6) * (device - start_s)) * NS_PER_S).astype(np.int64)
    mapper = DeviceClockMapper()
    feed(mapper, device, host)
    assert mapper.drift_ppm == pytest.approx(20.0, abs=0.01)
    assert abs(mapper.to_host_ns(float(device[-1])) - host[-1]) <= 2


def test_before_enough_samples_the_offset_is_the_smallest_seen() -> None:
    mapper = DeviceClockMapper(min_samples=8)
    with pytest.raises(LookupError):
        mapper.to_host_ns(1.0)
    mapper.observe(1.0, 5 * NS_PER_S)
    assert mapper.to_host_ns(1.0) == 5 * NS_PER_S  # one sample: its own offset
    assert mapper.offset_ns == 4 * NS_PER_S
    mapper.observe(1.1, int(5.3 * NS_PER_S))  # 0.2 s late
    assert not mapper.has_drift and mapper.drift_ppm == 0.0
    assert mapper.to_host_ns(1.1) == int(5.1 * NS_PER_S)
    assert mapper.sample_count == 2


def test_device_time_backwards_resets() -> None:
    mapper = DeviceClockMapper()
    feed(mapper, 100 + 0.08 * np.arange(50), (10 + 0.08 * np.arange(50)) * NS_PER_S)
    mapper.observe(2.0, 20 * NS_PER_S)  # device restarted: time since power-on again
    assert mapper.resets == 1 and "backwards" in mapper.last_reset_reason
    assert mapper.sample_count == 1
    assert mapper.to_host_ns(2.0) == 20 * NS_PER_S
    assert mapper.to_host_ns(2.5) == pytest.approx(20.5 * NS_PER_S, abs=10)


def test_device_time_jump_forward_resets() -> None:
    mapper = DeviceClockMapper()
    feed(mapper, 100 + 0.08 * np.arange(50), (10 + 0.08 * np.arange(50)) * NS_PER_S)
    mapper.observe(3600.0, int(14.1 * NS_PER_S))  # NTP set one hour ahead
    assert mapper.resets == 1 and "forward" in mapper.last_reset_reason
    assert mapper.to_host_ns(3600.0) == int(14.1 * NS_PER_S)


def test_late_sample_does_not_reset_or_move_the_estimate() -> None:
    mapper = DeviceClockMapper()
    device = 100 + 0.08 * np.arange(100)
    feed(mapper, device, np.round((10 + device) * NS_PER_S))
    before = mapper.to_host_ns(108.0)
    mapper.observe(108.0, int((118.0 + 2.0) * NS_PER_S))  # a 2 s stall, then the buffered scan arrives
    assert mapper.resets == 0
    assert abs(mapper.to_host_ns(108.0) - before) < 1000


def test_memory_is_bounded_by_the_window() -> None:
    mapper = DeviceClockMapper(window_samples=64, window_s=1e9)
    feed(mapper, 0.01 * np.arange(5000), (0.01 * np.arange(5000) * NS_PER_S).astype(np.int64))
    assert mapper.sample_count == 64
    mapper = DeviceClockMapper(window_samples=10_000, window_s=2.0)
    feed(mapper, 0.01 * np.arange(5000), (0.01 * np.arange(5000) * NS_PER_S).astype(np.int64))
    assert mapper.sample_count == 201


def test_explicit_reset() -> None:
    mapper = DeviceClockMapper()
    mapper.observe(1.0, NS_PER_S)
    mapper.reset()
    assert mapper.sample_count == 0 and mapper.resets == 1
    with pytest.raises(LookupError):
        mapper.to_host_ns(1.0)
    with pytest.raises(ValueError):
        mapper.observe(float("nan"), 0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-4, 0.5), st.floats(0.0, 0.05)), min_size=1, max_size=300),
       st.floats(-100.0, 100.0), st.floats(0.0, 1e4))
def test_estimate_is_a_lower_envelope(steps: list[tuple[float, float]], drift_ppm: float, start: float) -> None:
    """Whatever the latencies: no sample in the window maps later than it arrived, and time is monotonic."""
    mapper = DeviceClockMapper(window_samples=128)
    device, kept = start, []
    for step, latency in steps:
        device += step
        host_ns = round((50.0 + (1 + drift_ppm * 1e-6) * device + latency) * NS_PER_S)
        mapper.observe(device, host_ns)
        kept = ([*kept, (device, host_ns)])[-mapper.sample_count:]
    for d, h in kept:
        assert mapper.to_host_ns(d) <= h + 2
    mapped = [mapper.to_host_ns(d) for d, _ in kept]
    assert mapped == sorted(mapped)
    assert abs(mapper.drift_ppm) <= 500.0
    assert mapper.resets == 0


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0.0, 0.02, 0.02, 0.08]), st.floats(0.0, 0.01)), min_size=1, max_size=400),
       st.sampled_from([2, 3, 16, 64]), st.sampled_from([0.3, 60.0]))
def test_the_window_hull_is_kept_as_a_rebuild_would_make_it(steps: list[tuple[float, float]], window: int,
                                                             window_s: float) -> None:
    """Evictions (by count and by age) splice a rebuilt stretch onto the hull: it stays the window's lower hull,
    vertex for vertex, with repeated device times too."""
    from timesync_reference import _hull_push, _lower_hull

    mapper = DeviceClockMapper(window_samples=window, window_s=window_s)
    device = 10.0
    for step, latency in steps:
        device += step
        mapper.observe(device, round((5.0 + device + latency) * NS_PER_S))
        rebuilt: list[tuple[float, float]] = []
        for sample in mapper._samples:
            _hull_push(rebuilt, sample)
        assert mapper._hull == rebuilt == _lower_hull(mapper._samples, float("inf"))


def fitted_line(samples: list[tuple[float, float]], hull: list[tuple[float, float]], x_mean: float, *,
                min_samples: int = 8, min_span_s: float = 1.0, max_drift: float = 500e-6) -> tuple[float, float]:
    """The estimate as the module doc defines it, step by step: the hull edge over `x_mean`, the mean device time
    (the last edge beyond the hull's end), clamped, and the lowest line of that slope touching the hull."""
    slope = 0.0
    if len(samples) >= min_samples and len(hull) >= 2 and samples[-1][0] - samples[0][0] >= min_span_s:
        edges = list(itertools.pairwise(hull))
        (x1, y1), (x2, y2) = next((e for e in edges if e[1][0] >= x_mean), edges[-1])
        slope = min(max_drift, max(-max_drift, (y2 - y1) / (x2 - x1)))
    return min(y - slope * x for x, y in hull), slope


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0.0, 0.02, 0.08, 0.3]), st.floats(0.0, 0.01)), min_size=1, max_size=300),
       st.sampled_from([8, 64]))
def test_every_mapped_time_follows_the_hull_line(steps: list[tuple[float, float]], window: int) -> None:
    """The estimate written out for speed in `observe` and `to_host_ns` is the documented one, at every sample."""
    mapper = DeviceClockMapper(window_samples=window)
    device = 100.0
    for step, latency in steps:
        device += step
        mapper.observe(device, round((7.0 + device + latency) * NS_PER_S))
        # the mean device time from the mapper's running sum: a fresh sum can differ in its last bit
        intercept, slope = fitted_line(list(mapper._samples), mapper._hull, mapper._sum_x / mapper.sample_count)
        x = device - 0.01 - mapper._dev0
        expected = mapper._host0_ns + round((x + intercept + slope * x) * NS_PER_S)
        assert mapper.to_host_ns(device - 0.01) == expected
