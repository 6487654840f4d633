"""Sparse-graph helpers the steps share: adjacency from an edge list and back, node compaction."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix

# scipy's sparse graphs treat a stored 0 as "no edge", so zero lengths are nudged up.
EPS = 1e-9


def symmetric(edges: np.ndarray, w: np.ndarray, n: int) -> csr_matrix:
    """Symmetric (n, n) adjacency holding weight w[i] at both (u, v) and (v, u) of edge i."""
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    return coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n, n)).tocsr()


def upper_edges(adj: csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Each undirected edge of a symmetric adjacency once (u < v), with its weight."""
    c = adj.tocoo()
    m = c.row < c.col
    return np.stack([c.row[m], c.col[m]], 1).astype(np.int64), c.data[m]


def edge_lengths(nodes: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Euclidean length of each edge, nudged off zero (a stored 0 is no edge)."""
    return np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1) + EPS


def compact(nodes: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nodes some edge uses, and the edges renumbered onto them."""
    used, inv = np.unique(edges.ravel(), return_inverse=True)
    return nodes[used], inv.reshape(-1, 2)
