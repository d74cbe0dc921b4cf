"""The `model` refinement fits the marker model only where edge corners are not trusted: on the independent
generator's images (tests/perception/imagegen.py) a sharp, linear image keeps the edge corners of its markers with
clean borders (after one confirming fit), while blurred markers and a gamma-encoded image get the fit on every
marker."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import perception.markers as markers
from perception.errors import PerceptionError
from perception.marker_fit import edge_width_px
from perception.markers import DetectorConfig, MarkerDetector
from tests.perception.imagegen import ImageGenerator


@pytest.fixture(scope="module")
def frames():
    """Per condition: (gray image, scene) of 3 random table scenes."""
    gen = ImageGenerator()
    rng = np.random.default_rng(31)
    scenes = [gen.random_scene(rng) for _ in range(3)]
    out = {}
    for cond in ("clean", "motion_blur_6px", "defocus_2px", "gamma_2.2"):
        out[cond] = []
        for k, sc in enumerate(scenes):
            buf = gen.jpeg(gen.render_linear(sc), cond, np.random.default_rng(k), sc)
            out[cond].append((cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_GRAYSCALE), sc))
    return out


def _fitted_ids(monkeypatch, image, config=DetectorConfig()):
    """(detected ids, ids the model fit ran on) for one image."""
    calls = []
    real = markers.fit_marker

    def counting(gray, corners, marker_id, *args, **kw):
        calls.append(marker_id)
        return real(gray, corners, marker_id, *args, **kw)

    monkeypatch.setattr(markers, "fit_marker", counting)
    dets = MarkerDetector(config).detect(image)
    return [d.marker_id for d in dets], calls


def test_sharp_markers_skip_the_model_fit(monkeypatch, frames):
    """Clean images: all but one confirming fit skipped on markers with clean, sharp borders (a marker partly hidden
    by the other part keeps its fit)."""
    for gray, scene in frames["clean"]:
        ids, fitted = _fitted_ids(monkeypatch, gray)
        assert len(ids) >= 3 and len(fitted) < len(ids), f"clean image, markers {ids}: model fit on {fitted}"


@pytest.mark.parametrize("condition", ["motion_blur_6px", "defocus_2px"])
def test_blurred_markers_get_the_model_fit(monkeypatch, frames, condition):
    for gray, scene in frames[condition]:
        ids, fitted = _fitted_ids(monkeypatch, gray)
        assert ids and sorted(fitted) == sorted(ids)


def test_a_gamma_encoded_image_gets_the_model_fit_on_every_marker(monkeypatch, frames):
    for gray, scene in frames["gamma_2.2"]:
        ids, fitted = _fitted_ids(monkeypatch, gray)
        assert len(ids) >= 3 and sorted(fitted) == sorted(ids)


def test_sharp_edge_px_zero_fits_every_marker(monkeypatch, frames):
    gray, _ = frames["clean"][0]
    ids, fitted = _fitted_ids(monkeypatch, gray, DetectorConfig(sharp_edge_px=0.0))
    assert sorted(fitted) == sorted(ids)


def test_edge_width_separates_sharp_from_blurred_borders(frames):
    """Widths at the generator's true corners: sharp borders below 2.5 px, 2 px defocus above."""
    def widths(cond):
        return [edge_width_px(gray, sc.marker_corners_px[m], sc.side_px(m) / 6) for gray, sc in frames[cond]
                for m in sc.marker_corners_px if sc.side_px(m) >= 26]
    clean, blurred = widths("clean"), widths("defocus_2px")
    assert np.median(clean) < 2.0 and np.median(blurred) > 2.8


def test_a_negative_sharp_edge_px_is_refused():
    with pytest.raises(PerceptionError, match="sharp_edge_px"):
        MarkerDetector(DetectorConfig(sharp_edge_px=-1.0))
