"""Generators of small label maps shared by tests and tools (``tools/fuzz_campaign.py``)."""

import numpy as np


def noisy_labels(seed):
    """The multi-label fuzz campaign's maps (seed-reproducible): uniform label noise,
    blurred-field argmax with 5 % specks, or overlapping boxes, 2-13 voxels a side and
    1-5 labels; odd seeds get a random rotation, scaling, mirroring and shift."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    kind = seed % 3
    shape = tuple(int(v) for v in rng.integers(2, 14, 3))
    nl = int(rng.integers(1, 6))
    if kind == 0:
        lab = rng.integers(0, nl + 1, size=shape)
        lab[rng.random(shape) < rng.random()] = 0
    elif kind == 1:
        f = [gaussian_filter(rng.normal(size=shape), rng.uniform(0.5, 2)) for _ in range(nl + 1)]
        lab = np.argmax(f, axis=0)
        sp = rng.random(shape) < 0.05
        lab[sp] = rng.integers(0, nl + 1, size=int(sp.sum()))
    else:
        lab = np.zeros(shape, int)
        for _ in range(int(rng.integers(1, 6))):
            lo = [int(rng.integers(0, v)) for v in shape]
            hi = [int(rng.integers(a + 1, v + 1)) for a, v in zip(lo, shape)]
            lab[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = rng.integers(0, nl + 1)
    aff = np.eye(4)
    if seed % 2:
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        aff[:3, :3] = (q * np.sign(np.diag(r))) @ np.diag(rng.uniform(0.3, 3, 3) * rng.choice([-1, 1], 3))
        aff[:3, 3] = rng.uniform(-200, 200, 3)
    return lab.astype(np.int16), aff
