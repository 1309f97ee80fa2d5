"""Peer of `io/obj_parse_crane0`: trimesh parses one OBJ frame held in memory.

Usage: obj_parse.py <frame.obj>; prints {"median_s": ...} as its last line.
"""
import io, json, statistics, sys, time
import trimesh

data = open(sys.argv[1], "rb").read()
times = []
for _ in range(30):
    t = time.perf_counter()
    m = trimesh.load(io.BytesIO(data), file_type="obj", process=False)
    times.append(time.perf_counter() - t)
assert len(m.vertices) == 10002 and len(m.faces) == 20000
print(json.dumps({"median_s": statistics.median(times)}))
