"""int8 prediction (training.quantize): calibration, the int8 network, checkpoints that carry
it, and the command."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from vinedata.errors import VineError

pytestmark = pytest.mark.skipif(
    "x86" not in torch.backends.quantized.supported_engines, reason="no x86 int8 engine")


@pytest.fixture(scope="module")
def tiny4(tmp_path_factory):
    from vinedata.testing import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("q") / "tiny4.h5", n_scans=4)


def _module(seed=0):
    from training.module import SegModule

    torch.manual_seed(seed)
    return SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 2}, input_scale=1.0).eval()


def _checkpoint(model, path):
    import lightning as L

    trainer = L.Trainer(logger=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(model)
    trainer.save_checkpoint(path)
    return path


def test_int8_network_is_quantized_and_agrees_with_the_float_one():
    from training.quantize import calibrate, int8_network

    model = _module()
    g = torch.Generator().manual_seed(1)
    images = [torch.randint(0, 256, (1, 3, 32, 40), dtype=torch.uint8, generator=g)
              for _ in range(6)]
    obs = calibrate(model.net, (model.network_input(x) for x in images))
    assert obs and all("activation_post_process" in k for k in obs)
    q = int8_network(model.net, obs, model.network_input(images[0]))
    kinds = {type(m).__module__ for m in q.modules()}
    assert any("quantized" in k for k in kinds)  # int8 kernels, not the float modules
    with torch.no_grad():
        x = model.network_input(images[3])
        a, b = model.net(x), q(x)
    assert b.dtype == torch.float32 and b.shape == a.shape
    # int8 rounding moves logits by a few per cent of their range, not more
    assert (a - b).abs().max() < 0.1 * (a.max() - a.min())
    assert (a.argmax(1) == b.argmax(1)).float().mean() > 0.9
    # the network it was built from is left float
    assert all(p.dtype == torch.float32 for p in model.net.parameters())


@pytest.mark.skipif("onednn" not in torch.backends.quantized.supported_engines,
                    reason="no oneDNN int8 engine")
def test_onednn_kernels_predict_what_the_x86_engine_does_and_leave_torch_setting_alone():
    from training.quantize import calibrate, int8_network, kernel_engine

    assert kernel_engine() == "onednn"
    model = _module(3)
    g = torch.Generator().manual_seed(4)
    images = [torch.randint(0, 256, (1, 3, 48, 64), dtype=torch.uint8, generator=g)
              for _ in range(5)]
    obs = calibrate(model.net, (model.network_input(x) for x in images))
    before = torch.backends.quantized.engine
    fast = int8_network(model.net, obs, model.network_input(images[0]))
    ref = int8_network(model.net, obs, model.network_input(images[0]), engine="x86")
    assert torch.backends.quantized.engine == before
    assert (fast.int8_engine, ref.int8_engine) == ("onednn", "x86")
    with torch.no_grad():
        x = model.network_input(images[2])
        a, b = fast(x), ref(x)
    # the same qconfig and the same observers: the kernels differ, the classes do not
    assert (a.argmax(1) == b.argmax(1)).float().mean() > 0.999
    assert (a - b).abs().max() < 0.02 * (b.max() - b.min())
    with pytest.raises(VineError, match="no 'nosuch' int8 engine"):
        int8_network(model.net, obs, x, engine="nosuch")


def test_int8_upsampling_runs_in_float_and_matches_the_quantized_kernel():
    import torch.nn.functional as F

    from training.quantize import calibrate, int8_network, interpolate_in_float

    g = torch.Generator().manual_seed(5)
    x = torch.randn(1, 4, 9, 11, generator=g)
    q = torch.quantize_per_tensor(x, 0.03, 70, torch.quint8)
    kw = dict(size=(18, 22), mode="bilinear", align_corners=False)
    a, b = F.interpolate(q, **kw), interpolate_in_float(q, **kw)
    assert b.is_quantized and (b.q_scale(), b.q_zero_point()) == (a.q_scale(), a.q_zero_point())
    assert (a.int_repr().int() - b.int_repr().int()).abs().max() <= 1  # rounding only
    np.testing.assert_array_equal(interpolate_in_float(x, **kw), F.interpolate(x, **kw))
    model = _module()
    xin = model.network_input(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    net = int8_network(model.net, calibrate(model.net, [xin]), xin)
    targets = [n.target for n in net.graph.nodes if n.op == "call_function"]
    assert interpolate_in_float in targets and F.interpolate not in targets


def test_observers_of_another_network_are_refused():
    from training.quantize import calibrate, int8_network
    from training.module import SegModule

    model = _module()
    x = model.network_input(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    obs = calibrate(model.net, [x])
    other = SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 3}).eval()
    with pytest.raises(VineError, match="int8 observers do not match its network"):
        int8_network(other.net, obs, x)
    with pytest.raises(VineError, match="at least one image"):
        calibrate(model.net, [])


def test_quantized_checkpoint_predicts_int8_by_default_and_float32_on_request(tiny4, tmp_path):
    from training.predict import load_model, predict_file
    from training.quantize import OBSERVERS_KEY, quantize_checkpoint
    from vinedata.masks import read_masks

    model = _module()
    src = _checkpoint(model, tmp_path / "float.ckpt")
    dst = quantize_checkpoint(src, tiny4, tmp_path / "int8.ckpt", images=8)
    ck = torch.load(dst, weights_only=False)
    assert ck[OBSERVERS_KEY] and ck["vineskel_card"]["int8_calibration"]["images"] == 8
    assert load_model(src).use_int8() is False  # no observers: float32
    assert load_model(dst, int8=False).use_int8() is False
    m8 = load_model(dst)
    assert m8.use_int8() is True
    x = torch.randint(0, 256, (1, 3, 32, 40), dtype=torch.uint8)
    with torch.no_grad():
        lf, l8 = model(x), m8(x)
    assert not torch.equal(lf, l8) and (lf.argmax(1) == l8.argmax(1)).float().mean() > 0.9
    # a saved module keeps its observers (Lightning's on_save_checkpoint)
    again = _checkpoint(m8, tmp_path / "again.ckpt")
    assert torch.load(again, weights_only=False)[OBSERVERS_KEY].keys() == ck[OBSERVERS_KEY].keys()

    out8 = predict_file(dst, tiny4, tmp_path / "m8.h5", scans=["scan001"], progress=False)
    out32 = predict_file(dst, tiny4, tmp_path / "m32.h5", scans=["scan001"], progress=False,
                         int8=False)
    with h5py.File(out8) as f8, h5py.File(out32) as f32:
        assert json.loads(f8.attrs["params"])["int8"] is True
        assert json.loads(f8.attrs["params"])["int8_engine"] == m8.int8_engine in ("onednn", "x86")
        assert json.loads(f32.attrs["params"])["int8"] is False
    a, b = read_masks(out8, "scan001", "side"), read_masks(out32, "scan001", "side")
    assert a.shape == b.shape and 0.9 < (a == b).mean()
    from vinedata.store import VineFile

    img = VineFile(tiny4).scan("scan001").image("side", "left", 3)
    with torch.no_grad():  # the float32 masks are the float network's arg-max
        ref = model(torch.from_numpy(img.transpose(2, 0, 1))[None]).argmax(1)[0].numpy()
    np.testing.assert_array_equal(b[3], ref)


def test_vine_train_quantize_command_and_its_bad_inputs(tiny4, tmp_path):
    from training.cli import main
    from training.predict import load_model

    src = _checkpoint(_module(), tmp_path / "float.ckpt")
    out = tmp_path / "q.ckpt"
    assert main(["quantize", str(src), str(tiny4), str(out), "--images", "4"]) == 0
    assert load_model(out).use_int8()
    before = out.read_bytes()
    with pytest.raises(VineError, match="exists; pass --overwrite"):
        main(["quantize", str(src), str(tiny4), str(out)])
    with pytest.raises(VineError, match="--images must be >= 1"):
        main(["quantize", str(src), str(tiny4), str(tmp_path / "q2.ckpt"), "--images", "0"])
    with pytest.raises(VineError):
        main(["quantize", str(src), str(tmp_path / "none.h5"), str(tmp_path / "q3.ckpt")])
    assert out.read_bytes() == before
    assert not (tmp_path / "q2.ckpt").exists() and not (tmp_path / "q3.ckpt").exists()
    # vine train predict: int8 by default from it, float32 with --model.int8 false
    for flag, want in (([], True), (["--int8", "false"], False)):
        masks = tmp_path / f"m{want}.h5"
        assert main(["predict", "--ckpt_path", str(out), "--data.path", str(tiny4), "--out",
                     str(masks), "--data.predict_scans", "[scan002]",
                     "--trainer.enable_progress_bar", "false", *flag]) == 0
        with h5py.File(masks) as f:
            assert json.loads(f.attrs["params"])["int8"] is want


def test_shipped_checkpoint_predicts_int8_on_the_cpu():
    from training.predict import load_model

    from training.shipped import checkpoint_path

    m = load_model("unet-synth")
    assert m.use_int8()
    # trained on 612-px images: 2448-px (full preset, the real cameras) images at 1/4
    assert m.train_image_width == 612 and m.scale_for(2448) == pytest.approx(0.25)
    ck = torch.load(checkpoint_path("unet-synth"), weights_only=False)
    cal = ck["vineskel_card"]["int8_calibration"]
    # calibrated on the training seed (5), never on the held-out seed (777) it is scored on
    assert json.loads(cal["dataset_attrs"]["params"])["seed"] == 5
    x = torch.zeros(1, 3, 64, 64, dtype=torch.uint8)
    with torch.no_grad():
        y = m(x)
    assert y.shape == (1, 6, 64, 64) and torch.isfinite(y).all()


# -- the pixel scale of prediction (--scale auto) -----------------------------------------------

def test_auto_scale_brings_images_to_the_training_pixel_scale():
    m = _module()
    assert m.scale_for(2448) == 1.0  # no training width recorded: input_scale
    m.train_image_width = 612
    assert m.scale_for(612) == 1.0 and m.scale_for(2448) == pytest.approx(0.25)
    assert m.scale_for(204) == 1.0  # narrower images are not enlarged
    m.hparams.input_scale = 0.5  # trained on half-size 612-px images
    assert m.scale_for(612) == 0.5 and m.scale_for(1224) == pytest.approx(0.25)
    m.predict_scale = 0.75
    assert m.scale_for(2448) == 0.75
    m.predict_scale, m.hparams.input_scale = "auto", 1.0
    x = torch.randint(0, 256, (1, 3, 64, 160), dtype=torch.uint8)
    m.train_image_width = 40  # a quarter of this width: the network sees a quarter size
    assert m.scale_for(20) == 1.0
    assert m.scaled(x).shape[-2:] == (16, 40)
    with torch.no_grad():
        out = m.predict_step({"image": x, "ref": ["s/side/0"]}, 0)
    assert out["mask"].shape == (1, 64, 160)  # class ids at the input's full size


def test_a_fit_records_its_image_width_and_predict_its_scale(tiny4, tmp_path):
    import lightning as L

    from training.data import VineDataModule
    from training.module import TRAIN_WIDTH_KEY
    from training.predict import check_scale, load_model, predict_file

    dm = VineDataModule(str(tiny4), crop=32, batch_size=4, scale=1.0, num_workers=0)
    model = _module()
    trainer = L.Trainer(max_steps=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0,
                        default_root_dir=tmp_path)
    trainer.fit(model, datamodule=dm)
    ckpt = tmp_path / "fit.ckpt"
    trainer.save_checkpoint(ckpt)
    assert torch.load(ckpt, weights_only=False)[TRAIN_WIDTH_KEY] == 40 == dm.image_width()
    assert load_model(ckpt).train_image_width == 40
    out = predict_file(ckpt, tiny4, tmp_path / "m.h5", scans=["scan000"], progress=False,
                       scale=0.5)
    with h5py.File(out) as f:
        p = json.loads(f.attrs["params"])
    assert p["scale"] == 0.5 and p["train_image_width"] == 40
    for bad in (0, -1, "big", 9):
        with pytest.raises(VineError, match="--scale must be 'auto' or a number"):
            check_scale(bad)
