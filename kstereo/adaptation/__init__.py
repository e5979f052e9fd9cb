"""Self-supervised adaptation of the refiner to a user's own camera (``python -m kstereo.adapt``).

:mod:`~kstereo.adaptation.data` turns unlabelled pairs into prepared records (the pipeline's
frozen parts run once), :mod:`~kstereo.adaptation.module` trains the regression branch on the
photometric objective with a pull toward the starting weights, :mod:`~kstereo.adaptation.report`
gives the self-supervised figures before and after, :mod:`~kstereo.adaptation.run` ties them
into one resumable run. See ``docs/adapting.rst``.
"""

from kstereo.adaptation.data import AdaptationData, PairSpec, prepare_record, read_ndisp, recording_pairs, scene_pairs
from kstereo.adaptation.module import AdaptationModule, AdaptationReport, adapted_names, plot_adaptation_curves
from kstereo.adaptation.report import adapted_outputs, pooled, self_supervised_figures, write_report
from kstereo.adaptation.run import adapt, compose_config

__all__ = [
    "AdaptationData",
    "AdaptationModule",
    "AdaptationReport",
    "PairSpec",
    "adapt",
    "adapted_names",
    "adapted_outputs",
    "compose_config",
    "plot_adaptation_curves",
    "pooled",
    "prepare_record",
    "read_ndisp",
    "recording_pairs",
    "scene_pairs",
    "self_supervised_figures",
    "write_report",
]
