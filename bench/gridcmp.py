#!/usr/bin/env python3
"""Compares two value grids of the same shape by their zero-superlevel sets.

    python3 bench/gridcmp.py REFERENCE.npy CANDIDATE.npy

A value >= 0 is inside the set. The reference's zero level is the set of grid points whose sign
differs from that of a neighbour along one axis; every point's distance to it, in cells, is the
Euclidean distance transform of that set. Printed as one JSON line:

- `points`: grid points;
- `sign_agreement`: share of points where both grids have the same sign;
- `near_agreement`: the same share among the points within 3 cells of the reference's zero level
  (null when the reference has no zero level);
- `max_disagree_cells`: the largest distance, in cells, from a point where the signs differ to the
  reference's zero level (0 when every disagreement sits on it; 0 when there is none);
- `safe_fraction_ref`, `safe_fraction_cand`: share of points inside each set.

Exit code 1, with `{"error": ...}`, when the shapes differ or the candidate has a NaN or an
infinity. Needs numpy and scipy. `bench/hj_compare.py` imports `compare` and `zero_level_distance`.
"""
import json
import sys

import numpy as np
from scipy import ndimage

NEAR_CELLS = 3


def zero_level_distance(values):
    """Distance in cells from every point to the zero level of `values` (inf where it has none)."""
    inside = values >= 0
    edge = np.zeros(inside.shape, dtype=bool)
    for axis in range(values.ndim):
        changes = np.diff(inside.astype(np.int8), axis=axis) != 0
        lower = [slice(None)] * values.ndim
        upper = [slice(None)] * values.ndim
        lower[axis] = slice(0, -1)
        upper[axis] = slice(1, None)
        edge[tuple(lower)] |= changes
        edge[tuple(upper)] |= changes
    if not edge.any():
        return np.full(values.shape, np.inf)
    return ndimage.distance_transform_edt(~edge)


def compare(reference, candidate):
    """The agreement of two grids (arrays of one shape) as a dict; raises ValueError on bad input."""
    ref = np.asarray(reference, dtype=np.float64)
    cand = np.asarray(candidate, dtype=np.float64)
    if ref.shape != cand.shape:
        raise ValueError(f"shape {cand.shape} differs from the reference's {ref.shape}")
    if not np.all(np.isfinite(cand)):
        raise ValueError("the candidate has non-finite values")
    ref_in, cand_in = ref >= 0, cand >= 0
    distance = zero_level_distance(ref)
    near = distance <= NEAR_CELLS
    differ = ref_in != cand_in
    return {
        "points": int(ref.size),
        "sign_agreement": float(1.0 - differ.mean()),
        "near_agreement": float(1.0 - differ[near].mean()) if near.any() else None,
        "max_disagree_cells": float(distance[differ].max()) if differ.any() else 0.0,
        "safe_fraction_ref": float(ref_in.mean()),
        "safe_fraction_cand": float(cand_in.mean()),
    }


def main(argv):
    if len(argv) != 3:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    try:
        result = compare(np.load(argv[1]), np.load(argv[2]))
    except ValueError as e:
        print(json.dumps({"error": str(e)}))
        return 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
