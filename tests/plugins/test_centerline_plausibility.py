"""Plausibility checks (plugins/centerline/plausibility.py): both sides, with numbers.

Readable frames (clean, noise 50, blur, clutter 100, occlusion 0.12) are accepted and
accurate; frames on which the extractors used to return plainly wrong centerlines without a
word (noise 150, occlusion 0.9, clutter 500) are bad frames, and no frame is accepted with
an RMS error above 5 px. Each check fails with its measured value, limit and key."""

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import Observation, ObservationError
from rodexp.loop import centerline_of
from rodexp.plugins.backends.sim.camera import Camera
from rodexp.plugins.centerline import ordering
from rodexp.plugins.centerline.plausibility import PlausibilityConfig, check, measure
from rodexp.plugins.tasks.bench_centerline import DIFFICULTIES, sample_shapes

READABLE = ["clean", "noise50", "blur_light", "clutter100", "occlusion"]
UNREADABLE = ["noise150", "occlusion90", "clutter500"]


@pytest.fixture(scope="module")
def shapes():
    return sample_shapes(8, 0, ["paper_sim", "dual_arm"])


def frames(level, shapes, seed=1):
    cam = Camera(**DIFFICULTIES[level])
    return [cam.render(c, e, rng=np.random.default_rng([seed, i]))
            for i, (c, e) in enumerate(shapes)]


def obs_info(info):
    return {"reference_px": info["markers_px"][0], "markers_px": info["markers_px"],
            "rod_length_px": float(ordering.arc_length(info["centerline_px"])[-1])}


def rms(c, info):
    g = ordering.resample(info["centerline_px"], len(c))
    return float(np.sqrt(np.mean(np.sum((c - g) ** 2, axis=1))))


@pytest.mark.parametrize("level", READABLE)
def test_readable_frames_are_accepted(level, shapes):
    """No false rejection: a frame is rejected only when its centerline (checks off) is
    wrong; what is accepted is within 4 px RMS; clutter aside, every frame is accepted."""
    ex = registry.create("centerline", "som")
    off = registry.create("centerline", "som", plausibility={"enabled": False})
    accepted = 0
    for img, info in frames(level, shapes):
        ex.reset()
        try:
            c = ex.observe(img, obs_info(info))
        except ObservationError:
            assert rms(off.observe(img, obs_info(info)), info) > 5.0, level
            continue
        accepted += 1
        assert rms(c, info) < 4.0, level
        ms = ex.last_info_["plausibility"]
        # margins to the limits on what was measured (defaults in PlausibilityConfig)
        assert ms["end_marker_rel"] < 0.08 and 0.93 < ms["length_ratio"] < 1.05, ms
    assert accepted >= (6 if level == "clutter100" else 8), level


@pytest.mark.parametrize("level", UNREADABLE)
def test_unreadable_frames_are_bad_frames(level, shapes):
    """Bad frames (noise 150 and occlusion 0.9: all; clutter 500: the wrong ones -- its
    frames are sometimes read right now), and no frame is accepted with
    a centerline more than 5 px RMS off."""
    ex = registry.create("centerline", "som")
    rejected = 0
    for img, info in frames(level, shapes):
        ex.reset()
        try:
            c = ex.observe(img, obs_info(info))
        except ObservationError as exc:
            rejected += 1
            assert "implausible centerline" in str(exc) or "pixels" in str(exc)
        else:
            assert rms(c, info) <= 5.0, level  # what is accepted is right
    assert rejected >= (2 if level == "clutter500" else 8), level


def test_each_check_names_value_limit_and_key(shapes):
    (img, info), = frames("clean", shapes[:1])
    ex = registry.create("centerline", "thinning")
    c = ex.observe(img, obs_info(info))
    # markers where the rod's ends are not
    bad = dict(obs_info(info), markers_px=info["markers_px"] + [[60.0, 0.0], [0.0, 60.0]])
    with pytest.raises(ObservationError, match=r"ends too far from the markers "
                                               r"\(end_marker_rel = .*max_end_marker_rel"):
        ex.observe(img, bad)
    # the rod is 30 % longer than this frame shows
    long = dict(obs_info(info), rod_length_px=1.3 * obs_info(info)["rod_length_px"])
    with pytest.raises(ObservationError, match="too short for the rod.*min_length_ratio"):
        ex.observe(img, long)
    # a jump from the previous frame (after a good frame)
    ex.observe(img, obs_info(info))
    with pytest.raises(ObservationError, match="jumped too far.*max_jump_rel"):
        ex.observe(img, obs_info(info), previous=c + [60.0, 0.0])
    # after a bad frame the (possibly stale) previous is not used for the jump check
    ex.observe(img, obs_info(info), previous=c + [60.0, 0.0])
    # all off: anything goes
    lax = registry.create("centerline", "thinning", plausibility={"enabled": False})
    lax.observe(img, bad, previous=c + [60.0, 0.0])


