"""Post-training of TTP on the simulated PlugIn task (TactilePlugIn-v1), evaluated ID and OOD.

    python recipes/posttrain_plugin.py                          # pre-trained init (init=auto)
    python recipes/posttrain_plugin.py init=none                # "w/o pre-training"
    python recipes/posttrain_plugin.py tactile=false            # tactile-blind baseline
    python recipes/posttrain_plugin.py init=outputs/pretrain_bc/RUN
    python recipes/posttrain_plugin.py task.env.clearance=2.0e-4  # tight, paper-like clearance

PlugIn's named entry point of the generic recipe (:mod:`posttrain`; ``python
recipes/posttrain.py task=PlugIn`` runs the same): its config is ``posttrain.yaml`` with
``task=PlugIn`` (``config/task/PlugIn.yaml``: the task's and the expert's defaults, 24 demos,
300 steps, 50 evaluation episodes per split; ``task=PlugInAxial`` is the former design) and its
run directory under ``outputs/posttrain_plugin/``. ``<run_dir>/metrics.json`` holds
``id_success``, ``ood_success``, ``expert_id_success``, ``expert_ood_success``,
``episodes_per_split``, ``wall_s`` and the details.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _config_check import check_overrides  # noqa: E402
from posttrain import CONFIG_DIR, run  # noqa: E402

__all__ = ["CONFIG_DIR", "run", "main"]


@hydra.main(config_path="config", config_name="posttrain_plugin", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "posttrain_plugin.yaml")
    main()
