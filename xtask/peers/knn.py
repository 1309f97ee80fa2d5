"""Peer of spatial/knn_20k_k10: scipy cKDTree.query(k=10, workers=2) over the vertices."""
import json
import sys

import numpy as np
from scipy.spatial import cKDTree

from _spatial_queries import load, median_time, queries

mesh = load(sys.argv[1])
q = queries(mesh)
tree = cKDTree(np.asarray(mesh.vertices))
print(json.dumps({"median_s": median_time(lambda: tree.query(q, k=10, workers=2))}))
