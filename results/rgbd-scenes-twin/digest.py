"""Per-folder sha256 of a dataset's file hashes (a `find | sort | xargs sha256sum` list): a short fingerprint
another session's render and convert can be checked against."""
import collections, hashlib, sys
groups = collections.OrderedDict()
for line in open(sys.argv[1]):
    h, path = line.split(None, 1)
    parts = path.strip().lstrip("./").split("/")
    key = "/".join(parts[:2]) if len(parts) > 2 else parts[0]
    groups.setdefault(key, hashlib.sha256()).update(f"{h} {path.strip()}\n".encode())
for k, g in groups.items():
    print(g.hexdigest(), k)
