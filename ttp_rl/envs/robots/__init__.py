"""ManiSkill robot descriptions authored in ttp_rl: arms with the hands of the paper's datasets.

- :mod:`ttp_rl.envs.robots.panda_inspire`: ManiSkill's panda arm with the Inspire RH56DFX right
  hand at its flange (agent uid ``"panda_inspire_right"``), the URDF composed at import from the
  two bundled ManiSkill URDFs;
- :mod:`ttp_rl.envs.robots.rate_limited`: the hand's joint-position controller, its target's
  change per control step limited (the mimic tendons diverge under large jumps);
- :mod:`ttp_rl.envs.robots.inspire_arrays`: where the Inspire RH56DFTP's 17 piezoresistive
  arrays sit on that hand's links (:class:`~ttp_rl.envs.pads.TactilePadConfig`, plain data).

Lazy: importing this package imports neither sapien nor mani_skill (and does not import its
submodules). ``import ttp_rl.envs.robots.panda_inspire`` imports them (after
:func:`ttp_rl.envs.vulkan.import_sapien`) and registers the agent;
``ttp_rl.envs.robots.inspire_arrays`` stays sapien-free.
"""
