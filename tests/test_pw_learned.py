"""Field pruning weights in the generator, and the learned pruning-weight predictors: known
answers on constructed vines, the same splits as the linear model, the CLI and bad input."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.testing import PRED_CANE_PIXELS, write_vine_files


# ---- field weights ---------------------------------------------------------------------------
def _tube(points, r, age=1, vine=0, parent=None, cane_id=1):
    from vinedata.synth.growth import Tube

    pts = np.asarray(points, float)
    return Tube(pts, np.full(len(pts), r), F.CANE if age == 1 else F.CORDON, age, cane_id, vine,
                np.zeros(3), parent=parent)


def _line(x0, x1, z=1.7, n=11):
    return np.stack([np.linspace(x0, x1, n), np.zeros(n), np.full(n, z)], axis=1)


def _params(**kw):
    from vinedata.synth import preset_params

    base = dict(weight_noise_rel=0.0, weight_noise_kg=0.0, density_cv=0.0, misassign_prob=0.0)
    return preset_params("test", **{**base, **kw})


def test_cone_volume_whole_and_partial():
    from vinedata.synth.weights import cone_volume_m3

    pts = _line(0.0, 1.0)
    r = np.full(len(pts), 0.01)
    assert cone_volume_m3(pts, r) == pytest.approx(math.pi * 1e-4)
    # 0.25 m of a 1 m cylinder, cut between two of its points
    assert cone_volume_m3(pts, r, 0.25) == pytest.approx(math.pi * 1e-4 * 0.25)
    # a cone from r=0.02 to 0: a third of the cylinder
    cone = np.linspace(0.02, 0.0, len(pts))
    assert cone_volume_m3(pts, cone) == pytest.approx(math.pi * 4e-4 / 3)


def test_weight_models_on_constructed_vine():
    from vinedata.synth.weights import cone_volume_m3, measured_weight

    r = 0.005
    cordon = _tube(_line(-1.0, 1.0), 0.02, age=4)
    canes = [_tube(_line(0.1 * k, 0.1 * k + 0.8, z=1.7 + 0.01 * k), r, parent=(0, 5),
                   cane_id=2 + k) for k in range(4)]
    neighbour = _tube(_line(2.4, 1.0), r, vine=1, cane_id=9)  # reaches past x = 1.2
    tubes = [cordon, *canes, neighbour]
    rng = np.random.default_rng(0)
    v_cane = math.pi * r * r * 0.8
    rho = 950.0
    w, rec = measured_weight(tubes, 2.4, rng, _params(weight_model="volume"))
    assert w == pytest.approx(rho * 4 * v_cane) and rec["pruned_mass_kg"] == pytest.approx(w)
    # spur pruning keeps 2 nodes (0.2 m) of every cane: 0.6 m of each is weighed
    w, rec = measured_weight(tubes, 2.4, rng, _params(retain_rule="spur"))
    assert rec["kept_nodes"] == 8
    assert w == pytest.approx(rho * 4 * math.pi * r * r * 0.6)
    # balanced: 30 nodes wanted, 4 canes x 5 nodes (0.5 m each) is all there is
    w, rec = measured_weight(tubes, 2.4, rng, _params(retain_rule="balanced"))
    assert rec["kept_nodes"] == 20
    assert w == pytest.approx(rho * 4 * math.pi * r * r * 0.3)
    # nothing kept; the neighbour's cane crosses into this vine and is always weighed with
    # it; no cane of this vine reaches x = 1.2, so none leaves
    w, rec = measured_weight(tubes, 2.4, rng, _params(retain_rule="none", misassign_prob=1.0))
    assert rec["misassigned_out_kg"] == 0.0
    assert rec["misassigned_in_kg"] == pytest.approx(rho * cone_volume_m3(neighbour.points,
                                                                          neighbour.radius))
    assert w == pytest.approx(rho * 4 * v_cane + rec["misassigned_in_kg"])
    # density spread: the same vine weighs differently, by the recorded density
    w1, rec1 = measured_weight(tubes, 2.4, np.random.default_rng(1),
                               _params(retain_rule="none", density_cv=0.2))
    assert rec1["wood_density_kg_m3"] != rho
    assert w1 == pytest.approx(rec1["wood_density_kg_m3"] * 4 * v_cane)


def test_balanced_rule_reaches_its_fixed_point():
    """Many heavy canes: nodes = 30 + 10 (prunings in lb - 1), prunings after the nodes."""
    from vinedata.pruning import KG_PER_LB as LB_KG
    from vinedata.synth.weights import measured_weight

    r = 0.008
    tubes = [_tube(_line(-1.0, 1.0), 0.02, age=4)]
    tubes += [_tube(_line(-0.5, 0.5, z=1.7 + 0.01 * k), r + 1e-5 * k, parent=(0, 5),
                    cane_id=2 + k) for k in range(40)]
    w, rec = measured_weight(tubes, 2.4, np.random.default_rng(0), _params())
    nodes = rec["kept_nodes"]
    assert nodes == 30 + round(10 * (w / LB_KG - 1))
    # on the thickest canes (the last ones built), 5 nodes (0.5 m) each, the last one partly
    full, part = divmod(nodes, 5)
    radii = r + 1e-5 * np.arange(40)[::-1]
    kept = np.sum(math.pi * radii[:full] ** 2 * 0.5) + math.pi * radii[full] ** 2 * 0.1 * part
    assert rec["kept_mass_kg"] == pytest.approx(950 * kept)
    # the fewest nodes: one node fewer is less than its own (heavier) prunings ask for
    heavier = w + 950 * math.pi * radii[full] ** 2 * 0.1
    assert 30 + round(10 * (heavier / LB_KG - 1)) > nodes - 1


def test_field_weights_leave_the_images_alone():
    from vinedata.synth import generate_scan

    a = generate_scan(3, 11, "test", weight_model="volume")
    b = generate_scan(3, 11, "test")  # field, the default
    assert b.attrs["weight_model"] == "field" and a.attrs["weight_model"] == "volume"
    assert np.array_equal(a.images["side"]["left"], b.images["side"]["left"])
    assert a.attrs["cane_volume_m3"] == pytest.approx(b.attrs["cane_volume_m3"])
    assert b.attrs["pruning_weight_kg"] != a.attrs["pruning_weight_kg"]
    assert b.attrs["kept_mass_kg"] > 0
    with pytest.raises(VineError, match="retain rule"):
        generate_scan(0, 0, "test", retain_rule="cordon")


# ---- the export's views ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def export30(tmp_path_factory):
    """30 constructed vines: weight 0.5 + 0.1 i, cane voxels growing with i."""
    from skeleton.vigor.export import export_pruning_weight

    d = tmp_path_factory.mktemp("pw30")
    p = write_vine_files(d, n=30)
    out = d / "pw.h5"
    export_pruning_weight(p["dataset"], p["clouds"], out, skeletons=p["skeletons"],
                          masks=p["masks"], n_points=64, seed=0, view_block=4)
    return out


def test_views_hold_the_cane_share_per_block(export30):
    with h5py.File(export30) as f:
        assert f.attrs[F.A_VIEW_BLOCK] == 4
        g = f[F.scan_path("scan004")]
        v = g[F.E_VIEWS][()]
        assert v.dtype == np.float16 and v.shape[0] == 14
        assert float(v.astype(np.float64).sum()) * 16 == pytest.approx(PRED_CANE_PIXELS)
        assert g.attrs[F.A_CANE_AREA] > 0
    from vinedata.validate import validate

    assert validate(export30) == []


# ---- learned predictors ----------------------------------------------------------------------
def test_datamodule_uses_the_linear_models_splits_and_training_stats(export30):
    from skeleton.vigor.learned.data import PWDataModule
    from skeleton.vigor.model import split_indices

    dm = PWDataModule(str(export30), fold=2, folds=4, split_seed=5, val_fraction=0.2)
    dm.setup("fit")
    train, test = split_indices(30, 4, 0.3, 5)[2]
    assert dm.index["test"].tolist() == sorted(test.tolist())
    assert sorted(dm.index["train"].tolist() + dm.index["val"].tolist()) == sorted(train.tolist())
    weights = 0.5 + 0.1 * np.arange(30)
    assert dm.stats["y_mean"] == pytest.approx(weights[dm.index["train"]].mean())
    with pytest.raises(VineError, match="fold 4"):
        PWDataModule(str(export30), fold=4, folds=4)


def test_datamodule_streams_from_the_file_in_loader_workers(export30):
    """The export opens lazily in each DataLoader worker; batches carry every input."""
    from skeleton.vigor.learned.data import PWDataModule

    dm = PWDataModule(str(export30), folds=3, batch_size=5, num_workers=2)
    dm.setup("fit")
    seen = []
    for batch in dm.train_dataloader():
        assert batch["points"].shape[1:] == (64, 3) and batch["views"].shape[1] == 14
        seen += batch["scan_id"]
    train = dm.scan_ids("train")
    # every training vine once, but for the short last batch that drop_last leaves out
    assert set(seen) <= set(train) and len(set(seen)) == len(seen) > len(train) - 5


def test_module_predicts_in_kg_with_its_own_statistics():
    import torch

    from skeleton.vigor.learned.module import PWModule

    m = PWModule(arch="pointnet", arch_kwargs={"widths": [8]})
    m.set_stats({"y_mean": 1.5, "y_std": 0.5, "f_mean": [0.0] * 5, "f_std": [1.0] * 5,
                 "n_features": 5})
    for p in m.net.head.mlp[-1].parameters():
        torch.nn.init.zeros_(p)  # the net says 0 (the mean) for every vine
    batch = {"points": torch.zeros(3, 16, 3), "point_classes": torch.full((3, 16), F.CANE),
             "features": torch.tensor([[1.0, np.nan, 0, 0, 0]] * 3)}
    m.eval()
    assert m(batch).tolist() == pytest.approx([1.5] * 3)
    # the statistics are buffers: a checkpoint carries them
    sd = m.state_dict()
    assert sd["y_stats"].tolist() == [1.5, 0.5] and bool(sd["fitted"])


def test_linear_skip_is_the_linear_model_plus_the_network():
    import torch

    from skeleton.vigor.learned.models import create_pw_model

    net = create_pw_model("viewcnn", channels=[4], linear_skip=True)
    for p in net.head.mlp[-1].parameters():
        torch.nn.init.zeros_(p)
    with torch.no_grad():
        net.head.skip.weight.copy_(torch.tensor([[1.0, -2.0, 0.0, 0.5, 3.0]]))
        net.head.skip.bias.fill_(0.25)
    f = torch.tensor([[1.0, 1.0, 7.0, 2.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0]])
    batch = {"views": torch.rand(2, 14, 6, 5), "features": f}
    assert net(batch).tolist() == pytest.approx([1 - 2 + 1 + 0.25, 3.25])
    assert create_pw_model("viewcnn", linear_skip=False).head.skip is None


def test_fit_test_predict_learn_a_known_weight(export30, tmp_path, capsys):
    """Weight is linear in cane voxels: a fit must find it (test R² > 0.8); predict writes
    every vine; a second predict refuses to overwrite."""
    from vine.cli import main

    common = ["--data.path", str(export30), "--data.folds", "3", "--data.batch_size", "8",
              "--trainer.default_root_dir", str(tmp_path),
              "--trainer.logger.init_args.save_dir", str(tmp_path),
              "--trainer.enable_progress_bar", "false"]
    assert main(["vigor", "fit", "--config", "pointnet", *common, "--trainer.max_epochs", "60",
                 "--model.arch_kwargs", "{widths: [16, 32], use_features: true, dropout: 0.0}",
                 "--model.lr", "0.01"]) == 0
    ckpts = sorted(tmp_path.rglob("last.ckpt"))
    assert ckpts
    capsys.readouterr()
    assert main(["vigor", "test", "--config", "pointnet", *common, "--ckpt_path", str(ckpts[0]),
                 "--model.arch_kwargs", "{widths: [16, 32], use_features: true, dropout: 0.0}",
                 "--trainer.logger", "false"]) == 0
    out = capsys.readouterr().out
    r2 = float(next(ln.split()[-1] for ln in out.splitlines() if "test/r2" in ln))
    assert r2 > 0.8
    pred = tmp_path / "pred.json"
    assert main(["vigor", "predict", "--ckpt_path", str(ckpts[0]), "--data.path", str(export30),
                 "--out", str(pred), "--trainer.enable_progress_bar", "false"]) == 0
    doc = json.loads(pred.read_text())
    assert len(doc["predicted_kg"]) == 30
    before = pred.read_bytes()
    assert main(["vigor", "predict", "--ckpt_path", str(ckpts[0]), "--data.path", str(export30),
                 "--out", str(pred)]) == 2
    assert "exists" in capsys.readouterr().err and pred.read_bytes() == before


def test_compare_scores_every_model_on_the_same_splits(export30, tmp_path, capsys):
    from vine.cli import main

    figs = tmp_path / "figs"
    assert main(["vigor", "compare", str(export30), "--folds", "2", "--work", str(tmp_path / "w"),
                 "--out", str(figs), "--trainer-arg=--trainer.max_epochs=2",
                 "--trainer-arg=--data.batch_size=8", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["n_vines"] == 30 and doc["folds"] == 2
    assert set(doc["models"]) == {"ours", "cane pixel count (Millan 2019)",
                                  "cane surface area (Kicherer 2017)", "pointnet", "viewcnn"}
    assert all(len(m["r2"]) == 2 for m in doc["models"].values())
    # cane voxels are exactly linear in the weight here: the linear model is near perfect
    assert doc["models"]["ours"]["r2_mean"] > 0.99
    assert (figs / "compare.png").stat().st_size > 0
    assert (figs / "predicted_pointnet.png").stat().st_size > 0


def test_bad_inputs_are_one_line(export30, tmp_path, capsys):
    from vine.cli import main

    # an export with no vines
    empty = tmp_path / "empty.h5"
    with h5py.File(export30) as src, h5py.File(empty, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f.create_group("scans")
    for argv in (["vigor", "fit", "--config", "pointnet", "--data.path", str(empty)],
                 ["vigor", "compare", str(empty)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "no vines" in err[0]
    # a config for a model that does not exist, and a config file that does not exist
    assert main(["vigor", "fit", "--config", "pointnet", "--data.path", str(export30),
                 "--model.arch", "resnet"]) == 2
    assert "unknown pruning-weight model 'resnet'" in capsys.readouterr().err
    assert main(["vigor", "fit", "--config", "pointnet", "--data.path", str(export30),
                 "--model.arch_kwargs", "{colour: 2}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pruning-weight model pointnet: arch_kwargs {'colour': 2}" in err[0]
    assert main(["vigor", "compare", str(export30), "--configs", "gbm"]) == 2
    assert "no config 'gbm'" in capsys.readouterr().err
    # a feature file that does not match the model
    assert main(["vigor", "fit", "--config", "pointnet", "--data.path", str(export30),
                 "--model.n_features", "4", "--trainer.default_root_dir", str(tmp_path),
                 "--trainer.logger", "false"]) == 2
    assert "5 features per vine, but the model was built for 4" in capsys.readouterr().err
    # a dataset file where an export belongs; a predictions file of an unknown kind
    ds = tmp_path.parent / "d.h5"
    if ds.exists():
        assert main(["vigor", "fit", "--config", "viewcnn", "--data.path", str(ds)]) == 2
        assert "expected 'pruning-weight'" in capsys.readouterr().err
    ck = tmp_path / "x.ckpt"
    ck.write_bytes(b"not a checkpoint")
    assert main(["vigor", "predict", "--ckpt_path", str(ck), "--data.path", str(export30),
                 "--out", str(tmp_path / "p.json")]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
