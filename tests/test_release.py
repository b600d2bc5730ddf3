"""Release: Eq. 17 against the closed-form fall, Eq. 18, the interlocks and firing once."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.control.release import (
    ReleaseDecider,
    SimpleReleaseRule,
    load_kinematics,
    make_release_rule,
    release_point,
)
from uavdrop.state import LoadEstimate, TargetPrediction, VehicleState

G = 9.80665
DOWN = np.array([0.0, 0.0, -1.0])


def with_release(cfg: Config, **kw: object) -> Config:
    return dataclasses.replace(cfg, release=dataclasses.replace(cfg.release, **kw))


@pytest.fixture(scope="module")
def cfg() -> Config:
    """The repository's config with the release settings the hand-worked numbers assume."""
    return with_release(
        load_config(),
        d_m=0.15,
        gripper_latency_s=0.05,
        consecutive=3,
        max_estimate_age_s=0.15,
        max_telemetry_age_s=0.06,
        min_height_m=2.0,
        max_fall_s=1.0,  # the hand-worked scenes fall 3 m (0.83 s)
        simple_max_speed_mps=0.2,
    )


# --- Eq. 17 ----------------------------------------------------------------------------------
def test_fall_from_rest() -> None:
    # z0 = 3.4 onto h = 0.4: 3 m with no vertical speed, t = sqrt(2 * 3 / g).
    t_h, p = release_point(np.array([1.0, -2.0, 3.4]), np.zeros(3), 0.4, 0.0)
    assert t_h == pytest.approx(math.sqrt(6.0 / G), rel=1e-12)
    np.testing.assert_allclose(p, [1.0, -2.0, 0.4], atol=1e-12)


def test_fall_thrown_upwards_lands_at_the_positive_root() -> None:
    # 0.4 = 3.4 + 1 t - g t^2 / 2  ->  t = (1 + sqrt(1 + 6 g)) / g; x moves 2 m/s for t.
    t_h, p = release_point(np.array([0.0, 0.0, 3.4]), np.array([2.0, 0.0, 1.0]), 0.4, 0.0)
    t = (1.0 + math.sqrt(1.0 + 6.0 * G)) / G
    assert t_h == pytest.approx(t, rel=1e-12)
    np.testing.assert_allclose(p, [2.0 * t, 0.0, 0.4], atol=1e-12)


@pytest.mark.parametrize(
    "d_I",
    [(0.5, 0.0, 0.0), (-0.3, 0.4, 2.0)],
    ids=["drag-east", "drag-north-west-vertical-ignored"],
)
def test_drag_moves_the_landing_by_half_d_t_squared(d_I: tuple[float, float, float]) -> None:
    # From rest 3 m above h: t = sqrt(6 / g) as without drag; x, y move d t^2 / 2 (0.153 m at
    # 0.5 m/s^2); the vertical part of d is not used.
    t_h, p = release_point(np.array([1.0, -2.0, 3.4]), np.zeros(3), 0.4, 0.0, np.array(d_I))
    t = math.sqrt(6.0 / G)
    assert t_h == pytest.approx(t, rel=1e-12)
    np.testing.assert_allclose(
        p, [1.0 + 0.5 * d_I[0] * t * t, -2.0 + 0.5 * d_I[1] * t * t, 0.4], atol=1e-12
    )


def test_latency_shifts_the_release_by_v_times_latency() -> None:
    p0, v = np.array([0.0, 0.0, 3.4]), np.array([2.0, -1.0, 0.0])
    t0, land0 = release_point(p0, v, 0.4, 0.0)
    t1, land1 = release_point(p0, v, 0.4, 0.1)
    assert t1 == pytest.approx(t0 + 0.1, rel=1e-12)
    np.testing.assert_allclose(land1 - land0, [0.2, -0.1, 0.0], atol=1e-12)


def test_latency_while_descending_shortens_the_fall() -> None:
    # Descending at 0.5 m/s: after 0.1 s the load opens at z = 3.35; 2.95 m with vz = -0.5.
    t_h, p = release_point(np.array([0.0, 0.0, 3.4]), np.array([0.0, 0.0, -0.5]), 0.4, 0.1)
    fall = (-0.5 + math.sqrt(0.25 + 2.0 * G * 2.95)) / G
    assert t_h == pytest.approx(0.1 + fall, rel=1e-12)
    assert p[2] == 0.4


