"""Settings that each validate alone but contradict one another, checked when a file is loaded.

:func:`consistency` returns two lists of messages, each naming the keys involved: what is
refused (``load_config`` raises :class:`ConfigError` with them: the combination cannot measure or
fly what it claims) and what is warned about (logged once per process by ``load_config``, listed
by ``uavdrop config check`` and by a campaign's report: it flies, but not as one would expect).

Refused:

- ``[sim.target] mean_speed_mps`` above its ``peak_speed_mps`` (the simulated driver cannot);
- ``[campaign] target_peak_speed_mps`` (its high end) above ``[bezier] v_max_mps``: the campaign
  would draw targets faster than the predictor may ever predict;
- ``[camera] latency_s`` (or the high end of ``[campaign] camera_latency_s``) at or above
  ``[release] max_estimate_age_s``: every estimate would be too old to release on;
- ``[release] max_telemetry_age_s`` below the telemetry period ``1 / [links] telemetry_hz``.

Warned:

- ``[sim.target] peak_speed_mps`` above ``[bezier] v_max_mps`` (the fault campaign's fleeing
  target does it on purpose), ``[sim.target] max_accel_mps2`` above ``[bezier] a_max_mps2``;
- a simulated frame-drop rate ``[sim.camera] drop_probability`` that fails preflight's camera
  check (at least ``PREFLIGHT_RATE_FRACTION`` of ``[camera] rate_hz`` frames within
  ``PREFLIGHT_RATE_WINDOW_S``) in more than ``PREFLIGHT_FAIL_WARN`` of the flights (binomial);
- the camera latency plus one frame period above ``[release] max_estimate_age_s``: the
  estimates are fresh enough for the release during part of each frame period only.
"""

from __future__ import annotations

import math
from typing import Protocol

from uavdrop.config.control import ReleaseConfig
from uavdrop.config.estimation import BezierConfig
from uavdrop.config.links import LinksConfig
from uavdrop.config.perception import CameraConfig
from uavdrop.config.sim import CampaignConfig, SimConfig

PREFLIGHT_RATE_WINDOW_S = 1.0
"""how long preflight counts message and frame rates [s]"""
PREFLIGHT_RATE_FRACTION = 0.8
"""a rate counts as met at this share of the configured one"""
PREFLIGHT_FAIL_WARN = 0.01
"""warn when the configured frame drops fail preflight's camera check more often than this"""


class _Checked(Protocol):
    """The tables of :class:`~uavdrop.config.loader.Config` the checks read."""

    @property
    def sim(self) -> SimConfig: ...
    @property
    def bezier(self) -> BezierConfig: ...
    @property
    def campaign(self) -> CampaignConfig: ...
    @property
    def release(self) -> ReleaseConfig: ...
    @property
    def camera(self) -> CameraConfig: ...
    @property
    def links(self) -> LinksConfig: ...


def frames_needed(rate_hz: float) -> int:
    """Frames (or telemetry messages) preflight's rate checks need within their window
    (``PREFLIGHT_RATE_FRACTION`` of ``rate_hz`` over ``PREFLIGHT_RATE_WINDOW_S``)."""
    return math.ceil(PREFLIGHT_RATE_FRACTION * rate_hz * PREFLIGHT_RATE_WINDOW_S - 1e-9)


def camera_check_failure(rate_hz: float, drop_probability: float) -> float:
    """Probability that preflight's camera check fails on frame drops alone: of the
    ``rate_hz * PREFLIGHT_RATE_WINDOW_S`` frames of its window, each lost independently with
    ``drop_probability``, fewer than :func:`frames_needed` arrive (binomial tail)."""
    n = round(rate_hz * PREFLIGHT_RATE_WINDOW_S)
    need = frames_needed(rate_hz)
    p = drop_probability
    # fewer than `need` arrive <=> more than n - need are dropped
    return float(
        sum(math.comb(n, k) * p**k * (1.0 - p) ** (n - k) for k in range(n - need + 1, n + 1))
    )


def consistency(cfg: _Checked) -> tuple[list[str], list[str]]:
    """(refused, warned): the contradictions of ``cfg``, each message naming its keys."""
    refused: list[str] = []
    warned: list[str] = []
    target, bezier, campaign = cfg.sim.target, cfg.bezier, cfg.campaign
    if target.mean_speed_mps > target.peak_speed_mps:
        refused.append(
            f"[sim.target] mean_speed_mps = {target.mean_speed_mps} exceeds [sim.target] "
            f"peak_speed_mps = {target.peak_speed_mps}: the driver's average cannot exceed its peak"
        )
    peak_high = campaign.target_peak_speed_mps[1]
    if peak_high > bezier.v_max_mps:
        refused.append(
            f"[campaign] target_peak_speed_mps = {list(campaign.target_peak_speed_mps)} reaches "
            f"{peak_high} m/s, above the predictor's bound [bezier] v_max_mps = "
            f"{bezier.v_max_mps}: the campaign would draw targets the prediction cannot follow"
        )
    if target.peak_speed_mps > bezier.v_max_mps:
        warned.append(
            f"[sim.target] peak_speed_mps = {target.peak_speed_mps} is above the predictor's "
            f"bound [bezier] v_max_mps = {bezier.v_max_mps}: the prediction lags the target "
            "whenever it drives faster"
        )
    if target.max_accel_mps2 > bezier.a_max_mps2:
        warned.append(
            f"[sim.target] max_accel_mps2 = {target.max_accel_mps2} is above the predictor's "
            f"bound [bezier] a_max_mps2 = {bezier.a_max_mps2}"
        )
    max_age = cfg.release.max_estimate_age_s
    latencies = [("[camera] latency_s", cfg.camera.latency_s, str(cfg.camera.latency_s))]
    latencies.append(
        (
            "[campaign] camera_latency_s",
            campaign.camera_latency_s[1],
            str(list(campaign.camera_latency_s)),
        )
    )
    period = 1.0 / cfg.camera.rate_hz
    for key, latency, shown in latencies:
        if latency >= max_age:
            refused.append(
                f"{key} = {shown} reaches [release] max_estimate_age_s = {max_age} s: every "
                "camera estimate would be too old for the release"
            )
        elif latency + period > max_age:
            warned.append(
                f"{key} = {shown} plus the frame period 1 / [camera] rate_hz = {period:.3f} s "
                f"exceeds [release] max_estimate_age_s = {max_age} s: the estimates are fresh "
                "enough for the release during part of each frame period only"
            )
    telemetry_period = 1.0 / cfg.links.telemetry_hz
    if cfg.release.max_telemetry_age_s < telemetry_period:
        refused.append(
            f"[release] max_telemetry_age_s = {cfg.release.max_telemetry_age_s} s is below the "
            f"telemetry period 1 / [links] telemetry_hz = {telemetry_period:.3f} s: the release "
            "would never find the vehicle's telemetry fresh"
        )
    drop = cfg.sim.camera.drop_probability
    fail = camera_check_failure(cfg.camera.rate_hz, drop)
    if fail > PREFLIGHT_FAIL_WARN:
        n = round(cfg.camera.rate_hz * PREFLIGHT_RATE_WINDOW_S)
        warned.append(
            f"[sim.camera] drop_probability = {drop} fails preflight's camera check in "
            f"{fail:.1%} of the simulated flights: it needs {frames_needed(cfg.camera.rate_hz)} "
            f"of the {n} frames of [camera] rate_hz = {cfg.camera.rate_hz} within "
            f"{PREFLIGHT_RATE_WINDOW_S:g} s"
        )
    return refused, warned
