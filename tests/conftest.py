"""Shared fixtures. Fixtures are generated, never stored."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def tiny_h5(tmp_path_factory):
    """Two constructed scans (plane at 1 m, a cane stripe) in a valid dataset file."""
    from vinedata.testing import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "tiny.h5", n_scans=2)


@pytest.fixture(scope="session")
def synth_h5(tmp_path_factory):
    """Two synthetic scans (preset `test`, seed 0) with full ground truth."""
    from vinedata.synth import synthesize

    return str(synthesize(tmp_path_factory.mktemp("synth") / "synth.h5", n_scans=2, seed=0,
                          preset="test"))


@pytest.fixture
def small_fs(tmp_path):
    """A 1 MiB tmpfs for full-disk tests. Mounting needs root: CI and `make test` run as root,
    so these tests run there; elsewhere the skip reason says what the mount answered."""
    import subprocess
    import uuid

    mnt = tmp_path / f"fs-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                       capture_output=True)
    if r.returncode != 0:
        why = r.stderr.decode(errors="replace").strip() or f"exit {r.returncode}"
        pytest.skip(f"full-disk test needs a 1 MiB tmpfs, and mount (needs root) said: {why}")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)
