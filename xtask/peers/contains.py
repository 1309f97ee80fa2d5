"""Peer of spatial/contains_10k: trimesh Trimesh.contains on 10 000 points."""
import json
import sys

from _spatial_queries import load, median_time, queries

mesh = load(sys.argv[1])
q = queries(mesh)[::2]
mesh.contains(q[:10])  # build the ray intersector outside the timing
print(json.dumps({"median_s": median_time(lambda: mesh.contains(q), 3)}))
