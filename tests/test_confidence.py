"""Tests of zform.confidence: the row-stochastic confidence matrix C."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from zform.confidence import (
    DISTANCE_WEIGHT_FLOOR,
    confidence_matrix,
    confidence_weights,
    is_row_stochastic,
    orphans,
)
from zform.errors import InvalidParameter

SUM_TOL = 1e-12

SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def test_uniform_weights_batched() -> None:
    mask = np.array([[True, False, True, True], [False, False, False, False]])
    w = confidence_weights(mask, None)
    np.testing.assert_allclose(w[0], [1 / 3, 0, 1 / 3, 1 / 3])
    assert np.all(w[1] == 0.0)
    batch = confidence_weights(np.broadcast_to(mask, (5, 2, 4)), np.ones((5, 2, 4)))
    assert batch.shape == (5, 2, 4)
    np.testing.assert_allclose(batch[3], w)


def test_distance_weights_monotone_and_positive_at_range() -> None:
    h = 2.0
    d = np.linspace(0.0, h, 41)
    mask = np.ones_like(d, dtype=bool)
    w = confidence_weights(mask, d, policy="distance", h=h)
    assert w.sum() == pytest.approx(1.0, abs=SUM_TOL)
    assert np.all(np.diff(w) < 0.0)  # strictly decreasing in distance
    assert w[-1] > 0.0  # a neighbour exactly at h still counts (A3 is inclusive)
    raw = (1 - (d / h) ** 2) ** 2 + DISTANCE_WEIGHT_FLOOR
    np.testing.assert_allclose(w, raw / raw.sum())
    # masked-out entries are ignored even if garbage
    d2 = np.array([0.5, np.nan, 1.0])
    w2 = confidence_weights(np.array([True, False, True]), d2, policy="distance", h=h)
    assert w2[1] == 0.0 and w2.sum() == pytest.approx(1.0)


def test_weight_errors() -> None:
    mask = np.ones(3, dtype=bool)
    with pytest.raises(InvalidParameter, match="policy"):
        confidence_weights(mask, np.ones(3), policy="nearest")
    with pytest.raises(InvalidParameter, match="h is required"):
        confidence_weights(mask, np.ones(3), policy="distance")
    with pytest.raises(InvalidParameter, match="distances"):
        confidence_weights(mask, None, policy="distance", h=1.0)
    with pytest.raises(InvalidParameter, match="distances"):
        confidence_weights(mask, np.array([1.0, -1.0, 1.0]), policy="distance", h=1.0)


@pytest.mark.parametrize("policy", ["uniform", "distance"])
def test_matrix_structure(policy: str) -> None:
    C = confidence_matrix(SQUARE, h=1.0, leader=0, policy=policy)
    assert C.shape == (4, 4)
    assert is_row_stochastic(C, SUM_TOL)
    np.testing.assert_array_equal(C[0], [1.0, 0, 0, 0])  # c_11 = 1
    assert np.all(np.diag(C)[1:] == 0.0)
    # diagonal neighbours (sqrt 2 > h) are excluded
    assert C[1, 3] == 0.0 and C[3, 1] == 0.0 and C[2, 0] == 0.0
    if policy == "uniform":
        np.testing.assert_allclose(C[2], [0, 0.5, 0, 0.5])


def test_no_leader_and_leader_index() -> None:
    C = confidence_matrix(SQUARE, h=1.5, leader=None)
    assert np.all(np.diag(C) == 0.0)
    np.testing.assert_allclose(C, (1 - np.eye(4)) / 3)
    C2 = confidence_matrix(SQUARE, h=1.5, leader=2)
    np.testing.assert_array_equal(C2[2], [0, 0, 1.0, 0])
    with pytest.raises(InvalidParameter, match="leader"):
        confidence_matrix(SQUARE, h=1.0, leader=4)


def test_range_gating_at_exactly_h() -> None:
    pos = np.array([[0.0, 0, 0], [0.75, 0, 0], [0.0, 0.5, 0]])
    at = confidence_matrix(pos, h=0.75, leader=None)
    assert at[0, 1] > 0 and at[1, 0] > 0  # distance == h: neighbours
    below = confidence_matrix(pos, h=np.nextafter(0.75, 0.0), leader=None)
    assert below[0, 1] == 0.0 and below[1, 0] == 0.0
    # robot 2 (index 1) is now alone: orphan with a zero row
    np.testing.assert_array_equal(orphans(below), [False, True, False])
    assert not is_row_stochastic(below, SUM_TOL)
    dist_at = confidence_matrix(pos, h=0.75, leader=None, policy="distance")
    assert dist_at[1, 0] == pytest.approx(1.0) and dist_at[0, 1] > 0.0


def test_yaw_column_ignored_and_batched_positions() -> None:
    with_yaw = np.column_stack([SQUARE, [0.0, 3.0, -1.0, 2.0]])
    np.testing.assert_array_equal(confidence_matrix(with_yaw, 1.0), confidence_matrix(SQUARE, 1.0))
    batch = np.stack([SQUARE, 3.0 * SQUARE])
    Cb = confidence_matrix(batch, 1.0)
    np.testing.assert_allclose(Cb[0], confidence_matrix(SQUARE, 1.0))
    np.testing.assert_allclose(Cb[1], confidence_matrix(3.0 * SQUARE, 1.0))
    assert orphans(Cb).shape == (2, 4)
    assert np.all(orphans(Cb)[1, 1:])


def test_is_row_stochastic() -> None:
    assert is_row_stochastic(np.eye(3))
    assert not is_row_stochastic(np.array([[1.5, -0.5], [0.0, 1.0]]))
    assert not is_row_stochastic(np.array([[0.5, 0.4], [0.0, 1.0]]))
    assert is_row_stochastic(np.array([[0.5, 0.5 + 1e-13], [0.0, 1.0]]), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-5, 5)),
    st.floats(0.1, 6.0),
    st.sampled_from(["uniform", "distance"]),
    st.booleans(),
)
def test_random_positions_properties(pos: np.ndarray, h: float, policy: str, lead: bool) -> None:
    n = pos.shape[0]
    leader = 0 if lead else None
    C = confidence_matrix(pos, h, leader=leader, policy=policy)
    assert np.all(C >= 0.0)
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    lonely = orphans(C)
    for i in range(n):
        if leader == i:
            np.testing.assert_array_equal(C[i], np.eye(n)[i])
            continue
        assert C[i, i] == 0.0
        nbrs = (dist[i] <= h) & (np.arange(n) != i)
        # support of the row is exactly the neighbourhood (A3)
        np.testing.assert_array_equal(C[i] > 0.0, nbrs)
        if nbrs.any():
            assert C[i].sum() == pytest.approx(1.0, abs=SUM_TOL)
            assert not lonely[i]
        else:
            assert lonely[i] and np.all(C[i] == 0.0)
        if policy == "distance" and nbrs.sum() >= 2:
            # closer neighbours never get less weight
            order = np.argsort(dist[i][nbrs], kind="stable")
            assert np.all(np.diff(C[i][nbrs][order]) <= 1e-15)
    assert is_row_stochastic(C, SUM_TOL) == (not lonely.any())
