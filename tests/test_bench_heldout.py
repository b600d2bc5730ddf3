"""``uavdrop bench perception`` (perception/bench_heldout.py): the JSON the issue asks for, for
both detectors, on a few held-out frames."""

from __future__ import annotations

import json

import pytest

from uavdrop.lab.perception_heldout import DETECTORS, bench_perception, print_report

KEYS = (
    "cable_iou",
    "load_px_err",
    "target_center_px_err",
    "detection_rate",
    "false_detections",
    "ms_median",
    "ms_p99",
)


@pytest.fixture(scope="module")
def result() -> dict[str, object]:
    return bench_perception(n_sequences=2, frames_per_sequence=3, seed=7)


def test_both_detectors_with_the_asked_keys(
    result: dict[str, object], capsys: pytest.CaptureFixture[str]
) -> None:
    print_report(result, as_json=True)
    printed = json.loads(capsys.readouterr().out)
    assert printed["frames"] == 6
    assert set(printed["detectors"]) == set(DETECTORS)
    for kind in DETECTORS:
        scores = printed["detectors"][kind]
        assert set(KEYS) <= set(scores)
        # these six frames are easy (measured: every target and load found, none false, both
        # detectors within 2.4 px): a detector or a metric that breaks shows here
        assert scores["detection_rate"] == 1.0
        assert scores["false_detections"] == 0
        assert scores["load_px_err"] <= 3.0  # the load-pixel goal
        assert scores["target_center_px_err"] <= 3.0
        assert 0.5 <= scores["cable_iou"] <= 1.0
        assert 0.0 < scores["ms_median"] <= scores["ms_p99"]
    assert printed["detectors"]["cnn"]["detector_in_use"] == "CnnTargetDetector"


def test_text_report_has_a_line_per_detector(
    result: dict[str, object], capsys: pytest.CaptureFixture[str]
) -> None:
    print_report(result, as_json=False)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "held-out set: 6 frames in 2 sequences"
    assert [line.split(":")[0].strip() for line in lines[1:]] == list(DETECTORS)
