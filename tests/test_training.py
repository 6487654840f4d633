"""Training plumbing: metrics, split, augmentation, datasets, LightningCLI fit/resume/predict,
compare, DDP pass-through."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from vinedata import format as F
from vinedata.errors import VineError

REPO = Path(__file__).resolve().parents[1]
QUICK = ["--data.scale", "1", "--data.crop", "32", "--data.batch_size", "8",
         "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
         "--model.arch_kwargs", "{base: 8, depth: 3}"]


@pytest.fixture(scope="module")
def tiny4(tmp_path_factory):
    """Four constructed scans: 32 labelled images (every other position of both pairs)."""
    from vinedata.testing import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("tiny4") / "tiny4.h5", n_scans=4)


def fit_args(data, root, epochs=2, name="run", config=str(REPO / "training/configs/unet-quick.yaml")):
    return ["fit", "--config", config, "--data.path", str(data),
            "--trainer.max_epochs", str(epochs), "--trainer.default_root_dir", str(root),
            "--trainer.logger.init_args.save_dir", str(root),
            "--trainer.logger.init_args.name", name, *QUICK]


# -- metrics -----------------------------------------------------------------------------------

def test_macro_f1_leaves_out_classes_absent_from_prediction_and_truth():
    from sklearn.metrics import f1_score
    from torchmetrics.classification import MulticlassStatScores

    from training.module import scores_from_stats

    truth = torch.tensor([0, 0, 1, 1, 1, 2, 255, 255])
    pred = torch.tensor([0, 1, 1, 1, 0, 2, 3, 0])  # class 3 only on an ignored pixel; 4, 5 never
    st = MulticlassStatScores(6, average=None, ignore_index=255)
    st.update(pred, truth)
    s = scores_from_stats(st.compute())
    keep = truth != 255
    ref = f1_score(truth[keep], pred[keep], labels=[0, 1, 2], average=None)
    np.testing.assert_allclose(s["f1"][:3].numpy(), ref)
    assert torch.isnan(s["f1"][3:]).all()  # absent from both: no F1
    assert float(s["macro_f1"]) == pytest.approx(ref.mean())  # mean over 3 classes, not 6
    # IoU of class 1: tp 2, fp 1, fn 1
    assert float(s["iou"][1]) == pytest.approx(2 / 4)


def test_f1_of_a_class_predicted_but_absent_from_truth_is_zero():
    from training.module import scores_from_stats

    stats = torch.tensor([[5, 0, 0, 0, 5], [0, 3, 0, 0, 0]])  # tp, fp, tn, fn, support
    s = scores_from_stats(stats)
    assert s["f1"].tolist() == [1.0, 0.0]
    assert float(s["macro_f1"]) == 0.5


# -- losses and class imbalance -------------------------------------------------------------

def test_auto_class_weights_are_inverse_sqrt_share_mean_one_and_capped():
    from training.module import MAX_AUTO_WEIGHT, auto_class_weights

    w = auto_class_weights([900, 100, 0, 1])
    # shares 0.9, 0.1, -, 0.001 -> 1/sqrt 1.054, 3.162, 31.62; the last capped at 10 x 1.054
    raw = np.array([0.9, 0.1, 0.001]) ** -0.5
    raw[2] = MAX_AUTO_WEIGHT * raw[0]
    np.testing.assert_allclose([w[0], w[1], w[3]], raw / raw.mean(), atol=1e-4)
    assert w[3] / w[0] == pytest.approx(MAX_AUTO_WEIGHT, rel=1e-3)
    assert w[2] == 1.0  # never seen
    w = auto_class_weights([10, 10, 10, 10, 10, 10])
    assert w == [1.0] * 6


def test_losses_on_a_known_case():
    from training.module import dice_loss, focal_loss

    mask = torch.tensor([[[0, 1], [1, 255]]])  # three labelled pixels
    perfect = torch.full((1, 2, 2, 2), -20.0)
    perfect[0, 0, 0, 0] = perfect[0, 1, 0, 1] = perfect[0, 1, 1, 0] = 20.0
    assert float(dice_loss(perfect, mask, None)) == pytest.approx(0.0, abs=1e-6)
    assert float(focal_loss(perfect, mask, None, 2.0)) == pytest.approx(0.0, abs=1e-6)
    flat = torch.zeros(1, 2, 2, 2)  # p = 0.5 everywhere
    # focal: (1 - 0.5)^2 * log 2 per pixel; gamma 0 is cross-entropy
    assert float(focal_loss(flat, mask, None, 2.0)) == pytest.approx(0.25 * np.log(2))
    assert float(focal_loss(flat, mask, None, 0.0)) == pytest.approx(
        float(torch.nn.functional.cross_entropy(flat, mask, ignore_index=255)))
    # dice per class: class 0: inter 0.5, sums 1.5 + 1 -> (1 + 1)/(2.5 + 1);
    # class 1: inter 1.0, sums 1.5 + 2 -> (2 + 1)/(3.5 + 1); the ignored pixel counts nowhere
    d0, d1 = 2 / 3.5, 3 / 4.5
    assert float(dice_loss(flat, mask, None)) == pytest.approx(1 - (d0 + d1) / 2)
    w = torch.tensor([3.0, 1.0])
    assert float(dice_loss(flat, mask, w)) == pytest.approx((3 * (1 - d0) + (1 - d1)) / 4)
    # weighted focal: pixel weights 3, 1, 1
    assert float(focal_loss(flat, mask, w, 2.0)) == pytest.approx(0.25 * np.log(2))


@pytest.mark.parametrize("loss", ["ce", "focal", "dice", "ce+dice"])
def test_every_loss_trains_and_ignores_unlabelled_pixels(loss):
    from training.module import SegModule

    torch.manual_seed(0)
    m = SegModule(arch="unet", arch_kwargs={"base": 4, "depth": 2}, loss=loss,
                  class_weights=[1, 2, 2, 4, 4, 4])
    x = torch.randint(0, 255, (2, 3, 16, 16), dtype=torch.uint8)
    y = (x[:, 0].long() * 6) // 256  # the class is written in the red channel: learnable
    logits = m(x)
    first = m.loss(logits, y)
    assert torch.isfinite(first) and first > 0
    y2 = y.clone()
    y2[:, :4] = 255
    changed = logits.detach().clone()
    changed[:, :, :4] = torch.randn_like(changed[:, :, :4]) * 5  # only on ignored pixels
    assert float(m.loss(changed, y2)) == pytest.approx(float(m.loss(logits.detach(), y2)), rel=1e-5)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2)
    for _ in range(30):
        opt.zero_grad()
        m.loss(m(x), y).backward()
        opt.step()
    assert float(m.loss(m(x), y)) < 0.7 * float(first)


def test_rare_crops_hold_a_rare_class_pixel_in_the_kept_centre():
    from training.data import crop_around

    image = torch.zeros(3, 100, 120, dtype=torch.uint8)
    mask = torch.zeros(100, 120, dtype=torch.int64)
    mask[95:100, 0:3] = F.POST  # a corner: the window must be padded
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        img, m = crop_around(image, mask, [F.POST, F.LEAF], 48, 32, g)
        assert img.shape == (3, 48, 48) and m.shape == (48, 48)
        centre = m[8:40, 8:40]
        assert (centre == F.POST).any()
        assert (m == 255).any()  # outside the image
    assert crop_around(image, torch.zeros_like(mask), [F.POST], 48, 32, g) is None


def test_rare_crop_share_raises_the_share_of_crops_showing_a_rare_class(tiny4):
    from training.data import VineDataModule

    def share(p):
        torch.manual_seed(0)
        dm = VineDataModule(str(tiny4), scale=1.0, crop=8, augment="none", rare_crops=p,
                            rare_classes=("cordon",), split_by="image")
        dm.setup("fit")
        ds = dm.sets["train"]
        hits = [bool((ds[i % len(ds)]["mask"] == F.CORDON).any()) for i in range(60)]
        return np.mean(hits)

    assert share(1.0) == 1.0  # every tiny4 image shows the cordon
    assert share(0.0) < 0.5  # random 8 px crops of 32x40 images: 0.2 measured
    counts = VineDataModule(str(tiny4), scale=1.0).class_pixel_counts("train")
    assert len(counts) == 6 and counts[F.CORDON] > 0 and counts[F.BACKGROUND] > counts[F.CORDON]


def test_auto_weights_are_set_from_the_training_split_at_fit(tiny4, tmp_path):
    from training.data import VineDataModule
    from training.lightning import run_lightning
    from training.module import auto_class_weights

    root = tmp_path / "auto"
    cli = run_lightning(fit_args(tiny4, root, epochs=1, name="auto")[1:]
                        + ["--model.class_weights", "auto", "--model.loss", "ce+dice",
                           "--trainer.limit_train_batches", "1",
                           "--trainer.limit_val_batches", "1"], run=False)
    assert cli.model.class_weights is None  # set at fit, from the split
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    dm = VineDataModule(str(tiny4), scale=1.0, split_by=cli.datamodule.split_by)
    expect = auto_class_weights(dm.class_pixel_counts("train"))
    np.testing.assert_allclose(cli.model.class_weights.tolist(), expect, rtol=1e-6)
    assert expect[F.POST] > expect[F.BACKGROUND]


# -- split -------------------------------------------------------------------------------------

def test_split_is_seeded_70_20_10_and_disjoint():
    from training.data import split_images
    from vinedata.torch_data import ImageRef

    refs = [ImageRef(f"s{i // 7:02d}", "side", i % 7) for i in range(100)]
    a = split_images(refs, seed=3)
    assert [len(a[k]) for k in ("train", "val", "test")] == [70, 20, 10]
    assert not set(a["train"]) & set(a["val"]) and not set(a["val"]) & set(a["test"])
    assert a == split_images(refs, seed=3)
    assert a != split_images(refs, seed=4)
    b = split_images(refs, seed=3, by="scan")
    scans = {k: {r.scan_id for r in v} for k, v in b.items()}
    assert not scans["train"] & scans["test"] and not scans["train"] & scans["val"]
    assert sum(len(v) for v in b.values()) == 100
    with pytest.raises(VineError, match="at least 3"):
        split_images(refs[:2])


def test_validation_images_come_in_a_spread_order_so_a_limit_covers_every_scan(tmp_path):
    """`--trainer.limit_val_batches N` takes the first N images: in split order, scan by scan,
    those were the first validation scan's only."""
    from training.data import VineDataModule
    from vinedata.testing import write_tiny_dataset

    path = write_tiny_dataset(tmp_path / "six.h5", n_scans=6)
    dm = VineDataModule(path, scale=1.0, split=[0.34, 0.33, 0.33], split_by="scan",
                        num_workers=0)
    dm.setup("fit")
    val = dm.sets["val"].ds.refs
    scans = {r.scan_id for r in val}
    assert len(scans) == 2
    in_split_order = {r.scan_id for r in val[:len(val) // 2]}
    assert len(in_split_order) == 1  # the failure this order fixes
    served = [b["ref"][0] for b in dm.val_dataloader()]
    assert sorted(map(str, served)) == sorted(map(str, val))  # each image once
    assert {str(r).split("/")[0] for r in served[:len(served) // 2]} == scans
    assert served == [b["ref"][0] for b in dm.val_dataloader()]  # seeded


# -- augmentation ------------------------------------------------------------------------------

def test_geometric_moves_image_and_mask_together_photometric_only_the_image():
    from training.augment import apply, train_transform

    torch.manual_seed(0)
    mask = torch.zeros(64, 64, dtype=torch.int64)
    mask[:, 20:30] = 1
    mask[40:50, :] = 2
    colours = torch.tensor([[10, 10, 10], [200, 0, 0], [0, 200, 0]], dtype=torch.uint8)
    image = colours[mask].permute(2, 0, 1).contiguous()
    moved = 0
    for _ in range(10):
        img, m = apply(train_transform("geometric", 48), image, mask)
        assert img.shape == (3, 48, 48) and m.shape == (48, 48)
        inside = m != F.UNLABELLED
        # interior pixels (away from class borders, where blur and interpolation mix colours)
        # keep the colour of their class: image and mask were warped by one transform
        er = torch.nn.functional.max_pool2d((m[None, None] != torch.roll(m, 1, 1)[None, None]).float(), 5, 1, 2)[0, 0]
        core = inside & (er == 0) & (m >= 0)
        red = img[0].int() > 100
        assert (red[core] == (m[core] == 1)).float().mean() > 0.97
        moved += int((m != mask[:48, :48]).any())
    assert moved >= 5
    img, m = apply(train_transform("photometric", None), image, mask)
    assert torch.equal(m, mask) and not torch.equal(img, image)
    img, m = apply(train_transform("none", None), image, mask)
    assert torch.equal(m, mask) and torch.equal(img, image)
    with pytest.raises(VineError, match="unknown augmentation preset"):
        train_transform("colour", None)


# -- datasets ----------------------------------------------------------------------------------

def test_labelled_images_and_scan_images(tiny4, tmp_path):
    from vinedata.testing import tiny_scan
    from vinedata.store import DatasetWriter
    from vinedata.torch_data import LabelledImages, ScanImages

    ds = LabelledImages(tiny4)
    assert len(ds) == 4 * 2 * 4  # positions 0, 2, 4, 6 labelled in both pairs
    it = ds[0]
    assert it["image"].shape == (3, 32, 40) and it["image"].dtype == torch.uint8
    assert set(it["mask"].unique().tolist()) == {F.BACKGROUND, F.CANE, F.CORDON}
    half = LabelledImages(tiny4, scale=0.5)[0]
    assert half["image"].shape == (3, 16, 20) and half["mask"].shape == (16, 20)
    assert len(ScanImages(tiny4)) == 4 * 2 * 7
    assert len(ScanImages(tiny4, ["scan001"])) == 14
    with pytest.raises(VineError, match="no scan 'nope'"):
        ScanImages(tiny4, ["nope"])
    # a label stack whose size differs from the images: one clear line naming the image
    bad = tiny_scan("scan000")
    bad.labels = {p: np.zeros((7, 30, 40), np.uint8) for p in F.PAIRS}
    path = tmp_path / "bad.h5"
    with DatasetWriter(path, source="synthetic", params={}) as w:
        w.add_scan(bad)
    with pytest.raises(VineError, match=r"scan000/side/0: mask \(30, 40\) does not match"):
        LabelledImages(path)[0]


def test_image_cache_serves_repeat_reads_within_its_budget(tiny4):
    from vinedata.torch_data import LabelledImages

    one = 32 * 40 * 3 + 32 * 40  # an image and its mask, in bytes
    ds = LabelledImages(tiny4, cache_mb=2.5 * one / 2**20)  # room for two
    calls = []
    read = ds._read
    ds._read = lambda ref: calls.append(ref) or read(ref)
    a = ds.read(ds.refs[0])
    b = ds.read(ds.refs[0])
    assert b[0] is a[0] and b[1] is a[1] and len(calls) == 1  # a hit: no read, the same arrays
    ds.read(ds.refs[1])
    ds.read(ds.refs[0])  # refs[0] becomes the most recent, so refs[1] is dropped next
    ds.read(ds.refs[2])
    assert list(ds._cache) == [ds.refs[0], ds.refs[2]] and ds._cached == 2 * one
    assert len(calls) == 3
    item = ds[0]
    item["image"][:] = 0  # items are copies: changing one leaves the cache alone
    assert ds.read(ds.refs[0])[0].any()
    none = LabelledImages(tiny4)
    none.read(none.refs[0])
    assert not none._cache
    with pytest.raises(VineError, match="cache_mb must be >= 0"):
        LabelledImages(tiny4, cache_mb=-1)


# -- LightningCLI ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fitted(tiny4, tmp_path_factory):
    """One two-epoch `vine train fit` shared by the tests below (its log folder); the config
    named as a shipped one."""
    from training.cli import main

    root = tmp_path_factory.mktemp("fit")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(fit_args(tiny4, root, epochs=2, config="unet-quick")) == 0
    (root / "fit.stderr").write_text(err.getvalue())  # for the test of what a fit says
    return root / "run" / "version_0"


def test_fit_names_its_checkpoint_folder_on_stderr(fitted):
    said = (fitted.parents[1] / "fit.stderr").read_text().splitlines()
    line = next(ln for ln in said if ln.startswith("checkpoints in "))
    folder, names = line.removeprefix("checkpoints in ").split(": ")
    assert Path(folder) == fitted / "checkpoints" and Path(folder).is_dir()
    assert names.split(", ") == sorted(p.name for p in Path(folder).glob("*.ckpt"))
    assert "last.ckpt" in names


def test_lightning_info_lines_are_quiet_unless_verbose(tiny4, tmp_path):
    # a whole process: Lightning's handlers write to the real stderr, past in-process capture
    def fit(*extra):
        sub, *rest = fit_args(tiny4, tmp_path, epochs=1)
        r = subprocess.run([sys.executable, "-m", "vine.cli", "train", sub, *extra, *rest],
                           capture_output=True, text=True, timeout=300, cwd=REPO)
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout + r.stderr

    quiet, loud = fit(), fit("--verbose")
    for line in ("Seed set to 0", "GPU available:", "Tip:"):
        assert line not in quiet and line in loud
    assert "checkpoints in " in quiet  # what the fit says of its own stays


def test_ddp_fit_launches_two_cpu_ranks_and_writes_one_checkpoint_folder(tiny4, tmp_path):
    # gloo on CPU: the launcher starts rank 1 by running `vine train fit ...` again
    sub, *rest = fit_args(tiny4, tmp_path, epochs=1, name="ddp")
    r = subprocess.run([sys.executable, "-m", "vine.cli", "train", sub, "--verbose", *rest,
                        "--trainer.accelerator", "cpu", "--trainer.devices", "2",
                        "--trainer.strategy", "ddp"],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    said = r.stdout + r.stderr
    assert r.returncode == 0, said[-3000:]
    assert "GLOBAL_RANK: 0, MEMBER: 1/2" in said and "GLOBAL_RANK: 1, MEMBER: 2/2" in said
    assert "Starting with 2 processes" in said and "usage: vine" not in said
    assert said.count("checkpoints in ") == 1
    assert [p.name for p in (tmp_path / "ddp").iterdir()] == ["version_0"]
    assert {p.name for p in (tmp_path / "ddp" / "version_0" / "checkpoints").glob("*.ckpt")} \
        >= {"last.ckpt"}


def _free_port() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


@pytest.mark.parametrize("launcher, devices", [("lightning-env", 2), ("torchrun", 1)])
def test_two_node_ddp_fit_runs_a_rank_on_each_node(tiny4, tmp_path, launcher, devices):
    # two "nodes" on this machine, each started as a cluster starts one: the same command
    # with the environment Lightning reads (NODE_RANK, MASTER_ADDR, MASTER_PORT; Lightning
    # starts the node's second device itself), or under torchrun (static rendezvous,
    # --node-rank); docs/training.md, "Several machines"
    port = _free_port()
    sub, *rest = fit_args(tiny4, tmp_path, epochs=1, name="nodes")
    fit = ["-m", "vine.cli", "train", sub, "--verbose", *rest, "--trainer.accelerator", "cpu",
           "--trainer.devices", str(devices), "--trainer.num_nodes", "2",
           "--trainer.strategy", "ddp"]
    procs = []
    for node in ("0", "1"):
        env = {**os.environ, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port}
        if launcher == "torchrun":
            cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2",
                   "--nproc-per-node", "1", "--node-rank", node, "--master-addr", "127.0.0.1",
                   "--master-port", port, *fit]
        else:
            env["NODE_RANK"] = node
            cmd = [sys.executable, *fit]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, cwd=REPO, env=env))
    try:
        said = [p.communicate(timeout=600)[0] for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, out in zip(procs, said):
        assert p.returncode == 0, out[-3000:]
    world = 2 * devices  # every rank reports itself on its node's output
    for node, out in enumerate(said):
        for local in range(devices):
            rank = node * devices + local
            assert f"GLOBAL_RANK: {rank}, MEMBER: {rank + 1}/{world}" in out, out[-3000:]
    assert "".join(said).count("checkpoints in ") == 1  # rank 0 writes and says
    assert [p.name for p in (tmp_path / "nodes").iterdir()] == ["version_0"]
    assert (tmp_path / "nodes" / "version_0" / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.parametrize("argv, line", [
    (["predict", "--ckpt_path", "unet-synth", "--data.path", "{tiny4}"],
     r"^missing --out: the masks file to write \(\.h5\)$"),
    (["predict", "--ckpt_path", "unet-synth"],
     r"^missing --data.path: the dataset file \(\.h5\); --out: the masks file to write"),
    (["predict", "--out", "{tmp}/m.h5", "--overwrite", "maybe"],
     r"^--overwrite takes true or false, not 'maybe'$"),
    (["fit", "--trainer.enable_progress_bar", "--trainer.max_epochs", "1"],
     r"^--trainer.enable_progress_bar takes a value: --trainer.enable_progress_bar true or "
     r"--trainer.enable_progress_bar false$"),
    (["fit", "--trainer.enable_progress_bar", "yes please"],
     r"^--trainer.enable_progress_bar takes true or false, not 'yes please'$"),
    (["fit", "--trainer.max_epochs", "x"], r"^--trainer.max_epochs takes int, not 'x'$"),
    (["fit", "--nope", "1"], r"^unrecognized arguments: --nope 1 \(vine train fit --help lists"),
    (["fit", "--config", "{tmp}/none.yaml"], r"^--config: File does not exist: .*unet-quick"),
    (["fit", "--data.path", "{tiny4}", "--trainer.devices", "4096", "--trainer.accelerator", "cpu"],
     r"^--trainer.devices 4096: this machine has \d+ CPU cores?; use at most \d+$"),
    (["fit", "--data.path", "{tiny4}", "--trainer.devices", "0"],
     r"^--trainer.devices 0: give a positive number of devices$"),
    # a bad model or loss option, before any DDP rank is started
    (["fit", "--data.path", "{tiny4}", "--trainer.devices", "2", "--trainer.strategy", "ddp",
      "--model.loss", "lovasz"], r"^unknown loss 'lovasz'; choose from ce, focal, dice, ce\+dice$"),
    (["fit", "--data.path", "{tiny4}", "--trainer.devices", "2", "--trainer.strategy", "ddp",
      "--model.class_weights", "[1, 2, 3]"], r"^class_weights has 3 values for 6 classes$"),
    (["fit", "--data.path", "{tiny4}", "--model.class_weights", "[1, 1, 1, -1, 1, 1]"],
     r"^class_weights must be finite, non-negative"),
    (["fit", "--data.path", "{tiny4}", "--model.arch", "vgg"], r"unknown .*'vgg'"),
    (["fit", "--data.path", "{tiny4}", "--data.rare_classes", "[trunk]"],
     r"^unknown class 'trunk' in rare_classes; choose from background, cane"),
    (["fit", "--data.path", "{tiny4}", "--model.arch_kwargs", "{{base: 8, colour: 2}}"],
     r"^model unet: arch_kwargs \{'base': 8, 'colour': 2\}: .*unexpected keyword argument 'colour'"),
    (["fit", "--data.path", "{tiny4}", "--model.arch_kwargs", "{{base: 8, top_width: -2}}"],
     r"^model unet: arch_kwargs .*: top_width must be a positive channel count, got -2$"),
])
def test_lightningcli_errors_are_one_line_naming_the_option(argv, line, tiny4, tmp_path, capsys):
    """jsonargparse's usage screens and config keys (`predict.out`) become one line."""
    from training.cli import main

    with pytest.raises(VineError) as e:
        main([a.format(tmp=tmp_path, tiny4=tiny4) for a in argv])
    msg = str(e.value)
    assert "\n" not in msg and re.search(line, msg), msg
    assert capsys.readouterr().err == ""  # no usage screen, no tip


def test_a_gpu_trainer_on_a_machine_without_one_is_one_line(tiny4):
    import torch

    from training.cli import main

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(VineError, match=r"^--trainer.accelerator gpu: this machine has no CUDA "
                                        r"GPU \(use --trainer.accelerator cpu\)$"):
        main(["fit", "--data.path", str(tiny4), "--trainer.accelerator", "gpu"])


def test_fit_writes_best_and_last_checkpoints_and_records_split(tiny4, fitted, tmp_path):
    from training.cli import main

    run = fitted
    ckpts = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert "last.ckpt" in ckpts and any(c.startswith("best-") for c in ckpts)
    split = json.loads((run / "split.json").read_text())
    assert (len(split["train"]), len(split["val"]), len(split["test"])) == (23, 6, 3)  # round(0.2*32), round(0.1*32), the rest
    ck = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert ck["VineDataModule"]["split"]["test"] == split["test"]  # the split travels along
    assert ck["epoch"] == 1
    metrics = (run / "metrics.csv").read_text().splitlines()[0]
    for col in ("val/macro_f1", "val/f1_cane", "val/iou_cane", "val/miou", "train/loss_epoch"):
        assert col in metrics
    # test from the checkpoint
    assert main(["test", "--config", str(REPO / "training/configs/unet-quick.yaml"),
                 "--data.path", str(tiny4), "--ckpt_path", str(run / "checkpoints/last.ckpt"),
                 "--trainer.logger", "false", "--trainer.default_root_dir", str(tmp_path / "t"),
                 *QUICK]) == 0  # (without a root it wrote runs/split.json into the checkout)
    # a different split refuses to resume
    with pytest.raises(VineError, match="split differs"):
        main(fit_args(tiny4, tmp_path, epochs=3) + ["--data.seed", "7", "--ckpt_path",
                                                    str(run / "checkpoints/last.ckpt")])


KILLER = textwrap.dedent('''
    import os, signal
    from lightning.pytorch.callbacks import Callback

    class KillAt(Callback):
        """SIGKILL the process when epoch `epoch` starts (a crash, no clean-up at all)."""
        def __init__(self, epoch: int = 2):
            self.epoch = epoch
        def on_train_epoch_start(self, trainer, pl_module):
            if trainer.current_epoch == self.epoch:
                os.kill(os.getpid(), signal.SIGKILL)
''')


def test_killed_run_resumes_from_last_checkpoint_to_the_same_epoch_count(tiny4, tmp_path):
    from training.cli import main

    (tmp_path / "killer.py").write_text(KILLER)
    cfg = tmp_path / "cb.yaml"
    cfg.write_text(textwrap.dedent('''
        trainer:
          callbacks:  # added to the default checkpoint callbacks
            - class_path: killer.KillAt
              init_args: {epoch: 2}
    '''))
    args = fit_args(tiny4, tmp_path, epochs=4, name="killed") + ["--config", str(cfg)]
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{REPO}")
    r = subprocess.run([sys.executable, "-m", "vine.cli", "train", *args], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    last = tmp_path / "killed" / "version_0" / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["epoch"] == 1  # epochs 0 and 1 finished
    # resume without the killer: it ends where an uninterrupted 4-epoch run ends
    assert main(fit_args(tiny4, tmp_path, epochs=4, name="resumed") + ["--ckpt_path", str(last)]) == 0
    res = torch.load(tmp_path / "resumed/version_0/checkpoints/last.ckpt", weights_only=False)
    assert res["epoch"] == 3
    assert res["global_step"] == 4 * 3  # 23 training images, batch 8: 3 steps an epoch
    metrics = (tmp_path / "resumed/version_0/metrics.csv").read_text()
    assert "val/macro_f1" in metrics


def test_predict_from_checkpoint_writes_masks_file(tiny4, fitted, tmp_path):
    from training.cli import main
    from vinedata.masks import masks_scan_ids, read_masks

    ckpt = fitted / "checkpoints/last.ckpt"
    out = tmp_path / "masks.h5"
    # no config: architecture and training scale come from the checkpoint
    assert main(["predict", "--ckpt_path", str(ckpt), "--data.path", str(tiny4), "--out", str(out),
                 "--dilate", "2", "--trainer.enable_progress_bar", "false"]) == 0
    assert masks_scan_ids(out) == ["scan000", "scan001", "scan002", "scan003"]
    m = read_masks(out, "scan002", "down")
    assert m.shape == (7, 32, 40) and m.dtype == np.uint8
    import h5py
    with h5py.File(out) as f:
        assert f.attrs["kind"] == "masks" and json.loads(f.attrs["params"])["dilate_px"] == 2
    with pytest.raises(VineError, match=r"exists; pass --overwrite to replace it"):
        main(["predict", "--ckpt_path", str(ckpt), "--data.path", str(tiny4), "--out", str(out)])
    # ... and the flag it names works as written (bare, as on every other command)
    before = out.stat().st_mtime_ns
    assert main(["predict", "--ckpt_path", str(ckpt), "--data.path", str(tiny4), "--out", str(out),
                 "--overwrite", "--trainer.enable_progress_bar", "false"]) == 0
    assert out.stat().st_mtime_ns != before and masks_scan_ids(out)[0] == "scan000"
    with pytest.raises(VineError, match="no such checkpoint"):
        main(["predict", "--ckpt_path", str(tmp_path / "x.ckpt"), "--data.path", str(tiny4),
              "--out", str(tmp_path / "m2.h5")])


def test_predict_file_matches_model_output(tiny4, tmp_path):
    """The library form: masks equal the argmax of the model's logits on each image."""
    from training.module import SegModule
    from training.predict import predict_file
    from vinedata.masks import read_masks
    from vinedata.store import VineFile
    import lightning as L

    torch.manual_seed(0)
    model = SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 2}, input_scale=1.0)
    trainer = L.Trainer(logger=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(model)
    ckpt = tmp_path / "m.ckpt"
    trainer.save_checkpoint(ckpt)
    out = predict_file(ckpt, tiny4, tmp_path / "m.h5", scans=["scan001"], progress=False)
    img = VineFile(tiny4).scan("scan001").image("side", "left", 3)
    with torch.no_grad():
        ref = model.eval()(torch.from_numpy(img.transpose(2, 0, 1))[None]).argmax(1)[0].numpy()
    np.testing.assert_array_equal(read_masks(out, "scan001", "side")[3], ref)


def test_compare_summary_is_mean_and_sd_over_seeds_without_absent_classes():
    from training.compare import best, summarise

    def row(model, seed, cane, macro, post):
        return {"model": model, "augment": "none", "seed": seed, "steps": 10,
                "train_seconds": 1.0, "f1_cane": cane, "macro_f1": macro, "f1_post": post}

    rows = [row("unet", 0, 0.9, 0.5, float("nan")), row("unet", 1, 0.8, 0.7, 0.6),
            row("fcn", 0, 0.4, 0.8, 0.9), row("fcn", 1, 0.6, 0.8, 0.7)]
    s = {x["model"]: x for x in summarise(rows)}
    assert s["unet"]["f1_cane"] == pytest.approx(0.85)
    assert s["unet"]["f1_cane_sd"] == pytest.approx(np.std([0.9, 0.8], ddof=1))
    assert s["unet"]["f1_post"] == pytest.approx(0.6) and s["unet"]["f1_post_n"] == 1
    assert np.isnan(s["unet"]["f1_post_sd"])
    assert best(list(s.values()), "macro_f1")["model"] == "fcn"
    assert best(list(s.values()), "f1_cane")["model"] == "unet"


@pytest.mark.slow  # four tiny fits (~40 s on the shared machine); `make test-all` runs it
def test_compare_runs_seeds_at_equal_steps_and_writes_table_and_figure(tiny4, tmp_path):
    from training.cli import main

    assert main(["compare", str(tiny4), str(tmp_path / "cmp"), "--models", "unet", "--augment", "none",
                 "geometric", "--seeds", "2", "--steps", "3", "--", *QUICK]) == 0
    import csv

    rows = list(csv.DictReader(open(tmp_path / "cmp/results.csv")))
    assert len(rows) == 4 and {r["seed"] for r in rows} == {"0", "1"}
    assert {r["steps"] for r in rows} == {"3"}  # the same budget for every run
    md = (tmp_path / "cmp/results.md").read_text()
    assert "| unet | geometric | 2 |" in md and "best on macro F1" in md and " ± " in md
    assert (tmp_path / "cmp/f1.png").stat().st_size > 5000
    # two seeds of one run differ (they are different trainings), the split does not
    a, b = (json.loads((tmp_path / f"cmp/runs/unet-none-s{i}/result.json").read_text())
            for i in (0, 1))
    assert a["n_test_images"] == b["n_test_images"] and a["best_ckpt"] != b["best_ckpt"]
    with pytest.raises(VineError, match="unknown model"):
        main(["compare", str(tiny4), str(tmp_path / "cmp2"), "--models", "vgg"])


def test_a_fine_tuned_checkpoint_loads_without_the_file_it_started_from(tiny4, fitted, tmp_path):
    """A fine-tuning run's checkpoint names its starting checkpoint (init_weights), a path on
    the machine it was trained on: predicting from it elsewhere must not open that path, and
    the export keeps it as provenance in the card only."""
    from training.cli import main
    from training.export import export_checkpoint
    from training.predict import load_model
    from vinedata.masks import masks_scan_ids

    ck = torch.load(fitted / "checkpoints/last.ckpt", map_location="cpu", weights_only=False)
    gone = str(tmp_path / "elsewhere" / "best-026.ckpt")  # never existed here
    ck["hyper_parameters"]["init_weights"] = gone
    tuned = tmp_path / "tuned.ckpt"
    torch.save(ck, tuned)
    model = load_model(tuned)  # the gone file is never opened ...
    sd = {k: v.float() for k, v in ck["state_dict"].items()}
    assert model.weights_set and all(torch.equal(v, sd[k]) for k, v in model.state_dict().items()
                                     if k in sd)  # ... the checkpoint's weights are kept
    model.on_test_start()  # a run of the loaded model starts
    assert all(torch.equal(v, sd[k]) for k, v in model.state_dict().items() if k in sd)
    out = tmp_path / "masks.h5"
    assert main(["predict", "--ckpt_path", str(tuned), "--data.path", str(tiny4), "--out", str(out),
                 "--data.predict_scans", "[scan001]", "--trainer.enable_progress_bar", "false"]) == 0
    assert masks_scan_ids(out) == ["scan001"]
    # resuming the fine-tuning run elsewhere: the checkpoint's weights, not the gone file
    assert main(fit_args(tiny4, tmp_path, epochs=3, name="resumed") + ["--ckpt_path", str(tuned)]) == 0
    assert torch.load(tmp_path / "resumed/version_0/checkpoints/last.ckpt",
                      weights_only=False)["epoch"] == 2
    shipped = torch.load(export_checkpoint(tuned, tmp_path / "ship.ckpt"), weights_only=False)
    assert shipped["hyper_parameters"]["init_weights"] is None
    assert shipped["vineskel_card"]["init_weights"] == gone


def test_exported_float16_checkpoint_predicts_like_the_original(tiny4, fitted, tmp_path):
    from training.export import export_checkpoint
    from training.predict import load_model

    src = fitted / "checkpoints/last.ckpt"
    dst = export_checkpoint(src, tmp_path / "small.ckpt", card={"note": "test"})
    assert dst.stat().st_size < 0.6 * src.stat().st_size  # no optimizer state, half weights
    a, b = load_model(src), load_model(dst)
    x = torch.randint(0, 255, (1, 3, 32, 40), dtype=torch.uint8)
    with torch.no_grad():
        la, lb = a(x), b(x)
    assert (la.argmax(1) == lb.argmax(1)).float().mean() > 0.99
    assert torch.load(dst, weights_only=False)["vineskel_card"]["note"] == "test"
    # what predict's "auto" scale needs survives the export
    from training.module import TRAIN_WIDTH_KEY

    assert torch.load(dst, weights_only=False)[TRAIN_WIDTH_KEY] == 40 == b.train_image_width
    with pytest.raises(VineError, match="exists"):
        export_checkpoint(src, dst)
    before = dst.read_bytes()
    r = subprocess.run([sys.executable, "-m", "training.export", str(src), str(dst)],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        f"python -m training.export: error: {dst} exists; pass --overwrite to replace it"]
    assert dst.read_bytes() == before


# -- shipped checkpoint and configs, the command layer ----------------------------------------

SHIPPED_SHA256 = "bf4fd459122d3d68880736d21bbb8fd38eeb647c7c1afc2ca0bb78b0d6bf25e4"


def test_shipped_checkpoint_and_configs_are_found_by_name_inside_the_package(tmp_path, monkeypatch):
    import hashlib

    import yaml

    import training
    from training.shipped import (checkpoint_names, checkpoint_path, config_names, config_path,
                                  resolve_checkpoint, resolve_config)

    pkg = Path(training.__file__).parent
    assert "unet-synth" in checkpoint_names()
    assert {f"{m}-{v}" for m in ("fcn", "unet", "bisenet", "segformer")
            for v in ("quick", "full")} <= set(config_names())
    ck = checkpoint_path("unet-synth")
    assert ck == pkg / "checkpoints" / "unet-synth.ckpt" == checkpoint_path("unet-synth.ckpt")
    assert hashlib.sha256(ck.read_bytes()).hexdigest() == SHIPPED_SHA256  # the same bytes
    # nothing in its hyper-parameters names a file of the machine it was trained on
    hp = torch.load(ck, map_location="cpu", weights_only=False)["hyper_parameters"]
    assert hp["init_weights"] is None
    assert not [v for v in hp.values() if isinstance(v, str) and ("/" in v or "\\" in v)]
    assert yaml.safe_load(config_path("unet-quick").read_text())["model"]["arch"] == "unet"
    with pytest.raises(VineError, match="no shipped checkpoint 'vgg'; shipped: unet-synth"):
        checkpoint_path("vgg")
    with pytest.raises(VineError, match="no shipped config 'unet-huge'"):
        config_path("unet-huge")

    monkeypatch.chdir(tmp_path)
    assert resolve_checkpoint("unet-synth") == resolve_checkpoint("unet-synth.ckpt") == str(ck)
    assert resolve_config("unet-quick.yaml") == str(config_path("unet-quick"))
    # paths are left alone: with a folder, unknown names, and a file that exists (it wins)
    assert resolve_checkpoint("checkpoints/unet-synth.ckpt") == "checkpoints/unet-synth.ckpt"
    assert resolve_checkpoint("vgg.ckpt") == "vgg.ckpt"
    assert resolve_config("{trainer: {max_epochs: 1}}") == "{trainer: {max_epochs: 1}}"
    (tmp_path / "unet-synth.ckpt").write_bytes(b"mine")
    assert resolve_checkpoint("unet-synth.ckpt") == "unet-synth.ckpt"


def test_flag_values_are_rewritten_in_both_spellings():
    from training.commands.lightning import _flag, _rewrite

    argv = ["fit", "--config", "a", "--config=b", "--data.path", "d.h5", "--ckpt_path"]
    assert _rewrite(argv, "--config", str.upper) == ["fit", "--config", "A", "--config=B",
                                                      "--data.path", "d.h5", "--ckpt_path"]
    assert _flag(argv, "--config") == "a" and _flag(argv, "--data.path") == "d.h5"
    assert _flag(argv, "--ckpt_path") is None  # no value after it: LightningCLI's error


def test_predict_with_the_shipped_checkpoint_by_name(tiny4, tmp_path, monkeypatch):
    import h5py

    from training.cli import main
    from training.shipped import checkpoint_path
    from vinedata.masks import masks_scan_ids

    monkeypatch.chdir(tmp_path)  # nothing named unet-synth here: the shipped one is used
    out = tmp_path / "masks.h5"
    assert main(["predict", "--ckpt_path", "unet-synth", "--data.path", str(tiny4), "--out", str(out),
                 "--data.predict_scans", "[scan001]", "--trainer.enable_progress_bar", "false"]) == 0
    assert masks_scan_ids(out) == ["scan001"]
    with h5py.File(out) as f:
        params = json.loads(f.attrs["params"])
    assert params["ckpt"] == str(checkpoint_path("unet-synth")) and params["arch"] == "unet"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["masks.h5"]  # no config.yaml dropped


def test_train_group_lists_every_command_and_compare_takes_overrides_after_dashes(tiny4, tmp_path, capsys):
    from training.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    listing = capsys.readouterr().out
    for cmd in ("fit", "validate", "test", "predict", "compare"):
        assert f"\n    {cmd} " in listing
    # the model check runs before any training; the `--` overrides parse
    with pytest.raises(VineError, match="unknown model 'vgg'"):
        main(["compare", str(tiny4), str(tmp_path / "c"), "--models", "vgg", "--epochs", "1",
              "--", "--data.crop", "32", "--model.arch_kwargs", "{base: 8}"])


def test_run_group_hands_what_follows_dashes_to_a_passthrough_command(tmp_path, monkeypatch):
    from vinedata.cli_util import run_group

    (tmp_path / "echo_cmd.py").write_text(textwrap.dedent('''
        PASSTHROUGH = True
        seen = []
        def add_arguments(p):
            p.add_argument("a")
            p.add_argument("--n", type=int)
            p.set_defaults(passthrough=[])
        def run(args):
            seen.append((args.a, args.n, args.passthrough))
            return 0
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    import echo_cmd

    cmds = {"echo": ("echo_cmd", "echo")}
    assert run_group("t", "", cmds, ["echo", "x", "--n", "3", "--", "--n", "4", "y"]) == 0
    assert run_group("t", "", cmds, ["echo", "x"]) == 0
    assert echo_cmd.seen == [("x", 3, ["--n", "4", "y"]), ("x", None, [])]


def test_class_ids_are_the_argmax_ties_to_the_lowest_class():
    from training.module import class_ids

    logits = torch.randn(2, 6, 9, 11)
    logits[0, :, 0, 0] = 1.0  # a six-way tie
    logits[1, 2:4, 3, 3] = 50.0  # a two-way tie
    ids = class_ids(logits)
    assert torch.equal(ids, logits.argmax(1))
    assert ids[0, 0, 0] == 0 and ids[1, 3, 3] == 2
