"""Point-cloud networks for whole crowns: one crown's points and normals in its
tooth-local frame, ``(B, 6, N)``, to unnormalised class scores ``(B, C)``.

Two architectures, chosen by measurement (docs/RESULTS.md, "Crown classifier"):

* :class:`PointNetCrown`: a shared per-point MLP, max- and mean-pooled (PointNet, Qi et al. 2017);
* :class:`EdgeConvCrown`: two EdgeConv layers on the k-nearest-neighbour graph of the points
  (DGCNN, Wang et al. 2019; the per-tooth second stage of TGNet, Ben-Hamadou et al. 2023, is of
  this family), then the same pooling and head.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PointNetCrown", "EdgeConvCrown", "CROWN_ARCHITECTURES", "build_crown_net"]


def _mlp1d(sizes: list[int]) -> nn.Sequential:
    """1×1 convolutions with batch norm and ReLU between ``sizes``."""
    layers: list[nn.Module] = []
    for a, b in zip(sizes, sizes[1:]):
        layers += [nn.Conv1d(a, b, 1, bias=False), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class _Head(nn.Module):
    """Max- and mean-pooled point features → two fully connected layers → ``n_classes``."""

    def __init__(self, width: int, n_classes: int) -> None:
        super().__init__()
        self.fc = nn.Sequential(
            nn.Linear(2 * width, 256, bias=False), nn.BatchNorm1d(256), nn.ReLU(inplace=True), nn.Dropout(0.3),
            nn.Linear(256, 128, bias=False), nn.BatchNorm1d(128), nn.ReLU(inplace=True), nn.Linear(128, n_classes),
        )

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.cat([f.amax(dim=2), f.mean(dim=2)], dim=1))


class PointNetCrown(nn.Module):
    """PointNet: per-point MLP 6 → 64 → 128 → 256, pooled, head."""

    def __init__(self, n_classes: int, width: int = 256) -> None:
        super().__init__()
        self.n_classes = n_classes
        self.points = _mlp1d([6, 64, 128, width])
        self.head = _Head(width, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.points(x))


def _edge_features(x: torch.Tensor, k: int) -> torch.Tensor:
    """(B, C, N) → (B, 2C, N, k): each point's feature and its offsets to its k nearest
    neighbours in feature space (DGCNN's edge function)."""
    b, c, n = x.shape
    pts = x.transpose(1, 2)  # (B, N, C)
    idx = torch.cdist(pts, pts).topk(k, dim=2, largest=False).indices  # (B, N, k)
    flat = (idx + n * torch.arange(b, device=x.device).view(b, 1, 1)).reshape(-1)
    nb = pts.reshape(b * n, c)[flat].view(b, n, k, c)
    centre = pts.unsqueeze(2).expand(b, n, k, c)
    return torch.cat([centre, nb - centre], dim=3).permute(0, 3, 1, 2)


class EdgeConvCrown(nn.Module):
    """DGCNN: EdgeConv 6 → 64 (kNN on the points), EdgeConv 64 → 64 (kNN on the features),
    per-point MLP 128 → 256, pooled, head."""

    def __init__(self, n_classes: int, k: int = 16, width: int = 256) -> None:
        super().__init__()
        self.n_classes = n_classes
        self.k = k
        self.edge1 = nn.Sequential(nn.Conv2d(12, 64, 1, bias=False), nn.BatchNorm2d(64), nn.LeakyReLU(0.2))
        self.edge2 = nn.Sequential(nn.Conv2d(128, 64, 1, bias=False), nn.BatchNorm2d(64), nn.LeakyReLU(0.2))
        self.points = _mlp1d([128, width])
        self.head = _Head(width, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = self.edge1(_edge_features(x, self.k)).amax(dim=3)
        f2 = self.edge2(_edge_features(f1, self.k)).amax(dim=3)
        return self.head(self.points(torch.cat([f1, f2], dim=1)))


CROWN_ARCHITECTURES = {"pointnet": PointNetCrown, "edgeconv": EdgeConvCrown}


def build_crown_net(arch: str, n_classes: int) -> nn.Module:
    """A fresh crown network by name (:data:`CROWN_ARCHITECTURES`)."""
    return CROWN_ARCHITECTURES[arch](n_classes)
