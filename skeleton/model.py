"""The skeleton result and its file formats (.npz canonical, .ply, .json), per DESIGN.md."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from vinedata.atomic import atomic_path
from vinedata.errors import VineError
from vinedata.geometry import polyline_length


def edge_clusters(n_nodes: int, edges: np.ndarray) -> np.ndarray:
    """Connected-component id per edge (components numbered 0.. in order of first node)."""
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return np.zeros(0, np.int64)
    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_nodes, n_nodes))
    _, labels = connected_components(g, directed=False)
    # renumber so ids are dense over the components that have edges
    _, dense = np.unique(labels[edges[:, 0]], return_inverse=True)
    return dense.astype(np.int64)


@dataclass(frozen=True)
class Skeleton:
    """Line segments with radii: `edges` index `nodes`; connected segments share nodes.

    nodes (N, 3) float64 metres; edges (M, 2) int64; radius (M,) float64 metres per edge;
    cluster (M,) int64 connected-component id per edge; params: what produced it.
    """

    nodes: np.ndarray
    edges: np.ndarray
    radius: np.ndarray
    cluster: np.ndarray
    params: dict = field(default_factory=dict)

    @classmethod
    def from_graph(cls, nodes, edges, radius, params: dict | None = None) -> "Skeleton":
        """Build a skeleton, computing the cluster of each edge from connectivity."""
        nodes = np.asarray(nodes, np.float64).reshape(-1, 3)
        edges = np.asarray(edges, np.int64).reshape(-1, 2)
        radius = np.broadcast_to(np.asarray(radius, np.float64), (len(edges),)).copy()
        return cls(nodes, edges, radius, edge_clusters(len(nodes), edges), dict(params or {}))

    @classmethod
    def empty(cls, params: dict | None = None) -> "Skeleton":
        return cls.from_graph(np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0), params)

    def __repr__(self) -> str:
        # a summary, not the arrays: printing a skeleton of 10^4 segments should fit a line
        method = self.params.get("method")
        radius = (f"radius {self.radius.min() * 1e3:.1f}-{self.radius.max() * 1e3:.1f} mm"
                  if len(self.radius) else "no radius")
        k = self.n_clusters
        return (f"Skeleton({len(self.nodes)} nodes, {len(self.edges)} edges, "
                f"{k} cluster{'' if k == 1 else 's'}, {self.length_m:.2f} m, {radius}"
                + (f", method {method!r}" if method else "") + ")")

    @property
    def n_clusters(self) -> int:
        return int(len(np.unique(self.cluster))) if len(self.cluster) else 0

    def segment_lengths(self) -> np.ndarray:
        if len(self.edges) == 0:
            return np.zeros(0)
        d = self.nodes[self.edges[:, 1]] - self.nodes[self.edges[:, 0]]
        return np.linalg.norm(d, axis=1)

    @property
    def length_m(self) -> float:
        """Sum of segment lengths: paper §IV-D's "skeleton length" feature."""
        return polyline_length(self.nodes, self.edges)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"nodes": self.nodes, "edges": self.edges, "radius": self.radius,
                "cluster": self.cluster}

    # ---- files ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, overwrite: bool = True) -> Path:
        """Write .npz, .ply or .json by the file's suffix, atomically."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".npz", ".ply", ".json"):
            raise VineError(f"{path}: skeleton output must end in .npz, .ply or .json")
        with atomic_path(path, overwrite=overwrite) as tmp:
            if suffix == ".npz":
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **self.arrays(), params=json.dumps(self.params))
            elif suffix == ".json":
                doc = {k: v.tolist() for k, v in self.arrays().items()}
                doc["params"] = self.params
                tmp.write_text(json.dumps(doc))
            else:
                _write_ply(tmp, self)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Skeleton":
        path = Path(path)
        if not path.exists():
            raise VineError(f"{path}: no such file")
        suffix = path.suffix.lower()
        try:
            if suffix == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    params = json.loads(str(z["params"])) if "params" in z else {}
                    arrs = {k: z[k] for k in ("nodes", "edges", "radius", "cluster")}
            elif suffix == ".json":
                doc = json.loads(path.read_text())
                params = doc.get("params", {})
                arrs = {k: np.asarray(doc[k]) for k in ("nodes", "edges", "radius", "cluster")}
            elif suffix == ".ply":
                arrs, params = _read_ply(path), {}
            else:
                raise VineError(f"{path}: unknown skeleton format {suffix!r}")
        except (KeyError, ValueError, OSError) as e:
            raise VineError(f"{path}: not a readable skeleton file: {e}") from None
        nodes = np.asarray(arrs["nodes"], np.float64).reshape(-1, 3)
        edges = np.asarray(arrs["edges"], np.int64).reshape(-1, 2)
        radius = np.asarray(arrs["radius"], np.float64).reshape(-1)
        if len(radius) != len(edges) or (edges.size and (edges.min() < 0 or edges.max() >= len(nodes))):
            raise VineError(f"{path}: inconsistent skeleton arrays")
        cluster = arrs.get("cluster")
        cluster = edge_clusters(len(nodes), edges) if cluster is None else np.asarray(cluster, np.int64)
        return cls(nodes, edges, radius, cluster, params)


# The PLY layout of DESIGN.md: `vertex` (x, y, z) and `edge` (vertex1, vertex2, radius), plus
# the edge's cluster; binary little-endian, as written since the first release.
_VERTEX = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
_EDGE = [("vertex1", "<i4"), ("vertex2", "<i4"), ("radius", "<f8"), ("cluster", "<i4")]


def _write_ply(path: Path, sk: Skeleton) -> None:
    from plyfile import PlyData, PlyElement

    vertex = np.zeros(len(sk.nodes), _VERTEX)
    for j, (name, _) in enumerate(_VERTEX):
        vertex[name] = sk.nodes[:, j]
    edge = np.zeros(len(sk.edges), _EDGE)
    if len(sk.edges):
        edge["vertex1"], edge["vertex2"] = sk.edges[:, 0], sk.edges[:, 1]
        edge["radius"], edge["cluster"] = sk.radius, sk.cluster
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(edge, "edge")],
            text=False, byte_order="<").write(str(path))


def _read_ply(path: Path) -> dict[str, np.ndarray]:
    """The graph of a skeleton PLY (binary or ASCII); `cluster` absent when the file has none."""
    from plyfile import PlyData, PlyParseError

    try:
        ply = PlyData.read(str(path))
    except PlyParseError as e:
        raise ValueError(f"not a PLY file ({e})") from None
    names = [el.name for el in ply.elements]
    if "vertex" not in names or "edge" not in names:
        raise ValueError(f"a skeleton PLY needs vertex and edge elements (has {', '.join(names)})")
    v, e = ply["vertex"].data, ply["edge"].data
    out = {"nodes": np.stack([np.asarray(v[k], np.float64) for k in ("x", "y", "z")], axis=1),
           "edges": np.stack([np.asarray(e[k], np.int64) for k in ("vertex1", "vertex2")], axis=1),
           "radius": np.asarray(e["radius"], np.float64)}
    if "cluster" in e.dtype.names:
        out["cluster"] = np.asarray(e["cluster"], np.int64)
    return out
