"""The torch modules under :mod:`uwbml.models.torch_models`: the Focal-R loss and the networks.

* :func:`focal_r_loss` -- Yang et al. (2021), "Delving into deep imbalanced regression", ICML.
* :class:`MLPNet` -- P3's fully connected net (dense ReLU layers and a linear output).
* :class:`CIRCNNNet` -- a 1-D convolution stack over a TOA-aligned CIR window.
* :class:`RawInputModel` -- a fitted net with its input / target standardisation folded in: raw
  float32 input ``(n, d)`` to the final output ``(n, 1)`` (what ``predict`` and the ONNX export run).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from ..errors import InvalidValueError

__all__ = ["CIRCNNNet", "MLPNet", "RawInputModel", "focal_r_loss"]


# ---------------------------------------------------------------------------------------------
# losses
# ---------------------------------------------------------------------------------------------
def focal_r_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    beta: float = 0.2,
    gamma: float = 1.0,
    base: str = "l1",
    reduction: str = "mean",
) -> torch.Tensor:
    r"""Focal-R regression loss (Yang et al., ICML 2021).

    Y. Yang, K. Zha, Y.-C. Chen, H. Wang, D. Katabi, "Delving into Deep
    Imbalanced Regression", ICML 2021, arXiv:2102.09554, sec. 3 / appendix:
    the focal loss carried over to regression scales each sample's error by a
    factor that grows with the error, so the rare, large errors (NLOS, strong
    multipath) are not drowned by the many small LOS ones.  The paper writes
    the factor as :math:`\sigma(|\beta e_i|)^\gamma`; its reference
    implementation (``weighted_focal_l1_loss`` / ``weighted_focal_mse_loss`` in
    github.com/YyzHarry/imbalanced-regression) uses the zero-centred
    :math:`2\sigma(\beta|e_i|) - 1` (equal to :math:`\tanh(\beta|e_i|/2)`),
    which is what is computed here:

    .. math::

        L = \frac{1}{n} \sum_i \left(2\sigma(\beta |e_i|) - 1\right)^\gamma \, \ell(e_i),
        \qquad e_i = \hat y_i - y_i,\quad
        \ell(e) = |e| \ (\text{base="l1"}) \ \text{or}\ e^2 \ (\text{base="l2"}).

    Defaults ``beta=0.2, gamma=1`` are the reference implementation's.  The
    estimators apply it to standardised targets, so ``beta`` is in units of the
    training target's standard deviation.

    Parameters
    ----------
    pred, target : Tensor of the same shape
    beta : float, > 0
    gamma : float, >= 0
    base : {"l1", "l2"}
    reduction : {"mean", "none"}

    Returns
    -------
    Tensor
        Scalar for ``reduction="mean"``, else the per-element loss.
    """
    if base not in ("l1", "l2"):
        raise InvalidValueError(f"focal_r_loss: base must be 'l1' or 'l2', got {base!r}")
    if reduction not in ("mean", "none"):
        raise InvalidValueError(f"focal_r_loss: reduction must be 'mean' or 'none', got {reduction!r}")
    abs_err = torch.abs(pred - target)
    per = abs_err if base == "l1" else abs_err * abs_err
    per = per * (2.0 * torch.sigmoid(beta * abs_err) - 1.0) ** gamma
    return per.mean() if reduction == "mean" else per


# ---------------------------------------------------------------------------------------------
# modules
# ---------------------------------------------------------------------------------------------
class MLPNet(nn.Module):
    """Dense ReLU layers + a linear output: ``(n, d) -> (n, 1)``."""

    def __init__(self, n_features: int, hidden_sizes: Sequence[int], dropout: float) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_features
        for h in hidden_sizes:
            layers += [nn.Linear(width, int(h)), nn.ReLU()]
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
            width = int(h)
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class CIRCNNNet(nn.Module):
    """Conv1d + ReLU + MaxPool blocks over a ``(n, L)`` window, then dense head: ``-> (n, 1)``.

    'same' padding and ``ceil_mode`` pooling keep any window length >= 1 valid;
    the flattened feature map keeps the position relative to the TOA (index
    ``before`` of the window), which carries the ranging error.
    """

    def __init__(
        self,
        n_features: int,
        channels: Sequence[int],
        kernel_size: int,
        pool: int,
        hidden: int,
        dropout: float,
    ) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        c_in, length = 1, n_features
        for c in channels:
            blocks += [
                nn.Conv1d(c_in, int(c), kernel_size, padding=kernel_size // 2),
                nn.ReLU(),
            ]
            if pool > 1:
                blocks.append(nn.MaxPool1d(pool, ceil_mode=True))
                length = math.ceil(length / pool)
            c_in = int(c)
        self.features = nn.Sequential(*blocks)
        head: list[nn.Module] = [nn.Linear(c_in * length, hidden), nn.ReLU()]
        if dropout > 0:
            head.append(nn.Dropout(dropout))
        head.append(nn.Linear(hidden, 1))
        self.head = nn.Sequential(*head)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.features(x.unsqueeze(1))
        return self.head(torch.flatten(h, 1))


class RawInputModel(nn.Module):
    """Raw float32 input -> final output, the scalers folded in (``predict`` and ONNX)."""

    def __init__(
        self,
        core: nn.Module,
        x_mean: np.ndarray,
        x_std: np.ndarray,
        y_mean: float,
        y_std: float,
        probability: bool,
    ) -> None:
        super().__init__()
        self.core = core
        self.probability = probability
        self.register_buffer("x_mean", torch.as_tensor(x_mean, dtype=torch.float32).reshape(1, -1))
        self.register_buffer("x_std", torch.as_tensor(x_std, dtype=torch.float32).reshape(1, -1))
        self.register_buffer("y_mean", torch.tensor([[y_mean]], dtype=torch.float32))
        self.register_buffer("y_std", torch.tensor([[y_std]], dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.core((x - self.x_mean) / self.x_std)
        if self.probability:
            return torch.sigmoid(z)
        return z * self.y_std + self.y_mean
