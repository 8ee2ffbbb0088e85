"""The Taubin steps and the tangential relaxation of a multi-label surface.

Both are one compiled pass per step where numba is available (serial: on passes of
about half a millisecond two threads cost 1.7x the CPU for a few percent of wall
time), with NumPy loops that give the same numbers.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.multilabel.classes import CURVE, INTERFACE, _curve_ends


def _taubin_steps(x, lap, lam, mu, iterations, *, anchor=None, to_voxels=None, half=0.0, backend="auto"):
    """``iterations`` times ``x += lam * (L x)`` then ``x += mu * (L x)``; a new array
    (compiled where numba is available, the same numbers as the scipy products).

    With ``half`` > 0, after every step each vertex is kept in the box of half-width
    ``half`` voxels around its ``anchor`` position ((n, 3) world mm; the box is taken in
    voxel coordinates, ``to_voxels`` the inverse of the affine's 3 x 3 part): a vertex
    that left it is put on it, its displacement clipped axis by axis in voxel units.
    """
    held = half > 0 and anchor is not None
    if iterations and backend != "numpy":
        from meshsmooth.multilabel._kernels.steps import taubin_steps

        csr = lap.tocsr()
        out = taubin_steps(
            x,
            csr.indptr,
            csr.indices,
            csr.data,
            lam,
            mu,
            iterations,
            anchor=anchor,
            to_voxels=to_voxels,
            half=half if held else 0.0,
        )
        if out is not None:
            return out
    x = x.copy()
    to_world = np.linalg.inv(to_voxels) if held else None
    for _ in range(int(iterations)):
        for f in (lam, mu):
            x += f * (lap @ x)
            if held:
                v = (x - anchor) @ to_voxels.T
                out = (np.abs(v) > half).any(axis=1)
                x[out] = anchor[out] + np.clip(v[out], -half, half) @ to_world.T
    return x


def _relax_tangentially(
    x, lap, faces, face_labels, kinds, junction_edges, *, iterations=5, step=0.5, ends=None, backend="auto"
):
    """Move vertices within their surface (or along their curve) to even out triangles.

    Each interface vertex moves toward the area-weighted mean of the centroids of
    its faces, projected on its tangent plane: the area-weighted centroid evens out
    triangle areas and angles where the vertex's valence is irregular (next to
    junction curves), where the umbrella's neighbour average leaves thin wedges
    (BraTS pat0002's enhancing label: mean aspect ratio 1.151 against 1.192 with the
    umbrella). Normals of interface
    vertices come from faces oriented out of their smaller label, so both windings of
    one interface agree. Curve vertices move along the chord of their two curve
    neighbours (``ends``, from :func:`_curve_ends`) by the umbrella ``lap``'s
    displacement; corners stay.
    """
    from meshsmooth.multilabel._kernels.steps import normals_and_centroids, relax_steps

    f = faces.copy()
    flip = face_labels[:, 0] > face_labels[:, 1]
    f[flip] = f[flip][:, ::-1]
    n = len(x)
    if ends is None:
        ends = _curve_ends(kinds, junction_edges, n)
    lap = lap.tocsr()
    if backend != "numpy":
        out = relax_steps(x, lap.indptr, lap.indices, lap.data, f, kinds, ends, int(iterations), float(step))
        if out is not None:
            return out
    curve = np.flatnonzero((kinds == CURVE) & (ends[:, 1] >= 0))
    iface = kinds == INTERFACE
    x = x.copy()
    for _ in range(int(iterations)):
        vn, cs, ws = normals_and_centroids(x, f, backend="numpy")
        vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
        dt = np.zeros_like(x)
        ok = iface & (ws > 0)
        di = cs[ok] / ws[ok, None] - x[ok]
        dt[ok] = di - np.einsum("ij,ij->i", di, vn[ok])[:, None] * vn[ok]
        d = lap[curve] @ x
        t = x[ends[curve, 1]] - x[ends[curve, 0]]
        t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
        dt[curve] = np.einsum("ij,ij->i", d, t)[:, None] * t
        x += step * dt
    return x
