"""The reference earth mover's distance: POT's exact `ot.emd2` with uniform
weights and Euclidean ground cost (MAQ's WD). Reads {"a": [[...]], "b": [[...]]}
as JSON on stdin, prints {"emd": value}; with "standardize": true it first
standardises both sets with the mean and std of their union, as MAQ does."""
import json
import sys

import numpy as np
import ot


def main():
    request = json.load(sys.stdin)
    a = np.asarray(request["a"], dtype=np.float64)
    b = np.asarray(request["b"], dtype=np.float64)
    if request.get("standardize"):
        union = np.concatenate([a, b])
        mean, std = union.mean(axis=0), union.std(axis=0)
        std[std == 0] = 1.0
        a, b = (a - mean) / std, (b - mean) / std
    cost = ot.dist(a, b, metric="euclidean")
    value = ot.emd2(np.full(len(a), 1 / len(a)), np.full(len(b), 1 / len(b)), cost, numItermax=10_000_000)
    print(json.dumps({"emd": float(value)}))


main()
