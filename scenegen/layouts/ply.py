"""PLY point clouds: the vertex element only (what RGB-D Scenes v2's pc/NN.ply holds), read in ascii or
binary of either byte order, written binary little-endian."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..dataset import DatasetError

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
          "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
          "double": "f8", "float64": "f8"}
_NAMES = {np.dtype(v).str[1:]: k for k, v in reversed(list(_TYPES.items()))}


def read_vertices(path: Path | str) -> dict[str, np.ndarray]:
    """{property: (N,) array} of a PLY file's vertex element; DatasetError naming the file when it is not
    a PLY with vertices."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.readline().strip() != b"ply":
                raise DatasetError(f"{path}: not a PLY file")
            encoding, elements = None, []  # elements: [name, count, [(prop, dtype)]]
            while True:
                line = f.readline()
                if not line:
                    raise DatasetError(f"{path}: PLY header has no end_header")
                words = line.decode("ascii", "replace").split()
                if not words or words[0] in ("comment", "obj_info"):
                    continue
                if words[0] == "format":
                    encoding = words[1]
                elif words[0] == "element":
                    elements.append([words[1], int(words[2]), []])
                elif words[0] == "property":
                    if words[1] == "list":
                        if elements and elements[-1][0] == "vertex":
                            raise DatasetError(f"{path}: list properties on vertices are not supported")
                        elements[-1][2].append((words[-1], None))
                    else:
                        elements[-1][2].append((words[2], _TYPES[words[1]]))
                elif words[0] == "end_header":
                    break
            if not elements or elements[0][0] != "vertex":
                raise DatasetError(f"{path}: the PLY's first element is not vertex")
            _, count, props = elements[0]
            if encoding == "ascii":
                rows = np.loadtxt(f, max_rows=count, ndmin=2) if count else np.zeros((0, len(props)))
                if rows.shape != (count, len(props)):
                    raise DatasetError(f"{path}: {rows.shape[0]} vertex rows of {rows.shape[1]} values, the header "
                                       f"says {count} of {len(props)}")
                return {name: rows[:, i].astype(t) for i, (name, t) in enumerate(props)}
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(encoding)
            if order is None:
                raise DatasetError(f"{path}: unknown PLY format {encoding!r}")
            dtype = np.dtype([(name, order + t) for name, t in props])
            buf = f.read(count * dtype.itemsize)
            data = np.frombuffer(buf[:len(buf) - len(buf) % dtype.itemsize], dtype=dtype)
            if len(data) != count:
                raise DatasetError(f"{path}: truncated: {len(data)} of {count} vertices")
            return {name: data[name].astype(data[name].dtype.newbyteorder("=")) for name, _ in props}
    except (OSError, KeyError, IndexError, ValueError) as e:
        if isinstance(e, DatasetError):
            raise
        raise DatasetError(f"{path}: not a readable PLY ({e})") from None


def write_vertices(path: Path | str, fields: dict[str, np.ndarray]) -> None:
    """A binary little-endian PLY of one vertex element with ``fields`` {name: (N,) array}, in order;
    written to a temporary name first."""
    path = Path(path)
    n = len(next(iter(fields.values())))
    dtype = np.dtype([(k, "<" + np.asarray(v).dtype.str[1:]) for k, v in fields.items()])
    data = np.empty(n, dtype=dtype)
    for k, v in fields.items():
        data[k] = v
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {_NAMES[np.asarray(v).dtype.str[1:]]} {k}" for k, v in fields.items()]
    header.append("end_header")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(data.tobytes())
    os.replace(tmp, path)
