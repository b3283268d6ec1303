"""The synthetic detector's rarer failures (``core/synth/detections.py``: ``detector_errors``):
one limb pair swapped, a confident second person off the body, and the reader picking the
right person back out of such a file."""
import json

import numpy as np
import pytest

from core.body.base import BODY25_NAMES
from core.data.keypoints import read_openpose_json
from core.synth.detections import LIMB_SWAPS, detector_errors, openpose_json, second_person, swap_limb


def _layout(rng, centre=(700.0, 540.0)) -> np.ndarray:
    """(25, 2) keypoints of a 300 x 600 px person around ``centre``."""
    return np.asarray(centre) + rng.uniform([-150, -300], [150, 300], (25, 2))


def _kp(layout, conf=0.8) -> np.ndarray:
    return np.hstack([layout, np.full((25, 1), conf)]).astype(np.float32)


@pytest.mark.parametrize("limb", sorted(LIMB_SWAPS))
def test_a_limb_swap_exchanges_that_pair_alone(limb):
    kp = _kp(_layout(np.random.default_rng(1)))
    out = swap_limb(kp, limb)
    moved = {BODY25_NAMES[i] for i in np.flatnonzero((out != kp).any(1))}
    assert moved == {f"{side}_{part}" for part in LIMB_SWAPS[limb] for side in ("left", "right")}
    for part in LIMB_SWAPS[limb]:
        np.testing.assert_array_equal(out[BODY25_NAMES.index(f"left_{part}")], kp[BODY25_NAMES.index(f"right_{part}")])
    np.testing.assert_array_equal(swap_limb(out, limb), kp)


def test_a_second_person_is_confident_inside_the_image_and_off_the_box():
    rng = np.random.default_rng(2)
    layout = _layout(rng)
    avoid = np.r_[layout.min(0) - 50, layout.max(0) + 50]
    for _ in range(50):
        other = second_person(layout, avoid, rng)
        assert other is not None
        lo, hi = other[:, :2].min(0), other[:, :2].max(0)
        assert (lo >= 0).all() and hi[0] < 1920 and hi[1] < 1080
        assert hi[0] < avoid[0] or lo[0] > avoid[2] or hi[1] < avoid[1] or lo[1] > avoid[3]
        assert (other[:, 2] >= 0.6).all()
    # no room left in the image: no second person
    assert second_person(layout, np.array([0.0, 0.0, 1920.0, 1080.0]), rng) is None


def test_rates_follow_the_noise_and_the_view():
    rng = np.random.default_rng(3)
    layout = _layout(rng)
    kp = _kp(layout)
    mask = np.zeros((1080, 1920), bool)

    def rates(noise, back, n=3000):
        swaps = seconds = 0
        for _ in range(n):
            people, done = detector_errors(kp, layout, mask, rng, noise, back)
            swaps += bool(done["limb_swap"])
            seconds += done["second_person"]
            assert len(people) == 1 + done["second_person"]
        return swaps / n, seconds / n

    swap, second = rates(1.0, False)
    assert 0.015 < swap < 0.05 and 0.09 < second < 0.15
    assert 0.07 < rates(1.0, True)[0] < 0.13
    assert rates(0.0, True) == (0.0, 0.0)
    people, done = detector_errors(kp, layout, mask, rng, 0.0, True)
    assert len(people) == 1 and np.array_equal(people[0], kp)


def test_the_reader_picks_the_person_back_out_of_the_file(tmp_path):
    """Every file with a second person, read with the body mask, gives back the person, the
    body's mask being eroded to a few bits of it as furniture would leave."""
    rng = np.random.default_rng(4)
    found = 0
    for trial in range(60):
        layout = _layout(rng, centre=rng.uniform([400, 400], [1500, 680]))
        kp = _kp(layout, conf=0.3)
        mask = np.zeros((1080, 1920), bool)
        for j in rng.choice(25, 3, replace=False):   # three small bits near three keypoints
            u, v = np.round(layout[j] + rng.uniform(-25, 25, 2)).astype(int)
            mask[max(v - 6, 0):v + 6, max(u - 6, 0):u + 6] = True
        people, done = detector_errors(kp, layout, mask, np.random.default_rng([4, trial]), 1.5, False)
        if not done["second_person"]:
            continue
        found += 1
        path = tmp_path / f"{trial}.json"
        path.write_text(json.dumps(openpose_json(people)))
        got = read_openpose_json(path, mask)
        assert got["num_people"] == 2
        np.testing.assert_array_equal(got["pose"][:, :2], people[got["person_index"]][:, :2])
        assert got["person_index"] == next(i for i, p in enumerate(people) if np.array_equal(p, kp))
    assert found >= 5
