"""Seconds per call of the Python references on the inputs given as JSON on stdin:
{"pairs": [[a, b], ...], "emd_pairs": [[a, b], ...], "demo_emd_pairs": [...] (optional),
"repeats": R}. fastdtw(a, b, radius=1, dist=euclidean) on `pairs`; for each EMD
list, POT as MAQ calls it: ot.dist(a, b, metric="euclidean") then ot.emd2 with
uniform weights (and, apart, ot.emd2 alone on a precomputed cost matrix); the
demo list's figures are prefixed "demo_". Prints the seconds as JSON."""
import json
import sys
import time

import numpy as np
import ot
from fastdtw import fastdtw
from scipy.spatial.distance import euclidean

request = json.load(sys.stdin)
repeats = request["repeats"]
pairs = [(np.array(a), np.array(b)) for a, b in request["pairs"]]
start = time.perf_counter()
for _ in range(repeats):
    for a, b in pairs:
        fastdtw(a, b, radius=1, dist=euclidean)
out = {"fastdtw_s": (time.perf_counter() - start) / (repeats * len(pairs))}



def time_emd(emd_pairs):
    values = []
    start = time.perf_counter()
    for _ in range(repeats):
        values = []
        for a, b in emd_pairs:
            cost = ot.dist(a, b, metric="euclidean")
            values.append(ot.emd2(np.full(len(a), 1 / len(a)), np.full(len(b), 1 / len(b)), cost, numItermax=10_000_000))
    figures = {"emd_s": (time.perf_counter() - start) / (repeats * len(emd_pairs))}
    figures["emd_values"] = [float(v) for v in values]
    costs = [ot.dist(a, b, metric="euclidean") for a, b in emd_pairs]
    start = time.perf_counter()
    for _ in range(repeats):
        for (a, b), cost in zip(emd_pairs, costs):
            ot.emd2(np.full(len(a), 1 / len(a)), np.full(len(b), 1 / len(b)), cost, numItermax=10_000_000)
    figures["emd2_only_s"] = (time.perf_counter() - start) / (repeats * len(emd_pairs))
    return figures


for key, prefix in (("emd_pairs", ""), ("demo_emd_pairs", "demo_")):
    emd_pairs = [(np.array(a), np.array(b)) for a, b in request.get(key, [])]
    if emd_pairs:
        out.update({prefix + name: v for name, v in time_emd(emd_pairs).items()})
print(json.dumps(out))
