"""Training the bundled segmenter (needs the ``train`` extra: torch, onnx).

Modules: :mod:`~uwrange.training.deeplab` (the DeepLabv3+ model),
:mod:`~uwrange.training.samples` (training scenes rendered with :mod:`uwrange.synth`),
:mod:`~uwrange.training.train` (the one training command) and
:mod:`~uwrange.training.export` (ONNX export and model card). Nothing here is needed at run
time; importing this package does not import torch.
"""
