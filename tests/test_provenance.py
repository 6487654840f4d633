"""One provenance check for every pairing of a derived file with a dataset, and one
overwrite rule for commands with several outputs."""

import shutil

import h5py
import pytest

from vinedata import format as F
from vinedata.atomic import check_outputs, sha256_file
from vinedata.errors import VineError
from vinedata.provenance import check_derived_of, recorded_dataset
from vinedata.testing import write_tiny_dataset


def _derived(path, kind, dataset):
    with h5py.File(path, "w") as f:
        f.attrs[F.A_FORMAT], f.attrs[F.A_VERSION], f.attrs[F.A_KIND] = F.FORMAT, F.VERSION, kind
        f.attrs[F.A_DATASET], f.attrs[F.A_DATASET_SHA256] = str(dataset), sha256_file(dataset)
    return str(path)


@pytest.fixture(scope="module")
def two_datasets(tmp_path_factory):
    d = tmp_path_factory.mktemp("prov")
    a = write_tiny_dataset(d / "a.h5", n_scans=2)
    b = write_tiny_dataset(d / "b.h5", n_scans=3)  # same scan ids scan000, scan001
    return a, b, d


@pytest.mark.parametrize("kind, words", [(F.KIND_MASKS, "masks were predicted for"),
                                         (F.KIND_CLOUDS, "clouds were built from"),
                                         (F.KIND_SKELETONS, "skeletons were computed from"),
                                         (F.KIND_PRUNING_WEIGHT, "the export was made from")])
def test_a_file_of_another_dataset_is_refused_with_its_kind_named(two_datasets, kind, words):
    a, b, d = two_datasets
    derived = _derived(d / f"{kind}.h5", kind, a)
    check_derived_of(derived, a)  # its own dataset: accepted
    with pytest.raises(VineError, match=f"{words} a different dataset"):
        check_derived_of(derived, b)
    assert recorded_dataset(derived)[0] == kind


def test_a_moved_copy_of_the_dataset_is_accepted_by_its_checksum(two_datasets):
    a, _, d = two_datasets
    derived = _derived(d / "m.h5", F.KIND_MASKS, a)
    moved = shutil.copy(a, d / "moved.h5")
    check_derived_of(derived, moved)  # other path, same bytes
    check_derived_of(derived, moved, dataset_sha256=sha256_file(a))


def test_check_outputs_refuses_any_existing_output(tmp_path):
    names = [tmp_path / "fig.png", tmp_path / "table.csv"]
    assert check_outputs(names) == names
    names[1].write_text("old")
    with pytest.raises(VineError, match="table.csv exists; pass --overwrite"):
        check_outputs(names)
    assert check_outputs(names, overwrite=True) == names
