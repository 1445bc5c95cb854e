"""The compiled DeviceClockMapper equals the pure-Python one it replaced, bit for bit, on wild sample streams.

Ties in device time, collinear runs (orientation exactly 0), host times going backwards, device clock jumps and
resets, windows full and evicting by count and by age: after every step, every estimate, the window and its
hull are `==` to the reference's (tests/sick/timesync_reference.py). Marked `kernel_bounds`: the ring and hull
indexing of drivers/sick/timesync_kernels.py runs again under NUMBA_BOUNDSCHECK=1.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from timesync_reference import DeviceClockMapper as ReferenceMapper

from drivers.sick import timesync_kernels as kernels
from drivers.sick.timesync import DeviceClockMapper

# A stream is mostly regular: (device step s, latency s) with ties, and a latency of exactly 0 for collinear
# runs; some steps are wild (device step s, host step ns): either clock backwards or jumping; some resets.
regular = st.tuples(st.sampled_from([0.0, 0.01, 0.02, 0.02, 0.08, 0.08]),
                    st.one_of(st.just(0.0), st.floats(0.0, 0.005)))
wild = st.tuples(st.one_of(st.sampled_from([0.0, 0.3, 1.0, -0.05, 2.5]), st.floats(-0.1, 3.0)),
                 st.one_of(st.sampled_from([0, 20_000_000, 80_000_000]), st.integers(-5_000_000, 3_000_000_000)))
steps = st.one_of(regular, regular, regular, regular, regular, regular, wild, st.just(None))


def assert_same(mapper: DeviceClockMapper, reference: ReferenceMapper, device_s: float) -> None:
    assert mapper.sample_count == reference.sample_count
    assert mapper._samples == list(reference._samples)
    assert mapper._hull == reference._hull
    assert mapper._sum_x == reference._sum_x
    assert (mapper.resets, mapper.last_reset_reason) == (reference.resets, reference.last_reset_reason)
    assert mapper.has_drift == reference.has_drift
    assert mapper.drift_ppm == reference.drift_ppm
    assert mapper.offset_ns == reference.offset_ns
    if reference.sample_count:
        for probe in (device_s, device_s - 0.37, device_s + 12.5, 0.0):
            assert mapper.to_host_ns(probe) == reference.to_host_ns(probe)
    else:
        with pytest.raises(LookupError):
            mapper.to_host_ns(device_s)


@pytest.mark.kernel_bounds
@settings(max_examples=150, deadline=None)
@given(st.lists(steps, min_size=1, max_size=300), st.sampled_from([2, 3, 5, 16, 512]),
       st.sampled_from([0.05, 0.3, 2.0, 60.0]), st.sampled_from([2, 4, 8]), st.sampled_from([0.0, 0.1, 1.0]),
       st.sampled_from([0.0, 50.0, 500.0]), st.sampled_from([0.01, 0.5]))
def test_every_estimate_equals_the_pure_python_mapper(
        stream: list[tuple[float, float | int] | None], window_samples: int, window_s: float, min_samples: int,
        min_span_s: float, max_drift_ppm: float, jump_s: float) -> None:
    params = dict(window_samples=window_samples, window_s=window_s, min_samples=min_samples,
                  min_span_s=min_span_s, max_drift_ppm=max_drift_ppm, jump_s=jump_s)
    mapper, reference = DeviceClockMapper(**params), ReferenceMapper(**params)
    device_s, host_ns = 1000.0, 5_000_000_000
    assert_same(mapper, reference, device_s)
    for step in stream:
        if step is None:
            mapper.reset()
            reference.reset()
        else:
            device_step, host = step
            device_s += device_step
            if isinstance(host, float):  # a latency over a device clock 30 ppm slow
                host_ns = round((4000.0 + device_s * (1 + 30e-6) + host) * 1e9)
            else:
                host_ns += host
            mapper.observe(device_s, host_ns)
            reference.observe(device_s, host_ns)
        assert_same(mapper, reference, device_s)


@pytest.mark.kernel_bounds
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([2, 7, 64]), st.sampled_from([0.5, 1e9]))
def test_long_streams_wrap_the_ring_many_times(seed: int, window_samples: int, window_s: float) -> None:
    """A full window evicting at every sample (by count or by age), its ring head wrapping around many times,
    with repeated device times and runs of zero latency (collinear samples)."""
    rng = np.random.default_rng(seed)
    device_steps = rng.choice([0.0, 0.02, 0.08], 1000)
    latencies = rng.exponential(0.003, 1000) * (rng.random(1000) < 0.8)
    mapper = DeviceClockMapper(window_samples=window_samples, window_s=window_s)
    reference = ReferenceMapper(window_samples=window_samples, window_s=window_s)
    device_s = 0.0
    for step, latency in zip(device_steps.tolist(), latencies.tolist(), strict=True):
        device_s += step
        host_ns = round((3.0 + device_s * (1 + 40e-6) + latency) * 1e9)
        mapper.observe(device_s, host_ns)
        reference.observe(device_s, host_ns)
        assert mapper.to_host_ns(device_s) == reference.to_host_ns(device_s)
        assert mapper._fit == reference._fit
    assert reference.resets == 0
    assert_same(mapper, reference, device_s)


def test_the_scan_decoders_warm_up_compiles_what_the_mapper_calls() -> None:
    """The LMS1xx and LD-MRS warm-ups (run by the links' constructors and `atlascar2 warm-up`) leave nothing for
    the first scan to compile, whether device times come as floats or ints."""
    from drivers.sick.ldmrs import scan as ldmrs_scan
    from drivers.sick.lms import scan as lms_scan

    lms_scan.warm_up()
    ldmrs_scan.warm_up()
    compiled = len(kernels.observe_sample.signatures)
    assert compiled >= 1
    mapper = DeviceClockMapper()
    for device_s, host_ns in ((1.5, 2_000_000_000), (2, 2_600_000_000), (np.float64(2.25), np.int64(2_800_000_000))):
        mapper.observe(device_s, host_ns)
        mapper.to_host_ns(device_s)
    assert len(kernels.observe_sample.signatures) == compiled
