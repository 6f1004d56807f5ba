"""`sim.tasks.contact_force_between`, the force every contact monitor reads (grip, jam, damage),
checked against physics rather than against itself: an object at rest is carried by a contact
force equal to its weight, pointing up; it pushes its support down as much."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")


@pytest.mark.parametrize("task", ["chip", "fruit"])
def test_a_resting_object_is_carried_by_its_weight_upwards(task):
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.tasks import contact_force_between

    sim = TwinSim(task)
    sim.reset(3)
    for _ in range(30):  # settle under the held command
        sim.tick(sim.command)
    m, d = sim.model, sim.data
    objects = set(int(g) for g in sim.task.obj_geoms)
    table = set(range(m.ngeom)) - objects  # whatever it rests on
    weight = float(m.body_mass[np.unique(m.geom_bodyid[list(objects)])].sum()) * -m.opt.gravity[2]
    up = contact_force_between(m, d, objects, table)  # the support's force on the object
    np.testing.assert_allclose(up, [0.0, 0.0, weight], atol=0.02 * weight + 1e-4)
    down = contact_force_between(m, d, table, objects)  # the object's on its support
    np.testing.assert_allclose(down, -up, atol=1e-9)
