"""Boxes, Eq. 23 expansion, the ground mirror and the panels of a box."""

from __future__ import annotations

import numpy as np
import pytest

from planner import Box, DegenerateGeometryError
from planner.obstacles import (
    _BOX_NEIGHBOURS,
    box_faces,
    expand_vertices,
    expanded_mirrored_vertices,
    subdivide_quad,
)
from planner.panels import panels_from_boxes


def random_box(rng: np.random.Generator) -> Box:
    return Box(tuple(rng.uniform(-500, 500, 2)), tuple(rng.uniform(5, 400, 2)), rng.uniform(5, 800),
               rng.uniform(-360, 360))


def test_box_frame_follows_yaw_counter_clockwise_from_east():
    box = Box(center=(100.0, 50.0), size=(40.0, 10.0), height=30.0, yaw_deg=90.0)
    v = box.vertices()
    # length along North after a 90° turn: north extent 40, east extent 10
    assert np.ptp(v[:, 1]) == pytest.approx(40.0)
    assert np.ptp(v[:, 0]) == pytest.approx(10.0)
    assert v[:4, 2].tolist() == [0.0] * 4 and v[4:, 2].tolist() == [30.0] * 4
    inside = box.contains([(100.0, 65.0, 10.0), (100.0, 75.0, 10.0), (100.0, 50.0, -1.0)])
    assert inside.tolist() == [True, False, False]


def test_eq23_moves_every_face_out_by_exactly_the_wingspan(rng):
    for _ in range(50):
        box = random_box(rng)
        b = rng.uniform(0.5, 10.0)
        original = box_faces(box.vertices())
        expanded = box_faces(expand_vertices(box.vertices(), _BOX_NEIGHBOURS, b))
        for face_old, face_new in zip(original, expanded, strict=True):
            n = np.cross(face_old[1] - face_old[0], face_old[2] - face_old[1])
            n /= np.linalg.norm(n)
            # the new face is parallel to the old one, b further out along the outward normal
            offsets = (face_new - face_old[0]) @ n
            np.testing.assert_allclose(offsets, b, atol=1e-9 * max((*box.size, box.height)))


def test_ground_mirror_spans_minus_to_plus_height_plus_wingspan(rng):
    for _ in range(20):
        box = random_box(rng)
        b = 2.415
        v = expanded_mirrored_vertices(box, b)
        np.testing.assert_allclose(v[:4, 2], -(box.height + b))
        np.testing.assert_allclose(v[4:, 2], box.height + b)
        local = box.to_local(v)
        np.testing.assert_allclose(np.abs(local[:, 0]), box.size[0] / 2 + b, rtol=1e-12)
        np.testing.assert_allclose(np.abs(local[:, 1]), box.size[1] / 2 + b, rtol=1e-12)


def test_box_gives_six_panels_with_outward_normals_and_the_prism_area(rng):
    for _ in range(20):
        box = random_box(rng)
        b = 2.415
        panels = panels_from_boxes([box], b)
        assert len(panels) == 6
        centre = np.array([box.center[0], box.center[1], 0.0])  # centre of the mirrored prism
        outward = np.einsum("ij,ij->i", panels.normals, panels.centres - centre)
        assert np.all(outward > 0)
        L, W, H = box.size[0] + 2 * b, box.size[1] + 2 * b, 2 * (box.height + b)
        assert panels.areas.sum() == pytest.approx(2 * (L * W + L * H + W * H), rel=1e-12)
        # closed surface: Σ A_i n_i = 0
        np.testing.assert_allclose(panels.areas @ panels.normals, 0.0, atol=1e-9 * panels.areas.sum())


def test_subdivision_keeps_area_orientation_and_covers_the_face(rng):
    box = random_box(rng)
    whole = panels_from_boxes([box], 2.415)
    split = panels_from_boxes([box], 2.415, subdivide=(3, 4))
    assert len(split) == 6 * 12
    assert split.areas.sum() == pytest.approx(whole.areas.sum(), rel=1e-12)
    for face in range(6):
        part = slice(face * 12, (face + 1) * 12)
        np.testing.assert_allclose(split.normals[part], np.repeat(whole.normals[face:face + 1], 12, 0),
                                   atol=1e-12)
        np.testing.assert_allclose(split.areas[part] @ split.centres[part] / split.areas[part].sum(),
                                   whole.centres[face], atol=1e-9 * np.sqrt(whole.areas[face]))
    quad = box_faces(box.vertices())[0]
    assert subdivide_quad(quad, 1, 1) == pytest.approx(quad[None])


@pytest.mark.parametrize("kwargs", [
    {"center": (0, 0), "size": (0, 1), "height": 1},
    {"center": (0, 0), "size": (1, 1), "height": -1},
    {"center": (0, float("nan")), "size": (1, 1), "height": 1},
    {"center": (0, 0, 0), "size": (1, 1), "height": 1},
    {"center": (0, 0), "size": (1, 1), "height": 1, "yaw_deg": float("inf")},
])
def test_bad_box_is_a_clear_error(kwargs):
    with pytest.raises(DegenerateGeometryError):
        Box(**kwargs)
