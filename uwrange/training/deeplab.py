"""DeepLabv3+ with a MobileNetV2 backbone (PyTorch), sized for a 2-core CPU.

Architecture (Chen et al. 2018), output stride 16:

* **Backbone**: MobileNetV2 (Sandler et al. 2018) with a width multiplier ``width``; the last
  stride-2 stage runs at stride 1 with dilation 2 instead, so the high-level features are at
  1/16 of the input; the low-level features are taken after the 1/4-resolution stage.
* **ASPP**: a 1x1 branch, three 3x3 atrous branches (rates ``atrous_rates``, (6, 12, 18) at
  output stride 16 in the paper) and an image-pooling branch, concatenated and projected.
* **Decoder**: ASPP output upsampled x4, concatenated with the 1x1-projected low-level
  features, two 3x3 convolutions, a 1x1 classifier, and a bilinear x4 upsampling to the input
  size.

The ASPP and decoder 3x3 convolutions are depthwise-separable (depthwise 3x3 + pointwise
1x1), as in the paper's "Xception" variant: about 5x faster than regular convolutions on
this CPU (``docs/costs.md`` §4.2).

References
----------
L.-C. Chen, Y. Zhu, G. Papandreou, F. Schroff, H. Adam, "Encoder-Decoder with Atrous
Separable Convolution for Semantic Image Segmentation", ECCV 2018.
M. Sandler, A. Howard, M. Zhu, A. Zhmoginov, L.-C. Chen, "MobileNetV2: Inverted Residuals and
Linear Bottlenecks", CVPR 2018.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from uwrange.errors import InputError
from uwrange.io.formats import to_jsonable

__all__ = ["DeepLabConfig", "DeepLabV3Plus", "MobileNetV2Backbone", "make_divisible"]

# MobileNetV2 inverted-residual stages: (expansion t, channels c, repeats n, stride s).
_MOBILENETV2_STAGES = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),  # -> stride 4: low-level features
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),  # stride 2 replaced by dilation 2 for output stride 16
    (6, 320, 1, 1),
)
_LOW_LEVEL_STAGE = 1
#: Encoders of :class:`DeepLabConfig` ``backbone``.
BACKBONES = ("mobilenetv2", "efficientnet-lite0")


def make_divisible(value: float, divisor: int = 8) -> int:
    """Round a channel count to a multiple of ``divisor``, never below 90 % of ``value``.

    This is MobileNet's rule for width-multiplied channel counts (``_make_divisible`` in the
    reference implementation).
    """
    rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if rounded < 0.9 * value:
        rounded += divisor
    return rounded


@dataclass(frozen=True)
class DeepLabConfig:
    """Hyper-parameters of :class:`DeepLabV3Plus` (stored in checkpoints and model cards).

    Attributes
    ----------
    num_classes : int
        Output classes.
    width : float
        MobileNetV2 width multiplier (0.35, 0.5, 0.75, 1.0, ...).
    atrous_rates : tuple of int
        Dilation rates of the three ASPP 3x3 branches (output stride 16).
    aspp_channels : int
        Channels of every ASPP branch and of the ASPP projection.
    low_level_channels : int
        Channels of the projected low-level features.
    decoder_channels : int
        Channels of the decoder's two 3x3 convolutions.
    backbone : {"mobilenetv2", "efficientnet-lite0"}
        The encoder: MobileNetV2 with ``width`` (trained from scratch), or EfficientNet-Lite0
        (:mod:`uwrange.training.efficientnet`, ImageNet weights; ``width`` is not used).
    encoder_last_block : int
        EfficientNet-Lite0 only: the last MBConv block kept (10 = 112 channels at stride 16).
    """

    num_classes: int = 2
    width: float = 0.5
    atrous_rates: tuple[int, int, int] = (6, 12, 18)
    aspp_channels: int = 128
    low_level_channels: int = 32
    decoder_channels: int = 128
    backbone: str = "mobilenetv2"
    encoder_last_block: int = 10

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise InputError(f"expected backbone one of {', '.join(BACKBONES)}, got {self.backbone!r}")
        if self.num_classes < 2:
            raise InputError(f"expected num_classes >= 2, got {self.num_classes}")
        if not 0.1 <= self.width <= 2.0:
            raise InputError(f"expected width multiplier in [0.1, 2], got {self.width}")
        if len(self.atrous_rates) != 3 or min(self.atrous_rates) < 1:
            raise InputError(f"expected 3 atrous rates >= 1, got {self.atrous_rates}")
        for name in ("aspp_channels", "low_level_channels", "decoder_channels"):
            if getattr(self, name) < 1:
                raise InputError(f"expected {name} >= 1, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        """Plain-types mapping (YAML/JSON-ready)."""
        return to_jsonable(self)

    @classmethod
    def from_dict(cls, data: dict) -> DeepLabConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(data)
        d["atrous_rates"] = tuple(d.get("atrous_rates", (6, 12, 18)))
        return cls(**d)


def _conv_bn_relu(cin: int, cout: int, kernel: int, *, stride: int = 1, dilation: int = 1,
                  groups: int = 1, relu6: bool = False) -> nn.Sequential:
    padding = dilation * (kernel - 1) // 2
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, padding, dilation=dilation, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU6(inplace=True) if relu6 else nn.ReLU(inplace=True),
    )


def _separable(cin: int, cout: int, *, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 (dilated) + pointwise 1x1, each with batch norm and ReLU."""
    return nn.Sequential(
        _conv_bn_relu(cin, cin, 3, dilation=dilation, groups=cin),
        _conv_bn_relu(cin, cout, 1),
    )