@pytest.mark.parametrize(
    ("z", "vz", "latency"),
    [(0.3, 0.0, 0.0), (0.4, 5.0, 0.0), (0.5, -2.0, 0.1), (math.nan, 0.0, 0.0)],
    ids=["below-h", "at-h-rising", "below-h-when-open", "nan"],
)
def test_no_landing_on_the_box_top(z, vz, latency) -> None:
    assert release_point(np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]), 0.4, latency) is None


def test_negative_latency_is_refused() -> None:
    with pytest.raises(ValueError, match="latency_s"):
        release_point(np.array([0.0, 0.0, 3.0]), np.zeros(3), 0.4, -0.1)


def test_load_kinematics_extrapolates_to_the_check_time() -> None:
    n = np.array([0.6, 0.0, -0.8])
    ndot = np.array([0.0, 0.2, 0.0])
    veh = VehicleState(
        t=9.9, p_I=np.array([1.0, 2.0, 5.0]), v_I=np.array([1.0, 0, 0]), t_position=9.9
    )
    load = LoadEstimate(t=9.95, n_I=n, ndot_I=ndot, eta_L=(0, 0), etadot_L=(0, 0))
    p_L, v_L = load_kinematics(veh, load, 1.5, 10.0, max_age_s=1.0)
    # p + v * 0.1 + l (n + ndot * 0.05); v + l ndot.
    np.testing.assert_allclose(p_L, [1.1 + 0.9, 2.0 + 1.5 * 0.01, 5.0 - 1.2], atol=1e-12)
    np.testing.assert_allclose(v_L, [1.0, 0.3, 0.0], atol=1e-12)
    # Stale data is carried forward by at most max_age_s.
    p_L, _ = load_kinematics(veh, load, 1.5, 100.0, max_age_s=0.02)
    np.testing.assert_allclose(p_L, [1.02 + 0.9, 2.0 + 1.5 * 0.004, 3.8], atol=1e-12)


# --- the decider ------------------------------------------------------------------------------
def scene(
    cfg: Config,
    *,
    t: float = 10.0,
    x_L: float = 0.0,
    v: tuple[float, float, float] = (0.0, 0.0, 0.0),
    x_T: float = 0.0,
    v_T: float = 0.0,
    z_L: float | None = None,
    horizon: float = 1.5,
    age_vehicle: float = 0.0,
    age_load: float = 0.0,
    age_pred: float = 0.0,
) -> tuple[VehicleState, LoadEstimate, TargetPrediction]:
    """Load hanging straight below the vehicle at x_L (z_L: 3 m above the box top), moving with
    it at ``v``; target on a constant-velocity prediction through x_T at ``t``, moving v_T east."""
    cable, h = cfg.load.cable_length_m, cfg.target.height_m
    z_L = h + 3.0 if z_L is None else z_L
    veh = VehicleState(
        t=t - age_vehicle,
        p_I=np.array([x_L, 0.0, z_L + cable]),
        v_I=np.array(v, float),
        t_position=t - age_vehicle,
    )
    load = LoadEstimate(
        t=t - age_load,
        n_I=DOWN,
        ndot_I=np.zeros(3),
        eta_L=(0, 0),
        etadot_L=(0, 0),
        d_I=np.zeros(3),
        d_std_mps2=0.0,
    )
    t_N = t - age_pred
    times = np.array([t_N, t_N + horizon])
    p0 = np.array([x_T - v_T * age_pred, 0.0, h])
    vel = np.array([v_T, 0.0, 0.0])
    pred = TargetPrediction(
        t=t_N, times=times, p_T_I=np.array([p0, p0 + vel * horizon]), v_T_I=np.array([vel, vel])
    )
    return veh, load, pred


def fall_time(cfg: Config) -> float:
    """Command to touchdown for a 3 m fall from rest with the configured latency [s]."""
    return cfg.release.gripper_latency_s + math.sqrt(6.0 / G)


def test_aligned_load_satisfies_and_reports_the_prediction(cfg) -> None:
    rule = ReleaseDecider(cfg)
    chk = rule.check(10.0, *scene(cfg, x_L=1.0, x_T=1.0))
    assert chk.satisfied and chk.fresh and chk.inside_horizon and chk.high_enough
    assert chk.t_h == pytest.approx(10.0 + fall_time(cfg), rel=1e-12)
    np.testing.assert_allclose(chk.p_land_I, [1.0, 0.0, cfg.target.height_m], atol=1e-12)
    np.testing.assert_allclose(chk.p_T_I, [1.0, 0.0, cfg.target.height_m], atol=1e-12)
    assert chk.miss_m == pytest.approx(0.0, abs=1e-12)
    assert chk.count == 1
    assert not chk.fire  # consecutive = 3


