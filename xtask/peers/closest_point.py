"""Peer of spatial/closest_point_10k: trimesh.proximity.closest_point on 10 000 queries."""
import json
import sys

import trimesh

from _spatial_queries import load, median_time, queries

mesh = load(sys.argv[1])
q = queries(mesh)[::2]
trimesh.proximity.closest_point(mesh, q[:10])  # build the rtree outside the timing
print(json.dumps({"median_s": median_time(lambda: trimesh.proximity.closest_point(mesh, q), 3)}))