class _InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expand, 3x3 depthwise (stride/dilation), 1x1 linear project."""

    def __init__(self, cin: int, cout: int, *, stride: int, dilation: int, expansion: int) -> None:
        super().__init__()
        hidden = cin * expansion
        layers: list[nn.Module] = []
        if expansion != 1:
            layers.append(_conv_bn_relu(cin, hidden, 1, relu6=True))
        layers += [
            _conv_bn_relu(hidden, hidden, 3, stride=stride, dilation=dilation, groups=hidden, relu6=True),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.block(x)
        return x + out if self.residual else out


class MobileNetV2Backbone(nn.Module):
    """MobileNetV2 feature extractor at output stride 16.

    Parameters
    ----------
    width : float
        Width multiplier applied to every stage's channels (rounded to multiples of 8).

    Notes
    -----
    ``forward`` returns ``(low, high)``: low-level features at 1/4 of the input (after the
    24-channel stage) and high-level features at 1/16 (after the 320-channel stage). The
    stride-2 of the 160-channel stage is replaced by dilation 2 in its blocks (the atrous
    trick of DeepLab), keeping the receptive field without further down-sampling.
    """

    def __init__(self, width: float = 0.5) -> None:
        super().__init__()
        cin = make_divisible(32 * width)
        self.stem = _conv_bn_relu(3, cin, 3, stride=2, relu6=True)
        stages = []
        stride_so_far, dilation = 2, 1
        for t, c, n, s in _MOBILENETV2_STAGES:
            cout = make_divisible(c * width)
            if stride_so_far * s > 16:  # output stride 16: dilate instead of striding
                stage_stride, next_dilation = 1, dilation * s
            else:
                stage_stride, next_dilation = s, dilation
                stride_so_far *= s
            blocks = []
            for i in range(n):
                # The first block of a dilated stage still uses the previous dilation.
                blocks.append(_InvertedResidual(
                    cin, cout, stride=stage_stride if i == 0 else 1,
                    dilation=dilation if i == 0 else next_dilation, expansion=t,
                ))
                cin = cout
            dilation = next_dilation
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        self.low_channels = make_divisible(_MOBILENETV2_STAGES[_LOW_LEVEL_STAGE][1] * width)
        self.high_channels = cin

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        low = x
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i == _LOW_LEVEL_STAGE:
                low = x
        return low, x


class _ASPP(nn.Module):
    """Atrous spatial pyramid pooling with separable atrous branches and image pooling."""

    def __init__(self, cin: int, cout: int, rates: Sequence[int]) -> None:
        super().__init__()
        self.branches = nn.ModuleList(
            [_conv_bn_relu(cin, cout, 1)] + [_separable(cin, cout, dilation=r) for r in rates]
        )
        # Image pooling: global average -> 1x1 conv; no batch norm on a 1x1 map (batch-1
        # statistics would be degenerate), a bias instead.
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, cout, 1), nn.ReLU(inplace=True))
        self.project = nn.Sequential(_conv_bn_relu(cout * (len(rates) + 2), cout, 1), nn.Dropout(0.1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = [branch(x) for branch in self.branches]
        pooled = self.pool(x).expand(-1, -1, x.shape[2], x.shape[3])
        return self.project(torch.cat(feats + [pooled], dim=1))


class DeepLabV3Plus(nn.Module):
    """DeepLabv3+ (MobileNetV2 backbone, output stride 16) returning per-class logits.

    Parameters
    ----------
    config : DeepLabConfig, optional
        Hyper-parameters; defaults to ``DeepLabConfig()``.

    Notes
    -----
    Input ``(N, 3, H, W)`` float (normalised image), output ``(N, C, H, W)`` logits at the
    input resolution. ``H`` and ``W`` should be multiples of 16 (the output stride) so that
    the decoder's x4 upsampling lands exactly on the low-level grid; multiples of 32 are also
    the fastest in onnxruntime (``docs/costs.md`` §4.2).
    """

    def __init__(self, config: DeepLabConfig | None = None) -> None:
        super().__init__()
        self.config = config or DeepLabConfig()
        c = self.config
        if c.backbone == "efficientnet-lite0":
            from uwrange.training.efficientnet import EfficientNetLite0Encoder

            self.backbone = EfficientNetLite0Encoder(c.encoder_last_block)
        else:
            self.backbone = MobileNetV2Backbone(c.width)
        self.aspp = _ASPP(self.backbone.high_channels, c.aspp_channels, c.atrous_rates)
        self.low_project = _conv_bn_relu(self.backbone.low_channels, c.low_level_channels, 1)
        self.decoder = nn.Sequential(
            _separable(c.aspp_channels + c.low_level_channels, c.decoder_channels),
            _separable(c.decoder_channels, c.decoder_channels),
        )
        self.classifier = nn.Conv2d(c.decoder_channels, c.num_classes, 1)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        low, high = self.backbone(x)
        y = self.aspp(high)
        y = F.interpolate(y, size=low.shape[-2:], mode="bilinear", align_corners=False)
        y = self.decoder(torch.cat([y, self.low_project(low)], dim=1))
        y = self.classifier(y)
        return F.interpolate(y, size=size, mode="bilinear", align_corners=False)