def test_target_beyond_the_prediction_horizon_is_not_checked(cfg) -> None:
    # Aligned, but the prediction only reaches 0.5 s ahead while the fall takes ~0.83 s.
    chk = ReleaseDecider(cfg).check(10.0, *scene(cfg, horizon=0.5))
    assert chk.miss_m == pytest.approx(0.0, abs=1e-12)  # held at the end: would look fine
    assert not chk.inside_horizon
    assert not chk.satisfied


@pytest.mark.parametrize(
    "stale",
    ["age_vehicle", "age_load", "age_pred"],
    ids=["vehicle", "load", "prediction"],
)
def test_stale_estimates_block(cfg, stale) -> None:
    age = cfg.release.max_estimate_age_s + 0.05
    chk = ReleaseDecider(cfg).check(10.0, *scene(cfg, **{stale: age}))
    assert not chk.fresh
    assert not chk.satisfied


@pytest.mark.parametrize(
    "doubt", ["t_gps_fix_lost", "t_ekf_doubt"], ids=["no-3d-fix", "ekf-gps-glitch"]
)
def test_a_position_the_autopilot_doubts_blocks(cfg, doubt) -> None:
    """ArduCopter flew on in GUIDED through a GPS glitch and a release came 0.29 s into its
    EKF's glitch report (SITL, issue 26): an aligned, fresh scene no longer satisfies."""
    veh, load, pred = scene(cfg, x_L=1.0, x_T=1.0)
    chk = ReleaseDecider(cfg).check(10.0, dataclasses.replace(veh, **{doubt: 9.9}), load, pred)
    assert not chk.fresh
    assert not chk.satisfied


@pytest.mark.parametrize(
    ("warned_s_ago", "fresh"),
    [(0.1, False), (9.9, False), (10.1, True)],
    ids=["just-warned", "inside-hold", "after-hold"],
)
def test_an_autopilot_warning_holds_the_release(cfg, warned_s_ago, fresh) -> None:
    """ArduCopter said 'GPS Glitch or Compass error' 0.11 s before a release that its EKF status
    reported as glitching 2 ms after (SITL, issue 26): for warning_hold_s (10 s) after a
    warning in flight no scene is fresh."""
    c = with_release(cfg, warning_hold_s=10.0)
    veh, load, pred = scene(c, x_L=1.0, x_T=1.0)
    veh = dataclasses.replace(veh, t_autopilot_warning=10.0 - warned_s_ago)
    chk = ReleaseDecider(c).check(10.0, veh, load, pred)
    assert chk.fresh is fresh


def test_telemetry_older_than_its_own_limit_blocks(cfg) -> None:
    """Vehicle telemetry 0.1 s old is within max_estimate_age_s (0.15 s) but not within
    max_telemetry_age_s (0.06 s): a link that went silent 0.1 s ago stops the release."""
    c = with_release(cfg, max_telemetry_age_s=0.06)
    assert not ReleaseDecider(c).check(10.0, *scene(c, age_vehicle=0.1)).fresh
    assert ReleaseDecider(c).check(10.0, *scene(c, age_vehicle=0.05)).fresh


def test_estimates_just_within_age_pass(cfg) -> None:
    age = cfg.release.max_estimate_age_s - 0.01
    telemetry_age = cfg.release.max_telemetry_age_s - 0.01
    chk = ReleaseDecider(cfg).check(
        10.0, *scene(cfg, age_vehicle=telemetry_age, age_load=age, age_pred=age)
    )
    assert chk.fresh and chk.satisfied


def test_missing_estimates_block(cfg) -> None:
    veh, load, pred = scene(cfg)
    for chk in (
        ReleaseDecider(cfg).check(10.0, veh, None, pred),
        ReleaseDecider(cfg).check(10.0, veh, load, None),
    ):
        assert not chk.fresh and not chk.satisfied
        assert chk.t_h is None and chk.miss_m is None


