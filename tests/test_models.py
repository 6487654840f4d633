"""Each architecture: builds from scratch, keeps the input size, and can overfit two images."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.models import create_model, list_models
from training.module import SegModule
from vinedata.errors import VineError

MODELS = ["fcn", "unet", "bisenet", "segformer"]
LR = {"fcn": 1e-2, "unet": 1e-2, "bisenet": 1e-2, "segformer": 3e-3}


def two_images(size: int = 64, seed: int = 0):
    """Two images whose classes are written in their colours (a learnable, known answer):
    background, a vertical cane stripe, a horizontal cordon bar, a post square."""
    rng = np.random.default_rng(seed)
    colours = np.array([[20, 20, 30], [200, 150, 60], [120, 80, 40], [60, 180, 200]], np.float32)
    imgs, masks = [], []
    for k in range(2):
        m = np.zeros((size, size), np.int64)
        c0 = 10 + 25 * k
        m[:, c0:c0 + 6] = 1
        m[40 - 10 * k:48 - 10 * k, :] = 2
        m[5:15, 45 - 30 * k:55 - 30 * k] = 3
        img = colours[m] + rng.normal(0, 8, (size, size, 3))
        imgs.append(np.clip(img, 0, 255).astype(np.uint8).transpose(2, 0, 1))
        masks.append(m)
    return torch.from_numpy(np.stack(imgs)), torch.from_numpy(np.stack(masks))


def test_registry_lists_the_four():
    assert set(MODELS) <= set(list_models())
    with pytest.raises(VineError, match="unknown model 'resnet'"):
        create_model("resnet", 6)


@pytest.mark.parametrize("name", MODELS)
def test_output_keeps_size_of_any_input(name):
    torch.manual_seed(0)
    m = SegModule(arch=name, num_classes=6).eval()
    with torch.no_grad():
        out = m(torch.zeros(1, 3, 50, 70, dtype=torch.uint8))
    assert out.shape == (1, 6, 50, 70)


def test_unet_top_width_widens_only_the_last_expanding_block():
    from training.models.unet import UNet

    plain, wide = UNet(6, base=8, depth=2), UNet(6, base=8, depth=2, top_width=16)
    assert plain.head.in_channels == 8 and wide.head.in_channels == 16
    assert wide.up[-1][0].out_channels == 16 and wide.up[-1][0].in_channels == 16 + 8
    assert [b[0].out_channels for b in wide.up[:-1]] == [b[0].out_channels for b in plain.up[:-1]]
    # 3x3 convs 24->16 and 16->16 with their batch norms, head 16->6, against 24->8, 8->8, 8->6
    extra = (24 * 16 * 9 + 16 * 16 * 9 + 2 * 2 * 16 + 16 * 6 + 6) \
        - (24 * 8 * 9 + 8 * 8 * 9 + 2 * 2 * 8 + 8 * 6 + 6)
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(wide) - count(plain) == extra
    with torch.no_grad():
        assert wide.eval()(torch.zeros(1, 3, 36, 44)).shape == (1, 6, 36, 44)
    for bad in (-1, 0):
        with pytest.raises(ValueError, match="top_width"):
            UNet(6, base=8, top_width=bad)


@pytest.mark.parametrize("name", MODELS)
def test_drives_loss_near_zero_on_two_images(name):
    """Overfitting two images is the smallest proof that gradients reach every layer."""
    torch.manual_seed(0)
    torch.set_num_threads(1)  # one thread: steadier than two on a shared machine
    x, y = two_images()
    m = SegModule(arch=name, num_classes=4)
    opt = torch.optim.Adam(m.parameters(), lr=LR[name])
    loss0 = None
    for step in range(400):
        logits = m(x)
        loss = m.loss(logits, y)
        loss0 = float(loss.detach()) if loss0 is None else loss0
        opt.zero_grad()
        loss.backward()
        opt.step()
        if float(loss.detach()) < 0.05:
            break
    # Accuracy of the same forward pass as the loss (train mode): the claim is about the
    # optimisation; in eval mode batch-norm running statistics still lag after 100 steps.
    acc = float((logits.argmax(1) == y).float().mean())
    assert float(loss) < 0.05, f"{name}: loss {float(loss.detach()):.3f} after {step + 1} steps (from {loss0:.2f})"
    assert acc > 0.97


def test_init_weights_starts_from_a_checkpoints_network(tmp_path):
    """Fine-tuning our own model: the network of a checkpoint (a path or a shipped name)."""
    import pytest
    import torch

    src = SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 4}, input_scale=1.0)
    path = tmp_path / "a.ckpt"
    torch.save({"state_dict": src.state_dict(), "hyper_parameters": dict(src.hparams)}, path)
    m = SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 4}, init_weights=str(path))
    m.on_fit_start()  # what a run's start does (no checkpoint to restore)
    assert all(torch.equal(a, b) for a, b in zip(m.net.state_dict().values(),
                                                 src.net.state_dict().values()))
    top = {"base": 8, "depth": 5, "top_width": 16}  # the shipped network
    shipped = SegModule(arch="unet", arch_kwargs=top, init_weights="unet-synth")
    shipped.on_fit_start()
    fresh = SegModule(arch="unet", arch_kwargs=top)
    assert not torch.equal(shipped.net.state_dict()[next(iter(fresh.net.state_dict()))],
                           fresh.net.state_dict()[next(iter(fresh.net.state_dict()))])
    # once: a later run of the same module (test after fit) keeps the weights it has
    with torch.no_grad():
        next(m.net.parameters()).add_(1.0)
    m.on_test_start()
    assert not torch.equal(next(m.net.parameters()), next(src.net.parameters()))
    with pytest.raises(ValueError, match="does not match"):
        SegModule(arch="fcn", init_weights=str(path)).on_fit_start()
    with pytest.raises(ValueError, match=r"does not match this unet \(0 missing, 0 unexpected, "
                                         r"\d+ other-shaped tensors\): .* \(other arch_kwargs\?\)"):
        SegModule(arch="unet", arch_kwargs={"base": 8, "depth": 5},
                  init_weights="unet-synth").on_fit_start()
    with pytest.raises(VineError, match="no such checkpoint"):
        SegModule(arch="unet", init_weights=str(tmp_path / "gone.ckpt")).on_fit_start()
