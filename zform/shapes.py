"""Formation shapes, shape vectors and the shape-change interpolation.

Paper Sect. II-B (shape vectors, properties (3)), Sect. IV (eq. (8), the closest
approach b*, Delta of eq. (10)) and Sect. V (the interpolation b(t)).

Sign convention (docs/model.md §1): ``s_ij = x_j - x_i`` everywhere.

Robot numbers in error *messages* are 1-based, as in the paper; the ``pair`` /
``triple`` *attributes* of :class:`ShapeViolation` are 0-based, for indexing.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.distance import pdist

from zform.errors import InvalidParameter, InvalidShape

__all__ = [
    "BUILTIN_SHAPES",
    "CONSTANT_SNAP_MAGNITUDE",
    "CONSTANT_SNAP_SWITCH",
    "INTERPOLATION_EPS",
    "Progress",
    "Shape",
    "ShapeViolation",
    "builtin_shape",
    "check_separation",
    "grid",
    "helix",
    "interpolate",
    "line",
    "min_separation",
    "pairwise_min_distance_linear",
    "points",
    "polygon",
    "progress",
    "required_delta",
    "shape_vectors",
    "square",
    "v_shape",
    "validate_shape_vectors",
]

#: Below this value of ``1 - b(t_c)``, eq. (8) is replaced by its limit ``w``.
INTERPOLATION_EPS = 1e-12


class ShapeViolation(InvalidShape):
    """A shape breaks a rule; the message names the rule and the robots (1-based).

    Attributes
    ----------
    property : str
        ``"s_ii = 0"``, ``"s_ij = -s_ji"``, ``"s_ik = s_ij + s_jk"`` or ``"separation"``.
    pair : tuple[int, int]
        0-based robot indices of the offending pair (for a triple: ``(i, k)``).
    triple : tuple[int, int, int] or None
        0-based ``(i, j, k)`` for the consistency property.
    """

    def __init__(
        self,
        message: str,
        *,
        property: str,
        pair: tuple[int, int],
        triple: tuple[int, int, int] | None = None,
    ) -> None:
        super().__init__(message)
        self.property = property
        self.pair = pair
        self.triple = triple


# ---------------------------------------------------------------------------
# Shape


@dataclass(frozen=True)
class Shape:
    """A formation: slot offsets relative to the group reference point g(t).

    Attributes
    ----------
    name : str
    offsets : (N, 4) array [x, y, z, yaw], m, m, m, rad
        Row k is slot k. A (N, 3) input gets yaw 0. The leader (real or virtual) sits
        at the reference, offset 0, which need not be a slot.
    """

    name: str
    offsets: NDArray[np.float64]

    def __post_init__(self) -> None:
        off = np.array(self.offsets, dtype=np.float64, copy=True)
        if off.ndim != 2 or off.shape[0] < 1 or off.shape[1] not in (3, 4):
            raise InvalidParameter(f"offsets must have shape (N, 4) or (N, 3), got {off.shape}")
        if not np.all(np.isfinite(off)):
            raise InvalidParameter("offsets must be finite")
        if off.shape[1] == 3:
            off = np.column_stack([off, np.zeros(off.shape[0])])
        off.setflags(write=False)
        object.__setattr__(self, "offsets", off)

    @property
    def n(self) -> int:
        """Number of slots N."""
        return int(self.offsets.shape[0])

    @property
    def positions(self) -> NDArray[np.float64]:
        """(N, 3) array, m: slot positions relative to the reference."""
        return self.offsets[:, :3]


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise InvalidParameter(f"{name} must be finite and > 0, got {value!r}")
    return v


def _count(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InvalidParameter(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _with_yaw(xyz: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.column_stack([xyz, np.zeros(xyz.shape[0])])


def square(edge: float = 1.0, z: float = 0.0) -> Shape:
    """Square of side ``edge`` (m) at height ``z`` (m), centred on the reference.

    Slots counter-clockwise from (-e/2, -e/2): 0 (-,-), 1 (+,-), 2 (+,+), 3 (-,+).
    """
    e = _positive("edge", edge) / 2.0
    if not math.isfinite(z):
        raise InvalidParameter(f"z must be finite, got {z!r}")
    xyz = np.array([[-e, -e, z], [e, -e, z], [e, e, z], [-e, e, z]])
    return Shape("square", _with_yaw(xyz))


_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def line(n: int, spacing: float = 1.0, axis: str = "x") -> Shape:
    """``n`` slots ``spacing`` m apart along ``axis`` ("x", "y" or "z"), centred."""
    n = _count("n", n, 1)
    step = _positive("spacing", spacing)
    if axis not in _AXIS_INDEX:
        raise InvalidParameter(f"axis must be one of {sorted(_AXIS_INDEX)}, got {axis!r}")
    xyz = np.zeros((n, 3))
    xyz[:, _AXIS_INDEX[axis]] = (np.arange(n) - (n - 1) / 2.0) * step
    return Shape("line", _with_yaw(xyz))


def polygon(n: int, radius: float) -> Shape:
    """Regular ``n``-gon (n >= 3) of circumradius ``radius`` (m) in the x-y plane.

    Slot k at angle ``2 pi k / n`` from +x; edge length ``2 radius sin(pi / n)``.
    """
    n = _count("n", n, 3)
    r = _positive("radius", radius)
    angle = 2.0 * np.pi * np.arange(n) / n
    xyz = np.column_stack([r * np.cos(angle), r * np.sin(angle), np.zeros(n)])
    return Shape("polygon", _with_yaw(xyz))


def v_shape(n: int, spacing: float = 1.0, angle_rad: float = np.pi / 2) -> Shape:
    """V formation flying towards +x with its apex (slot 0) at the reference.

    Parameters
    ----------
    n : int >= 1
    spacing : float, m
        Distance between consecutive slots along one arm (apex to first slot included).
    angle_rad : float, rad
        Full opening angle between the two arms, in (0, pi).

    Slots 1, 3, 5, ... trail on the left arm (+y), 2, 4, 6, ... on the right arm (-y);
    slot ``2q-1`` and ``2q`` are ``q spacing`` from the apex.
    """
    n = _count("n", n, 1)
    step = _positive("spacing", spacing)
    a = float(angle_rad)
    if not (0.0 < a < np.pi):
        raise InvalidParameter(f"angle_rad must be in (0, pi), got {angle_rad!r}")
    k = np.arange(n)
    level = (k + 1) // 2  # distance along the arm, in spacings
    side = np.where(k % 2 == 1, 1.0, -1.0)
    side[0] = 0.0
    xyz = np.column_stack(
        [-level * step * np.cos(a / 2), side * level * step * np.sin(a / 2), np.zeros(n)]
    )
    return Shape("v_shape", _with_yaw(xyz))


def grid(rows: int, cols: int, spacing: float = 1.0) -> Shape:
    """``rows`` x ``cols`` grid of pitch ``spacing`` (m) in the x-y plane, centred.

    Slot ``r cols + c`` sits at ``x = (c - (cols-1)/2) spacing``,
    ``y = ((rows-1)/2 - r) spacing``.
    """
    rows = _count("rows", rows, 1)
    cols = _count("cols", cols, 1)
    step = _positive("spacing", spacing)
    r, c = np.divmod(np.arange(rows * cols), cols)
    xyz = np.column_stack(
        [(c - (cols - 1) / 2.0) * step, ((rows - 1) / 2.0 - r) * step, np.zeros(rows * cols)]
    )
    return Shape("grid", _with_yaw(xyz))


def helix(n: int, radius: float, pitch: float, turns: float = 1.0) -> Shape:
    """``n`` slots on a helix about z: radius (m), rise ``pitch`` (m) per turn, ``turns`` turns.

    Slot k at angle ``theta_k = 2 pi turns k / n`` and height ``pitch theta_k / (2 pi)``,
    heights centred on the reference. With ``pitch = 0, turns = 1`` it is ``polygon(n)``.
    """
    n = _count("n", n, 1)
    r = _positive("radius", radius)
    p = float(pitch)
    t = _positive("turns", turns)
    if not math.isfinite(p):
        raise InvalidParameter(f"pitch must be finite, got {pitch!r}")
    theta = 2.0 * np.pi * t * np.arange(n) / n
    height = p * theta / (2.0 * np.pi)
    xyz = np.column_stack([r * np.cos(theta), r * np.sin(theta), height - height.mean()])
    return Shape("helix", _with_yaw(xyz))


def points(n: int, points: ArrayLike | None = None) -> Shape:
    """A shape of the user's own: slot k at ``points[k]``, (n, 3) array [x, y, z], m.

    The points are offsets from the group reference, like every shape's; the team's Δ is
    checked by the caller (:func:`check_separation`), as for the other shapes.
    """
    n = _count("n", n, 1)
    if points is None:
        raise InvalidParameter("points: the shape needs its points, one [x, y, z] a robot")
    xyz = np.asarray(points, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InvalidParameter(f"points must be rows [x, y, z], got an array of shape {xyz.shape}")
    if xyz.shape[0] != n:
        raise InvalidParameter(f"points: {xyz.shape[0]} points for {n} robots (one per robot)")
    if not np.all(np.isfinite(xyz)):
        raise InvalidParameter("points must be finite")
    return Shape("points", _with_yaw(xyz))


def _grid_by_count(n: int, **params: Any) -> Shape:
    rows = params.pop("rows", None)
    cols = params.pop("cols", None)
    if rows is None and cols is None:
        rows = max(d for d in range(1, math.isqrt(n) + 1) if n % d == 0)
    if rows is None:
        rows = n // int(cols) if int(cols) > 0 and n % int(cols) == 0 else -1
    if cols is None:
        cols = n // int(rows) if int(rows) > 0 and n % int(rows) == 0 else -1
    if int(rows) * int(cols) != n:
        raise InvalidParameter(
            f"grid: rows * cols must equal n = {n}, got rows={rows}, cols={cols}"
        )
    return grid(int(rows), int(cols), **params)


def _square_by_count(n: int, **params: Any) -> Shape:
    if n != 4:
        raise InvalidParameter(f"square has 4 slots, got n = {n}")
    return square(**params)


_BUILDERS: dict[str, Any] = {
    "square": (_square_by_count, {"edge", "z"}),
    "line": (line, {"spacing", "axis"}),
    "polygon": (polygon, {"radius"}),
    "v_shape": (v_shape, {"spacing", "angle_rad"}),
    "grid": (_grid_by_count, {"rows", "cols", "spacing"}),
    "helix": (helix, {"radius", "pitch", "turns"}),
    "points": (points, {"points"}),
}
#: Names accepted by :func:`builtin_shape`.
BUILTIN_SHAPES: tuple[str, ...] = tuple(_BUILDERS)


def builtin_shape(name: str, n: int, **params: Any) -> Shape:
    """Library shape ``name`` with ``n`` slots; ``params`` go to the builder.

    Raises
    ------
    InvalidParameter
        Unknown ``name`` (the message lists :data:`BUILTIN_SHAPES`), unknown parameter,
        or ``n`` not realisable (e.g. square with n != 4, grid with rows*cols != n).
    """
    if name not in _BUILDERS:
        raise InvalidParameter(
            f"name: unknown shape {name!r}; allowed: {', '.join(BUILTIN_SHAPES)}"
        )
    builder, allowed = _BUILDERS[name]
    unknown = set(params) - allowed
    if unknown:
        raise InvalidParameter(
            f"{name}: unknown parameter(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
        )
    n = _count("n", n, 1)
    shape: Shape = builder(n, **params)
    return shape


# ---------------------------------------------------------------------------
# shape vectors, properties (3)


def shape_vectors(offsets: ArrayLike) -> NDArray[np.float64]:
    """Shape vectors ``s_ij = o_j - o_i`` (docs/model.md §1 sign).

    Parameters
    ----------
    offsets : (..., N, D) array (D = 4: [x, y, z, yaw], or 3), m / rad

    Returns
    -------
    (..., N, N, D) array with ``S[..., i, j] = offsets[..., j] - offsets[..., i]``.
    """
    o = np.asarray(offsets, dtype=np.float64)
    if o.ndim < 2:
        raise InvalidParameter(f"offsets must have shape (..., N, D), got {o.shape}")
    return o[..., None, :, :] - o[..., :, None, :]


def validate_shape_vectors(S: ArrayLike, atol: float = 1e-9) -> None:
    """Check properties (3): ``s_ii = 0``, ``s_ij = -s_ji``, ``s_ik = s_ij + s_jk``.

    Parameters
    ----------
    S : (N, N, D) array, D in {3, 4}
    atol : float, absolute tolerance per component (m / rad)

    Raises
    ------
    ShapeViolation
        Naming the property and the worst pair or triple (1-based in the message).

    Notes
    -----
    Given the first two properties, the third holds for all triples iff
    ``s_ij = s_0j - s_0i`` for all (i, j); a failure is reported as the (genuinely
    violating) triple ``(i, 0, j)``. This makes the check O(N^2), not O(N^3).
    """
    s = np.asarray(S, dtype=np.float64)
    if s.ndim != 3 or s.shape[0] != s.shape[1] or s.shape[2] not in (3, 4):
        raise InvalidParameter(f"S must have shape (N, N, 3|4), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise InvalidParameter("S must be finite")
    if not atol >= 0.0:
        raise InvalidParameter(f"atol must be >= 0, got {atol}")
    n = s.shape[0]
    if n == 0:
        return
    idx = np.arange(n)
    diag = np.abs(s[idx, idx]).max(axis=-1)
    if diag.max(initial=0.0) > atol:
        i = int(np.argmax(diag))
        raise ShapeViolation(
            f"property s_ii = 0 violated for robot {i + 1}: |s_{i + 1},{i + 1}| = {diag[i]:.3g}",
            property="s_ii = 0",
            pair=(i, i),
        )
    anti = np.abs(s + s.transpose(1, 0, 2)).max(axis=-1)
    if anti.max(initial=0.0) > atol:
        i, j = (int(v) for v in np.unravel_index(np.argmax(anti), anti.shape))
        i, j = min(i, j), max(i, j)
        raise ShapeViolation(
            f"property s_ij = -s_ji violated for pair ({i + 1}, {j + 1}): "
            f"|s_ij + s_ji| = {anti[i, j]:.3g}",
            property="s_ij = -s_ji",
            pair=(i, j),
        )
    consistent = s[0][None, :, :] - s[0][:, None, :]  # s_0j - s_0i
    err = np.abs(s - consistent).max(axis=-1)
    if err.max(initial=0.0) > atol:
        i, k = (int(v) for v in np.unravel_index(np.argmax(err), err.shape))
        raise ShapeViolation(
            f"property s_ik = s_ij + s_jk violated for triple ({i + 1}, 1, {k + 1}): "
            f"|s_ik - s_ij - s_jk| = {err[i, k]:.3g}",
            property="s_ik = s_ij + s_jk",
            pair=(i, k),
            triple=(i, 0, k),
        )


# ---------------------------------------------------------------------------
# separation, eq. (10)


def min_separation(offsets: ArrayLike) -> tuple[float, tuple[int, int]]:
    """Smallest 3-D distance between two slots (yaw ignored).

    Parameters
    ----------
    offsets : (N, 3) or (N, 4) array, m, N >= 2

    Returns
    -------
    (distance in m, (i, j)) with 0-based ``i < j``.
    """
    o = np.asarray(offsets, dtype=np.float64)
    if o.ndim != 2 or o.shape[0] < 2 or o.shape[1] not in (3, 4):
        raise InvalidParameter(f"offsets must have shape (N, 3|4), N >= 2, got {o.shape}")
    dist = pdist(o[:, :3])
    k = int(np.argmin(dist))
    n = o.shape[0]
    # condensed index k -> (i, j): row i holds n-1-i entries
    starts = np.concatenate([[0], np.cumsum(np.arange(n - 1, 0, -1))])
    i = int(np.searchsorted(starts, k, side="right") - 1)
    j = int(k - starts[i] + i + 1)
    return float(dist[k]), (i, j)


def check_separation(shape: Shape, delta: float) -> float:
    """Raise if two slots of ``shape`` are closer than ``delta`` (m); return the minimum.

    Sect. IV requires ``||u_ij||, ||w_ij|| >= Delta`` for start and target shapes.
    A one-slot shape passes (returns ``inf``).

    Raises
    ------
    ShapeViolation
        ``property = "separation"``, naming the closest pair (1-based in the message).
    """
    d = float(delta)
    if not math.isfinite(d) or d < 0.0:
        raise InvalidParameter(f"delta must be finite and >= 0 m, got {delta!r}")
    if shape.n < 2:
        return math.inf
    dist, (i, j) = min_separation(shape.offsets)
    if dist < d:
        raise ShapeViolation(
            f"shape {shape.name!r}: robots {i + 1} and {j + 1} are {dist:.4g} m apart, "
            f"below Delta = {d:.4g} m",
            property="separation",
            pair=(i, j),
        )
    return dist


def required_delta(d_r: float) -> float:
    """Minimum slot separation ``Delta = sqrt(2) d_r`` (eq. (10)) for robot diameter d_r (m)."""
    return math.sqrt(2.0) * _positive("d_r", d_r)


# ---------------------------------------------------------------------------
# b(t), Sect. IV-V

#: Switch point ``a = (2 - sqrt(2)) / 4`` of the constant-snap profile (normalised time).
CONSTANT_SNAP_SWITCH = (2.0 - math.sqrt(2.0)) / 4.0


class Progress(enum.Enum):
    """Shape-change progress b(t) in [0, 1] between t_s1 and t_s2.

    LINEAR
        ``b = (t - t_s1) / (t_s2 - t_s1)``: the experiments' choice (Sect. V), which
        minimises max |b'|, at the price of velocity jumps at t_s1 and t_s2.
    CONSTANT_SNAP
        The paper's alternative (Sect. V): ``b' = b'' = 0`` at both ends and
        ``|b''''|`` constant. See :func:`progress` for the derivation.
    """

    LINEAR = "linear"
    CONSTANT_SNAP = "constant_snap"


def _constant_snap_pieces() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Breakpoints (5,) and per-piece Taylor data (4, 5) [b, b', b'', b''', snap] at start.

    Built by integrating the snap profile exactly, piece by piece, with snap = +-1,
    then scaled so that b(1) = 1.
    """
    a = CONSTANT_SNAP_SWITCH
    breaks = np.array([0.0, a, 0.5, 1.0 - a, 1.0])
    snaps = np.array([1.0, -1.0, 1.0, -1.0])
    state = np.zeros(4)  # b, b', b'', b''' at the start of the piece
    data = np.zeros((4, 5))
    for k in range(4):
        data[k, :4] = state
        data[k, 4] = snaps[k]
        h = breaks[k + 1] - breaks[k]
        b, v, acc, jerk = state
        s = snaps[k]
        state = np.array(
            [
                b + v * h + acc * h**2 / 2 + jerk * h**3 / 6 + s * h**4 / 24,
                v + acc * h + jerk * h**2 / 2 + s * h**3 / 6,
                acc + jerk * h + s * h**2 / 2,
                jerk + s * h,
            ]
        )
    data /= state[0]  # linear in snap (zero initial state): scale to b(1) = 1
    return breaks, data


_SNAP_BREAKS, _SNAP_DATA = _constant_snap_pieces()


def constant_snap_table() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The constant-snap profile's breakpoints (5,) and per-piece Taylor data (4, 5) (b and
    its first three derivatives, and the snap, at each piece's start), normalised time."""
    return _SNAP_BREAKS, _SNAP_DATA