def test_low_vehicle_blocks(cfg) -> None:
    # Vehicle 0.1 m below min_height_m; the box top is lowered to the ground so that the load,
    # 0.4 m up on its 1.5 m cable, still has a fall to make: an otherwise good drop is blocked.
    c = dataclasses.replace(cfg, target=dataclasses.replace(cfg.target, height_m=0.0))
    z_L = cfg.release.min_height_m - 0.1 - cfg.load.cable_length_m
    chk = ReleaseDecider(c).check(10.0, *scene(c, z_L=z_L))
    assert chk.inside_horizon and chk.miss_m == pytest.approx(0.0, abs=1e-12)
    assert not chk.high_enough and not chk.satisfied


@pytest.mark.parametrize(
    ("d_east", "d_std", "calm"),
    [
        (0.9, 0.0, True),
        (1.1, 0.0, False),
        (0.5, 0.2, True),  # 0.5 + 2 x 0.2 = 0.9
        (0.5, 0.3, False),  # 1.1: not known well enough to be within the limit
        (0.0, math.inf, False),  # never estimated
        (math.nan, 0.0, False),
    ],
    ids=["within-limit", "beyond-limit", "uncertain-within", "uncertain-beyond", "unknown", "nan"],
)
def test_drag_beyond_the_envelope_blocks(cfg, d_east: float, d_std: float, calm: bool) -> None:
    """The target waits where the drag carries the load (0.5 d t_h^2 east): only the limit
    ([release] max_drag_mps2 = 1.0) on |d| + 2 std decides."""
    c = with_release(cfg, max_drag_mps2=1.0)
    t_fall = math.sqrt(6.0 / G)
    shift = 0.5 * d_east * t_fall * t_fall if math.isfinite(d_east) else 0.0
    veh, load, pred = scene(c, x_T=shift)
    load = dataclasses.replace(load, d_I=np.array([d_east, 0.0, 0.0]), d_std_mps2=d_std)
    chk = ReleaseDecider(c).check(10.0, veh, load, pred)
    assert chk.calm is calm
    assert chk.satisfied is calm
    if calm:
        assert chk.miss_m == pytest.approx(0.0, abs=1e-12)


def test_consecutive_count_resets_on_a_miss(cfg) -> None:
    rule = ReleaseDecider(cfg)  # consecutive = 3
    pattern = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # the target 1 m off at the third check
    times = [10.0 + 0.02 * k for k in range(len(pattern))]
    results = [
        rule.check(t, *scene(cfg, t=t, x_T=x_T)) for t, x_T in zip(times, pattern, strict=True)
    ]
    assert [r.count for r in results] == [1, 2, 0, 1, 2, 3]
    assert [r.fire for r in results] == [False] * 5 + [True]


@pytest.mark.parametrize(
    ("closest", "fires_at"),
    [(False, 2), (True, 5)],
    ids=["first-inside-d", "closest-approach"],
)
def test_landing_point_sweeping_across_the_target(cfg, closest: bool, fires_at: int) -> None:
    """The target's offset from the landing point shrinks by 2 cm a check, to 1 cm, then grows
    (d = 0.1 m, consecutive = 3): the rule opens at its third check inside d, or with
    closest_approach at the first check after the smallest miss."""
    rule = ReleaseDecider(with_release(cfg, d_m=0.1, consecutive=3, closest_approach=closest))
    offsets = [0.09, 0.07, 0.05, 0.03, 0.01, 0.02, 0.04, 0.06]
    times = [10.0 + 0.02 * k for k in range(len(offsets))]
    checks = [rule.check(t, *scene(cfg, t=t, x_T=x)) for t, x in zip(times, offsets, strict=True)]
    assert [c.miss_m for c in checks] == pytest.approx(offsets, abs=1e-9)
    assert [c.fire for c in checks].index(True) == fires_at
    assert sum(c.fire for c in checks) == 1


def test_closest_approach_does_not_wait_past_the_circle(cfg) -> None:
    """A miss still shrinking when an interlock drops (stale telemetry) restarts the count: the
    rule does not open on the strength of checks before the gap."""
    rule = ReleaseDecider(with_release(cfg, consecutive=2, closest_approach=True))
    ages = [0.0, 0.0, 0.0, 1.0, 0.0]
    offsets = [0.09, 0.07, 0.05, 0.03, 0.04]
    fires = [
        rule.check(10.0, *scene(cfg, x_T=x, age_vehicle=a)).fire
        for x, a in zip(offsets, ages, strict=True)
    ]
    assert fires == [False, False, False, False, False]


