"""Tests of plantsim.sets.Polytope: membership, geometry, sampling, JSON round-trip, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plantsim.sets import EmptySetError, Polytope, PolytopeError
from plantsim.spec import Box


def triangle() -> Polytope:
    # x >= 0, y >= 0, x + y <= 1
    return Polytope([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]], [0.0, 0.0, 1.0])


def test_contains_single_and_batch() -> None:
    P = triangle()
    assert P.contains([0.2, 0.2]) is True
    assert P.contains([0.8, 0.8]) is False
    pts = np.array([[0.2, 0.2], [0.8, 0.8], [0.5, 0.5], [np.nan, 0.1]])
    np.testing.assert_array_equal(P.contains(pts), [True, False, True, False])
    assert P.contains([0.8, 0.8], tol=0.61) is True


def test_max_violation_and_signed_distance() -> None:
    P = triangle()
    assert P.max_violation([0.2, 0.2]) == pytest.approx(-0.2)
    np.testing.assert_allclose(P.max_violation(np.array([[2.0, 0.0], [0.1, 0.1]])), [1.0, -0.1])
    Pn = P.normalized()
    # distance from (0.2, 0.2) to the hypotenuse is 0.6 / sqrt 2 > 0.2: nearest facet is an axis
    assert Pn.max_violation([0.2, 0.2]) == pytest.approx(-0.2)
    assert Pn.max_violation([0.4, 0.45]) == pytest.approx(-0.15 / np.sqrt(2))


def test_vertices_area_bbox() -> None:
    P = triangle()
    V = P.vertices()
    assert len(V) == 3
    assert P.area() == pytest.approx(0.5)
    bb = P.bounding_box()
    np.testing.assert_allclose(bb.lo, [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(bb.hi, [1.0, 1.0], atol=1e-12)
    # counter-clockwise: positive signed area
    x, y = V[:, 0], V[:, 1]
    assert 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0


def test_from_box_intersection_and_redundancy() -> None:
    box = Box((0.0, 345.0), (1.0, 355.0))
    P = Polytope.from_box(box)
    assert P.area() == pytest.approx(10.0)
    Q = triangle().intersect(Box((0.0, 0.0), (0.5, 0.5)))
    assert Q.area() == pytest.approx(0.25)
    assert Q.remove_redundant().n_constraints == 4  # x+y <= 1 only touches the corner
    big = triangle().intersect(Box((-1.0, -1.0), (2.0, 2.0)))
    assert big.remove_redundant().n_constraints == 3


def test_volume_3d_and_shrink() -> None:
    cube = Polytope.from_box(Box((0.0, 0.0, 0.0), (1.0, 2.0, 3.0)))
    assert cube.volume() == pytest.approx(6.0)
    assert cube.shrink(0.25).volume() == pytest.approx(0.5 * 1.5 * 2.5)


def test_sample_uniform_and_inside() -> None:
    P = triangle()
    rng = np.random.default_rng(0)
    x = P.sample(rng, 4000)
    assert x.shape == (4000, 2)
    assert P.contains(x).all()
    # uniform on the triangle: E[x] = 1/3
    np.testing.assert_allclose(x.mean(axis=0), [1 / 3, 1 / 3], atol=0.02)
    again = P.sample(np.random.default_rng(0), 4000)
    np.testing.assert_array_equal(x, again)


def test_empty_polytope() -> None:
    E = Polytope([[1.0, 0.0], [-1.0, 0.0]], [0.0, -1.0])  # x <= 0 and x >= 1
    assert E.is_empty()
    assert E.vertices().shape == (0, 2)
    assert E.area() == 0.0
    with pytest.raises(EmptySetError):
        E.sample(np.random.default_rng(0), 3)
    with pytest.raises(EmptySetError):
        E.bounding_box()


def test_unbounded_is_an_error() -> None:
    H = Polytope([[1.0, 0.0]], [1.0])
    with pytest.raises(PolytopeError, match="unbounded"):
        H.bounding_box()


def test_json_round_trip_exact() -> None:
    P = triangle().intersect(Box((0.1, 0.0), (0.7, 0.3)))
    Q = Polytope.from_dict(json.loads(json.dumps(P.to_dict())))
    assert Q == P
    assert hash(Q) == hash(P)


@pytest.mark.parametrize(
    ("A", "b", "match"),
    [
        ([1.0, 0.0], [1.0], "shape"),
        ([[1.0, 0.0]], [1.0, 2.0], "shape"),
        ([[np.nan, 0.0]], [1.0], "non-finite"),
        ([[1.0, 0.0]], [np.inf], "non-finite"),
        ([[0.0, 0.0]], [1.0], "all zeros"),
    ],
)
def test_validation(A: object, b: object, match: str) -> None:
    with pytest.raises(PolytopeError, match=match):
        Polytope(A, b)  # type: ignore[arg-type]


def test_bad_points_and_dicts() -> None:
    P = triangle()
    with pytest.raises(PolytopeError, match="shape"):
        P.contains([1.0, 2.0, 3.0])
    with pytest.raises(PolytopeError, match="keys"):
        Polytope.from_dict({"A": [[1.0]], "b": [1.0], "c": 3})
    with pytest.raises(PolytopeError):
        Polytope.from_dict({"A": "x", "b": [1.0]})


def test_immutable() -> None:
    P = triangle()
    with pytest.raises(ValueError):
        P.A[0, 0] = 5.0
