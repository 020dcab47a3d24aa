"""contact_events: a body's load from SAPIEN's contacts (a box resting, a box pressed)."""

import numpy as np
import pytest

from ttp_rl.envs.contact_events import ForceFilter, tangential_speed

pytestmark = pytest.mark.sim


def _scene():
    from ttp_rl.envs.vulkan import import_sapien

    sapien = import_sapien()
    scene = sapien.Scene()
    scene.set_timestep(1 / 100)
    ground = scene.add_ground(0.0)
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=[0.02, 0.02, 0.02], density=1000.0)
    builder.initial_pose = sapien.Pose(p=[0, 0, 0.02])
    box = builder.build(name="box")
    return sapien, scene, ground, box


def _body(entity):
    from ttp_rl.envs.vulkan import import_sapien

    sapien = import_sapien()
    for kind in (sapien.physx.PhysxRigidDynamicComponent, sapien.physx.PhysxRigidStaticComponent):
        comp = entity.find_component_by_type(kind)
        if comp is not None:
            return comp
    raise AssertionError(entity)


def test_a_resting_box_carries_its_weight():
    from ttp_rl.envs.contact_events import body_load, pair_load

    sapien, scene, ground, box = _scene()
    for _ in range(50):
        scene.step()
    contacts = scene.get_contacts()
    body, floor = _body(box), _body(ground)
    load = body_load(contacts, body, inv_dt=100.0)
    weight = body.mass * 9.81
    assert load.total == pytest.approx(weight, rel=0.02)
    np.testing.assert_allclose(load.net, [0, 0, weight], atol=0.02 * weight)
    assert (load.points[:, 2] < 1e-3).all()  # on the floor
    assert len(pair_load(contacts, body, floor, inv_dt=100.0)) == len(load)
    assert len(body_load(contacts, body, inv_dt=100.0, exclude=(floor,))) == 0
    down = body_load(contacts, floor, inv_dt=100.0)  # the floor's view: pushed down
    np.testing.assert_allclose(down.net, [0, 0, -weight], atol=0.02 * weight)


def test_filter_and_speed():
    f = ForceFilter(0.5)
    assert f.update(4.0) == 2.0 and f.update(0.0) == 1.0 and f.peak == 2.0
    f.reset()
    assert f.value == 0.0 and f.peak == 0.0
    with pytest.raises(ValueError, match="alpha"):
        ForceFilter(0.0)
    assert tangential_speed([3.0, 4.0, 5.0], [0.0, 0.0, 1.0]) == pytest.approx(5.0)