#: |b''''| of the constant-snap profile in normalised time (b(1) = 1).
CONSTANT_SNAP_MAGNITUDE = float(_SNAP_DATA[0, 4])


def progress_derivatives(kind: Progress, u: ArrayLike, count: int) -> NDArray[np.float64]:
    """b and its first ``count - 1`` derivatives in normalised time ``u`` (t_s1 = 0, t_s2 = 1).

    The same values as ``progress(kind, u, 0.0, 1.0, k)`` for k = 0 .. count - 1, stacked on a
    new leading axis, (count, ...). Why: the planner evaluates all derivatives at the horizon's
    quadrature nodes at every replan (ShapeSchedule.horizon_profiles); the piece lookup is
    shared instead of repeated per derivative.
    """
    if not isinstance(kind, Progress):
        raise InvalidParameter(f"kind must be a Progress, got {kind!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InvalidParameter(f"count must be an int >= 1, got {count!r}")
    tt = np.asarray(u, dtype=np.float64)
    out = np.zeros((count, *tt.shape))
    inside = (tt >= 0.0) & (tt <= 1.0)
    if kind is Progress.LINEAR:
        out[0] = np.minimum(np.maximum(tt, 0.0), 1.0)
        if count > 1:
            out[1] = np.where(inside, 1.0, 0.0)
        return out
    uc = np.minimum(np.maximum(tt, 0.0), 1.0)
    piece = np.minimum(np.maximum(np.searchsorted(_SNAP_BREAKS, uc, side="right") - 1, 0), 3)
    h = uc - _SNAP_BREAKS[piece]
    data = _SNAP_DATA[piece]  # (..., 5)
    powers = [np.ones_like(h)]
    for _ in range(4):
        powers.append(powers[-1] * h)
    for k in range(min(count, 5)):
        acc = np.zeros(tt.shape)
        for n in range(k, 5):
            acc = acc + data[..., n] * powers[n - k] / math.factorial(n - k)
        if k == 0:
            out[0] = np.where(tt > 1.0, 1.0, np.where(tt < 0.0, 0.0, acc))
        else:
            out[k] = np.where(inside, acc, 0.0)
    return out


def progress(
    kind: Progress, t: ArrayLike, t_s1: float, t_s2: float, derivative: int = 0
) -> NDArray[np.float64]:
    """b(t) or its time derivative, vectorised in ``t`` (s).

    ``b = 0`` before ``t_s1``, ``1`` after ``t_s2``; derivatives are 0 outside
    ``[t_s1, t_s2]`` (at the two end instants the inside formula is used).

    Constant-snap derivation (normalised time ``u = (t - t_s1) / T``, ``T = t_s2 - t_s1``)
    ------------------------------------------------------------------------------
    Ask for ``b(0) = 0``, ``b(1) = 1``, ``b'(0) = b''(0) = b'(1) = b''(1) = 0`` and
    ``|b''''| = s`` constant. One quartic cannot meet six conditions, so snap is
    piecewise ``+-s`` (b piecewise quartic, C^3: jerk is the integral of a bounded snap).
    Impose the point symmetry ``b(1 - u) = 1 - b(u)``: then b' and b''' are even and
    b'' and b'''' odd about ``u = 1/2``, so snap is ``+s`` on ``[0, a)``, ``-s`` on
    ``[a, 1/2)``, ``+s`` on ``[1/2, 1 - a)``, ``-s`` on ``[1 - a, 1]``, and the conditions
    at ``u = 1`` follow from those at 0 plus ``b(1/2) = 1/2`` and ``b''(1/2) = 0``.
    We also choose zero jerk at the ends, ``b'''(0) = b'''(1) = 0`` (so b is C^3 across
    t_s1 and t_s2, one order better than the C^2 the paper asks for). With ``j(u) = s u``
    on ``[0, a)`` and ``s (2a - u)`` on ``[a, 1/2]``:
    ``b''(1/2) = s (a^2/2 + 2a(1/2 - a) - (1/4 - a^2)/2) = -s (a^2 - a + 1/8) = 0``
    gives ``a = (2 - sqrt(2)) / 4 ~ 0.1464`` (:data:`CONSTANT_SNAP_SWITCH`), and
    ``b(1/2) = 1/2`` fixes ``s = 384`` (:data:`CONSTANT_SNAP_MAGNITUDE`, computed by
    piecewise integration), with peak ``b'(1/2) = 8 - 4 sqrt(2) ~ 2.343`` (linear: 1).
    b'' > 0 on (0, 1/2), so b is strictly increasing.

    Parameters
    ----------
    kind : Progress
    t : scalar or (...) array, s
    t_s1, t_s2 : float, s, with ``t_s2 > t_s1``
    derivative : int >= 0, order of the time derivative (units s^-derivative)

    Returns
    -------
    (...) array
    """
    if not isinstance(kind, Progress):
        raise InvalidParameter(f"kind must be a Progress, got {kind!r}")
    if isinstance(derivative, bool) or not isinstance(derivative, int | np.integer):
        raise InvalidParameter(f"derivative must be an int >= 0, got {derivative!r}")
    if derivative < 0:
        raise InvalidParameter(f"derivative must be >= 0, got {derivative}")
    t1, t2 = float(t_s1), float(t_s2)
    if not (math.isfinite(t1) and math.isfinite(t2)) or t2 <= t1:
        raise InvalidParameter(f"t_s2 must be finite and > t_s1, got t_s1={t_s1}, t_s2={t_s2}")
    tt = np.asarray(t, dtype=np.float64)
    span = t2 - t1
    u = np.minimum(np.maximum((tt - t1) / span, 0.0), 1.0)
    inside = (tt >= t1) & (tt <= t2)
    if kind is Progress.LINEAR:
        if derivative == 0:
            return u
        value = np.full(tt.shape, 1.0 / span if derivative == 1 else 0.0)
        return np.where(inside, value, 0.0)
    # CONSTANT_SNAP: Taylor expansion from the start of the piece containing u
    piece = np.minimum(np.maximum(np.searchsorted(_SNAP_BREAKS, u, side="right") - 1, 0), 3)
    h = u - _SNAP_BREAKS[piece]
    data = _SNAP_DATA[piece]  # (..., 5)
    out = np.zeros(tt.shape)
    for n in range(derivative, 5):
        out = out + data[..., n] * h ** (n - derivative) / math.factorial(n - derivative)
    if derivative == 0:
        return np.where(tt > t2, 1.0, np.where(tt < t1, 0.0, out))
    return np.where(inside, out / span**derivative, 0.0)


def interpolate(
    v: ArrayLike, w: ArrayLike, b_now: ArrayLike, b_t: ArrayLike
) -> NDArray[np.float64]:
    """Eq. (8): shape vector at progress ``b_t`` re-planned from ``v`` at progress ``b_now``.

    ``s(t) = (1 - b(t)) / (1 - b(t_c)) v + (b(t) - b(t_c)) / (1 - b(t_c)) w``; where
    ``1 - b(t_c) < INTERPOLATION_EPS`` the limit ``w`` is returned.

    Parameters
    ----------
    v, w : (..., D) arrays: current and target shape vectors, m
    b_now, b_t : arrays broadcast against the leading axes ``...`` of ``v`` and ``w``
        (e.g. ``b_t[:, None]`` for times along a new axis in front of a (P,) batch).

    Returns
    -------
    (..., D) array, m
    """
    vv = np.asarray(v, dtype=np.float64)
    ww = np.asarray(w, dtype=np.float64)
    bn = np.asarray(b_now, dtype=np.float64)[..., None]
    bt = np.asarray(b_t, dtype=np.float64)[..., None]
    remaining = 1.0 - bn
    done = remaining < INTERPOLATION_EPS
    safe = np.where(done, 1.0, remaining)
    s = (1.0 - bt) / safe * vv + (bt - bn) / safe * ww  # eq. (8)
    return np.where(done, np.broadcast_to(ww, s.shape), s)


def pairwise_min_distance_linear(
    v: ArrayLike, w: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closest approach of a pair moving along ``s(b) = (1 - b) v + b w``, b in [0, 1].

    Sect. IV: ``b* = v.(v - w) / |v - w|^2``; the minimum is at b* clamped to [0, 1]
    (at an end when b* is outside). The distance is evaluated as ``|s(b*)|`` rather than
    with the paper's ``sqrt(v.v - (v.(v-w))^2 / |v-w|^2)``, which is the same number in
    exact arithmetic but cancels catastrophically when the pair nearly collides.

    Parameters
    ----------
    v, w : (..., D) arrays, m

    Returns
    -------
    d_min : (...) array, m
    b_star : (...) array in [0, 1]: the minimiser (0 when ``v = w``)
    """
    vv = np.asarray(v, dtype=np.float64)
    ww = np.asarray(w, dtype=np.float64)
    diff = vv - ww
    den = np.einsum("...i,...i->...", diff, diff)
    num = np.einsum("...i,...i->...", vv, diff)
    b = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)
    b = np.clip(b, 0.0, 1.0)
    s = (1.0 - b)[..., None] * vv + b[..., None] * ww
    return np.linalg.norm(s, axis=-1), b
