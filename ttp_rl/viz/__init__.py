"""See it: rerun logging of rollouts, predictions and dataset episodes, tactile heatmaps on the hands.

- :class:`RerunLogger` (:mod:`ttp_rl.viz.rerun_log`): one ``rerun.RecordingStream`` of its own
  writing an ``.rrd`` file (or streaming to a viewer), one control step per ``log_step``.
- :func:`log_rollout`, :func:`log_predictions` (:mod:`ttp_rl.viz.rollout`) and
  :func:`log_dataset_episode` (:mod:`ttp_rl.viz.dataset`, also
  ``python -m ttp_rl.viz.dataset DIR --episode N --out FILE.rrd``).
- :func:`render_tactile_png` (:mod:`ttp_rl.viz.export`): a headless PNG of the heatmap on the
  two hands.
- :class:`TactileHands` / :class:`TaxelInterpolator` / :func:`tactile_colors`: the hand meshes,
  the taxel -> vertex interpolation and the colour map underneath.

rerun and matplotlib are imported lazily, when something is logged or rendered.

>>> import torch
>>> from ttp_rl.viz import log_rollout
>>> log_rollout("/tmp/rollout.rrd", tactile=torch.rand(10, 2, 351))  # doctest: +SKIP
PosixPath('/tmp/rollout.rrd')
"""

from importlib import import_module

# name -> submodule. Loaded on first access (PEP 562), so that ``python -m ttp_rl.viz.dataset`` /
# ``python -m ttp_rl.viz.export`` do not import their own module twice, and ``import ttp_rl.viz``
# stays cheap.
_EXPORTS: dict[str, str] = {
    "COLORMAPS": "heatmap",
    "NO_DATA_COLOR": "heatmap",
    "TaxelInterpolator": "heatmap",
    "colormap_table": "heatmap",
    "tactile_colors": "heatmap",
    "TactileHands": "hands",
    "RerunLogger": "rerun_log",
    "log_predictions": "rollout",
    "log_rollout": "rollout",
    "rollout_arrays": "rollout",
    "log_dataset_episode": "dataset",
    "render_tactile_png": "export",
    "render_dataset_frame": "export",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'ttp_rl.viz' has no attribute {name!r}")
    value = getattr(import_module(f"ttp_rl.viz.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
