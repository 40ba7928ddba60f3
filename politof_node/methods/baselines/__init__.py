"""Methods the estimator is compared with; each module registers its methods on import
(:mod:`politof_node.methods` imports them; docs/BASELINES.md describes them).

=================================  ======================  ======================================
module                             methods                 family
=================================  ======================  ======================================
``polarization_difference``        ``pdi``,                parallel - cross difference, with a
                                   ``treibitz_schechner``, real DoP (Treibitz & Schechner) or a
                                   ``zhang2022``           complex DoP phasor (Zhang et al.)
``scattering_background``          ``fujimura2020``        scattering phasor from background
                                                           pixels by robust IRLS
``multifrequency``                 ``muraji2019``          same-depth clusters across
                                                           modulation frequencies
``dehaze_depth``                   ``dehaze``              instant dehazing (seed 001) on offsets
=================================  ======================  ======================================

The paired report (not a method) puts every method beside the estimator on the pixels both
give depth on: ``python -m politof_node.cli.report DIR``.
"""
