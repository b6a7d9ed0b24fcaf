"""3D and bird's-eye IoU of upright boxes (`core.overlap`): exact cases, a polygon-clipping reference, invariances."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motsfusion_jax.core.overlap import box_overlaps_batched


def _footprint(x, z, heading, w, l):
    u = np.array([math.cos(heading), math.sin(heading)]) * l / 2
    v = np.array([-math.sin(heading), math.cos(heading)]) * w / 2
    c = np.array([x, z])
    return [c + u + v, c - u + v, c - u - v, c + u - v]


def _area(poly):
    return sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly, poly[1:] + poly[:1])) / 2


def _clipped(subject, clipper):
    """Sutherland-Hodgman: ``subject`` clipped by the convex ``clipper`` (both counter-clockwise)."""
    out = list(subject)
    for a, b in zip(clipper, clipper[1:] + clipper[:1]):
        side = lambda p: (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        points, out = out, []
        for p, q in zip(points[-1:] + points[:-1], points):
            if side(q) >= 0:
                if side(p) < 0:
                    out.append(p + side(p) / (side(p) - side(q)) * (q - p))
                out.append(q)
            elif side(p) >= 0:
                out.append(p + side(p) / (side(p) - side(q)) * (q - p))
        if not out:
            return []
    return out


def reference(a, b):
    """(IoU 3D, IoU bird's-eye) of boxes (x, y_middle, z, heading, h, w, l), by clipping polygons in float64."""
    pa, pb = _footprint(a[0], a[2], a[3], a[5], a[6]), _footprint(b[0], b[2], b[3], b[5], b[6])
    inter = _clipped(pa, pb)
    area = abs(_area(inter)) if len(inter) >= 3 else 0.0
    tall = max(0.0, min(a[1] + a[4] / 2, b[1] + b[4] / 2) - max(a[1] - a[4] / 2, b[1] - b[4] / 2))
    shared = area * tall
    return shared / (a[4] * a[5] * a[6] + b[4] * b[5] * b[6] - shared), area / (a[5] * a[6] + b[5] * b[6] - area)


def overlaps(a, b):
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    split = lambda x: (jnp.asarray(x[:, :3], jnp.float32), jnp.asarray(x[:, 3], jnp.float32), jnp.asarray(x[:, 4:], jnp.float32))
    iou3d, bev = box_overlaps_batched(*split(a), *split(b))
    return np.asarray(iou3d, float), np.asarray(bev, float)


def test_overlaps_equal_polygon_clipping_on_random_pairs():
    rng = np.random.default_rng(3)
    n = 512
    a = np.c_[rng.uniform(-30, 30, n), rng.uniform(0, 2, n), rng.uniform(5, 70, n), rng.uniform(-4, 4, n),
              rng.uniform(1, 2, n), rng.uniform(0.5, 2, n), rng.uniform(0.5, 5, n)]
    b = a.copy()
    b[:, :3] += rng.normal(0, 1.0, (n, 3)) * [1, 0.3, 1]
    b[:, 3] += rng.normal(0, 0.8, n)
    b[:, 4:] *= rng.uniform(0.6, 1.4, (n, 3))
    iou3d, bev = overlaps(a, b)
    expected = np.array([reference(p, q) for p, q in zip(a, b)])
    assert 0.3 < np.mean(expected[:, 0] > 0) < 1  # the pairs cover overlapping and separate boxes
    np.testing.assert_allclose(iou3d, expected[:, 0], atol=2e-5)
    np.testing.assert_allclose(bev, expected[:, 1], atol=2e-5)


def test_exact_cases():
    cube = [0.0, 1.0, 20.0, 0.3, 2.0, 2.0, 2.0]
    cases = {
        "the same box": ([cube], [cube], 1.0, 1.0),
        "turned around": ([cube], [[*cube[:3], 0.3 + math.pi, *cube[4:]]], 1.0, 1.0),
        "one metre along its length": ([[0, 1, 20, 0, 2, 2, 2]], [[1, 1, 20, 0, 2, 2, 2]], 4 / 12, 2 / 6),
        "half its height apart": ([[0, 1, 20, 0, 2, 2, 2]], [[0, 2, 20, 0, 2, 2, 2]], 4 / 12, 1.0),
        "far apart": ([cube], [[10.0, 1.0, 20.0, 0.3, 2.0, 2.0, 2.0]], 0.0, 0.0),
        "touching": ([[0, 1, 20, 0, 2, 2, 2]], [[2, 1, 20, 0, 2, 2, 2]], 0.0, 0.0),
        "inside": ([[0, 1, 20, 0.5, 2, 2, 4]], [[0, 1, 20, 0.5, 1, 1, 2]], 1 / 8, 1 / 4),
    }
    octagon = 8 * (math.sqrt(2) - 1)  # a 2 m square and the same turned by 45 degrees
    cases["turned 45 degrees"] = ([[0, 1, 20, 0, 2, 2, 2]], [[0, 1, 20, math.pi / 4, 2, 2, 2]], octagon / (8 - octagon), octagon / (8 - octagon))
    for name, (a, b, want_3d, want_bev) in cases.items():
        got_3d, got_bev = overlaps(a, b)
        assert got_3d[0] == pytest.approx(want_3d, abs=1e-5), name
        assert got_bev[0] == pytest.approx(want_bev, abs=1e-5), name


def test_a_box_of_no_size_overlaps_nothing():
    iou3d, bev = overlaps([[0, 1, 20, 0, 0, 0, 0]], [[0, 1, 20, 0, 0, 0, 0]])
    assert (iou3d[0], bev[0]) == (0.0, 0.0)


boxes = st.tuples(st.floats(-20, 20), st.floats(-1, 2), st.floats(2, 60), st.floats(-math.pi, math.pi),
                  st.floats(0.5, 3), st.floats(0.3, 3), st.floats(0.3, 6))


@settings(max_examples=60, deadline=None)
@given(boxes, st.floats(-2, 2), st.floats(-2, 2), st.floats(-0.3, 0.3), st.floats(-math.pi, math.pi))
def test_iou_is_symmetric_and_moves_with_both_boxes(a, dx, dz, dy, turn):
    b = (a[0] + dx, a[1] + dy, a[2] + dz, a[3] + turn, a[4] * 0.8, a[5] * 1.1, a[6] * 0.9)
    forward, backward = overlaps(a, b), overlaps(b, a)
    np.testing.assert_allclose(forward, backward, atol=2e-5)

    def moved(box, angle=0.7, shift=(3.0, 5.0)):  # both turned about the origin and shifted on the ground
        c, s = math.cos(angle), math.sin(angle)
        return (c * box[0] - s * box[2] + shift[0], box[1], s * box[0] + c * box[2] + shift[1], box[3] + angle, *box[4:])

    np.testing.assert_allclose(overlaps(moved(a), moved(b)), forward, atol=5e-5)
