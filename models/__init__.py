"""Cleaning models. The runtime half, what the daemon and ``mocapfilter clean`` load: ``inference``
(onnxruntime sessions on the shipped ONNX files), ``streaming`` (the live cleaner), ``windows``
(network inputs, the same live and in batch), ``cleanfile`` (recorded files), ``corruption`` (the
simulator behind the bundled sample), ``plot``. Training and the benchmark: ``training``.
"""
