"""Collision and near-miss accounting, batched over trials.

Positions come as ``(T, N, 3)``: T independent trials of N robots. Following docs/model.md §9,
two numbers are kept apart:

- a **collision** is contact of the airframes: centre distance below the physical diameter
  (rotor tip to tip, 0.54 m for the Hummingbird);
- a **near miss** is an intrusion into the paper's safety envelope: centre distance below the
  effective diameter d_r (0.7 m, a sphere), or the relative position inside the downwash
  ellipsoid ``(dx^2 + dy^2)/a^2 + dz^2/c^2 < 1`` (taller than wide, c >= a).

Both are counted as **events**: a pair entering the region counts once and is counted again only
after it has left. A collision is also inside the envelope, so it is a near-miss event as well.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter
from zform.vehicle.params import VehicleParams

__all__ = [
    "SafetyMonitor",
    "SafetySummary",
    "inside_downwash",
    "pair_indices",
    "pairwise_distances",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


def pair_indices(n_robots: int) -> tuple[IntArray, IntArray]:
    """Indices ``(i, j)``, ``i < j``, of the ``N (N - 1) / 2`` unordered pairs (row-major order)."""
    i, j = np.triu_indices(n_robots, k=1)
    return i.astype(np.int64), j.astype(np.int64)


def pairwise_distances(positions: ArrayLike) -> FloatArray:
    """Centre distances of every pair of robots in every trial.

    Parameters
    ----------
    positions : (T, N, 3) array, m.

    Returns
    -------
    (T, N, N) array, m, symmetric with a zero diagonal.
    """
    x = np.asarray(positions, dtype=np.float64)
    difference = x[:, :, None, :] - x[:, None, :, :]
    result: FloatArray = np.sqrt(np.einsum("tijk,tijk->tij", difference, difference))
    return result


def inside_downwash(
    relative_position: ArrayLike, radius_m: float, half_height_m: float
) -> BoolArray:
    """Whether relative positions lie strictly inside the downwash ellipsoid.

    Parameters
    ----------
    relative_position : (..., 3) array, m: ``x_j - x_i`` (the test is symmetric in i and j).
    radius_m : horizontal semi-axis ``a``, m.
    half_height_m : vertical semi-axis ``c``, m.

    Returns
    -------
    (...) bool array: ``(dx^2 + dy^2)/a^2 + dz^2/c^2 < 1``.
    """
    d = np.asarray(relative_position, dtype=np.float64)
    scaled = (d[..., 0] ** 2 + d[..., 1] ** 2) / radius_m**2 + d[..., 2] ** 2 / half_height_m**2
    result: BoolArray = scaled < 1.0
    return result


@dataclass(frozen=True)
class SafetySummary:
    """Per-trial safety statistics of a run.

    Attributes
    ----------
    collisions : (T,) int array, collision events.
    near_misses : (T,) int array, near-miss events (envelope or downwash intrusions).
    min_separation_m : (T,) array, m, smallest centre distance seen over all pairs
        (``inf`` if no pair was ever alive together).
    min_separation_pair_m : (T, P) array, m, smallest distance of each pair (see
        :func:`pair_indices` for the pair order).
    steps : number of updates seen.
    """

    collisions: IntArray
    near_misses: IntArray
    min_separation_m: FloatArray
    min_separation_pair_m: FloatArray
    steps: int


@dataclass
class SafetyMonitor:
    """Accumulates collision and near-miss events over a run (T trials of N robots).

    Call :meth:`update` at every physics or mocap step; read :meth:`summary` at the end.
    Sampling coarser than the motion can miss short contacts; the physics rate is exact to
    the simulation.

    Parameters
    ----------
    n_trials, n_robots : T and N.
    physical_diameter_m : collision threshold on centre distance, m.
    effective_diameter_m : near-miss sphere threshold d_r, m.
    downwash_radius_m, downwash_half_height_m : semi-axes a and c of the downwash ellipsoid, m.
    """

    n_trials: int
    n_robots: int
    physical_diameter_m: float
    effective_diameter_m: float
    downwash_radius_m: float
    downwash_half_height_m: float
    _pair_i: IntArray = field(init=False, repr=False)
    _pair_j: IntArray = field(init=False, repr=False)
    _in_contact: BoolArray = field(init=False, repr=False)
    _in_envelope: BoolArray = field(init=False, repr=False)
    _collisions: IntArray = field(init=False, repr=False)
    _near_misses: IntArray = field(init=False, repr=False)
    _min_pair_sq: FloatArray = field(init=False, repr=False)
    _steps: int = field(init=False, default=0, repr=False)

    def __post_init__(self) -> None:
        if self.n_trials < 1 or self.n_robots < 1:
            raise InvalidParameter(
                f"n_trials and n_robots must be >= 1, got {self.n_trials}, {self.n_robots}"
            )
        for name in (
            "physical_diameter_m",
            "effective_diameter_m",
            "downwash_radius_m",
            "downwash_half_height_m",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise InvalidParameter(f"SafetyMonitor.{name}: expected finite > 0, got {value!r}")
        self._pair_i, self._pair_j = pair_indices(self.n_robots)
        n_pairs = self._pair_i.size
        self._in_contact = np.zeros((self.n_trials, n_pairs), dtype=bool)
        self._in_envelope = np.zeros((self.n_trials, n_pairs), dtype=bool)
        self._collisions = np.zeros(self.n_trials, dtype=np.int64)
        self._near_misses = np.zeros(self.n_trials, dtype=np.int64)
        self._min_pair_sq = np.full((self.n_trials, n_pairs), np.inf)

    @classmethod
    def from_params(cls, params: VehicleParams, n_trials: int, n_robots: int) -> SafetyMonitor:
        """Monitor with the thresholds of a vehicle type."""
        return cls(
            n_trials=n_trials,
            n_robots=n_robots,
            physical_diameter_m=params.physical_diameter_m,
            effective_diameter_m=params.effective_diameter_m,
            downwash_radius_m=params.downwash_radius_m,
            downwash_half_height_m=params.downwash_half_height_m,
        )

    def update(self, positions: ArrayLike, alive_mask: ArrayLike | None = None) -> None:
        """Account one instant.

        Parameters
        ----------
        positions : (T, N, 3) array, m.
        alive_mask : (T, N) bool array; pairs with a dead (absent) robot are ignored and
            leave contact. Default: all alive.
        """
        x = np.asarray(positions, dtype=np.float64)
        if x.shape != (self.n_trials, self.n_robots, 3):
            raise InvalidParameter(
                f"positions: expected shape {(self.n_trials, self.n_robots, 3)}, got {x.shape}"
            )
        alive = None if alive_mask is None else np.asarray(alive_mask, dtype=bool)
        if alive is not None and alive.shape != (self.n_trials, self.n_robots):
            raise InvalidParameter(
                f"alive_mask: expected shape {(self.n_trials, self.n_robots)}, got {alive.shape}"
            )
        self._account(x[None], None if alive is None else alive[None])

    def update_many(self, positions: ArrayLike, alive_mask: ArrayLike | None = None) -> None:
        """Account S successive instants at once: the same counts as S calls of :meth:`update`.

        Why: the world process checks every 1 kHz physics step but steps 6 or 7 of them per
        mocap frame; one call per frame does the pairwise work in one set of array operations.

        Parameters
        ----------
        positions : (S, T, N, 3) array, m, oldest instant first.
        alive_mask : (S, T, N) bool array (see :meth:`update`). Default: all alive.
        """
        x = np.asarray(positions, dtype=np.float64)
        if x.ndim != 4 or x.shape[1:] != (self.n_trials, self.n_robots, 3):
            raise InvalidParameter(
                f"positions: expected shape (S, {self.n_trials}, {self.n_robots}, 3), got {x.shape}"
            )
        alive = None if alive_mask is None else np.asarray(alive_mask, dtype=bool)
        if alive is not None and alive.shape != x.shape[:3]:
            raise InvalidParameter(f"alive_mask: expected shape {x.shape[:3]}, got {alive.shape}")
        self._account(x, alive)

    def _account(self, x: FloatArray, alive: BoolArray | None) -> None:
        """:meth:`update_many` on checked (S, T, N, 3) positions and (S, T, N) or None."""
        instants = x.shape[0]
        self._steps += instants
        if self._pair_i.size == 0 or instants == 0:
            return
        relative = x[:, :, self._pair_j] - x[:, :, self._pair_i]  # (S, T, P, 3)
        # squared distances throughout (no square root per step); the minimum is rooted on read
        component_sq = relative * relative
        horizontal_sq = component_sq[..., 0] + component_sq[..., 1]
        vertical_sq = component_sq[..., 2]
        distance_sq = horizontal_sq + vertical_sq
        contact = distance_sq < self.physical_diameter_m**2
        envelope = (distance_sq < self.effective_diameter_m**2) | (
            horizontal_sq * self.downwash_radius_m**-2
            + vertical_sq * self.downwash_half_height_m**-2
            < 1.0
        )  # the same test as inside_downwash
        if alive is not None:
            both = alive[:, :, self._pair_i] & alive[:, :, self._pair_j]
            contact &= both
            envelope &= both
            distance_sq = np.where(both, distance_sq, np.inf)
        # an event is a pair that enters the region at an instant and was outside at the one
        # before (the last instant of the previous call for the first)
        was_contact = np.concatenate([self._in_contact[None], contact[:-1]])
        was_envelope = np.concatenate([self._in_envelope[None], envelope[:-1]])
        self._collisions += np.count_nonzero(contact & ~was_contact, axis=(0, 2))
        self._near_misses += np.count_nonzero(envelope & ~was_envelope, axis=(0, 2))
        self._in_contact = contact[-1]
        self._in_envelope = envelope[-1]
        np.minimum(self._min_pair_sq, distance_sq.min(axis=0), out=self._min_pair_sq)

    def summary(self) -> SafetySummary:
        """Per-trial statistics so far (copies; the monitor keeps accumulating)."""
        pair_min = np.sqrt(self._min_pair_sq)
        overall = pair_min.min(axis=1) if pair_min.shape[1] else np.full(self.n_trials, np.inf)
        return SafetySummary(
            collisions=self._collisions.copy(),
            near_misses=self._near_misses.copy(),
            min_separation_m=overall,
            min_separation_pair_m=pair_min,
            steps=self._steps,
        )
