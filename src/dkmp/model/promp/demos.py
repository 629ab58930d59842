"""Demonstrations → the sums EM needs: validation, stacking by length, phases, grouping.

Demonstrations recorded at the same phases share one Gram matrix ``ΦᵀΦ``, so the EM of
:mod:`dkmp.model.promp.em` runs on per-group sums of the data, never on the data themselves:
this module checks the demonstrations (naming the first bad one), stacks those of equal length,
maps their times to phases, optionally resamples them all at one set of phases, groups them by
phase sampling and reduces each group to ``Σ y``, ``Σ |y|²`` and ``vec(ΦᵀY_i)``, centred and
scaled afterwards (:func:`em_statistics`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.model.promp.basis import NormalizedGaussianBasis

#: Phases of two demonstrations that differ by at most this much everywhere are one sampling
#: (one Gram matrix): equally spaced demonstrations of different durations map to phases that
#: differ by rounding only (about 1e-16).
PHASE_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class _Block:
    """Demonstrations of one length: rows ``index`` of the input, values (n, T, D), phases
    (n, T), and ``sum_sq``, the sum of all the values squared."""

    index: np.ndarray
    values: np.ndarray
    phases: np.ndarray
    sum_sq: float


@dataclass(frozen=True, eq=False)
class EMStatistics:
    """What EM needs of the (centred, scaled) demonstrations, per sampling group ``g``.

    gram (G, n, n): ``ΦᵀΦ``; proj (N, K): ``vec(ΦᵀỸ_i)`` dimension-major; group (N,): the group
    of each demonstration; sizes (G,): members; obs_per_demo (G,): scalar observations ``T·D``
    of one member; yy (G,): ``Σ_i |Ỹ_i|²``; centre (D,) and scale: ``Ỹ = (Y − centre) / scale``;
    data_var: ``scale²`` (the data's own).
    """

    gram: np.ndarray
    proj: np.ndarray
    group: np.ndarray
    sizes: np.ndarray
    obs_per_demo: np.ndarray
    yy: np.ndarray
    centre: np.ndarray
    scale: float
    data_var: float

    @property
    def n_obs(self) -> float:
        """Scalar observations in all, ``Σ_g n_g T_g D``."""
        return float((self.sizes * self.obs_per_demo).sum())


@dataclass(frozen=True, eq=False)
class _GroupSums:
    """Raw sums over the demonstrations of one sampling group (before centring/scaling):
    members ``index`` (n_g,), samples per demonstration ``t_len``, basis ``phi`` (T, n),
    ``sum_y`` = Σ y (D,), ``sum_sq`` = Σ |y|², and ``proj`` = vec(ΦᵀY_i) per member (n_g, K)."""

    index: np.ndarray
    t_len: int
    phi: np.ndarray
    sum_y: np.ndarray
    sum_sq: float
    proj: np.ndarray


def _first_bad_row(ok: np.ndarray) -> int:
    return int(np.flatnonzero(~ok)[0])


def _phases_of(times: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Phases (n, T) of stacked sampling times (n, T), computed in place in ``times`` (a fresh
    array of the caller's, no temporaries of its size); errors name ``times[i]``."""
    t = times
    finite = np.isfinite(t).all(axis=1)
    increasing = (t[:, 1:] > t[:, :-1]).all(axis=1)
    ok = finite & increasing
    if not ok.all():
        i = index[_first_bad_row(ok)]
        raise InputError(f"times[{i}]: time: expected finite, strictly increasing values")
    t -= t[:, :1].copy()
    t /= t[:, -1:].copy()
    return t


def _demonstration_blocks(
    trajectories: Any, times: Any, n_dims: int, n_phases: int | None
) -> list[_Block]:
    """Validate the demonstrations and stack those of equal length (with their phases).

    The stacked values may be the caller's own array (an (N, T, D) input): never write to them.
    """
    if isinstance(trajectories, np.ndarray) and trajectories.ndim == 3:
        arrays: list[np.ndarray] | None = None
        n = trajectories.shape[0]
    elif isinstance(trajectories, list | tuple):
        arrays, n = list(trajectories), len(trajectories)
    else:
        raise InputError(
            "trajectories: expected a list of arrays of shape (T, D) or an array (N, T, D), got "
            f"{type(trajectories).__name__}"
        )
    if n < 2:
        raise InputError("trajectories: expected a list of at least 2 arrays of shape (T, D)")
    if times is not None and len(times) != n:
        raise InputError(f"times: expected {n} arrays (one per trajectory), got {len(times)}")
    by_length: dict[int, list[int]] = {}
    if arrays is None:
        stacked = np.asarray(trajectories, dtype=float)
        if stacked.shape[2] != n_dims or stacked.shape[1] < 2:
            raise InputError(
                f"trajectories: expected shape (N, T, {n_dims}) with T >= 2, got {stacked.shape}"
            )
        by_length[stacked.shape[1]] = list(range(n))
    elif len({y.shape if isinstance(y, np.ndarray) else None for y in arrays}) == 1 and (
        isinstance(arrays[0], np.ndarray)
        and arrays[0].ndim == 2
        and arrays[0].shape[0] >= 2
        and arrays[0].shape[1] == n_dims
    ):
        # All of one shape (the common case): stack at once, no per-demonstration checks.
        stacked = np.concatenate(arrays).astype(float, copy=False).reshape(n, -1, n_dims)
        arrays = None
        by_length[stacked.shape[1]] = list(range(n))
    else:
        for i, y in enumerate(arrays):
            try:
                y = np.asarray(y, dtype=float)
            except (TypeError, ValueError):
                raise InputError(
                    f"trajectories[{i}]: expected numbers of shape (T, {n_dims})"
                ) from None
            if y.ndim != 2 or y.shape[1] != n_dims or y.shape[0] < 2:
                raise InputError(
                    f"trajectories[{i}]: expected finite values of shape (T, {n_dims}) with "
                    f"T >= 2, got shape {y.shape}"
                )
            arrays[i] = y
            by_length.setdefault(y.shape[0], []).append(i)
    blocks = []
    for t_len, rows in by_length.items():
        index = np.asarray(rows, dtype=np.intp)
        if arrays is None:
            values = stacked
        else:
            values = np.concatenate([arrays[i] for i in rows]).reshape(len(rows), t_len, n_dims)
        # The sum of squares is needed anyway, and is finite only if every value is: look
        # for the bad row only when it is not.
        sum_sq = float(np.vdot(values, values))
        if not np.isfinite(sum_sq):
            finite = np.isfinite(values).all(axis=(1, 2))
            if finite.all():
                i = index[int(np.abs(values).max(axis=(1, 2)).argmax())]
                raise InputError(
                    f"trajectories[{i}]: values too large (their squares overflow); rescale them"
                )
            i = index[_first_bad_row(finite)]
            raise InputError(
                f"trajectories[{i}]: expected finite values of shape (T, {n_dims}) with T >= 2, "
                "got NaN or inf"
            )
        if times is None:
            phases = np.broadcast_to(np.linspace(0.0, 1.0, t_len), (index.size, t_len))
        else:
            phases = _phases_of(_stacked_times(times, rows, t_len), index)
        blocks.append(_Block(index, values, phases, sum_sq))
    if n_phases is not None:
        if not isinstance(n_phases, int | np.integer) or isinstance(n_phases, bool) or n_phases < 2:
            raise InputError(f"n_phases: expected an integer >= 2 or None, got {n_phases!r}")
        blocks = [_resampled(blocks, int(n_phases))]
    return blocks


def _stacked_times(times: Any, rows: list[int], t_len: int) -> np.ndarray:
    """Sampling times of ``rows`` as a new (n, T) float array; errors name ``times[i]``."""
    if isinstance(times, np.ndarray) and times.ndim == 2 and times.shape[1] == t_len:
        return np.array(times[rows], dtype=float)
    picked = [times[i] for i in rows]
    for i, t in zip(rows, picked):
        # ``.shape`` of an array is far cheaper than np.shape (this runs once per demo).
        shape = t.shape if isinstance(t, np.ndarray) else np.shape(t)
        if shape != (t_len,):
            raise InputError(
                f"times[{i}]: expected shape ({t_len},) like trajectories[{i}], got {shape}"
            )
    try:
        return np.concatenate(picked, dtype=float).reshape(len(rows), t_len)
    except (TypeError, ValueError):
        raise InputError("times: expected arrays of numbers (seconds)") from None


def _resampled(blocks: list[_Block], n_phases: int) -> _Block:
    """All demonstrations linearly interpolated at ``n_phases`` equally spaced phases."""
    grid = np.linspace(0.0, 1.0, n_phases)
    index, values = [], []
    for b in blocks:
        n_b, t_len = b.phases.shape
        # One search for all rows: row r's phases shifted by 2r keep the whole array sorted.
        offset = 2.0 * np.arange(n_b)[:, None]
        flat = (b.phases + offset).ravel()
        targets = (grid + offset).ravel()
        row_start = np.arange(0, n_b * t_len, t_len).repeat(n_phases)
        pos = np.searchsorted(flat, targets, side="right") - 1
        pos = np.clip(pos, row_start, row_start + t_len - 2)  # segment [pos, pos + 1]
        w = ((targets - flat[pos]) / (flat[pos + 1] - flat[pos]))[:, None]
        y = b.values.reshape(n_b * t_len, -1)
        index.append(b.index)
        values.append((y[pos] * (1.0 - w) + y[pos + 1] * w).reshape(n_b, n_phases, -1))
    idx, y = np.concatenate(index), np.concatenate(values)
    return _Block(idx, y, np.broadcast_to(grid, (idx.size, n_phases)), float(np.vdot(y, y)))


def _group_phases(phases: np.ndarray, tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rows of ``phases`` (n, T) that agree within ``tol`` everywhere, as (rows, phases)."""
    everyone = np.arange(phases.shape[0])
    # One sampling for all (the usual case) costs two column reductions, no temporaries.
    if phases.strides[0] == 0 or (phases.max(axis=0) - phases.min(axis=0)).max() <= tol:
        return [(everyone, phases[0])]
    remaining = everyone
    groups = []
    while remaining.size:
        rep = phases[remaining[0]]
        close = np.abs(phases[remaining] - rep).max(axis=1) <= tol
        groups.append((remaining[close], rep))
        remaining = remaining[~close]
    return groups


def em_statistics(
    basis: NormalizedGaussianBasis,
    n_dims: int,
    trajectories: Any,
    times: Any,
    n_phases: int | None,
) -> EMStatistics:
    """Group the demonstrations by phase sampling and reduce them to EM's statistics.

    One pass over the data per group gives the raw sums ``Σ y``, ``Σ |y|²`` and
    ``vec(ΦᵀY_i)``; centring and scaling are applied to those sums afterwards (the centre
    c moves ``vec(ΦᵀY_i)`` by ``c ⊗ Φᵀ1``), so the data are never copied to be centred.

    Parameters
    ----------
    basis : NormalizedGaussianBasis
    n_dims : int
        ``D``: every demonstration has shape (T_i, D).
    trajectories : sequence of ndarray, each of shape (T_i, D), or ndarray (N, T, D)
    times : sequence of ndarray, each of shape (T_i,), or ndarray (N, T), or None
    n_phases : int or None
        As :meth:`dkmp.model.promp.ProMP.fit` takes them.

    Returns
    -------
    EMStatistics
        Centred on the demonstrations' mean position and divided by their spread.
    """
    blocks = _demonstration_blocks(trajectories, times, n_dims, n_phases)
    k, d = n_dims * basis.n_basis, n_dims
    n_demos = sum(b.index.size for b in blocks)
    raw: list[_GroupSums] = []
    for block in blocks:
        for members, z in _group_phases(block.phases, PHASE_TOLERANCE):
            whole = members.size == block.index.size
            y = block.values if whole else block.values[members]
            n_g, t_len = y.shape[:2]
            phi = basis(z)  # (T, n)
            # vec(Φᵀ Y_i), dimension-major: one matrix product of the (n_g·D, T) rows.
            proj = (np.swapaxes(y, 1, 2).reshape(-1, t_len) @ phi).reshape(n_g, k)
            raw.append(
                _GroupSums(
                    index=block.index[members],
                    t_len=t_len,
                    phi=phi,
                    # Σ_t y_t = Σ_j (Φᵀ Y)_j: the normalized basis sums to one at every t.
                    sum_y=proj.reshape(n_g, d, -1).sum(axis=(0, 2)),
                    sum_sq=block.sum_sq if whole else float(np.vdot(y, y)),
                    proj=proj,
                )
            )
    count = sum(r.index.size * r.t_len for r in raw)
    centre = sum(r.sum_y for r in raw) / count
    data_var = max(0.0, (sum(r.sum_sq for r in raw) / count - float(centre @ centre)) / d)
    # Constant data carry no scale; keep their units (the priors are then absolute).
    scale = float(np.sqrt(data_var)) if data_var > 0 else 1.0
    proj = np.empty((n_demos, k))
    group = np.empty(n_demos, dtype=np.intp)
    yy = np.empty(len(raw))
    for g, r in enumerate(raw):
        shift = np.outer(centre, r.phi.sum(axis=0)).ravel()  # c ⊗ Φᵀ1
        proj[r.index] = (r.proj - shift) * (1.0 / scale)
        group[r.index] = g
        n_samples = r.index.size * r.t_len
        centred_sq = r.sum_sq - 2.0 * float(centre @ r.sum_y) + n_samples * (centre @ centre)
        yy[g] = centred_sq / scale**2
    return EMStatistics(
        np.stack([r.phi.T @ r.phi for r in raw]),
        proj,
        group,
        np.array([r.index.size for r in raw], dtype=float),
        np.array([r.t_len * d for r in raw], dtype=float),
        yy,
        centre,
        scale,
        data_var,
    )
