"""Training and evaluation: the torch networks, their ONNX export, the benchmark and model cards.

Needs the ``train`` extra (torch, onnx) for training and export; nothing here is imported by the
daemon, the replay sources or ``mocapfilter clean`` (the runtime half is the package above:
inference, streaming, windows, cleanfile, corruption, plot).
"""
