"""Peer of `io/sequence_crane`: trimesh loads every OBJ frame of a folder in order.

Usage: sequence_stream.py <folder>; prints {"median_s": ...} as its last line.
"""
import json, os, statistics, sys, time
import trimesh

folder = sys.argv[1]
times = []
for _ in range(3):
    t = time.perf_counter()
    files = sorted(f for f in os.listdir(folder) if f.endswith(".obj"))
    n = 0
    for f in files:
        m = trimesh.load(os.path.join(folder, f), process=False)
        n += len(m.vertices)
    times.append(time.perf_counter() - t)
print(json.dumps({"median_s": statistics.median(times)}))
