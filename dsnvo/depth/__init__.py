"""dsnvo.depth: the only package that imports torch.

Modules (import them directly; nothing is imported here so ``import dsnvo.depth``
stays cheap):

* :mod:`~dsnvo.depth.encoders`, :mod:`~dsnvo.depth.dsn` - the DSN (``build_dsn``,
  ``ENCODERS``, ``count_parameters``);
* :mod:`~dsnvo.depth.losses` - SIDE losses (``get_loss``);
* :mod:`~dsnvo.depth.normals` - surface-normals head, GT normals (Eq. MMQ2), 2.5D loss;
* :mod:`~dsnvo.depth.sparse` - sparse-depth sampling (Eq. prob1) and closing densification;
* :mod:`~dsnvo.depth.metrics`, :mod:`~dsnvo.depth.evaluate` - depth metrics, ``dsnvo depth-eval``;
* :mod:`~dsnvo.depth.train_config` (options, torch-free), :mod:`~dsnvo.depth.samples` (data,
  augmentation, batches), :mod:`~dsnvo.depth.train` (the loop), :mod:`~dsnvo.depth.checkpoint` -
  ``dsnvo train`` (its adapter is :mod:`dsnvo.cli.depth`), checkpoints;
* :mod:`~dsnvo.depth.providers` - ``DepthProvider`` protocol and ``make_provider``;
* :mod:`~dsnvo.depth.info` - ``dsnvo depth info``.
"""
