"""HESR: spectral-normalised x2 grey super-resolution (paper section 3).

Run time (``infer.py``) needs only onnxruntime, numpy and OpenCV. Training (``model.py``,
``train.py``, ``export.py``) needs the ``train`` extra (torch, onnx, onnxscript).
"""
