"""Offline tools of the robust estimator (docs/REALISTIC_FOG.md): ``ablation`` (the realistic
captures, the ablation table and the ``politof`` subcommands) and ``timing`` (its cost). The
estimator itself is :mod:`politof_node.estimator` (options: :mod:`politof_node.estimator.options`),
its methods :mod:`politof_node.methods.robust`, its calibration
:mod:`politof_node.calibration.robust_fit`.
"""
