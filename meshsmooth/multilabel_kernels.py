"""Compiled loops of the multi-label smoothing (numba), with NumPy fallbacks.

Each kernel has a NumPy twin that gives the same numbers to rounding; the
NumPy versions run where numba does not import. Inputs are float64 / int64
arrays; nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

__all__ = ["component_volumes", "vertex_normals", "slot_gradients", "HAVE_NUMBA"]

try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    HAVE_NUMBA = False


def _component_volumes_numpy(v, faces, face_component, n_components):
    p0, p1, p2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    det = (p0[:, 0] * (p1[:, 1] * p2[:, 2] - p1[:, 2] * p2[:, 1])
           + p0[:, 1] * (p1[:, 2] * p2[:, 0] - p1[:, 0] * p2[:, 2])
           + p0[:, 2] * (p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0])) / 6.0
    vol = np.zeros(n_components)
    for side, sign in ((0, 1.0), (1, -1.0)):
        c = face_component[:, side]
        ok = c >= 0
        vol += sign * np.bincount(c[ok], weights=det[ok], minlength=n_components)
    return vol


def _vertex_normals_numpy(v, faces):
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    n = len(v)
    out = np.stack([np.bincount(faces.ravel(), weights=np.repeat(fn[:, k], 3), minlength=n)
                    for k in range(3)], axis=1)
    return out


def _slot_gradients_numpy(v, faces, slot_fsc, n_slots):
    p0, p1, p2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    g = np.stack([np.cross(p1, p2), np.cross(p2, p0), np.cross(p0, p1)], axis=1) / 6.0
    out = np.zeros((n_slots, 3))
    for side, sign in ((0, 1.0), (1, -1.0)):
        s = slot_fsc[:, side, :]
        ok = s >= 0
        for k in range(3):
            out[:, k] += sign * np.bincount(s[ok], weights=g[..., k][ok], minlength=n_slots)
    return out


if HAVE_NUMBA:
    @numba.njit(cache=True)
    def _slot_gradients_numba(v, faces, slot_fsc, n_slots):  # pragma: no cover
        out = np.zeros((n_slots, 3))
        for f in range(faces.shape[0]):
            for c in range(3):
                a = faces[f, (c + 1) % 3]
                b = faces[f, (c + 2) % 3]
                gx = (v[a, 1] * v[b, 2] - v[a, 2] * v[b, 1]) / 6.0
                gy = (v[a, 2] * v[b, 0] - v[a, 0] * v[b, 2]) / 6.0
                gz = (v[a, 0] * v[b, 1] - v[a, 1] * v[b, 0]) / 6.0
                s0 = slot_fsc[f, 0, c]
                if s0 >= 0:
                    out[s0, 0] += gx
                    out[s0, 1] += gy
                    out[s0, 2] += gz
                s1 = slot_fsc[f, 1, c]
                if s1 >= 0:
                    out[s1, 0] -= gx
                    out[s1, 1] -= gy
                    out[s1, 2] -= gz
        return out

    @numba.njit(cache=True)
    def _component_volumes_numba(v, faces, face_component, n_components):  # pragma: no cover
        vol = np.zeros(n_components)
        for f in range(faces.shape[0]):
            i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
            det = (v[i, 0] * (v[j, 1] * v[k, 2] - v[j, 2] * v[k, 1])
                   + v[i, 1] * (v[j, 2] * v[k, 0] - v[j, 0] * v[k, 2])
                   + v[i, 2] * (v[j, 0] * v[k, 1] - v[j, 1] * v[k, 0])) / 6.0
            c0 = face_component[f, 0]
            c1 = face_component[f, 1]
            if c0 >= 0:
                vol[c0] += det
            if c1 >= 0:
                vol[c1] -= det
        return vol

    @numba.njit(cache=True)
    def _vertex_normals_numba(v, faces):  # pragma: no cover
        out = np.zeros(v.shape)
        for f in range(faces.shape[0]):
            i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
            ax, ay, az = v[j, 0] - v[i, 0], v[j, 1] - v[i, 1], v[j, 2] - v[i, 2]
            bx, by, bz = v[k, 0] - v[i, 0], v[k, 1] - v[i, 1], v[k, 2] - v[i, 2]
            nx = ay * bz - az * by
            ny = az * bx - ax * bz
            nz = ax * by - ay * bx
            for q in (i, j, k):
                out[q, 0] += nx
                out[q, 1] += ny
                out[q, 2] += nz
        return out


def component_volumes(v, faces, face_component, n_components, *, backend="auto"):
    """Signed volume per component (faces count + for side 0, - for side 1), mm^3.

    ``v`` should already be centred near the origin (see ``multilabel_volume``).
    """
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        return _component_volumes_numba(np.ascontiguousarray(v, np.float64),
                                        np.ascontiguousarray(faces, np.int64),
                                        np.ascontiguousarray(face_component, np.int64),
                                        int(n_components))
    return _component_volumes_numpy(v, faces, face_component, int(n_components))


def vertex_normals(v, faces, *, backend="auto"):
    """Unnormalised area-weighted vertex normals (sum of face cross products), (n, 3)."""
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        return _vertex_normals_numba(np.ascontiguousarray(v, np.float64),
                                     np.ascontiguousarray(faces, np.int64))
    return _vertex_normals_numpy(v, faces)


def slot_gradients(v, faces, slot_fsc, n_slots, *, backend="auto"):
    """Volume gradient per (component, vertex) slot, (slots, 3) mm^2.

    ``slot_fsc[f, side, corner]`` is the slot of corner ``corner`` of face ``f`` for
    the component on ``side`` (-1 for none); side 0 counts +, side 1 counts -.
    """
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        return _slot_gradients_numba(np.ascontiguousarray(v, np.float64),
                                     np.ascontiguousarray(faces, np.int64),
                                     np.ascontiguousarray(slot_fsc, np.int64), int(n_slots))
    return _slot_gradients_numpy(v, faces, slot_fsc, int(n_slots))