@pytest.mark.parametrize(
    ("drop_m", "short"),
    [(1.0, True), (1.5, False)],
    ids=["from-z-des-0.50s", "still-descending-0.60s"],
)
def test_a_fall_longer_than_max_fall_s_blocks(cfg, drop_m: float, short: bool) -> None:
    """From rest, the fall takes latency + sqrt(2 drop / g): 0.05 + 0.452 = 0.502 s from 1 m,
    0.05 + 0.553 = 0.603 s from 1.5 m; max_fall_s = 0.6 s lets only the first through."""
    c = with_release(cfg, max_fall_s=0.6)
    chk = ReleaseDecider(c).check(10.0, *scene(c, z_L=c.target.height_m + drop_m))
    assert chk.t_h - 10.0 == pytest.approx(0.05 + math.sqrt(2.0 * drop_m / G), rel=1e-12)
    assert chk.short_fall is short
    assert chk.satisfied is short


def test_fires_exactly_once(cfg) -> None:
    rule = ReleaseDecider(with_release(cfg, consecutive=2))
    fires = [rule.check(10.0, *scene(cfg)).fire for _ in range(20)]
    assert fires.count(True) == 1 and fires[1]
    assert rule.fired
    rule.reset()
    assert not rule.fired
    assert [rule.check(10.0, *scene(cfg)).fire for _ in range(2)] == [False, True]


@pytest.mark.parametrize(
    ("x_T", "v_T", "v_L", "ok"),
    [
        (-2.0 * 0.832_195_5, 2.0, 0.0, True),  # target 2 m/s east, 1.664 m behind: meets it
        (-2.0 * 0.832_195_5 + 0.3, 2.0, 0.0, False),  # too close: past the landing point by then
        (-2.0 * 0.832_195_5 - 0.3, 2.0, 0.0, False),  # too far: still 0.3 m short by then
        (0.0, 2.0, 0.0, False),  # right under the load now: lands 1.66 m behind the target
        (2.0 * 0.832_195_5, 0.0, 2.0, True),  # static target, load flying 2 m/s east, 1.664 m short
        (0.0, 2.0, 2.0, True),  # flying along with the target, over it
    ],
    ids=["target-behind", "too-close", "too-far", "over-now", "load-leads", "matched"],
)
def test_moving_target_is_led(cfg, x_T, v_T, v_L, ok) -> None:
    # Hand numbers for the 3 m fall: t_h = 0.05 + sqrt(6 / 9.80665) = 0.05 + 0.7821955
    # = 0.8321955 s; at 2 m/s the lead is 2 * 0.8321955 = 1.664391 m.
    assert fall_time(cfg) == pytest.approx(0.832_195_5, abs=1e-6)
    chk = ReleaseDecider(cfg).check(10.0, *scene(cfg, x_T=x_T, v_T=v_T, v=(v_L, 0.0, 0.0)))
    assert chk.satisfied is ok
    if ok:
        assert chk.miss_m == pytest.approx(0.0, abs=1e-5)


# --- the baseline's simple rule -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("x_T", "v_T", "ok"),
    [(0.0, 0.0, True), (0.1, 0.1, True), (0.3, 0.0, False), (0.0, 0.5, False)],
    ids=["over-still", "near-slow", "off-target", "fast-target"],
)
def test_simple_rule(cfg, x_T, v_T, ok) -> None:
    # d = 0.15 m, relative speed limit 0.2 m/s.
    rule = SimpleReleaseRule(cfg)
    chk = rule.check(10.0, *scene(cfg, x_T=x_T, v_T=v_T))
    assert chk.satisfied is ok
    assert chk.t_h == pytest.approx(10.0 + fall_time(cfg), rel=1e-12)  # logged all the same


def test_simple_rule_shares_the_interlocks(cfg) -> None:
    rule = SimpleReleaseRule(with_release(cfg, consecutive=2))
    stale = scene(cfg, age_load=1.0)
    assert not rule.check(10.0, *stale).satisfied
    fires = [rule.check(10.0, *scene(cfg)).fire for _ in range(5)]
    assert fires == [False, True, False, False, False]


@pytest.mark.parametrize(
    ("name", "cls"),
    [("ballistic", ReleaseDecider), ("simple", SimpleReleaseRule)],
    ids=["ballistic", "simple"],
)
def test_rule_selection(cfg, name, cls) -> None:
    assert isinstance(make_release_rule(with_release(cfg, rule=name)), cls)
