"""Network architectures: the Table 1 CNN (TGCNN / TTCNN, Sec. 4.3.2) and the MLP of the Table 3
"NN" variant.

Both take one face per sample, as its normalised 600-vector ``(B, 600)`` or its 20×30 feature
image ``(B, 1, 20, 30)`` (Sec. 4.2; the CNN packs the vector row-major, as
:func:`toothseg.features.to_images` does, the MLP reads it flat); both return unnormalised class scores ``(B, C)``
(the softmax of Table 1 is applied by the loss in training and by :func:`torch.softmax` at
inference).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..features import IMAGE_SHAPE, N_FEATURES

__all__ = ["Ignore", "TableOneCNN", "MLP", "ARCHITECTURES", "build_net", "class_probabilities"]

Ignore = tuple[tuple[int, int], ...]
"""Column ranges ``(start, stop)`` of the 600-vector a network zeroes (reads as absent)."""


class _FaceNet(nn.Module):
    """Common input handling: the 600-vector, with the column ranges ``ignore = ((start, stop), ...)``
    zeroed (how the Guo et al. variant of Table 3 goes without the COORD block, and a model
    without a feature block it does not pay for). The mask is a buffer, saved with the weights."""

    def __init__(self, n_classes: int, ignore: Ignore = ()) -> None:
        super().__init__()
        self.n_classes = n_classes
        mask = torch.ones(N_FEATURES)
        for start, stop in ignore:
            mask[start:stop] = 0.0
        self.register_buffer("input_mask", mask)

    def _inputs(self, x: torch.Tensor) -> torch.Tensor:
        return x.reshape(-1, N_FEATURES) * self.input_mask


class TableOneCNN(_FaceNet):
    """Table 1: conv 3×5,16 → conv 3×3,32 → 2×2 max pool → conv 3×3,64 → conv 3×3,128 → 2×2 max
    pool → fc 100 → dropout 0.5 → fc ``n_classes``; every layer but the last followed by a PReLU
    with one slope per channel (Eq. 6–7). Convolutions are unpadded (Caffe's default), so the
    20×30 image shrinks to 18×26, 16×24, 8×12, 6×10, 4×8, 2×4 (×128 = 1024 inputs to fc1).
    """

    def __init__(self, n_classes: int, ignore: Ignore = ()) -> None:
        super().__init__(n_classes, ignore)
        self.features = nn.Sequential(
            nn.Conv2d(1, 16, (3, 5)), nn.PReLU(16),
            nn.Conv2d(16, 32, 3), nn.PReLU(32),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 64, 3), nn.PReLU(64),
            nn.Conv2d(64, 128, 3), nn.PReLU(128),
            nn.MaxPool2d(2),
        )
        h, w = IMAGE_SHAPE
        h, w = (h - 2 - 2) // 2, (w - 4 - 2) // 2  # conv1, conv2, pool1
        h, w = (h - 2 - 2) // 2, (w - 2 - 2) // 2  # conv3, conv4, pool2
        self.classifier = nn.Sequential(
            nn.Flatten(), nn.Linear(128 * h * w, 100), nn.PReLU(100),
            nn.Dropout(0.5), nn.Linear(100, n_classes),
        )
        self.to(memory_format=torch.channels_last)  # oneDNN runs these small convolutions ~2x faster

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: (B, 1, 20, 30) or (B, 600) normalised features → (B, n_classes) scores."""
        return self.classifier(self.features(self._inputs(x).reshape(-1, 1, *IMAGE_SHAPE)))


class MLP(_FaceNet):
    """Table 3 "NN": a fully connected network on the 600-vector (the paper's Fig. 12a is not in
    the text we have; here 600 → 512 → 256 → 128 → ``n_classes``, PReLU, dropout 0.5 before the
    output layer)."""

    def __init__(
        self, n_classes: int, ignore: Ignore = (), hidden: tuple[int, ...] = (512, 256, 128)
    ) -> None:
        super().__init__(n_classes, ignore)
        layers: list[nn.Module] = []
        width = N_FEATURES
        for h in hidden:
            layers += [nn.Linear(width, h), nn.PReLU(h)]
            width = h
        layers += [nn.Dropout(0.5), nn.Linear(width, n_classes)]
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: (B, 600) or (B, 1, 20, 30) normalised features → (B, n_classes) scores."""
        return self.layers(self._inputs(x))


ARCHITECTURES: dict[str, type[_FaceNet]] = {"cnn": TableOneCNN, "mlp": MLP}


def build_net(arch: str, n_classes: int, ignore: Ignore = ()) -> nn.Module:
    """A fresh network of architecture ``arch`` ("cnn" = Table 1, "mlp" = Table 3 NN) that
    ignores the feature column ranges ``ignore``."""
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {arch!r}; expected one of {sorted(ARCHITECTURES)}")
    return ARCHITECTURES[arch](n_classes, ignore)


@torch.no_grad()
def class_probabilities(net: nn.Module, x: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """Softmax output (Table 1's last layer) of ``net`` in eval mode for normalised features
    ``x`` (N, 600) → (N, n_classes) float32."""
    was_training = net.training
    net.eval()
    out = np.empty((len(x), net.n_classes), dtype=np.float32)
    for s in range(0, len(x), batch_size):
        xb = torch.from_numpy(np.ascontiguousarray(x[s : s + batch_size], dtype=np.float32))
        out[s : s + batch_size] = torch.softmax(net(xb), dim=1).numpy()
    net.train(was_training)
    return out
