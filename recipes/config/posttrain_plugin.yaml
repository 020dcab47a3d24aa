# Post-training of TTP on TactilePlugIn-v1 (recipes/posttrain_plugin.py): the generic recipe's
# config (posttrain.yaml) with task=PlugIn (config/task/PlugIn.yaml) and its own run directory.
defaults:
  - posttrain
  - override task: PlugIn
  - _self_

run_dir: outputs/posttrain_plugin/${now:%Y-%m-%d_%H-%M-%S}
