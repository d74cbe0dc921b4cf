"""The glare decoder on images of the independent generator (tests/perception/imagegen.py): a highlight over a
marker's cells, the marker found with its right id and corners, and never an id that is not in the image."""

from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest

from perception.glare import GlareDecoder
from perception.markers import DetectorConfig, MarkerDetector
from tests.perception.imagegen import ImageGenerator, Marker

N_SCENES = 12
BLOCK_IDS = set(range(6))
PEG_IDS = set(range(10, 15))


def _glare_on_largest_block_marker(gen: ImageGenerator, rng: np.random.Generator, max_tries: int = 50):
    """(scene, JPEG gray image, marker id, its corners) with a saturating highlight on the largest facing block marker
    and the peg away; the highlight covers two to three cells next to a random black data cell."""
    s = gen.setup
    for _ in range(max_tries):
        scene = gen.random_scene(rng)
        lin = gen.render_linear(scene)
        ids = [m for m in scene.marker_corners_px if m in {mk.id for mk in s.markers["block"]}]
        if not ids:
            continue
        m = max(ids, key=scene.side_px)
        if scene.side_px(m) < 34:
            continue
        bits = cv2.aruco.generateImageMarker(s.dictionary, m % 50, 6, borderBits=1) > 127
        black = [(i, j) for i in range(1, 5) for j in range(1, 5) if not bits[i, j]]
        i, j = black[rng.integers(len(black))]
        H = cv2.getPerspectiveTransform(np.float32([[0, 0], [6, 0], [6, 6], [0, 6]]),
                                        np.float32(scene.marker_corners_px[m]))
        c = cv2.perspectiveTransform(np.float32([[[j + 0.5, i + 0.5]]]), H)[0, 0]
        sigma = 0.6 * scene.side_px(m) / 6
        yy, xx = np.mgrid[0:lin.shape[0], 0:lin.shape[1]].astype(np.float32)
        lit = lin + 1.3 * np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * sigma ** 2))
        buf = gen.jpeg(lit, "clean", rng, scene)
        return scene, cv2.imdecode(np.frombuffer(buf, np.uint8), 0), m, scene.marker_corners_px[m]
    raise AssertionError("no scene with a large block marker")


@pytest.fixture(scope="module")
def glared():
    gen = ImageGenerator()
    rng = np.random.default_rng(31)
    return [_glare_on_largest_block_marker(gen, rng) for _ in range(N_SCENES)]


def test_glare_on_a_marker_is_read_through(glared):
    # OpenCV alone loses most of these markers; the glare pass reads them with the right id and corners (wanted:
    # a part whose only marker is the glared one, so the passes for missing parts run)
    full, plain = MarkerDetector(DetectorConfig()), MarkerDetector(DetectorConfig(second_pass=False))
    n_full = n_plain = 0
    for scene, img, m, truth in glared:
        dets = {d.marker_id: d for d in full.detect(img, [{m}, PEG_IDS])}
        assert set(dets) <= set(scene.marker_corners_px), sorted(dets)
        if m in dets:
            n_full += 1
            assert np.linalg.norm(dets[m].corners_px - truth, axis=1).max() < 1.0, (m, dets[m].corners_px, truth)
        n_plain += m in {d.marker_id for d in plain.detect(img)}
    assert n_plain <= N_SCENES - 4, n_plain       # the highlights are strong enough to matter
    assert n_full >= n_plain + 5 and n_full >= 8, (n_full, n_plain)


def test_glare_never_turns_a_foreign_marker_into_a_wanted_one():
    # the block carries ids 20-25, which no part owns; under the same highlights no wanted id may appear
    gen0 = ImageGenerator()
    setup = copy.copy(gen0.setup)
    setup.markers = dict(setup.markers)
    setup.markers["block"] = [Marker(mk.id + 20, mk.size_m, mk.X_PM) for mk in gen0.setup.markers["block"]]
    gen = ImageGenerator(setup)
    rng = np.random.default_rng(31)
    det = MarkerDetector(DetectorConfig())
    for _ in range(N_SCENES):
        scene, img, m, _ = _glare_on_largest_block_marker(gen, rng)
        ids = {d.marker_id for d in det.detect(img, [BLOCK_IDS, PEG_IDS])}
        assert not ids & BLOCK_IDS, sorted(ids)
        assert ids <= set(scene.marker_corners_px), sorted(ids)


def test_glare_decoder_reads_no_wrong_id_from_any_candidate():
    # every square OpenCV rejects in glared table scenes, decoded against all 50 ids: each id read is a marker
    # that is in the image at that place
    gen = ImageGenerator()
    det = MarkerDetector(DetectorConfig())
    decoder = GlareDecoder(det.dictionary, gen.setup.quiet_frac * 6)
    rng = np.random.default_rng(5)
    n_cand = n_read = 0
    for k in range(8):
        scene = gen.random_scene(rng)
        lin = gen.render_linear(scene)
        img = cv2.imdecode(np.frombuffer(gen.jpeg(lin, "specular", np.random.default_rng(k), scene), np.uint8), 0)
        for quad in cv2.aruco.ArucoDetector(det.dictionary).detectMarkers(img)[2]:
            n_cand += 1
            read = decoder.decode(img, np.asarray(quad, np.float64).reshape(4, 2), set(range(50)))
            if read is not None:
                n_read += 1
                assert read[0] in scene.marker_corners_px, read[0]
                assert np.linalg.norm(read[1] - scene.marker_corners_px[read[0]], axis=1).max() < 5.0
    assert n_cand >= 20 and n_read >= 1, (n_cand, n_read)
