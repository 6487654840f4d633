"""Skeleton files: the PLY layout (plyfile), skeletons files (one reader), the one skeleton length."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from skeleton.model import Skeleton
from vinedata import format as F
from vinedata.errors import FormatError, VineError
from vinedata.geometry import polyline_length


def triangle_and_stick() -> Skeleton:
    """A 3-4-5 right triangle (12 m of segments) and a separate 2 m stick: 14 m, 2 clusters."""
    nodes = [[0, 0, 0], [3, 0, 0], [3, 4, 0], [10, 0, 0], [10, 0, 2]]
    return Skeleton.from_graph(nodes, [[0, 1], [1, 2], [2, 0], [3, 4]],
                               [0.01, 0.02, 0.03, 0.004], params={"constructed": True})


def test_one_skeleton_length_on_a_constructed_graph():
    sk = triangle_and_stick()
    assert sk.length_m == 14.0
    assert polyline_length(sk.nodes, sk.edges) == 14.0
    assert sk.segment_lengths().tolist() == [3.0, 4.0, 5.0, 2.0]
    assert Skeleton.empty().length_m == 0.0
    assert sk.cluster.tolist() == [0, 0, 0, 1]


def test_repr_is_a_short_summary():
    sk = triangle_and_stick()
    assert repr(sk) == "Skeleton(5 nodes, 4 edges, 2 clusters, 14.00 m, radius 4.0-30.0 mm)"
    big = Skeleton.from_graph(np.random.default_rng(0).random((5000, 3)),
                              np.c_[np.arange(4999), np.arange(1, 5000)], 0.005,
                              params={"method": "graph"})
    assert len(repr(big)) < 120 and repr(big).endswith("1 cluster, " + f"{big.length_m:.2f}"
                                                        " m, radius 5.0-5.0 mm, method 'graph')")
    assert str(Skeleton.empty()) == "Skeleton(0 nodes, 0 edges, 0 clusters, 0.00 m, no radius)"


def test_ply_round_trip_and_layout(tmp_path):
    from plyfile import PlyData

    sk = triangle_and_stick()
    path = sk.save(tmp_path / "s.ply")
    ply = PlyData.read(str(path))
    # DESIGN.md: vertex (x, y, z); edge (vertex1, vertex2, radius), plus the edge's cluster
    assert [e.name for e in ply.elements] == ["vertex", "edge"]
    assert [p.name for p in ply["vertex"].properties] == ["x", "y", "z"]
    assert [p.name for p in ply["edge"].properties] == ["vertex1", "vertex2", "radius", "cluster"]
    assert not ply.text and ply.byte_order == "<"
    assert ply["edge"]["radius"].tolist() == [0.01, 0.02, 0.03, 0.004]
    back = Skeleton.load(path)
    np.testing.assert_array_equal(back.nodes, sk.nodes)  # doubles: exact
    np.testing.assert_array_equal(back.edges, sk.edges)
    np.testing.assert_array_equal(back.radius, sk.radius)
    np.testing.assert_array_equal(back.cluster, sk.cluster)
    assert back.edges.dtype == np.int64 and back.length_m == 14.0
    # an empty skeleton round-trips too
    empty = Skeleton.load(Skeleton.empty().save(tmp_path / "e.ply"))
    assert empty.nodes.shape == (0, 3) and empty.edges.shape == (0, 2)


def test_ply_from_another_tool(tmp_path):
    """An ASCII PLY without clusters reads, clusters from connectivity; a point cloud does not."""
    from plyfile import PlyData, PlyElement

    v = np.array([(0, 0, 0), (1, 0, 0), (5, 0, 0), (5, 1, 0)],
                 dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    e = np.array([(0, 1, 0.01), (2, 3, 0.02)],
                 dtype=[("vertex1", "i4"), ("vertex2", "i4"), ("radius", "f4")])
    path = tmp_path / "a.ply"
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(e, "edge")],
            text=True).write(str(path))
    sk = Skeleton.load(path)
    assert sk.cluster.tolist() == [0, 1] and sk.length_m == pytest.approx(2.0)
    cloud = tmp_path / "cloud.ply"
    PlyData([PlyElement.describe(v, "vertex")]).write(str(cloud))
    with pytest.raises(VineError, match="vertex and edge"):
        Skeleton.load(cloud)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"not a ply at all\n")
    with pytest.raises(VineError, match="junk.ply: not a readable skeleton file"):
        Skeleton.load(junk)


def test_skeletons_file_reader(tmp_path):
    from skeleton.io import (load_batch_skeleton, open_skeletons, read_skeleton_arrays,
                             skeleton_methods, write_skeleton_group)
    from skeleton.vigor.features import skeleton_length_of

    path = tmp_path / "sk.h5"
    sk = triangle_and_stick()
    with h5py.File(path, "w") as f:
        f.attrs[F.A_FORMAT], f.attrs[F.A_VERSION] = F.FORMAT, F.VERSION
        f.attrs[F.A_KIND] = F.KIND_SKELETONS
        write_skeleton_group(f, "scan000", "graph", sk)
    assert skeleton_methods(path) == {"scan000": ["graph"]}
    back = load_batch_skeleton(path, "scan000", "graph")
    np.testing.assert_array_equal(back.nodes, sk.nodes)
    assert back.params == {"constructed": True}
    # the vigor feature reads the same length
    assert skeleton_length_of(np.zeros((0, 3)), "scan000", path) == 14.0
    with open_skeletons(path) as f:
        with pytest.raises(VineError, match="no skeleton of method 'laplacian' \\(has graph\\)"):
            read_skeleton_arrays(f, "scan000", "laplacian")
        with pytest.raises(VineError, match="no scan 'scan009'"):
            read_skeleton_arrays(f, "scan009", "graph")
    with h5py.File(path, "a") as f:
        del f[F.skeleton_path("scan000", "graph", "radius")]
        f[F.skeleton_path("scan000", "graph", "radius")] = np.zeros(3)  # 4 edges
    with open_skeletons(path) as f, pytest.raises(FormatError, match="inconsistent"):
        read_skeleton_arrays(f, "scan000", "graph")
    other = tmp_path / "c.h5"
    with h5py.File(other, "w") as f:
        f.attrs[F.A_FORMAT], f.attrs[F.A_VERSION] = F.FORMAT, F.VERSION
        f.attrs[F.A_KIND] = F.KIND_CLOUDS
    with pytest.raises(VineError, match="vine skeleton batch"):
        open_skeletons(other)