def test_measures_and_limits_with_numbers():
    s = np.linspace(0.0, 1.0, 50)
    c = np.column_stack([20 + 200 * s, 50 + 0 * s])
    mask = np.zeros((100, 300), bool)
    mask[47:54, 20:221] = True
    ms = measure(c, mask, (0, 0), 7.0, markers=np.array([[10.0, 50.0], [230.0, 50.0]]))
    assert ms["mask_coverage"] > 0.99 and ms["off_mask_frac"] == 0.0
    assert abs(ms["end_marker_rel"] - 10.0 / 220.0) < 1e-9
    stub = c[:10]
    ms = measure(stub, mask, (0, 0), 7.0, markers=np.array([[10.0, 50.0], [230.0, 50.0]]))
    assert ms["mask_coverage"] < 0.25 and ms["end_marker_rel"] > 0.7
    cfg = PlausibilityConfig()
    with pytest.raises(ObservationError, match="covers too little"):
        check(ms, cfg)
    # a centerline leaving the mask for half its length
    mask2 = mask.copy()
    mask2[:, 120:221] = False
    ms = measure(c, mask2, (0, 0), 7.0)
    assert 0.45 < ms["off_mask_frac"] < 0.55 and ms["off_mask_run"] > 0.45
    with pytest.raises(ObservationError, match="off the rod mask.*max_off_mask_frac"):
        check(ms, cfg)
    check(ms, PlausibilityConfig(max_off_mask_frac=0.6, max_off_mask_run=0.6,
                                 min_mask_coverage=0.0))


def test_expected_length_is_learned_from_the_first_good_frames(shapes):
    (img, info), = frames("clean", shapes[:1])
    ex = registry.create("centerline", "som", plausibility={"learn_frames": 2})
    i0 = {"reference_px": info["markers_px"][0], "markers_px": info["markers_px"]}
    c = ex.observe(img, i0)
    ex.observe(img, i0, previous=c)
    assert len(ex.lengths_) == 2
    # a frame of a rod 40 % shorter (the same markers): too short for the learned length
    s = np.linspace(0.0, 1.0, 100)
    short_m = np.column_stack([0.25 + 0.2 * s, 0.15 + 0.02 * s])
    img2, info2 = Camera().render(short_m)
    with pytest.raises(ObservationError, match="too short for the rod"):
        ex.observe(img2, {"reference_px": info2["markers_px"][0],
                          "markers_px": info2["markers_px"]})
    ex.reset()
    assert ex.lengths_ == [] and ex.observe(img2, {"markers_px": info2["markers_px"]}).shape


def test_bad_config_names_the_key():
    with pytest.raises(registry.PluginConfigError, match="plausibility.max_off_mask_frac"):
        registry.create("centerline", "som", plausibility={"max_off_mask_frac": 1.5})
    with pytest.raises(registry.PluginConfigError, match="route.max_gap_w"):
        registry.create("centerline", "kmeans", route={"max_gap_w": 0.0})


def test_occluded_sim_frames_are_bad_frames_in_the_loop():
    """backend.observation=image with camera occlusion 0.95: every frame is a bad frame
    (the loop holds the robot), not a silently wrong centerline."""
    b = registry.create("backend", "sim", observation="image", camera={"occlusion": 0.95})
    ex = registry.create("centerline", "som")
    obs = b.reset(seed=0)
    n_bad = 0
    for _ in range(5):
        try:
            centerline_of(obs, ex)
        except ObservationError:
            n_bad += 1
        obs = b.apply(np.zeros(b.q))
    b.close()
    assert n_bad == 5
    clean = registry.create("backend", "sim", observation="image")
    c = centerline_of(clean.reset(seed=0), ex)
    clean.close()
    assert isinstance(Observation, type) and c.shape == (50, 2)
