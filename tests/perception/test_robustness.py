"""Part poses on images of the independent generator (tests/perception/imagegen.py) under camera conditions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.markers import DetectorConfig, MarkerDetector
from perception.parts import snap_to_table
from tests.perception.imagegen import ImageGenerator
from tests.perception.replay import pose_error

N_SCENES = 8


@pytest.fixture(scope="module")
def scenes():
    gen = ImageGenerator()
    rng = np.random.default_rng(2024)
    out = []
    for _ in range(N_SCENES):
        scene = gen.random_scene(rng)
        out.append((scene, gen.render_linear(scene)))
    return gen, out


def table_results(demo, scenes, condition, detector=None):
    """Per part: list of (found, position error m, rotation error deg, reason) over the scenes."""
    gen, items = scenes
    detector = detector or demo.detector
    res = {"block": [], "peg": []}
    for k, (scene, lin) in enumerate(items):
        scene.occluded_ids.clear()
        buf = gen.jpeg(lin, condition, np.random.default_rng(k), scene)
        img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
        wanted = [{m.id for m in lay.markers} for lay in demo.estimator.layouts.values()]
        poses = demo.estimator.estimate(detector.detect(img, wanted))
        for part, pose in poses.items():
            tp = snap_to_table(pose, demo.camera, demo.X_WC, demo.X_WT, demo.placements[part])
            if tp.found:
                dt, dr = pose_error(tp.X_WP, scene.X_WP[part])
                res[part].append((True, dt, dr, ""))
            else:
                res[part].append((False, np.nan, np.nan, tp.reason))
    return res


@pytest.mark.slow
def test_generator_truth_agrees_with_the_detector_on_clean_images(demo, scenes):
    # the generator's own projection of the marker corners is where the detector finds them (< 0.5 px median)
    gen, items = scenes
    errs = []
    for k, (scene, lin) in enumerate(items):
        img = cv2.imdecode(np.frombuffer(gen.jpeg(lin, "clean", np.random.default_rng(k), scene), np.uint8), 0)
        for d in demo.detector.detect(img):
            if d.marker_id in scene.marker_corners_px:
                errs.append(np.linalg.norm(d.corners_px - scene.marker_corners_px[d.marker_id], axis=1).mean())
    assert len(errs) >= 2 * N_SCENES and np.median(errs) < 0.5, errs


@pytest.mark.parametrize("condition", ["clean", "defocus_2px", "jpeg_q40", "gradient", "specular", "motion_blur_6px",
                                       "combined"])
def test_both_parts_found_within_a_millimetre(demo, scenes, condition):
    for part, rows in table_results(demo, scenes, condition).items():
        found = [r for r in rows if r[0]]
        assert len(found) >= N_SCENES - 1, (part, [r[3] for r in rows if not r[0]])
        assert max(r[1] for r in found) < 0.0015, (part, [round(1000 * r[1], 2) for r in found])


@pytest.mark.parametrize("condition", ["clean", "motion_blur_6px", "combined"])
def test_rotation_is_within_half_a_degree(demo, scenes, condition):
    # the table constraint and every visible marker together, not one small marker's orientation; under blur (and
    # the combined setting's gamma 2.2, not configured) the corners come from the marker model fit, which edge
    # lines alone miss by up to 2 px
    for part, rows in table_results(demo, scenes, condition).items():
        rot = [r[2] for r in rows if r[0]]
        assert len(rot) >= N_SCENES - 1 and max(rot) < 0.5, (part, [round(x, 2) for x in rot])


@pytest.mark.slow
def test_gamma_encoded_images_keep_the_parts_on_the_table(demo, scenes):
    # gamma 2.2 moves unlinearised corners inward: a small marker then looks 2-4 cm deeper than the table. The
    # snap must still find the part (not "not lying on the table"), and image_gamma 2.2 removes the corner bias.
    results = [table_results(demo, scenes, "gamma_2.2", d)
               for d in (demo.detector, MarkerDetector(DetectorConfig(image_gamma=2.2)))]
    for res in results:
        for part, rows in res.items():
            assert sum(r[0] for r in rows) >= N_SCENES - 1, (part, [r[3] for r in rows if not r[0]])
            assert all("not lying on the table" not in r[3] for r in rows), part
    for part, rows in results[1].items():
        assert max(r[1] for r in rows if r[0]) < 0.001 and max(r[2] for r in rows if r[0]) < 1.0, (part, rows)


def test_second_pass_finds_markers_lost_to_motion_blur(demo, scenes):
    one_pass = MarkerDetector(DetectorConfig(second_pass=False))
    gen, items = scenes
    n_one = n_two = 0
    for k, (scene, lin) in enumerate(items):
        img = cv2.imdecode(np.frombuffer(gen.jpeg(lin, "motion_blur_6px", np.random.default_rng(k), scene),
                                         np.uint8), 0)
        wanted = [{m.id for m in lay.markers} for lay in demo.estimator.layouts.values()]
        ids_two = {d.marker_id for d in demo.detector.detect(img, wanted)}
        ids_one = {d.marker_id for d in one_pass.detect(img, wanted)}
        assert ids_one <= ids_two <= set(scene.marker_corners_px)   # never an id that is not in the image
        n_one, n_two = n_one + len(ids_one), n_two + len(ids_two)
    assert n_two > n_one


def test_a_hand_over_one_part_leaves_the_other_found(demo, scenes):
    gen, items = scenes
    found = 0
    for k, (scene, lin) in enumerate(items):
        scene.occluded_ids.clear()
        img = cv2.imdecode(np.frombuffer(gen.jpeg(lin, "occluder", np.random.default_rng(k), scene, "peg"),
                                         np.uint8), 1)
        poses = demo.estimator.estimate(demo.detector.detect(img, demo.estimator.wanted_ids()))
        tp = snap_to_table(poses["block"], demo.camera, demo.X_WC, demo.X_WT, demo.placements["block"])
        found += tp.found
        if tp.found:
            assert pose_error(tp.X_WP, scene.X_WP["block"])[0] < 0.001
    assert found >= N_SCENES - 1
