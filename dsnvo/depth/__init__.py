"""dsnvo.depth: the only package that imports torch, by role (import the modules directly; nothing
is imported here so ``import dsnvo.depth`` stays cheap):

* :mod:`~dsnvo.depth.net` - the DSN (:mod:`~dsnvo.depth.net.dsn`, its encoders, the surface-normals
  head), checkpoints and their range calibration, the inference engines, export, ``dsnvo depth info``;
* :mod:`~dsnvo.depth.train` - ``dsnvo train``: options (:mod:`~dsnvo.depth.train.config`, torch-free),
  samples and augmentation, sparse-depth sampling, the SIDE and photometric losses, the loop
  (:mod:`~dsnvo.depth.train.loop`; its CLI adapter is :mod:`dsnvo.cli.depth`);
* :mod:`~dsnvo.depth.eval` - depth metrics, ``dsnvo depth-eval``, reference depth from poses;
* :mod:`~dsnvo.depth.providers` - the ``DepthProvider`` protocol, the ``--depth`` grammar, one
  module per provider kind and the adapters (camera-height scale, online adaptation).
"""
